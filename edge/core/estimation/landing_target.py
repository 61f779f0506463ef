"""Where the landing pad is, from a downward camera's detections: precision landing's estimator.

The idea is PX4's landing-target estimator (`landing_target_estimator`, fed by an IR-LOCK or a camera):
the pad is static on the ground, so its position in the vehicle's own local frame is a constant that every
detection measures. The camera's ray to the box centre (bearing and elevation in the body frame, from
`edge.perception.geometry`) is turned into the local frame with the vehicle's attitude at the frame's
capture time and cut with the ground plane at the camera's height:

    ray_ned = R(roll, pitch, yaw) @ ray_body        rel_ne = ray_ne * h_cam / ray_down
    z = camera_ne(t_frame) + rel_ne                 (the pad, in the frame the vehicle flies in)

A scalar-variance Kalman filter per axis averages the measurements; its process noise is the slow drift of
the flight estimate against the ground (the positioning bias walk), so the pad estimate follows it. Steering
the vehicle onto this estimate cancels whatever error the position estimate had while it looked at the pad:
what is left is the measurement noise (about a pixel: 1-2 cm at 2-3 m) and the estimate's drift between the
last look and the touchdown. That is a measurement raw positioning cannot have, which is why the bench's
vision variant lands closer than both the fused and the raw one.

Inputs are checked and answered with a `Verdict` (never raised): an unhealthy frame carries no detections;
a box below the height band (where the pad fills the frame and its box is biased), a ray near the horizon,
no attitude or position near the frame's time, NaN or infinite values, a pad far from where it was expected
and an innovation outside the gate are refused and counted.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TypeVar

from edge.core.estimation.common import (
    NS_PER_S,
    EstimationError,
    Source,
    Verdict,
    VerdictCounts,
    is_finite,
    rotation_ned_from_body,
    validate_params,
)
from edge.core.types import AttitudeReading, TargetObservation, Vec3, VisionFrame


@dataclass(frozen=True, slots=True)
class LandingTargetParams:
    """Every number of the pad estimator, with units in the names."""

    class_name: str = "landing_pad"
    """The detector class of the pad."""
    min_confidence: float = 0.5
    """Weaker detections are not used (the bench detector scores the pad 0.6-0.9 from 1.5-3 m)."""
    min_height_m: float = 0.9
    """Below this the pad fills so much of the frame that its box is cut or biased: the estimate is held
    from here down to the touchdown. For the bench's 1.2 m pad under a 120 degree, 320 px camera the box
    centre is off by a median 3 px down to 0.8 m and the pad is lost at 0.6 m (80 degrees: lost at 1.2 m)."""
    max_height_m: float = 20.0
    """Above this the pad is a few pixels wide: its centre says little."""
    min_ray_down: float = 0.5
    """A ray whose down component is smaller (more than 60 degrees off the vertical) is not cut with the
    ground: its range error grows with the tangent of the angle."""
    angle_sigma_rad: float = 0.03
    """Error of the ray through a box centre: the bench detector's pad box centre is off by a median 3 px
    (92 px focal length of a 120 degree, 320 px wide camera; 0.016 for 80 degrees)."""
    floor_sigma_m: float = 0.01
    """Smallest error of one measurement, whatever the height."""
    drift_sigma_mps: float = 0.005
    """Random walk of the flight estimate against the ground (process noise of the pad's position)."""
    max_offset_m: float = 2.0
    """A measurement further than this from the expected pad position is something else and refused."""
    gate_sigma: float = 5.0
    """Once initialised, a measurement whose innovation exceeds this many sigmas is refused..."""
    reset_after_rejections: int = 8
    """...and after this many refusals in a row the estimate restarts from the next measurement."""
    min_measurements: int = 5
    """The estimate is `ready` (a mission may steer on it) after this many accepted measurements."""
    max_age_s: float = 0.3
    """The attitude and position used for a frame must be this close to its capture time."""
    camera_offset_body_m: Vec3 = (0.0, 0.0, 0.0)
    """Where the camera sits in the body frame (forward, right, down) from the vehicle's reference point."""

    def __post_init__(self) -> None:
        if not self.class_name:
            raise EstimationError("LandingTargetParams.class_name must be a class name, got ''")
        if not (len(self.camera_offset_body_m) == 3 and is_finite(*self.camera_offset_body_m)):
            raise EstimationError(
                f"LandingTargetParams.camera_offset_body_m must be 3 finite numbers, "
                f"got {self.camera_offset_body_m!r}"
            )
        validate_params(self, skip=frozenset({"class_name", "camera_offset_body_m"}))
        if not self.min_confidence < 1.0:
            raise EstimationError(
                f"LandingTargetParams.min_confidence must be < 1, got {self.min_confidence!r}"
            )
        if not self.min_height_m < self.max_height_m:
            raise EstimationError(
                f"LandingTargetParams.min_height_m ({self.min_height_m}) must be < max_height_m "
                f"({self.max_height_m})"
            )
        if not self.min_ray_down <= 1.0:
            raise EstimationError(f"LandingTargetParams.min_ray_down must be <= 1, got {self.min_ray_down!r}")


@dataclass(frozen=True, slots=True)
class LandingTargetEstimate:
    """The pad's north/east position in the flight estimate's local frame, and its one-sigma error."""

    pos_ne_m: tuple[float, float]
    sigma_m: float
    measurements: int
    last_t_ns: int  # capture time of the last accepted frame


@dataclass(frozen=True, slots=True)
class _Pose:
    t_ns: int
    pos_ne_m: tuple[float, float]
    height_m: float


_Stamped = TypeVar("_Stamped", _Pose, AttitudeReading)


class LandingTargetFilter:
    """The pad's position from detections; feed it poses every tick and each new vision frame."""

    HISTORY = 64  # poses and attitudes kept (1.3 s at 50 Hz ticks): enough for a frame's latency

    def __init__(self, params: LandingTargetParams, expected_ne_m: tuple[float, float]) -> None:
        if not (len(expected_ne_m) == 2 and is_finite(*expected_ne_m)):
            raise EstimationError(
                f"LandingTargetFilter expected_ne_m must be 2 finite numbers, got {expected_ne_m!r}"
            )
        self.params = params
        self.expected_ne_m = expected_ne_m
        self.counts = VerdictCounts()
        self._poses: deque[_Pose] = deque(maxlen=self.HISTORY)
        self._attitudes: deque[AttitudeReading] = deque(maxlen=self.HISTORY)
        self._last_frame_t_ns: int | None = None
        self._pos: tuple[float, float] | None = None
        self._var = 0.0
        self._t_ns = 0
        self._n = 0
        self._rejected_in_row = 0

    # ------------------------------------------------------------------ what it knows of the vehicle
    def note_pose(self, t_ns: int, pos_ne_m: tuple[float, float] | None, height_m: float | None) -> None:
        """The position the vehicle flies on at a tick (None: none; that tick is skipped)."""
        if pos_ne_m is None or height_m is None or not is_finite(*pos_ne_m, height_m):
            return
        if self._poses and t_ns <= self._poses[-1].t_ns:
            return
        self._poses.append(_Pose(t_ns, pos_ne_m, height_m))

    def note_attitude(self, reading: AttitudeReading) -> None:
        if not is_finite(*reading.euler_rad) or (
            self._attitudes and reading.t_ns <= self._attitudes[-1].t_ns
        ):
            return
        self._attitudes.append(reading)

    # ------------------------------------------------------------------ the estimate
    @property
    def estimate(self) -> LandingTargetEstimate | None:
        if self._pos is None:
            return None
        return LandingTargetEstimate(self._pos, math.sqrt(self._var), self._n, self._t_ns)

    def tally(self) -> str:
        """One line for the flight log: the estimate and what became of every pad detection."""
        counts = {v: n for (_, v), n in self.counts.snapshot().items()}
        used = counts.pop(Verdict.ACCEPTED, 0) + counts.pop(Verdict.INITIALISED, 0)
        refused = ", ".join(f"{v.value} {n}" for v, n in sorted(counts.items(), key=lambda kv: kv[0].value))
        est = self.estimate
        if est is None:
            seen = "landing pad never located"
        else:
            off = math.hypot(est.pos_ne_m[0] - self.expected_ne_m[0], est.pos_ne_m[1] - self.expected_ne_m[1])
            seen = (
                f"landing pad at ({est.pos_ne_m[0]:.2f}, {est.pos_ne_m[1]:.2f}) m, {off:.2f} m from the "
                f"configured point, sigma {est.sigma_m:.3f} m from {est.measurements} measurements"
            )
        return f"{seen}; detections used {used}, refused {sum(counts.values())}" + (
            f" ({refused})" if refused else ""
        )

    @property
    def ready(self) -> bool:
        return self._pos is not None and self._n >= self.params.min_measurements

    def update(self, frame: VisionFrame | None) -> Verdict | None:
        """Take a vision frame if it is new; None when there was nothing new to take."""
        if frame is None or frame.frame_t_ns == self._last_frame_t_ns:
            return None
        self._last_frame_t_ns = frame.frame_t_ns
        if not frame.healthy:
            return None  # an unhealthy frame carries no detections: nothing seen, nothing to refuse
        p = self.params
        pads = [
            o for o in frame.observations if o.class_name == p.class_name and o.confidence >= p.min_confidence
        ]
        if not pads:
            return None
        return self._measure(max(pads, key=lambda o: o.confidence))

    def _nearest(self, seq: deque[_Stamped], t_ns: int) -> _Stamped | None:
        """The entry of `seq` closest in time to t_ns, if within max_age_s."""
        best = min(seq, key=lambda x: abs(x.t_ns - t_ns), default=None)
        if best is None or abs(best.t_ns - t_ns) > self.params.max_age_s * NS_PER_S:
            return None
        return best

    def _measure(self, obs: TargetObservation) -> Verdict:
        p = self.params
        add = self.counts.add
        if not is_finite(obs.bearing_rad, obs.elevation_rad):
            return add(Source.VISION, Verdict.INVALID)
        pose = self._nearest(self._poses, obs.t_ns)
        att = self._nearest(self._attitudes, obs.t_ns)
        if pose is None:
            return add(Source.VISION, Verdict.NOT_INITIALISED)
        if att is None:
            return add(Source.VISION, Verdict.NO_ATTITUDE)
        ce = math.cos(obs.elevation_rad)
        r_nb = rotation_ned_from_body(att.euler_rad)
        ray_body = (
            ce * math.cos(obs.bearing_rad),
            ce * math.sin(obs.bearing_rad),
            -math.sin(obs.elevation_rad),
        )
        ray = [float(c) for c in r_nb @ ray_body]
        off = [float(c) for c in r_nb @ p.camera_offset_body_m]
        h_cam = pose.height_m - off[2]
        if not p.min_height_m <= h_cam <= p.max_height_m:
            return add(Source.VISION, Verdict.OUT_OF_RANGE)
        if ray[2] < p.min_ray_down:
            return add(Source.VISION, Verdict.TILT)
        k = h_cam / ray[2]
        z = (pose.pos_ne_m[0] + off[0] + k * ray[0], pose.pos_ne_m[1] + off[1] + k * ray[1])
        if math.hypot(z[0] - self.expected_ne_m[0], z[1] - self.expected_ne_m[1]) > p.max_offset_m:
            return add(Source.VISION, Verdict.GATE)
        # A ray error of angle_sigma moves the ground point by slant / cos(off-vertical angle) * angle.
        r = p.floor_sigma_m**2 + (k * p.angle_sigma_rad / ray[2]) ** 2
        if self._pos is None or self._rejected_in_row >= p.reset_after_rejections:
            self._start(z, r, obs.t_ns)
            return add(Source.VISION, Verdict.INITIALISED)
        dt = max(0.0, (obs.t_ns - self._t_ns) / NS_PER_S)
        var = self._var + p.drift_sigma_mps**2 * dt
        s = var + r
        dn, de = z[0] - self._pos[0], z[1] - self._pos[1]
        if (dn * dn + de * de) / s > p.gate_sigma**2:
            self._rejected_in_row += 1
            return add(Source.VISION, Verdict.GATE)
        gain = var / s
        self._pos = (self._pos[0] + gain * dn, self._pos[1] + gain * de)
        self._var = (1.0 - gain) * var
        self._t_ns = obs.t_ns
        self._n += 1
        self._rejected_in_row = 0
        return add(Source.VISION, Verdict.ACCEPTED)

    def _start(self, z: tuple[float, float], r: float, t_ns: int) -> None:
        self._pos = z
        self._var = r
        self._t_ns = t_ns
        self._n = 1
        self._rejected_in_row = 0
