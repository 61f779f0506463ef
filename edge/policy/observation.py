"""The one conversion between navigation domain types and policy arrays, for training and the daemon.

Frame: the local NED frame, metres. Heading w is the direction of flight, clockwise from north (a NED yaw),
so the vehicle moves along (cos w, sin w) in (north, east). Ranger i (i = -4..4) points at w + i * pi/8:
element 0 is 90 deg to the left, element 4 straight ahead, element 8 90 deg to the right (the order of
the bench's OBSTACLE_DISTANCE, whose angles are clockwise from forward).

Observation array (float32, OBS_DIM = 13), every element in [-1, 1]:

    [0:9]  ranger i = -4..4: distance / reach_m, clipped to [0, 1] (1 = nothing within reach)
    [9]    speed / max_speed_mps, in [0, 1]
    [10]   cos(goal bearing - w)
    [11]   sin(goal bearing - w)             (positive: the goal is to the right)
    [12]   d / (d + goal_scale_m), d the distance to the goal in metres (0 at the goal, -> 1 far away)

Action array (float32, ACT_DIM = 2), each in [-1, 1] (values outside are clipped):

    [0]    heading change: a0 * max_heading_change_rad over one step, positive clockwise (to the right)
    [1]    acceleration: a1 * max_accel_mps2 over one step of step_s seconds

The model (the paper's: commands take effect at once, fixed altitude):

    w'  = wrap(w + a0 * max_heading_change_rad)
    v'  = clip(v + a1 * max_accel_mps2 * step_s, 0, max_speed_mps)
    p'  = p + v' * step_s * (cos w', sin w')

The recurrent policies read x_t = [observation_t, action_{t-1}] (INPUT_DIM = 15) with action_{-1} = 0.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from edge.core.types import ObstacleScan
from edge.policy.errors import ObservationError

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

N_RAYS: Final = 9
RAY_STEP_RAD: Final = 0.125 * math.pi
#: Ranger offsets from the heading, element order of the observation (left to right).
RAY_OFFSETS_RAD: Final = tuple((i - (N_RAYS - 1) // 2) * RAY_STEP_RAD for i in range(N_RAYS))
OBS_DIM: Final = N_RAYS + 4
ACT_DIM: Final = 2
INPUT_DIM: Final = OBS_DIM + ACT_DIM
# A scan angle within this of a ranger's nominal angle is that ranger (OBSTACLE_DISTANCE rounds to 0.01 deg).
ANGLE_TOLERANCE_RAD: Final = math.radians(1.0)


@dataclass(frozen=True, slots=True)
class ObservationSpec:
    """The scales of the observation and action arrays, carried by a policy file so a daemon can drive it."""

    reach_m: float
    """Ranger reach: a distance at or beyond it reads 1.0."""
    max_speed_mps: float
    """Speed limit of the model; the speed element is v / max_speed_mps."""
    goal_scale_m: float
    """The goal distance d is squashed as d / (d + goal_scale_m)."""
    step_s: float
    """Duration of one policy step (the control period the policy was trained at)."""
    max_heading_change_rad: float
    """Heading change per step at action[0] = +-1."""
    max_accel_mps2: float
    """Acceleration at action[1] = +-1."""
    success_radius_m: float
    """C: the goal counts as reached within this distance."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ObservationError(f"ObservationSpec.{f.name} = {value!r}: expected a positive number")

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Any, where: str) -> ObservationSpec:
        """The spec stored in a policy file; a missing or extra key is named with the file."""
        if not isinstance(data, dict):
            raise ObservationError(f"{where}: observation spec is {type(data).__name__}, expected a mapping")
        names = {f.name for f in fields(cls)}
        missing = sorted(names - data.keys())
        extra = sorted(data.keys() - names)
        if missing or extra:
            raise ObservationError(f"{where}: observation spec keys missing {missing}, unexpected {extra}")
        try:
            return cls(**{k: float(data[k]) for k in names})
        except (TypeError, ValueError) as exc:
            raise ObservationError(f"{where}: observation spec {data!r}: {exc}") from None


@dataclass(frozen=True, slots=True)
class NavObservation:
    """What the policy sees at one step, in domain units (NED, metres, radians clockwise from north)."""

    ranges_m: tuple[float, ...]
    speed_mps: float
    heading_rad: float
    pos_ne_m: tuple[float, float]
    goal_ne_m: tuple[float, float]


@dataclass(frozen=True, slots=True)
class NavAction:
    """One step's command of the model: heading change (clockwise positive) and acceleration."""

    heading_change_rad: float
    accel_mps2: float


def wrap_pi(angle: F64) -> F64:
    """Angles wrapped to [-pi, pi)."""
    return np.asarray((angle + np.pi) % (2.0 * np.pi) - np.pi, dtype=np.float64)


def features(
    ranges_m: F64, speed_mps: F64, heading_rad: F64, pos_ne_m: F64, goal_ne_m: F64, *, spec: ObservationSpec
) -> F32:
    """Observation arrays [N, OBS_DIM] from batches (ranges [N, 9], speed [N], heading [N], positions [N, 2]).

    No validation: the environment calls this every step on values it made; the daemon goes through
    `observation_to_array`, which validates first.
    """
    n = speed_mps.shape[0]
    out = np.empty((n, OBS_DIM), dtype=np.float32)
    out[:, :N_RAYS] = np.clip(ranges_m / spec.reach_m, 0.0, 1.0)
    out[:, N_RAYS] = np.clip(speed_mps / spec.max_speed_mps, 0.0, 1.0)
    d = goal_ne_m - pos_ne_m
    dist = np.hypot(d[:, 0], d[:, 1])
    rel = np.arctan2(d[:, 1], d[:, 0]) - heading_rad
    out[:, N_RAYS + 1] = np.cos(rel)
    out[:, N_RAYS + 2] = np.sin(rel)
    out[:, N_RAYS + 3] = dist / (dist + spec.goal_scale_m)
    return out


def split_array(obs: F32, spec: ObservationSpec) -> tuple[F64, F64, F64, F64]:
    """The inverse of `features` for what it keeps: ranges (m), speed, goal bearing from w, goal distance.

    Classical controllers read the same arrays as the networks through this, so they see no more.
    """
    o = obs.astype(np.float64)
    ranges = o[:, :N_RAYS] * spec.reach_m
    speed = o[:, N_RAYS] * spec.max_speed_mps
    bearing = np.arctan2(o[:, N_RAYS + 2], o[:, N_RAYS + 1])
    g = np.clip(o[:, N_RAYS + 3], 0.0, 1.0 - 1e-6)
    return ranges, speed, bearing, spec.goal_scale_m * g / (1.0 - g)


def _finite(name: str, value: float, where: str) -> None:
    if not math.isfinite(value):
        raise ObservationError(f"{where}: {name} = {value!r}: expected a finite number")


def checked_array(obs: F32, where: str) -> F32:
    """One observation array as float32 [OBS_DIM]; ObservationError naming `where` for another shape or a
    non-finite element (what every controller that takes an array refuses)."""
    o = np.asarray(obs, dtype=np.float32)
    if o.shape != (OBS_DIM,):
        raise ObservationError(f"{where}: observation of shape {o.shape}, expected ({OBS_DIM},)")
    if not np.all(np.isfinite(o)):
        bad = [i for i in range(OBS_DIM) if not math.isfinite(float(o[i]))]
        raise ObservationError(f"{where}: observation elements {bad} are not finite: {o.tolist()}")
    return o


def observation_to_array(obs: NavObservation, spec: ObservationSpec, where: str = "observation") -> F32:
    """One validated observation as the policy's array [OBS_DIM]; NaN, inf or a wrong ray count raise."""
    if len(obs.ranges_m) != N_RAYS:
        raise ObservationError(f"{where}: {len(obs.ranges_m)} ranges {obs.ranges_m!r}: expected {N_RAYS}")
    for i, r in enumerate(obs.ranges_m):
        _finite(f"ranges_m[{i}]", r, where)
        if r < 0.0:
            raise ObservationError(f"{where}: ranges_m[{i}] = {r!r}: expected a distance >= 0")
    _finite("speed_mps", obs.speed_mps, where)
    _finite("heading_rad", obs.heading_rad, where)
    for name, pair in (("pos_ne_m", obs.pos_ne_m), ("goal_ne_m", obs.goal_ne_m)):
        for k, v in enumerate(pair):
            _finite(f"{name}[{k}]", v, where)
    if obs.speed_mps < 0.0:
        raise ObservationError(f"{where}: speed_mps = {obs.speed_mps!r}: expected >= 0")
    arr = features(
        np.asarray([obs.ranges_m], dtype=np.float64),
        np.asarray([obs.speed_mps], dtype=np.float64),
        np.asarray([obs.heading_rad], dtype=np.float64),
        np.asarray([obs.pos_ne_m], dtype=np.float64),
        np.asarray([obs.goal_ne_m], dtype=np.float64),
        spec=spec,
    )
    return np.asarray(arr[0], dtype=np.float32)


def action_commands(action: F32 | F64, spec: ObservationSpec) -> tuple[F64, F64]:
    """Batch actions [N, 2] in [-1, 1] (clipped) as (heading change rad, acceleration m/s^2) arrays [N]."""
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    return a[:, 0] * spec.max_heading_change_rad, a[:, 1] * spec.max_accel_mps2


def array_to_action(action: F32 | F64, spec: ObservationSpec, where: str = "policy output") -> NavAction:
    """One action array [ACT_DIM] as a NavAction; a non-finite element raises (the caller holds)."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape != (ACT_DIM,):
        raise ObservationError(f"{where}: action of shape {a.shape}: expected ({ACT_DIM},)")
    if not np.all(np.isfinite(a)):
        raise ObservationError(f"{where}: action {a.tolist()!r} is not finite")
    dw, acc = action_commands(a[None, :], spec)
    return NavAction(float(dw[0]), float(acc[0]))


def kinematic_step(
    heading_rad: F64, speed_mps: F64, pos_ne_m: F64, action: F32 | F64, spec: ObservationSpec
) -> tuple[F64, F64, F64]:
    """The paper's model for one step (module docstring): new heading [N], speed [N] and position [N, 2]."""
    dw, acc = action_commands(action, spec)
    w = wrap_pi(heading_rad + dw)
    v = np.clip(speed_mps + acc * spec.step_s, 0.0, spec.max_speed_mps)
    step = (v * spec.step_s)[:, None] * np.stack([np.cos(w), np.sin(w)], axis=1)
    return w, v, pos_ne_m + step


def scan_rays(scan: ObstacleScan, where: str = "OBSTACLE_DISTANCE") -> tuple[float | None, ...]:
    """The nine rangers' distances from a body-frame scan, unclipped; None for a ranger with no element or
    whose element is None (a dropout or a reading below the sensor's minimum).

    Each ranger is the scan element within ANGLE_TOLERANCE_RAD of its nominal angle. A non-finite angle
    or distance raises ObservationError.
    """
    found: list[float | None] = [None] * N_RAYS
    for angle, dist in zip(scan.angles_rad, scan.distances_m, strict=True):
        if not math.isfinite(angle):
            raise ObservationError(f"{where}: angle {angle!r} is not finite")
        for i, nominal in enumerate(RAY_OFFSETS_RAD):
            if abs(math.remainder(angle - nominal, 2.0 * math.pi)) <= ANGLE_TOLERANCE_RAD:
                if dist is not None and not math.isfinite(dist):
                    raise ObservationError(f"{where}: ranger {i} distance {dist!r} is not finite")
                found[i] = None if dist is None else float(dist)
    return tuple(found)


def missing_rays_error(missing: list[int], where: str = "OBSTACLE_DISTANCE") -> ObservationError:
    """The error that names rangers without a valid reading."""
    angles = [round(math.degrees(RAY_OFFSETS_RAD[i]), 1) for i in missing]
    return ObservationError(f"{where}: rangers {missing} (at {angles} deg) have no valid reading")


def clip_ranges(ranges_m: tuple[float, ...], spec: ObservationSpec) -> tuple[float, ...]:
    """Distances clipped to [0, reach_m], as the observation reads them."""
    return tuple(min(max(d, 0.0), spec.reach_m) for d in ranges_m)


def ranges_from_scan(
    scan: ObstacleScan, spec: ObservationSpec, where: str = "OBSTACLE_DISTANCE"
) -> tuple[float, ...]:
    """The nine rangers' distances from a body-frame scan (`scan_rays`), clipped to the reach.

    A ranger with no valid reading raises ObservationError naming the rangers: a caller with nothing to
    bridge it with holds position rather than guess.
    """
    found = scan_rays(scan, where)
    missing = [i for i, d in enumerate(found) if d is None]
    if missing:
        raise missing_rays_error(missing, where)
    return clip_ranges(tuple(d for d in found if d is not None), spec)
