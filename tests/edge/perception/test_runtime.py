"""The perception runtime off the control path: health for camera failures, back-off, non-blocking poll."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from edge.perception.runtime import PerceptionConfig, PerceptionRuntime
from edge.perception.types import Detection, HealthStatus, PerceptionConfigError

pytestmark = pytest.mark.realtime

FRAME = np.zeros((48, 64, 3), np.uint8)


def config(**kw: object) -> PerceptionConfig:
    base: dict[str, object] = {
        "model_path": Path("unused.onnx"),
        "model_sha256": "0" * 64,
        "source": "0",
        "stall_timeout_s": 0.15,
        "reopen_min_s": 0.02,
        "reopen_max_s": 0.16,
    }
    base.update(kw)
    return PerceptionConfig(**base)  # type: ignore[arg-type]


def wait_for(cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.005)


class FakeDetector:
    def __init__(self, delay_s: float = 0.0, fail: bool = False) -> None:
        self.delay_s = delay_s
        self.fail = fail
        self.calls = 0

    def detect(self, frame_bgr: np.ndarray, t_ns: int) -> list[Detection]:
        self.calls += 1
        if self.delay_s:
            time.sleep(self.delay_s)
        if self.fail:
            raise RuntimeError("inference blew up")
        return [Detection(t_ns, "uav", 0.9, (20.0, 10.0, 30.0, 20.0))]


class FakeSource:
    """A scripted camera: open() results, then frames from a callable of the frame's number, read
    (decoded) or skipped (None = read failure)."""

    def __init__(self, opens: Callable[[int], bool], frames: Callable[[int], np.ndarray | None]) -> None:
        self._opens = opens
        self._frames = frames
        self.open_times: list[float] = []
        self.reads = 0
        self.skips = 0
        self.released = 0
        self.block = threading.Event()

    def open(self) -> bool:
        self.open_times.append(time.monotonic())
        return self._opens(len(self.open_times))

    def read(self) -> tuple[bool, np.ndarray | None]:
        self.reads += 1
        frame = self._frames(self.reads + self.skips)
        time.sleep(0.002)  # about a 500 Hz camera: keeps the fake from spinning a core
        return (frame is not None), frame

    def skip(self) -> bool:
        self.skips += 1
        frame = self._frames(self.reads + self.skips)
        time.sleep(0.002)
        return frame is not None

    def release(self) -> None:
        self.released += 1


def test_a_camera_that_never_opens_is_reported_disconnected_and_retried_with_growing_back_off():
    src = FakeSource(lambda n: False, lambda n: FRAME)
    with PerceptionRuntime(config(), FakeDetector(), src) as rt:
        wait_for(lambda: len(src.open_times) >= 6)
        h = rt.poll().health
    assert h.status is HealthStatus.CAMERA_DISCONNECTED
    assert not h.healthy
    assert h.reopen_attempts >= 4
    gaps = np.diff(src.open_times[:6])
    # Waits of 0.02, 0.04, 0.08, 0.16 (the cap), 0.16 s: scheduling noise can only lengthen them.
    assert len(gaps) == 5
    for gap, nominal in zip(gaps, (0.02, 0.04, 0.08, 0.16, 0.16), strict=False):
        assert gap >= nominal * 0.95


def test_a_first_open_still_under_way_is_starting_not_disconnected():
    """FFMPEG probes a stream before open() returns: that is not a camera failure yet."""
    opening, release = threading.Event(), threading.Event()

    def opens(n: int) -> bool:
        opening.set()
        release.wait(5.0)
        return n > 1  # the first attempt fails once it returns

    src = FakeSource(opens, lambda n: FRAME)
    with PerceptionRuntime(config(), FakeDetector(), src) as rt:
        assert opening.wait(5.0)
        h = rt.poll().health
        assert (h.status, h.detail) == (HealthStatus.STARTING, "opening the camera")
        release.set()
        wait_for(lambda: rt.health().status is not HealthStatus.STARTING)
        assert rt.health().status in (HealthStatus.CAMERA_DISCONNECTED, HealthStatus.OK)
        wait_for(lambda: rt.health().status is HealthStatus.OK)


def test_frames_flow_and_detections_come_with_bearings_when_the_camera_works():
    src = FakeSource(lambda n: True, lambda n: FRAME)
    with PerceptionRuntime(config(), FakeDetector(), src) as rt:
        wait_for(lambda: rt.poll().detections != ())
        out = rt.poll()
    assert out.health.status is HealthStatus.OK
    assert out.health.healthy
    assert out.detections[0].class_name == "uav"
    obs = out.observations[0]
    assert obs.bearing_rad < 0  # box centre left of the image centre
    assert obs.range_m is not None and obs.range_sigma_m is not None


def test_a_disconnect_releases_the_camera_and_reopens_it_after_a_back_off():
    src = FakeSource(lambda n: True, lambda n: None if n == 20 else FRAME)
    with PerceptionRuntime(config(), FakeDetector(), src) as rt:
        wait_for(lambda: len(src.open_times) >= 2 and rt.health().frames > 25)
        assert rt.health().status is HealthStatus.OK
    assert src.released >= 1
    assert src.open_times[1] - src.open_times[0] >= 0.02


def test_a_stalled_stream_is_unhealthy_while_reads_block_and_is_reopened_when_the_read_times_out():
    state = {"stall": False}
    src = FakeSource(lambda n: True, lambda n: FRAME)

    def read() -> tuple[bool, np.ndarray | None]:
        if state["stall"]:
            time.sleep(0.4)  # like FFMPEG's read timeout: blocks, then reports failure
            state["stall"] = False
            return False, None
        time.sleep(0.002)
        return True, FRAME

    src.read = read  # type: ignore[method-assign]
    with PerceptionRuntime(config(), FakeDetector(), src) as rt:
        wait_for(lambda: rt.health().status is HealthStatus.OK)
        state["stall"] = True
        wait_for(lambda: rt.health().status is HealthStatus.CAMERA_STALLED)
        assert not rt.poll().health.healthy
        wait_for(lambda: len(src.open_times) >= 2)
        wait_for(lambda: rt.health().status is HealthStatus.OK)


def test_empty_and_wrong_size_frames_are_rejected_and_reported():
    frames = {1: np.zeros((0, 0, 3), np.uint8), 2: np.zeros((48, 64), np.uint8)}
    src = FakeSource(lambda n: True, lambda n: frames.get(n, np.zeros((40, 30, 3), np.uint8)))
    with PerceptionRuntime(config(frame_size=(64, 48)), FakeDetector(), src) as rt:
        wait_for(lambda: rt.health().status is HealthStatus.BAD_FRAMES)
        h = rt.health()
    assert h.frames == 0
    assert h.bad_frames >= 3
    assert "30x40 differs from the configured 64x48" in h.detail


def test_the_first_frame_fixes_the_size_when_none_is_configured():
    src = FakeSource(lambda n: True, lambda n: FRAME if n < 5 else np.zeros((10, 10, 3), np.uint8))
    with PerceptionRuntime(config(), FakeDetector(), src) as rt:
        wait_for(lambda: rt.health().bad_frames > 3)
        assert rt.health().frames == 4


def test_a_slow_detector_never_delays_poll_and_old_frames_are_skipped():
    src = FakeSource(lambda n: True, lambda n: FRAME)
    det = FakeDetector(delay_s=0.25)
    with PerceptionRuntime(config(stall_timeout_s=1.0), det, src) as rt:
        wait_for(lambda: det.calls >= 1)
        worst = 0.0
        for _ in range(50):  # the control loop ticking while an inference is in flight
            t0 = time.perf_counter()
            rt.poll()
            worst = max(worst, time.perf_counter() - t0)
        wait_for(lambda: rt.health().frames > 40)
        calls, frames = det.calls, rt.health().frames
    assert worst < 0.05  # an inference takes 0.25 s: poll does not wait for it
    assert calls < frames / 4


class ChargedDetector(FakeDetector):
    """A detector whose every inference costs `cpu_s` of CPU on a clock the test holds."""

    def __init__(self, cpu_s: float) -> None:
        super().__init__()
        self.cpu_s = cpu_s
        self.cpu = 0.0

    def detect(self, frame_bgr: np.ndarray, t_ns: int) -> list[Detection]:
        self.cpu += self.cpu_s
        return super().detect(frame_bgr, t_ns)


def paced(cfg: PerceptionConfig, cpu_s: float, inferences: int = 6) -> list[float]:
    """The waits the inference thread asks for between its first `inferences` inferences."""
    src = FakeSource(lambda n: True, lambda n: FRAME)
    det = ChargedDetector(cpu_s)
    waits: list[float] = []
    with PerceptionRuntime(cfg, det, src, cpu_clock_s=lambda: det.cpu, pause_s=waits.append) as rt:
        wait_for(lambda: det.calls >= inferences)
        assert rt.health().status is HealthStatus.OK
    return waits[: inferences - 1]


def test_a_cpu_budget_spaces_the_inferences_by_their_cost_over_the_budget():
    """10 ms of CPU an inference within 10 % of a core: the next starts 100 ms after one began."""
    waits = paced(config(cpu_budget=0.1), cpu_s=0.010)
    assert len(waits) == 5 and all(0.09 < w <= 0.1 for w in waits), waits
    # a dearer inference (a slower board) waits longer: the detector's rate falls, not the budget
    assert all(0.36 < w <= 0.4 for w in paced(config(cpu_budget=0.1), cpu_s=0.040)), "40 ms"


def test_a_rate_cap_spaces_the_inferences_and_the_stricter_of_cap_and_budget_wins():
    assert all(0.04 < w <= 0.05 for w in paced(config(max_rate_hz=20.0), cpu_s=0.001))
    assert all(0.09 < w <= 0.1 for w in paced(config(max_rate_hz=20.0, cpu_budget=0.1), cpu_s=0.010))
    assert all(0.04 < w <= 0.05 for w in paced(config(max_rate_hz=20.0, cpu_budget=0.5), cpu_s=0.010))


def test_without_a_cap_or_budget_every_new_frame_is_inferred_at_once():
    assert paced(config(), cpu_s=0.010) == []


def test_a_paced_detector_s_frames_are_the_only_ones_decoded():
    """At 20 inferences a second from a 500 Hz camera, the frames in between are skipped undecoded."""
    src = FakeSource(lambda n: True, lambda n: FRAME)
    det = FakeDetector()
    with PerceptionRuntime(config(max_rate_hz=20.0), det, src) as rt:
        wait_for(lambda: det.calls >= 8)
        h = rt.health()
        calls, reads, skips = det.calls, src.reads, src.skips
    assert h.status is HealthStatus.OK
    assert h.frames >= reads + skips - 1  # every frame taken off the stream counts as one received
    assert skips > 5 * reads, (reads, skips)
    assert reads <= 2 * calls + 2, (reads, calls)


def test_without_pacing_no_frame_is_skipped():
    src = FakeSource(lambda n: True, lambda n: FRAME)
    with PerceptionRuntime(config(), FakeDetector(), src) as rt:
        wait_for(lambda: rt.health().frames > 30)
    assert src.skips == 0


def test_a_paced_camera_s_broken_frames_are_reported_though_skipped_frames_keep_coming():
    """A camera that breaks after its 60th frame: the few frames decoded fail and the skipped ones,
    which arrive as before, do not make the stream look healthy."""
    src = FakeSource(lambda n: True, lambda n: FRAME if n < 60 else np.zeros((10, 10, 3), np.uint8))
    with PerceptionRuntime(config(max_rate_hz=20.0), FakeDetector(), src) as rt:
        wait_for(lambda: rt.health().status is HealthStatus.OK)
        wait_for(lambda: rt.health().status is HealthStatus.BAD_FRAMES)
        h = rt.health()
    assert not h.healthy
    assert "10x10 differs from" in h.detail
    assert src.skips > 60


def test_a_detector_that_raises_makes_perception_unhealthy_but_the_runtime_keeps_going():
    src = FakeSource(lambda n: True, lambda n: FRAME)
    det = FakeDetector(fail=True)
    with PerceptionRuntime(config(), det, src) as rt:
        wait_for(lambda: rt.health().status is HealthStatus.DETECTOR_ERROR)
        assert "inference blew up" in rt.health().detail
        det.fail = False
        wait_for(lambda: rt.health().status is HealthStatus.OK)


def test_close_stops_the_threads_releases_the_camera_and_reports_stopped():
    src = FakeSource(lambda n: True, lambda n: FRAME)
    rt = PerceptionRuntime(config(), FakeDetector(), src).start()
    wait_for(lambda: rt.health().frames > 0)
    rt.close()
    rt.close()
    assert rt.health().status is HealthStatus.STOPPED
    assert src.released >= 1
    assert not any(t.name.startswith("perception-") and t.is_alive() for t in threading.enumerate())


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("conf_threshold", 1.5, "conf_threshold"),
        ("iou_threshold", 0.0, "iou_threshold"),
        ("stall_timeout_s", -1.0, "stall_timeout_s"),
        ("reopen_min_s", 0.0, "back-off"),
        ("known_size_m", {"ufo": 1.0}, "ufo"),
        ("frame_size", (4, 4), "frame_size"),
        ("class_names", ("a", "a"), "class_names"),
        ("hfov_rad", 4.0, "hfov_rad"),
        ("max_rate_hz", -1.0, "max_rate_hz"),
        ("max_rate_hz", 500.0, "max_rate_hz"),
        ("max_rate_hz", float("nan"), "max_rate_hz"),
        ("cpu_budget", 1.5, "cpu_budget"),
        ("cpu_budget", -0.1, "cpu_budget"),
        ("cpu_budget", float("nan"), "cpu_budget"),
    ],
)
def test_configuration_problems_are_errors_at_start_naming_the_field(field: str, value: object, match: str):
    with pytest.raises(PerceptionConfigError, match=match):
        config(**{field: value})
