"""Perception's domain types: detections, target observations (bearing, elevation, range) and health."""

from __future__ import annotations

import enum
from dataclasses import dataclass

# The detections and observations are core domain types (the core sees them in a VisionFrame).
from edge.core.types import Detection, TargetObservation, VisionFrame

__all__ = [
    "Detection",
    "FrameError",
    "HealthStatus",
    "ModelFileError",
    "PerceptionConfigError",
    "PerceptionError",
    "PerceptionHealth",
    "PerceptionOutput",
    "TargetObservation",
]


class PerceptionError(Exception):
    """Base of perception errors; messages name the bad value and where it came from."""


class PerceptionConfigError(PerceptionError):
    """A perception setting is wrong (checked at start, before anything runs)."""


class ModelFileError(PerceptionConfigError):
    """The model file is missing, corrupt, or not the one whose sha256 the config names."""


class FrameError(PerceptionError):
    """A frame cannot be used (empty, wrong type, or not the configured size)."""


class HealthStatus(enum.Enum):
    STARTING = "starting"
    OK = "ok"
    CAMERA_DISCONNECTED = "camera_disconnected"  # never opened or lost; reopening with back-off
    CAMERA_STALLED = "camera_stalled"  # open but no frame for longer than the stall timeout
    BAD_FRAMES = "bad_frames"  # frames arrive but are empty or of another size
    DETECTOR_ERROR = "detector_error"  # inference raised
    STOPPED = "stopped"


@dataclass(frozen=True, slots=True)
class PerceptionHealth:
    """The detector's health as the control loop sees it: control goes on without vision when not healthy."""

    t_ns: int
    status: HealthStatus
    detail: str
    frames: int
    bad_frames: int
    reopen_attempts: int
    last_frame_age_s: float | None
    inference_ms: float | None

    @property
    def healthy(self) -> bool:
        return self.status is HealthStatus.OK


@dataclass(frozen=True, slots=True)
class PerceptionOutput:
    """The latest result the control loop can take without waiting: detections of the newest frame."""

    t_ns: int  # capture time of the frame these came from (0 before the first)
    detections: tuple[Detection, ...]
    observations: tuple[TargetObservation, ...]
    health: PerceptionHealth

    def vision_frame(self, t_ns: int) -> VisionFrame:
        """What the core is handed of this poll at `t_ns`: the detections only while healthy (else stale)."""
        h = self.health
        if not h.healthy:
            return VisionFrame(t_ns, self.t_ns, False, h.status.value, h.detail)
        return VisionFrame(
            t_ns, self.t_ns, True, h.status.value, h.detail, self.detections, self.observations
        )
