"""What the estimators share: the verdict each input gets, its source, the input clock and the error type.

Nothing here raises on bad sensor data: an input is answered with a `Verdict` and counted, so a daemon
that receives garbage keeps running. Exceptions are kept for wrong parameters and wrong calls.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

NS_PER_S = 1_000_000_000


class EstimationError(ValueError):
    """A parameter or argument given to an estimator is wrong; the message names it and its value."""


class Source(enum.Enum):
    """Where an input came from (the key of the per-source counters and clocks)."""

    CLOCK = "clock"  # a bare `predict_to` / `estimate` call: the core's tick
    IMU = "imu"
    ATTITUDE = "attitude"
    GPS = "gps"
    BARO = "baro"
    RANGE = "range"
    VELOCITY = "velocity"  # the autopilot's LOCAL_POSITION_NED velocity
    VISION = "vision"  # a detection of the landing pad in a camera frame


class Verdict(enum.Enum):
    """What an estimator did with one input."""

    ACCEPTED = "accepted"  # fused into the state
    INITIALISED = "initialised"  # the state was started from it
    STORED = "stored"  # kept as a control input or for a check (IMU, attitude, velocity before a fix)
    REANCHORED = "reanchored"  # accepted by moving a bias (or the position) to it after K gate rejections
    OUT_OF_ORDER = "out_of_order"  # older than this source's previous input, or too far behind the state
    NOT_INITIALISED = "not_initialised"  # needs a state this input cannot start
    INVALID = "invalid"  # None, NaN, infinite, negative or physically implausible
    NO_FIX = "no_fix"  # a GPS fix type below 3D
    OUT_OF_RANGE = "out_of_range"  # outside the rangefinder's own [min, max], less the margin
    NO_ATTITUDE = "no_attitude"  # a range cannot be tilt-compensated without a recent attitude
    TILT = "tilt"  # the vehicle leans too far for a downward rangefinder
    ABOVE_HORIZON = "above_horizon"  # a camera ray too near or above the horizon to be cut with the ground
    NO_RANGE = "no_range"  # a camera ray of unknown depth without a range from size (a box cut by the edge)
    STUCK = "stuck"  # the rangefinder repeats one value while the vehicle moves
    GATE = "gate"  # the innovation is outside the sigma gate
    RESET = "reset"  # gated, but another source agreed with it: the state was reset from the two
    UNKNOWN_PEER = "unknown_peer"  # a peer input from a vehicle not in the roster (or this vehicle)


class InputClock:
    """Admits input time stamps: monotonic per source, and at most `max_lag_ns` behind the state.

    A fix measured a little before the last IMU sample is normal (sensors have latencies, the bench stamps
    measurement times); it is fused at the state time, an error of climb * lag. Anything older than the
    lag, or older than the same source's previous input, is refused.
    """

    def __init__(self, max_lag_ns: int) -> None:
        self._max_lag_ns = max_lag_ns
        self._last_ns: dict[Source, int] = {}
        self.state_t_ns: int | None = None

    def admit(self, source: Source, t_ns: int) -> bool:
        last = self._last_ns.get(source)
        if last is not None and t_ns < last:
            return False
        if self.state_t_ns is not None and t_ns < self.state_t_ns - self._max_lag_ns:
            return False
        self._last_ns[source] = t_ns
        return True


class VerdictCounts:
    """How many inputs of each source got each verdict (the estimator's diagnostics for the flight log)."""

    def __init__(self) -> None:
        self._counts: dict[tuple[Source, Verdict], int] = {}

    def add(self, source: Source, verdict: Verdict) -> Verdict:
        key = (source, verdict)
        self._counts[key] = self._counts.get(key, 0) + 1
        return verdict

    def get(self, source: Source, verdict: Verdict) -> int:
        return self._counts.get((source, verdict), 0)

    def snapshot(self) -> Mapping[tuple[Source, Verdict], int]:
        return dict(self._counts)


def is_finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def validate_params(
    params: Any, *, non_negative: frozenset[str] = frozenset(), skip: frozenset[str] = frozenset()
) -> None:
    """Check that every numeric field of a parameter dataclass is finite and > 0 (>= 0 when listed).

    Booleans and the fields in `skip` (checked by the caller) are skipped; the error names the class, the
    field and the value.
    """
    cls = type(params).__name__
    for f in fields(params):
        value = getattr(params, f.name)
        if isinstance(value, bool) or f.name in skip:
            continue
        if not isinstance(value, int | float):
            raise EstimationError(f"{cls}.{f.name} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise EstimationError(f"{cls}.{f.name} must be finite, got {value!r}")
        if f.name in non_negative:
            if value < 0:
                raise EstimationError(f"{cls}.{f.name} must be >= 0, got {value!r}")
        elif value <= 0:
            raise EstimationError(f"{cls}.{f.name} must be > 0, got {value!r}")


def rotation_ned_from_body(euler_rad: tuple[float, float, float]) -> NDArray[np.float64]:
    """R with v_ned = R @ v_body for ZYX Euler angles (roll, pitch, yaw), as MAVLink's ATTITUDE gives them."""
    r, p, y = euler_rad
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
            [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
            [-sp, sr * cp, cr * cp],
        ]
    )
