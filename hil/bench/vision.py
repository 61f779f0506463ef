"""The vision variant's downward camera in lockstep: rendered, detected and handed to the core late.

A run of the `vision` variant flies the fused core with precision landing on
(`FixedPointLandingParams.precision_landing`, `edge.core.estimation.landing_target`). Its vehicle carries
a downward bench camera (`DOWNWARD_MOUNT`, 5 cm below the reference point, looking straight down) that is
rendered from the vehicle's true pose every 1 / rate_hz of sim time; the scenario's detector (the
committed ONNX model, checked against its sha256) runs on each frame through the same `OnnxDetector` and
`observe` the live daemon's perception uses, and the result reaches the core `latency_s` after the capture,
as a `VisionFrame` stamped with the capture time, the way the daemon's perception hands it over.

The scenario's `[vision]` table (`VisionSpec`) names the model and the camera. Nothing here draws random
numbers: the renderer and onnxruntime on one thread are deterministic, so a run re-flies identically.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

from edge.core.types import Detection, TargetObservation, VisionFrame
from edge.perception.detector import OnnxDetector
from edge.perception.geometry import CameraGeometry, RangeModel, observe
from edge.perception.runtime import DEFAULT_CLASSES, DEFAULT_KNOWN_SIZES
from hil.errors import ConfigError
from hil.sim.camera import BenchCamera, CameraMount, Intrinsics, scene_from_lockstep

if TYPE_CHECKING:
    from hil.lockstep import LockstepWorld

NS: Final = 1_000_000_000
#: The vision variant's camera: 5 cm below the vehicle's reference point, optical axis straight down.
DOWNWARD_MOUNT: Final = CameraMount(offset_body_m=(0.0, 0.0, 0.05), euler_rad=(0.0, -math.pi / 2, 0.0))
#: The swarm's target camera: 10 cm ahead of and 5 cm below the reference point, pitched 45 degrees down, so
#: that from a 6 m search height it sees the ground from below the vehicle out to the horizon.
FORWARD_MOUNT: Final = CameraMount(offset_body_m=(0.10, 0.0, 0.05), euler_rad=(0.0, -math.pi / 4, 0.0))
#: The peer cameras: four level cameras at the reference point looking ahead, right, behind and left, so that
#: with 90 degrees each the ring sees every direction in which a peer at the vehicle's height can be (the
#: peer tracker takes a detection's ray from the body origin: these sit there).
PEER_RING_MOUNTS: Final = tuple(
    CameraMount(offset_body_m=(0.0, 0.0, 0.0), euler_rad=(0.0, 0.0, k * math.pi / 2)) for k in range(4)
)
MOUNTS: Final = ("down", "peer_ring")


@dataclass(frozen=True, slots=True)
class VisionSpec:
    """A scenario's [vision] table: the detector and the downward camera of the `vision` variant."""

    model_path: str = ""
    """The ONNX detector, relative to the scenario file (the committed models/detector/yolov5n_bench.onnx)."""
    model_sha256: str = ""
    """Its sha256: a file that differs is refused when the scenario is loaded."""
    rate_hz: float = 10.0
    """Frames per second of sim time."""
    latency_s: float = 0.05
    """Capture to core: what the live daemon measured on this machine (26-70 ms, README)."""
    hfov_deg: float = 120.0
    """Wide, so the 1.2 m pad stays whole in the frame down to 0.8 m (80 degrees loses it at 1.2 m)."""
    width_px: int = 320
    height_px: int = 240
    conf_threshold: float = 0.25
    iou_threshold: float = 0.45
    mount: str = "down"
    """"down": the vision variant's landing camera (DOWNWARD_MOUNT); "peer_ring": a swarm's peer cameras
    (PEER_RING_MOUNTS), flown in every variant, whose `uav` detections feed the cores' peer tracks."""

    def __post_init__(self) -> None:
        if self.mount not in MOUNTS:
            raise ConfigError(f"mount {self.mount!r}: expected one of {', '.join(MOUNTS)}")
        if not 0 < self.rate_hz <= 60:
            raise ConfigError(f"rate_hz {self.rate_hz}: expected 0 < rate <= 60")
        if not 0 <= self.latency_s < 1:
            raise ConfigError(f"latency_s {self.latency_s}: expected 0 <= latency < 1 s")
        if not 10 <= self.hfov_deg <= 170:
            raise ConfigError(f"hfov_deg {self.hfov_deg}: expected 10..170 degrees")
        if min(self.width_px, self.height_px) < 32:
            raise ConfigError(f"width_px x height_px {self.width_px}x{self.height_px}: expected >= 32")
        for name in ("conf_threshold", "iou_threshold"):
            if not 0 < getattr(self, name) < 1:
                raise ConfigError(f"{name} {getattr(self, name)}: expected 0..1")

    @property
    def camera_offset_body_m(self) -> tuple[float, float, float]:
        return DOWNWARD_MOUNT.offset_body_m

    @property
    def mounts(self) -> tuple[CameraMount, ...]:
        """The cameras this spec puts on a vehicle."""
        return PEER_RING_MOUNTS if self.mount == "peer_ring" else (DOWNWARD_MOUNT,)

    @property
    def peer_cameras(self) -> bool:
        """Whether these are a swarm's peer cameras (flown in every variant), not the landing camera."""
        return self.mount == "peer_ring"


def target_camera_spec(model_path: str, model_sha256: str) -> VisionSpec:
    """The swarm's target camera (on FORWARD_MOUNT): 90 degrees across 320 x 240 px (160 px focal length),
    ten frames a second, so a 1 m target 8 m away is 20 px across (the detector was trained on 10-150 px)."""
    return VisionSpec(model_path, model_sha256, rate_hz=10.0, hfov_deg=90.0, width_px=320, height_px=240)


def bench_camera(spec: VisionSpec, mount: CameraMount = DOWNWARD_MOUNT) -> BenchCamera:
    """The camera of `spec` on `mount` (by default the downward one), as the bench renders it."""
    intrinsics = Intrinsics.from_hfov(spec.width_px, spec.height_px, math.radians(spec.hfov_deg))
    return BenchCamera(intrinsics, mount)


def perception_table(spec: VisionSpec, source: str, mount: CameraMount = DOWNWARD_MOUNT) -> dict[str, Any]:
    """The `edge run` config's [perception] for this camera (process mode: `source` is its MJPEG URL)."""
    return {
        "model_path": spec.model_path,
        "model_sha256": spec.model_sha256,
        "source": source,
        "conf_threshold": spec.conf_threshold,
        "iou_threshold": spec.iou_threshold,
        "frame_size": [spec.width_px, spec.height_px],
        "hfov_rad": math.radians(spec.hfov_deg),
        "mount_euler_rad": list(mount.euler_rad),
        "threads": 1,
    }


class LockstepVision:
    """One vehicle's cameras and detector on the lockstep clock.

    `mount` gives the one camera (downward unless it says otherwise); without it, the spec's own mounts
    (`VisionSpec.mounts`: one, or the four of a peer ring). Every camera is rendered at the same capture
    time and its detections are put in the body frame by its own mount, so a capture is one `VisionFrame`
    holding every camera's observations (the core keeps the newest frame: frames of one capture must not
    overwrite each other). `known_size_m` (by class) replaces the daemon's default sizes that the ranges
    from box size assume: the world's own targets' size, as a daemon's [perception] known_size_m would."""

    def __init__(
        self,
        bench: LockstepWorld,
        sysid: int,
        spec: VisionSpec,
        mount: CameraMount | None = None,
        known_size_m: Mapping[str, float] | None = None,
    ) -> None:
        self.bench = bench
        self.sysid = sysid
        mounts = (mount,) if mount is not None else spec.mounts
        self.cameras = tuple(bench_camera(spec, m) for m in mounts)
        self.camera = self.cameras[0]
        self.geometries = tuple(
            CameraGeometry.from_hfov(spec.width_px, spec.height_px, math.radians(spec.hfov_deg), m.euler_rad)
            for m in mounts
        )
        self.geometry = self.geometries[0]
        # The sizes the ranges from box size assume: the daemon's defaults unless the world's are given.
        self.ranges = RangeModel({**DEFAULT_KNOWN_SIZES, **(known_size_m or {})})
        self.detector = OnnxDetector(
            Path(spec.model_path),
            spec.model_sha256,
            DEFAULT_CLASSES,
            conf_threshold=spec.conf_threshold,
            iou_threshold=spec.iou_threshold,
            threads=1,
        )
        self.period_ns = round(NS / spec.rate_hz)
        self.latency_ns = round(spec.latency_s * NS)
        self._next_ns = 0
        self._pending: deque[VisionFrame] = deque()
        self.frames = 0
        self.detections: dict[str, int] = {}  # per class, over the run

    def step(self, t_ns: int) -> list[VisionFrame]:
        """Capture a frame when one is due; the frames whose latency has passed, oldest first."""
        if t_ns >= self._next_ns:
            self._next_ns += self.period_ns
            scene = scene_from_lockstep(self.bench)
            truth = self.bench.vehicle(self.sysid).truth
            own = (f"uav{self.sysid}",)
            dets: list[Detection] = []
            obs: list[TargetObservation] = []
            for camera, geometry in zip(self.cameras, self.geometries, strict=True):
                image = camera.render(scene, truth.pos_ned_m, truth.euler_rad, exclude=own).image_bgr
                found = self.detector.detect(image, t_ns)
                dets += found
                obs += (observe(d, geometry, self.ranges) for d in found)
            for d in dets:
                self.detections[d.class_name] = self.detections.get(d.class_name, 0) + 1
            self._pending.append(
                VisionFrame(t_ns + self.latency_ns, t_ns, True, "ok", "", tuple(dets), tuple(obs))
            )
            self.frames += 1
        out: list[VisionFrame] = []
        while self._pending and self._pending[0].t_ns <= t_ns:
            out.append(self._pending.popleft())
        return out

    def note(self) -> str:
        """The trace's line: frames captured and detections per class."""
        per = ", ".join(f"{k} {n}" for k, n in sorted(self.detections.items())) or "none"
        return f"camera: {self.frames} frames x {len(self.cameras)} cameras, detections: {per}"
