"""Cascaded multicopter control for the F450: position -> velocity -> attitude -> rate -> mixer.

The structure follows ArduPilot's AC_PosControl / AC_AttitudeControl: a P position loop giving a velocity
target, a PID velocity loop giving an acceleration, converted to a lean angle and a collective thrust,
a P attitude loop (square-root shaped) giving body rates, and a PID rate loop driving the X mixer.
Scalar float maths on purpose: this runs every physics step for every vehicle, and numpy's per-call
overhead on 3-vectors is larger than the arithmetic.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

from hil.sim.state import Vec3, VehicleTruth

GRAVITY_MPS2 = 9.80665

# Steady per-motor thrust (N) of the F450's DJI 2212/9450 set at throttle 0.0, 0.1, ... 1.0, measured
# from JSBSim at rest (tools: a 1 s run at each throttle). Used to linearise the mixer.
_THRUST_TABLE_N = (0.0, 0.2348, 0.9063, 1.9323, 3.2535, 4.5638, 5.6603, 6.512, 7.3227, 8.049, 8.7753)
_THROTTLE_TABLE = tuple(i / 10.0 for i in range(11))


def throttle_for_thrust(thrust_n: float) -> float:
    """Inverse of the measured thrust curve (piecewise linear), clipped to [0, 1]."""
    if thrust_n <= 0.0:
        return 0.0
    if thrust_n >= _THRUST_TABLE_N[-1]:
        return 1.0
    i = bisect.bisect_right(_THRUST_TABLE_N, thrust_n)
    t0, t1 = _THRUST_TABLE_N[i - 1], _THRUST_TABLE_N[i]
    return _THROTTLE_TABLE[i - 1] + 0.1 * (thrust_n - t0) / (t1 - t0)


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class ControlGains:
    """Gains and limits of the cascade; the autopilot fills them from the parameter file (PSC_*, ATC_*)."""

    mass_kg: float = 1.4
    pos_xy_p: float = 1.0  # PSC_POSXY_P, 1/s
    vel_xy_p: float = 3.0  # PSC_VELXY_P, 1/s
    vel_xy_i: float = 1.0  # PSC_VELXY_I
    vel_xy_d: float = 0.25  # PSC_VELXY_D
    vel_xy_imax_mps2: float = 2.0
    vel_xy_d_filter_hz: float = 5.0  # PSC_VELXY_FLTD: the D term is low-passed, as in AC_PID
    pos_z_p: float = 1.5  # PSC_POSZ_P
    vel_z_p: float = 5.0  # PSC_VELZ_P
    acc_z_i: float = 4.0  # integrates vertical speed error into thrust (N per m/s s, normalised)
    acc_z_imax: float = 0.3  # fraction of hover thrust
    max_speed_xy_mps: float = 5.0  # WPNAV_SPEED
    max_speed_up_mps: float = 2.5  # WPNAV_SPEED_UP / PILOT_SPEED_UP
    max_speed_down_mps: float = 1.5  # WPNAV_SPEED_DN
    max_accel_xy_mps2: float = 5.0
    # Share of max_accel_xy the position loop plans its braking with (the rest is margin for the PID).
    pos_accel_frac: float = 0.3
    angle_max_rad: float = math.radians(30.0)  # ANGLE_MAX
    ang_rp_p: float = 6.0  # ATC_ANG_RLL_P / ATC_ANG_PIT_P, 1/s
    ang_yaw_p: float = 3.0  # ATC_ANG_YAW_P
    max_rate_rp_rps: float = math.radians(180.0)
    max_rate_yaw_rps: float = math.radians(90.0)
    rat_rp_p: float = 0.12  # ATC_RAT_RLL_P, normalised torque per rad/s
    rat_rp_i: float = 0.10
    rat_rp_d: float = 0.004
    rat_yaw_p: float = 0.25
    rat_yaw_i: float = 0.05
    rat_imax: float = 0.1


@dataclass(frozen=True, slots=True)
class ControlTarget:
    """What the cascade should achieve this step. Position None means "velocity control" on that axis."""

    pos_ne_m: tuple[float, float] | None
    vel_ne_mps: tuple[float, float]
    pos_d_m: float | None
    vel_d_mps: float
    yaw_rad: float | None
    yaw_rate_rps: float = 0.0


class CascadedController:
    """The four-stage cascade with its integrator state; `update` returns motor commands in engine order."""

    def __init__(self, gains: ControlGains | None = None) -> None:
        self.gains = gains or ControlGains()
        self.reset()

    def reset(self) -> None:
        """Clear integrators and derivative memory (at arming, and when switching to ground idle)."""
        self._i_vel_n = self._i_vel_e = 0.0
        self._i_vel_d = 0.0
        self._prev_vel_err_ne = (0.0, 0.0)
        self._d_vel_ne = (0.0, 0.0)
        self._i_rate = [0.0, 0.0, 0.0]
        self._prev_rate_err = [0.0, 0.0, 0.0]
        self.last_vel_sp_ned: Vec3 = (0.0, 0.0, 0.0)
        self.last_euler_sp: Vec3 = (0.0, 0.0, 0.0)

    def update(
        self,
        target: ControlTarget,
        pos_ned_m: Vec3,
        vel_ned_mps: Vec3,
        truth: VehicleTruth,
        dt_s: float,
        *,
        thrust_scale: float = 1.0,
        integrate: bool = True,
    ) -> tuple[float, float, float, float]:
        """One step of the cascade.

        Position and velocity come from the autopilot's navigation estimate; attitude and rates from the
        IMU/AHRS (here the truth: gyros are fast and an AHRS attitude error is tiny against our budgets).
        thrust_scale < 1 lets landing spool down smoothly; integrate=False freezes the integrators on the
        ground so they do not wind up before takeoff.
        """
        g = self.gains
        # Position -> velocity (P with a square-root shape for large errors, as AC_PosControl does).
        vn_sp, ve_sp = target.vel_ne_mps
        if target.pos_ne_m is not None:
            en = target.pos_ne_m[0] - pos_ned_m[0]
            ee = target.pos_ne_m[1] - pos_ned_m[1]
            vn_sp += _sqrt_controller(en, g.pos_xy_p, g.max_accel_xy_mps2 * g.pos_accel_frac)
            ve_sp += _sqrt_controller(ee, g.pos_xy_p, g.max_accel_xy_mps2 * g.pos_accel_frac)
        speed = math.hypot(vn_sp, ve_sp)
        if speed > g.max_speed_xy_mps:
            k = g.max_speed_xy_mps / speed
            vn_sp *= k
            ve_sp *= k
        vd_sp = target.vel_d_mps
        if target.pos_d_m is not None:
            vd_sp += _sqrt_controller(target.pos_d_m - pos_ned_m[2], g.pos_z_p, 2.5)
        vd_sp = min(max(vd_sp, -g.max_speed_up_mps), g.max_speed_down_mps)
        self.last_vel_sp_ned = (vn_sp, ve_sp, vd_sp)

        # Velocity -> acceleration (PID, derivative on error, integrator clamped).
        evn = vn_sp - vel_ned_mps[0]
        eve = ve_sp - vel_ned_mps[1]
        if integrate:
            self._i_vel_n = _clamp(self._i_vel_n + g.vel_xy_i * evn * dt_s, g.vel_xy_imax_mps2)
            self._i_vel_e = _clamp(self._i_vel_e + g.vel_xy_i * eve * dt_s, g.vel_xy_imax_mps2)
        # Derivative of the error, low-passed (first order at vel_xy_d_filter_hz) so estimate noise is not
        # amplified into attitude commands.
        alpha = dt_s / (dt_s + 1.0 / (2.0 * math.pi * g.vel_xy_d_filter_hz))
        raw_dn = (evn - self._prev_vel_err_ne[0]) / dt_s
        raw_de = (eve - self._prev_vel_err_ne[1]) / dt_s
        dn = self._d_vel_ne[0] + alpha * (raw_dn - self._d_vel_ne[0])
        de = self._d_vel_ne[1] + alpha * (raw_de - self._d_vel_ne[1])
        self._d_vel_ne = (dn, de)
        self._prev_vel_err_ne = (evn, eve)
        an = g.vel_xy_p * evn + self._i_vel_n + g.vel_xy_d * dn
        ae = g.vel_xy_p * eve + self._i_vel_e + g.vel_xy_d * de
        amag = math.hypot(an, ae)
        if amag > g.max_accel_xy_mps2:
            k = g.max_accel_xy_mps2 / amag
            an *= k
            ae *= k

        # Vertical: speed error -> acceleration, with an integrator that learns the hover thrust.
        evd = vd_sp - vel_ned_mps[2]
        if integrate:
            self._i_vel_d = _clamp(self._i_vel_d + g.acc_z_i * evd * dt_s, g.acc_z_imax * GRAVITY_MPS2)
        ad = g.vel_z_p * evd + self._i_vel_d  # positive = accelerate downwards

        # Acceleration -> lean angles in the heading frame, and collective thrust.
        roll, pitch, yaw = truth.euler_rad
        cy, sy = math.cos(yaw), math.sin(yaw)
        a_fwd = an * cy + ae * sy
        a_right = -an * sy + ae * cy
        pitch_sp = math.atan2(-a_fwd, GRAVITY_MPS2)
        roll_sp = math.atan2(a_right * math.cos(pitch_sp), GRAVITY_MPS2)
        tilt = math.hypot(roll_sp, pitch_sp)
        if tilt > g.angle_max_rad:
            k = g.angle_max_rad / tilt
            roll_sp *= k
            pitch_sp *= k
        yaw_sp = yaw if target.yaw_rad is None else target.yaw_rad
        self.last_euler_sp = (roll_sp, pitch_sp, yaw_sp)
        cos_tilt = max(math.cos(roll) * math.cos(pitch), 0.5)
        thrust_total_n = g.mass_kg * (GRAVITY_MPS2 - ad) / cos_tilt * thrust_scale
        thrust_total_n = min(max(thrust_total_n, 0.0), 4.0 * _THRUST_TABLE_N[-1])

        # Attitude -> body rates (P on the angle error, square-root shaped; yaw rate feed-forward).
        p_sp = _clamp(_sqrt_controller(roll_sp - roll, g.ang_rp_p, 30.0), g.max_rate_rp_rps)
        q_sp = _clamp(_sqrt_controller(pitch_sp - pitch, g.ang_rp_p, 30.0), g.max_rate_rp_rps)
        yaw_err = wrap_pi(yaw_sp - yaw) if target.yaw_rad is not None else 0.0
        r_sp = _clamp(g.ang_yaw_p * yaw_err + target.yaw_rate_rps, g.max_rate_yaw_rps)

        # Rates -> normalised torques (PID).
        rates = truth.rates_body_rps
        torque = [0.0, 0.0, 0.0]
        for axis, (sp, kp, ki, kd) in enumerate(
            (
                (p_sp, g.rat_rp_p, g.rat_rp_i, g.rat_rp_d),
                (q_sp, g.rat_rp_p, g.rat_rp_i, g.rat_rp_d),
                (r_sp, g.rat_yaw_p, g.rat_yaw_i, 0.0),
            )
        ):
            err = sp - rates[axis]
            if integrate:
                self._i_rate[axis] = _clamp(self._i_rate[axis] + ki * err * dt_s, g.rat_imax)
            d = (err - self._prev_rate_err[axis]) / dt_s
            self._prev_rate_err[axis] = err
            torque[axis] = kp * err + self._i_rate[axis] + kd * d
        return mix(thrust_total_n, torque[0], torque[1], torque[2])


def mix(thrust_total_n: float, roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """X mixer in JSBSim's engine order (FR, AL, FL, AR), torques in normalised throttle units.

    Signs are the F450 FlightControl.xml mixer's: FR = T-R+P+Y, AL = T+R-P+Y, FL = T+R+P-Y, AR = T-R-P-Y.
    Collective is linearised through the measured thrust curve; when a motor would saturate, yaw gives
    way first, then roll and pitch are scaled, so attitude authority is kept (as ArduPilot's mixer does).
    """
    base = throttle_for_thrust(thrust_total_n / 4.0)
    head = min(base, 1.0 - base)
    rp = abs(roll) + abs(pitch)
    if rp > head:
        # Keep some collective authority: lift the base towards the middle rather than clip torques away.
        base = min(max(base, rp), 1.0 - rp) if rp < 0.5 else 0.5
        head = min(base, 1.0 - base)
        if rp > head and rp > 0.0:
            k = head / rp
            roll *= k
            pitch *= k
        yaw = 0.0
    else:
        yaw = _clamp(yaw, head - rp)
    return (
        base - roll + pitch + yaw,
        base + roll - pitch + yaw,
        base + roll + pitch - yaw,
        base - roll - pitch - yaw,
    )


def _clamp(x: float, limit: float) -> float:
    return -limit if x < -limit else (limit if x > limit else x)


def _sqrt_controller(error: float, p: float, second_ord_lim: float) -> float:
    """AC_PosControl's sqrt_controller: linear P near zero, sqrt(2 a |e|) far away, continuous at the join."""
    if second_ord_lim <= 0.0 or p <= 0.0:
        return p * error
    linear_dist = second_ord_lim / (p * p)
    if error > linear_dist:
        return math.sqrt(2.0 * second_ord_lim * (error - linear_dist / 2.0))
    if error < -linear_dist:
        return -math.sqrt(2.0 * second_ord_lim * (-error - linear_dist / 2.0))
    return p * error
