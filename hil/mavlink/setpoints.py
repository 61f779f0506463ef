"""SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT fields to a `GuidedTarget`, refusing what cannot be flown.

Frames, as ArduPilot Copter (GCS_Mavlink.cpp, handle_set_position_target_local_ned) reads them:
- LOCAL_NED (1): position and velocity in the local NED frame, yaw absolute.
- LOCAL_OFFSET_NED (7): position is an offset from the current position; velocity NED.
- BODY_NED (8) and BODY_OFFSET_NED (9): x/y (position offset and velocity) are forward/right, rotated by
  the current heading; z is an offset (position) or NED (velocity); yaw is relative to the current heading.
- GLOBAL_INT / GLOBAL (5, 0): lat/lon degE7, altitude above mean sea level.
- GLOBAL_RELATIVE_ALT_INT / GLOBAL_RELATIVE_ALT (6, 3): altitude above home.
Other frames (BODY_FRD, terrain-relative, ...) are not flown: such a setpoint is ignored and logged.

type_mask: a group (position, velocity) is used only when none of its three "ignore" bits is set; a group
with some axes ignored is refused, as ArduPilot drops it too. Acceleration and force setpoints are refused
(the autopilot's cascade has no acceleration input). Yaw and yaw rate together are refused. A setpoint that
commands nothing, or carries NaN or infinity in a field it uses, is refused.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hil.mavlink.geodesy import LocalOrigin
from hil.sim.autopilot_api import GuidedTarget, NavEstimate
from hil.sim.state import Vec3

# type_mask bits (common.xml POSITION_TARGET_TYPEMASK), grouped as the decoder reads them.
POS_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
VEL_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
ACC_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)
FORCE_SET = mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET
YAW_IGNORE = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
YAW_RATE_IGNORE = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE

MAV_FRAME_GLOBAL = mavlink.MAV_FRAME_GLOBAL
MAV_FRAME_LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED
MAV_FRAME_GLOBAL_RELATIVE_ALT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
MAV_FRAME_GLOBAL_INT = mavlink.MAV_FRAME_GLOBAL_INT
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
MAV_FRAME_LOCAL_OFFSET_NED = mavlink.MAV_FRAME_LOCAL_OFFSET_NED
MAV_FRAME_BODY_NED = mavlink.MAV_FRAME_BODY_NED
MAV_FRAME_BODY_OFFSET_NED = mavlink.MAV_FRAME_BODY_OFFSET_NED

LOCAL_FRAMES = frozenset(
    {MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_OFFSET_NED, MAV_FRAME_BODY_NED, MAV_FRAME_BODY_OFFSET_NED}
)
GLOBAL_MSL_FRAMES = frozenset({MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_INT})
GLOBAL_REL_FRAMES = frozenset({MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})


@dataclass(frozen=True, slots=True)
class SetpointRefusal:
    """Why a setpoint was not passed on. `unsupported_frame` refusals are logged only (no STATUSTEXT)."""

    reason: str
    unsupported_frame: bool = False


@dataclass(frozen=True, slots=True)
class _Use:
    pos: bool
    vel: bool
    yaw: bool
    yaw_rate: bool


def _group_used(type_mask: int, bits: int, name: str) -> bool | SetpointRefusal:
    ignored = type_mask & bits
    if ignored == bits:
        return False
    if ignored == 0:
        return True
    return SetpointRefusal(f"mask 0x{type_mask:04X}: some {name} axes ignored")


def decode_type_mask(type_mask: int) -> _Use | SetpointRefusal:
    """Which fields a type_mask enables, or why this autopilot cannot fly it."""
    pos = _group_used(type_mask, POS_IGNORE, "position")
    if isinstance(pos, SetpointRefusal):
        return pos
    vel = _group_used(type_mask, VEL_IGNORE, "velocity")
    if isinstance(vel, SetpointRefusal):
        return vel
    if type_mask & ACC_IGNORE != ACC_IGNORE:
        kind = "force" if type_mask & FORCE_SET else "acceleration"
        return SetpointRefusal(f"mask 0x{type_mask:04X}: {kind} unsupported")
    yaw = not type_mask & YAW_IGNORE
    yaw_rate = not type_mask & YAW_RATE_IGNORE
    if yaw and yaw_rate:
        return SetpointRefusal(f"mask 0x{type_mask:04X}: yaw and yaw rate both set")
    if not (pos or vel or yaw or yaw_rate):
        return SetpointRefusal(f"mask 0x{type_mask:04X} commands nothing")
    return _Use(pos, vel, yaw, yaw_rate)


def _finite(names: tuple[str, ...], values: tuple[float, ...]) -> SetpointRefusal | None:
    for name, value in zip(names, values, strict=True):
        if not math.isfinite(value):
            return SetpointRefusal(f"field {name} is {value}")
    return None


def _wrap_pi(angle_rad: float) -> float:
    return math.atan2(math.sin(angle_rad), math.cos(angle_rad))


def _check_used(
    use: _Use, pos: tuple[float, ...], pos_names: tuple[str, ...], vel: Vec3, yaws: tuple[float, float]
) -> SetpointRefusal | None:
    yaw, yaw_rate = yaws
    if use.pos and (bad := _finite(pos_names, pos)):
        return bad
    if use.vel and (bad := _finite(("vx", "vy", "vz"), vel)):
        return bad
    if use.yaw and (bad := _finite(("yaw",), (yaw,))):
        return bad
    if use.yaw_rate and (bad := _finite(("yaw_rate",), (yaw_rate,))):
        return bad
    return None


def local_ned_target(
    *,
    frame: int,
    type_mask: int,
    pos: Vec3,
    vel: Vec3,
    yaw_rad: float,
    yaw_rate_rps: float,
    nav: Callable[[], NavEstimate],
) -> GuidedTarget | SetpointRefusal:
    """A SET_POSITION_TARGET_LOCAL_NED as a target; `nav` is asked only by the offset and body frames."""
    if frame not in LOCAL_FRAMES:
        return SetpointRefusal(f"SET_POSITION_TARGET_LOCAL_NED frame {frame} is not supported", True)
    use = decode_type_mask(type_mask)
    if isinstance(use, SetpointRefusal):
        return use
    if bad := _check_used(use, pos, ("x", "y", "z"), vel, (yaw_rad, yaw_rate_rps)):
        return bad
    if frame == MAV_FRAME_LOCAL_NED:
        return GuidedTarget(
            pos if use.pos else None,
            vel if use.vel else None,
            yaw_rad if use.yaw else None,
            yaw_rate_rps if use.yaw_rate else None,
        )
    here = nav()
    cur_n, cur_e, cur_d = here.pos_ned_m
    heading = here.euler_rad[2]
    body = frame in (MAV_FRAME_BODY_NED, MAV_FRAME_BODY_OFFSET_NED)
    target_pos: Vec3 | None = None
    if use.pos:
        dn, de = _rotate(pos[0], pos[1], heading) if body else (pos[0], pos[1])
        target_pos = (cur_n + dn, cur_e + de, cur_d + pos[2])
    target_vel: Vec3 | None = None
    if use.vel:
        vn, ve = _rotate(vel[0], vel[1], heading) if body else (vel[0], vel[1])
        target_vel = (vn, ve, vel[2])
    yaw = (_wrap_pi(heading + yaw_rad) if body else yaw_rad) if use.yaw else None
    return GuidedTarget(target_pos, target_vel, yaw, yaw_rate_rps if use.yaw_rate else None)


def global_int_target(
    *,
    frame: int,
    type_mask: int,
    lat_int: int,
    lon_int: int,
    alt_m: float,
    vel: Vec3,
    yaw_rad: float,
    yaw_rate_rps: float,
    origin: LocalOrigin | None,
    home_alt_msl_m: float | None,
) -> GuidedTarget | SetpointRefusal:
    """A SET_POSITION_TARGET_GLOBAL_INT as a local target (needs the origin when position is used)."""
    if frame not in GLOBAL_MSL_FRAMES and frame not in GLOBAL_REL_FRAMES:
        return SetpointRefusal(f"SET_POSITION_TARGET_GLOBAL_INT frame {frame} is not supported", True)
    use = decode_type_mask(type_mask)
    if isinstance(use, SetpointRefusal):
        return use
    if bad := _check_used(use, (alt_m,), ("alt",), vel, (yaw_rad, yaw_rate_rps)):
        return bad
    target_pos: Vec3 | None = None
    if use.pos:
        if not (-900_000_000 <= lat_int <= 900_000_000 and -1_800_000_000 <= lon_int <= 1_800_000_000):
            return SetpointRefusal(f"lat/lon {lat_int}/{lon_int} out of range")
        if origin is None:
            return SetpointRefusal("global position needs a home (no origin yet)")
        alt_msl = alt_m
        if frame in GLOBAL_REL_FRAMES:
            if home_alt_msl_m is None:
                return SetpointRefusal("relative altitude needs a home")
            alt_msl = home_alt_msl_m + alt_m
        target_pos = origin.to_ned(lat_int * 1e-7, lon_int * 1e-7, alt_msl)
    return GuidedTarget(
        target_pos,
        vel if use.vel else None,
        yaw_rad if use.yaw else None,
        yaw_rate_rps if use.yaw_rate else None,
    )


def _rotate(forward: float, right: float, heading_rad: float) -> tuple[float, float]:
    """Body forward/right to north/east for a vehicle heading `heading_rad` (0 = north, clockwise)."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return forward * c - right * s, forward * s + right * c
