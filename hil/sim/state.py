"""Ground-truth vehicle state shared by the physics, the sensors and the autopilot."""

from __future__ import annotations

from dataclasses import dataclass

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class VehicleTruth:
    """What the physics says the vehicle is doing, in the world's local NED frame (metres, radians)."""

    t_s: float
    pos_ned_m: Vec3
    vel_ned_mps: Vec3
    # Specific force in the body frame (forward, right, down), what an accelerometer measures.
    specific_force_body_mps2: Vec3
    # Roll, pitch, yaw (ZYX Euler), radians; yaw 0 = north.
    euler_rad: Vec3
    rates_body_rps: Vec3
    on_ground: bool
    motor_cmd: tuple[float, float, float, float]

    @property
    def alt_agl_m(self) -> float:
        """Height above the flat ground (the world's ground is at down = 0)."""
        return -self.pos_ned_m[2]


@dataclass(frozen=True, slots=True)
class CrashReport:
    """Why the physics declared a crash; a crashed vehicle stays crashed."""

    t_s: float
    reason: str
    pos_ned_m: Vec3
    speed_mps: float
