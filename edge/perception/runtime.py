"""The detector off the control path: a capture thread, an inference thread, and a non-blocking poll.

    camera --(capture thread)--> latest-frame slot (size 1) --(inference thread)--> latest result
                                                                                      ^
                                                      control tick: poll() -------------+  (never waits)

The slot holds only the newest frame: a slow detector skips frames rather than queueing them, so its
results are never older than one inference. The inference is paced when configured: at most
`max_rate_hz`, and within `cpu_budget` of one core (after an inference of c CPU seconds the next waits
until c / cpu_budget after it began), so on a board too slow for every frame the detector's rate falls
and not the control loop's; the frames it would not see are taken off the stream undecoded where the
stream allows (edge.perception.camera). A camera that fails to open, drops out, or returns nothing
for read_timeout_s is released and reopened after an exponential back-off; meanwhile health() says why
vision is unavailable and the control loop goes on without it. Threads are daemons with an explicit
close(); all times come from an injected monotonic clock in nanoseconds.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Final, Protocol

import numpy as np
from numpy.typing import NDArray

from edge.perception.camera import Backoff, CvCapture, FrameSource, parse_source
from edge.perception.detector import OnnxDetector, check_frame
from edge.perception.geometry import CameraGeometry, RangeModel, observe
from edge.perception.types import (
    Detection,
    FrameError,
    HealthStatus,
    PerceptionConfigError,
    PerceptionHealth,
    PerceptionOutput,
    TargetObservation,
)

log = logging.getLogger(__name__)

#: The highest `max_rate_hz` (a camera faster than this is paced by the camera itself).
MAX_RATE_HZ: Final = 120.0
#: The bench detector's classes, in the model's output order.
DEFAULT_CLASSES: Final = ("uav", "landing_pad", "target", "obstacle", "obstacle_marker")
#: Sizes the bench renders by default (metres across); obstacles have none: their size varies.
DEFAULT_KNOWN_SIZES: Final[Mapping[str, float]] = MappingProxyType(
    {"uav": 0.65, "landing_pad": 1.2, "target": 0.5, "obstacle_marker": 0.6}
)


@dataclass(frozen=True, slots=True)
class PerceptionConfig:
    """The [perception] section: what to load, where frames come from, and how to judge health."""

    model_path: Path
    """ONNX model file (models/detector/yolov5n_bench.onnx)."""
    model_sha256: str
    """The model file's sha256 (64 hex digits): a file that does not match is refused at start."""
    source: str
    """Camera: a device index ("0"), a device path (/dev/video0), a file, or an rtsp:// or http:// URL."""
    class_names: tuple[str, ...] = DEFAULT_CLASSES
    """Class names in the model's output order."""
    conf_threshold: float = 0.25
    """Minimum objectness x class score of a detection."""
    iou_threshold: float = 0.45
    """NMS overlap above which the weaker of two same-class boxes is dropped."""
    frame_size: tuple[int, int] | None = None
    """Expected (width, height); None: the first frame's size. Frames of another size are rejected."""
    hfov_rad: float = math.radians(80.0)
    """Horizontal field of view of the camera (pinhole, square pixels, centred principal point)."""
    mount_euler_rad: tuple[float, float, float] = (0.0, -0.35, 0.0)
    """Camera frame (forward-right-down) in the body frame as ZYX Euler angles; pitch < 0 looks down."""
    known_size_m: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_KNOWN_SIZES))
    """Known object sizes by class, for range from box size."""
    stall_timeout_s: float = 1.0
    """No frame for this long: the camera is reported stalled (unhealthy)."""
    read_timeout_s: float = 2.0
    """A read that returns nothing for this long ends the connection; it is reopened with back-off."""
    open_timeout_s: float = 5.0
    """How long one open attempt may take."""
    reopen_min_s: float = 0.5
    """First back-off before reopening; it doubles per failed attempt..."""
    reopen_max_s: float = 8.0
    """...up to this."""
    threads: int = 1
    """onnxruntime intra-op threads."""
    max_rate_hz: float = 0.0
    """At most this many inferences a second (the newest frame each time); 0: one on every new frame."""
    cpu_budget: float = 0.0
    """At most this fraction of one core for the detector (its thread's CPU time): after an inference
    of c CPU seconds the next starts no sooner than c / cpu_budget after it began, so on a slower board
    the detector's rate falls and the control loop keeps its share. 0: no budget. With threads > 1 the
    intra-op threads' CPU is not counted."""

    def __post_init__(self) -> None:
        if not 0.0 < self.conf_threshold < 1.0:
            raise PerceptionConfigError(f"perception.conf_threshold {self.conf_threshold}: expected 0..1")
        if not 0.0 < self.iou_threshold < 1.0:
            raise PerceptionConfigError(f"perception.iou_threshold {self.iou_threshold}: expected 0..1")
        if not self.class_names or len(set(self.class_names)) != len(self.class_names):
            raise PerceptionConfigError(f"perception.class_names {self.class_names}: expected unique names")
        unknown = set(self.known_size_m) - set(self.class_names)
        if unknown:
            raise PerceptionConfigError(
                f"perception.known_size_m: classes {sorted(unknown)} are not in class_names"
            )
        if self.frame_size is not None and (len(self.frame_size) != 2 or min(self.frame_size) < 8):
            raise PerceptionConfigError(
                f"perception.frame_size {self.frame_size}: expected (width, height) >= 8"
            )
        for name in ("stall_timeout_s", "read_timeout_s", "open_timeout_s"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                raise PerceptionConfigError(
                    f"perception.{name} {value}: expected a positive number of seconds"
                )
        if self.threads < 1:
            raise PerceptionConfigError(f"perception.threads {self.threads}: expected >= 1")
        if not 0.0 <= self.max_rate_hz <= MAX_RATE_HZ:
            raise PerceptionConfigError(
                f"perception.max_rate_hz {self.max_rate_hz}: expected 0 (every frame) .. {MAX_RATE_HZ:g}"
            )
        if not 0.0 <= self.cpu_budget <= 1.0:
            raise PerceptionConfigError(
                f"perception.cpu_budget {self.cpu_budget}: expected 0 (none) .. 1 (a whole core)"
            )
        Backoff(self.reopen_min_s, self.reopen_max_s)
        RangeModel(self.known_size_m)
        CameraGeometry.from_hfov(640, 480, self.hfov_rad, self.mount_euler_rad)


class Detector(Protocol):
    def detect(self, frame_bgr: NDArray[np.uint8], t_ns: int) -> list[Detection]: ...


class _LatestFrame:
    """A one-slot handoff: put() replaces whatever is there, take() waits (bounded) for something new."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: tuple[NDArray[np.uint8], int] | None = None

    def put(self, frame: NDArray[np.uint8], t_ns: int) -> None:
        with self._cond:
            self._item = (frame, t_ns)
            self._cond.notify()

    def take(self, timeout_s: float) -> tuple[NDArray[np.uint8], int] | None:
        with self._cond:
            if self._item is None:
                self._cond.wait(timeout_s)
            item, self._item = self._item, None
            return item

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()


class PerceptionRuntime:
    """Capture + inference threads around a Detector; see the module docstring."""

    def __init__(
        self,
        config: PerceptionConfig,
        detector: Detector,
        source: FrameSource,
        *,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        cpu_clock_s: Callable[[], float] = time.thread_time,
        pause_s: Callable[[float], object] | None = None,
    ) -> None:
        """`cpu_clock_s`: the inference thread's CPU seconds (the budget's measure); `pause_s`: how the
        inference thread waits out its pacing (None: a wait that close() cuts short)."""
        self.config = config
        self._detector = detector
        self._source = source
        self._clock = clock_ns
        self._cpu_clock = cpu_clock_s
        self._pause = pause_s or self._stop_wait
        self._backoff = Backoff(config.reopen_min_s, config.reopen_max_s)
        self._ranges = RangeModel(config.known_size_m)
        self._slot = _LatestFrame()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._started_ns = clock_ns()
        self._opened = False
        self._open_attempts = 0
        self._open_failures = 0
        self._ever_opened = False
        self._frames = 0
        self._bad_frames = 0
        self._last_frame_ns: int | None = None
        self._frame_gap_ns = 0
        self._next_inference_ns = 0
        """When the paced inference thread takes its next frame (0: unpaced, every frame)."""
        self._decoded_ok = True
        self._last_bad_ns: int | None = None
        self._last_bad_reason = ""
        self._detector_error: str | None = None
        self._inference_ms: float | None = None
        self._frame_wh: tuple[int, int] | None = config.frame_size
        self._geometry: CameraGeometry | None = None
        self._output: tuple[int, tuple[Detection, ...], tuple[TargetObservation, ...]] | None = None
        self._threads = [
            threading.Thread(target=self._capture_loop, name="perception-capture", daemon=True),
            threading.Thread(target=self._inference_loop, name="perception-inference", daemon=True),
        ]

    # -- life cycle
    def start(self) -> PerceptionRuntime:
        for t in self._threads:
            t.start()
        return self

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop both threads and release the camera (idempotent)."""
        self._stop.set()
        self._slot.wake()
        for t in self._threads:
            if t.is_alive():
                t.join(timeout_s)
        self._source.release()

    def __enter__(self) -> PerceptionRuntime:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- what the control loop calls
    def poll(self) -> PerceptionOutput:
        """The newest detections and the current health; never waits for a frame or an inference."""
        health = self.health()
        with self._lock:
            out = self._output
        if out is None:
            return PerceptionOutput(0, (), (), health)
        return PerceptionOutput(out[0], out[1], out[2], health)

    def health(self) -> PerceptionHealth:
        now = self._clock()
        c = self.config
        with self._lock:
            last = self._last_frame_ns
            age = None if last is None else (now - last) / 1e9
            stalled_for = (now - (last if last is not None else self._started_ns)) / 1e9
            recent_bad = self._last_bad_ns is not None and (now - self._last_bad_ns) / 1e9 < c.stall_timeout_s
            if self._stop.is_set():
                status, detail = HealthStatus.STOPPED, "closed"
            elif self._detector_error is not None:
                status, detail = HealthStatus.DETECTOR_ERROR, self._detector_error
            elif not self._opened:
                if not self._ever_opened and self._open_failures == 0:
                    # The first open is still under way (FFMPEG probes a stream first): not a failure yet.
                    status, detail = HealthStatus.STARTING, "opening the camera"
                else:
                    status, detail = (
                        HealthStatus.CAMERA_DISCONNECTED,
                        (f"camera {c.source} not open; {self._open_attempts} open attempts"),
                    )
            elif stalled_for > c.stall_timeout_s:
                if recent_bad:
                    status, detail = HealthStatus.BAD_FRAMES, self._last_bad_reason
                else:
                    status, detail = HealthStatus.CAMERA_STALLED, f"no frame for {stalled_for:.1f} s"
            elif last is None:
                status, detail = HealthStatus.STARTING, "waiting for the first frame"
            else:
                status, detail = HealthStatus.OK, ""
            return PerceptionHealth(
                now,
                status,
                detail,
                self._frames,
                self._bad_frames,
                max(0, self._open_attempts - 1),
                age,
                self._inference_ms,
            )

    # -- threads
    def _capture_loop(self) -> None:
        src = self._source
        while not self._stop.is_set():
            if not self._opened:
                with self._lock:
                    self._open_attempts += 1
                try:
                    ok = src.open()
                except Exception as exc:  # a driver can raise anything; it only means "not open"
                    log.warning("camera %s: open raised %s", self.config.source, exc)
                    ok = False
                if not ok:
                    with self._lock:
                        self._open_failures += 1
                    self._wait_backoff("could not open")
                    continue
                with self._lock:
                    self._opened = True
                    self._ever_opened = True
                    self._started_ns = self._clock()
                log.info("camera %s: open", self.config.source)
            decode = self._frame_wanted()
            frame: NDArray[np.uint8] | None = None
            try:
                if decode:
                    ok, frame = src.read()
                    if ok and frame is not None:
                        check_frame(frame, self._frame_wh)
                else:
                    ok = src.skip()
            except FrameError as exc:
                self._bad_frame(self._clock(), str(exc))
                continue
            except Exception as exc:
                log.warning("camera %s: read raised %s", self.config.source, exc)
                ok, frame = False, None
            now = self._clock()
            if not ok or (decode and frame is None):
                src.release()
                with self._lock:
                    self._opened = False
                self._wait_backoff("read failed (disconnected, end of stream or read timeout)")
                continue
            with self._lock:
                if self._last_frame_ns is not None:
                    self._frame_gap_ns = now - self._last_frame_ns
                if frame is not None:
                    self._decoded_ok = True
                    if self._frame_wh is None:
                        self._frame_wh = (frame.shape[1], frame.shape[0])
                elif not self._decoded_ok:
                    # A skipped frame says the stream is alive only while the frames decoded are good:
                    # a stream of broken frames goes on being reported as bad frames.
                    continue
                self._frames += 1
                self._last_frame_ns = now
            self._backoff.reset()
            if frame is not None:
                self._slot.put(frame, now)

    def _frame_wanted(self) -> bool:
        """Whether to decode the next frame: not when the paced inference thread would only see a newer
        one (the next frame, due about one frame interval from now, arrives before its next inference)."""
        with self._lock:
            due_ns, gap_ns = self._next_inference_ns, self._frame_gap_ns
        return self._clock() + gap_ns >= due_ns

    def _bad_frame(self, now: int, reason: str) -> None:
        with self._lock:
            self._bad_frames += 1
            self._last_bad_ns = now
            self._last_bad_reason = reason
            self._decoded_ok = False

    def _wait_backoff(self, why: str) -> None:
        delay = self._backoff.next_delay_s()
        log.warning("camera %s: %s; reopening in %.1f s", self.config.source, why, delay)
        self._stop.wait(delay)

    def _stop_wait(self, seconds: float) -> None:
        self._stop.wait(seconds)

    def _inference_loop(self) -> None:
        while not self._stop.is_set():
            item = self._slot.take(0.1)
            if item is None:
                continue
            frame, t_ns = item
            started_ns, cpu0 = self._clock(), self._cpu_clock()
            self._infer(frame, t_ns)
            self._pace(started_ns, self._cpu_clock() - cpu0)

    def _infer(self, frame: NDArray[np.uint8], t_ns: int) -> None:
        t0 = time.perf_counter()
        try:
            dets = self._detector.detect(frame, t_ns)
        except Exception as exc:  # reported as health, never raised into the daemon
            log.exception("detector failed on a frame")
            with self._lock:
                self._detector_error = f"{type(exc).__name__}: {exc}"
            return
        ms = (time.perf_counter() - t0) * 1e3
        geom = self._geometry_for(frame)
        obs = tuple(observe(d, geom, self._ranges) for d in dets)
        with self._lock:
            self._detector_error = None
            self._inference_ms = ms
            self._output = (t_ns, tuple(dets), obs)

    def _pace(self, started_ns: int, cpu_s: float) -> None:
        """Wait until the next inference may start: `max_rate_hz` and `cpu_budget` (PerceptionConfig)."""
        c = self.config
        spacing_s = max(
            1.0 / c.max_rate_hz if c.max_rate_hz > 0 else 0.0,
            max(cpu_s, 0.0) / c.cpu_budget if c.cpu_budget > 0 else 0.0,
        )
        with self._lock:
            self._next_inference_ns = started_ns + round(spacing_s * 1e9)
        wait_s = spacing_s - (self._clock() - started_ns) / 1e9
        if wait_s > 0.0:
            self._pause(wait_s)

    def _geometry_for(self, frame: NDArray[np.uint8]) -> CameraGeometry:
        h, w = frame.shape[:2]
        g = self._geometry
        if g is None or (g.width_px, g.height_px) != (w, h):
            g = CameraGeometry.from_hfov(w, h, self.config.hfov_rad, self.config.mount_euler_rad)
            self._geometry = g
        return g


def start_perception(
    config: PerceptionConfig, clock_ns: Callable[[], int] = time.monotonic_ns
) -> PerceptionRuntime:
    """Check everything that is configuration (model file and hash, source string) and start the threads.

    A missing, corrupt or mismatched model or a bad source string raises PerceptionConfigError here; a
    camera that does not open is not a configuration error: the runtime reports it and keeps retrying.
    """
    spec = parse_source(config.source)
    detector = OnnxDetector(
        config.model_path,
        config.model_sha256,
        config.class_names,
        conf_threshold=config.conf_threshold,
        iou_threshold=config.iou_threshold,
        threads=config.threads,
    )
    source = CvCapture(spec, config.open_timeout_s, config.read_timeout_s)
    return PerceptionRuntime(config, detector, source, clock_ns=clock_ns).start()
