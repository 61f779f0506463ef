"""Perception's domain types: detections, target observations (bearing, elevation, range) and health."""

from __future__ import annotations

import enum
from dataclasses import dataclass


class PerceptionError(Exception):
    """Base of perception errors; messages name the bad value and where it came from."""


class PerceptionConfigError(PerceptionError):
    """A perception setting is wrong (checked at start, before anything runs)."""


class ModelFileError(PerceptionConfigError):
    """The model file is missing, corrupt, or not the one whose sha256 the config names."""


class FrameError(PerceptionError):
    """A frame cannot be used (empty, wrong type, or not the configured size)."""


@dataclass(frozen=True, slots=True)
class Detection:
    """One detected object in one frame: box (x1, y1, x2, y2) in the frame's pixels."""

    t_ns: int  # capture time of the frame, on the daemon's clock
    class_name: str
    confidence: float
    box_xyxy_px: tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class TargetObservation:
    """Where a detection lies from the vehicle, in the body frame (forward-right-down).

    bearing_rad: clockwise from forward (right positive); elevation_rad: above the body's horizontal plane.
    range_m is estimated from the box size and the class's known size; None when the box is cut by the
    image edge or the class has no known size. range_sigma_m is its one-sigma uncertainty, ready for a
    fusion with inter-UAV ranges.
    """

    t_ns: int
    class_name: str
    confidence: float
    bearing_rad: float
    elevation_rad: float
    range_m: float | None
    range_sigma_m: float | None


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
