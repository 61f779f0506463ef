"""The live daemon with a detector: polled every tick without waiting, new results and health changes handed
to the core as VisionFrames and recorded, control going on while vision is unhealthy, closed at shutdown."""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

import pytest

from edge.core.types import CoreInput, Detection, TargetObservation, VisionFrame
from edge.perception.types import HealthStatus, PerceptionHealth, PerceptionOutput
from edge.service.config import EdgeConfig, parse_config
from edge.service.daemon import EXIT_FAILURE, EXIT_OK, EdgeDaemon
from tests.edge.service.fake_autopilot import FakeAutopilot
from tests.edge.service.test_daemon import ScriptedCore, _real_log, config_text, fly, make_config

T_FRAME = 1_000_000_000


class ScriptedPerception:
    """A PerceptionRuntime's interface with scripted results: what the test sets is what poll() returns."""

    def __init__(self) -> None:
        self.polls = 0
        self.closed = False
        self.fail = False
        self.out = self._output(HealthStatus.STARTING, "opening the camera", 0)

    @staticmethod
    def _output(status: HealthStatus, detail: str, frame_t_ns: int, n: int = 0) -> PerceptionOutput:
        dets = tuple(
            Detection(frame_t_ns, "landing_pad", 0.8, (10.0 + k, 20.0, 40.0 + k, 35.0)) for k in range(n)
        )
        obs = tuple(
            TargetObservation(frame_t_ns, "landing_pad", 0.8, 0.1 * k, -0.4, 4.5, 1.1) for k in range(n)
        )
        health = PerceptionHealth(0, status, detail, 7, 0, 2, 0.05, 11.0)
        return PerceptionOutput(frame_t_ns, dets, obs, health)

    def show(self, status: HealthStatus, detail: str = "", frame: int = 0, n: int = 1) -> None:
        self.out = self._output(status, detail, T_FRAME * frame, n)

    def poll(self) -> PerceptionOutput:
        self.polls += 1
        if self.fail:
            raise RuntimeError("a bug in poll")
        return self.out

    def close(self) -> None:
        self.closed = True


class VisionCore(ScriptedCore):
    """The real core (scripted setpoints) that keeps every VisionFrame it is handed."""

    def __init__(self, config: EdgeConfig) -> None:
        super().__init__(config)
        self.frames: list[VisionFrame] = []

    def handle(self, x: CoreInput) -> None:
        if isinstance(x, VisionFrame):
            self.frames.append(x)
        super().handle(x)


def test_new_results_and_health_changes_reach_the_core_and_the_log_and_control_goes_on_meanwhile(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, "edge.service.daemon")
    cfg = make_config(tmp_path)
    core = VisionCore(cfg)
    cam = ScriptedPerception()
    during: dict[str, int] = {}

    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await ap.beat(0.3)
        cam.show(HealthStatus.OK, frame=1, n=2)
        await ap.beat(0.3)
        cam.show(HealthStatus.OK, frame=2, n=1)
        await ap.beat(0.3)
        # The camera drops out: the runtime still holds frame 2's detections, which are now stale.
        cam.out = PerceptionOutput(
            cam.out.t_ns,
            cam.out.detections,
            cam.out.observations,
            PerceptionHealth(
                0, HealthStatus.CAMERA_DISCONNECTED, "camera not open; 3 open attempts", 7, 0, 3, 1.2, 11.0
            ),
        )
        ticks, sent = d.stats.ticks, d.stats.setpoints_sent
        await ap.beat(0.6)
        during["ticks"], during["setpoints"] = d.stats.ticks - ticks, d.stats.setpoints_sent - sent
        cam.show(HealthStatus.OK, frame=3, n=1)
        await ap.beat(0.3)

    code, d, _ = fly(cfg, scenario, core=core, perception=cam, flight_log=_real_log)
    assert code == EXIT_OK
    assert [(f.status, f.frame_t_ns, len(f.detections)) for f in core.frames] == [
        ("starting", 0, 0),
        ("ok", T_FRAME, 2),
        ("ok", 2 * T_FRAME, 1),
        ("camera_disconnected", 2 * T_FRAME, 0),  # unhealthy: no detections for the core
        ("ok", 3 * T_FRAME, 1),
    ]
    assert [f.healthy for f in core.frames] == [False, True, True, False, True]
    assert core.frames[3].detail == "camera not open; 3 open attempts"
    assert core.frames[1].observations[1].bearing_rad == pytest.approx(0.1)
    # Polled at every tick, handed over only when something changed.
    assert cam.polls >= d.stats.ticks > 5 * len(core.frames)
    assert d.stats.vision_frames == 5
    assert d.stats.vision_health_changes == 3  # starting -> ok -> camera_disconnected -> ok
    # The mission sees the latest one.
    assert core.core.vision == core.frames[-1]
    # Control went on at the tick rate without vision (50 Hz, scripted setpoints every third tick).
    assert during["ticks"] >= 20 and during["setpoints"] >= 6
    assert "vision starting (opening the camera)" in caplog.text
    assert caplog.text.count("vision healthy: frames from") == 1  # the first time only
    assert "vision unhealthy: camera_disconnected (camera not open; 3 open attempts)" in caplog.text
    assert "control goes on without vision" in caplog.text
    assert "vision healthy again after" in caplog.text
    assert "unhealthy (last camera_disconnected; 2 camera reopen attempts so far)" in caplog.text
    assert cam.closed
    # Every VisionFrame is in the flight log as the core got it.
    from edge.service.flightlog import open_flight_log

    assert d.flight_log is not None and d.flight_log.path is not None
    with open_flight_log(d.flight_log.path) as fl:
        recorded = [r for r in fl.records() if isinstance(r, VisionFrame)]
    assert recorded == core.frames


def test_a_poll_that_raises_turns_vision_off_and_the_daemon_flies_on(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    cfg = make_config(tmp_path)
    core = ScriptedCore(cfg)
    cam = ScriptedPerception()
    seen: dict[str, int] = {}

    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await ap.beat(0.3)
        cam.fail = True
        ticks = d.stats.ticks
        await ap.beat(0.5)
        seen["ticks"] = d.stats.ticks - ticks

    code, _, _ = fly(cfg, scenario, core=core, perception=cam)
    assert code == EXIT_OK
    assert seen["ticks"] >= 15
    assert "perception: poll raised; flying on without vision" in caplog.text
    assert cam.closed


def test_a_model_that_is_gone_when_the_daemon_starts_is_a_failure_naming_it(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # check-config passed earlier; the file was removed since.
    sha = "0" * 64
    text = config_text(
        tmp_path / "flights",
        perception=f'model_path = "gone.onnx"\nmodel_sha256 = "{sha}"\nsource = "http://127.0.0.1:9/x.mjpg"',
    )
    cfg = parse_config(text, tmp_path / "edge.toml", check_files=False)

    async def body() -> int:
        from edge.service.logsink import NullFlightLog

        return await EdgeDaemon(cfg, flight_log=lambda c: NullFlightLog()).run()

    assert asyncio.run(body()) == EXIT_FAILURE
    assert f"perception: model file {tmp_path / 'gone.onnx'}: no such file" in caplog.text
