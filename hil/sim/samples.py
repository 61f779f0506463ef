"""Sensor samples as the simulated sensors produce them and the MAVLink/CAN servers publish them.

Every sample carries the sim time it was measured at (t_s), which can be earlier than the time it is
published (latency).
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.sim.state import Vec3


@dataclass(frozen=True, slots=True)
class PositionFix:
    """A GNSS/RTK-like fix: geodetic and the same point in the local NED frame."""

    t_s: float
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    pos_ned_m: Vec3
    vel_ned_mps: Vec3
    fix_type: int  # GPS_FIX_TYPE: 0 no GPS, 1 no fix, 3 3D, 6 RTK fixed
    satellites: int
    eph_m: float
    epv_m: float


@dataclass(frozen=True, slots=True)
class RangeSample:
    """Downward ultrasonic range. distance_m is None when the sensor returned no echo (dropout)."""

    t_s: float
    distance_m: float | None
    min_m: float
    max_m: float
    fov_rad: float
    signal_quality: int  # 0 unknown, 1 bad ... 100 good (DISTANCE_SENSOR)


@dataclass(frozen=True, slots=True)
class RangingScan:
    """The nine horizontal ranging sensors at yaw + i*0.125*pi for i = -4..4 (index 0 is i = -4).

    distances_m[i] is the range to the nearest obstacle, max_m when nothing is in reach, None on a dropout.
    """

    t_s: float
    yaw_rad: float
    angle_step_rad: float
    distances_m: tuple[float | None, ...]
    min_m: float
    max_m: float


@dataclass(frozen=True, slots=True)
class BaroSample:
    t_s: float
    pressure_pa: float
    temperature_c: float
    alt_msl_m: float  # pressure altitude as the sensor's driver would compute it


@dataclass(frozen=True, slots=True)
class ImuSample:
    """Body frame (forward, right, down): specific force and angular rate."""

    t_s: float
    accel_mps2: Vec3
    gyro_rps: Vec3
    temperature_c: float
