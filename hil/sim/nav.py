"""The virtual autopilot's navigation estimate, standing in for ArduPilot's EKF3.

Model (documented because every LOCAL_POSITION_NED the bench sends comes from it):
- velocity: the truth plus a first-order Gauss-Markov error of standard deviation `vel_sigma_mps` and
  correlation time `vel_tau_s` (an IMU-aided EKF's velocity error is a few cm/s and smooth, not white:
  the IMU integrates between fixes); the noise is seeded;
- position: a complementary filter that integrates that velocity every physics step and pulls towards
  each positioning fix with time constant `pos_tau_s` (so the positioning noise is averaged, its bias is
  not, as in a real EKF);
- attitude and body rates: the truth (an AHRS attitude error of a fraction of a degree is far below
  anything the bench measures).
Until the first 3D fix arrives the position is unknown and `initialised` is False (an arming check).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.sim.autopilot_api import NavEstimate
from hil.sim.control import wrap_pi
from hil.sim.samples import PositionFix
from hil.sim.state import Vec3, VehicleTruth


@dataclass(frozen=True, slots=True)
class NavParams:
    vel_sigma_mps: float = 0.0
    vel_tau_s: float = 1.0
    pos_tau_s: float = 2.0
    # A fix further than this from the prediction is rejected, as EKF3's innovation gate would.
    pos_gate_m: float = 10.0
    # Fixes lost for this long make the estimate unhealthy (EKF "position lost").
    fix_timeout_s: float = 1.0


NAV_IDEAL = NavParams()
NAV_PAPER = NavParams(vel_sigma_mps=0.02)


class NavFilter:
    """Position/velocity estimate from truth-derived velocity and positioning fixes."""

    def __init__(self, params: NavParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self._pos: list[float] = [0.0, 0.0, 0.0]
        self._vel: Vec3 = (0.0, 0.0, 0.0)
        self._vel_err = [0.0, 0.0, 0.0]
        self._noise: list[float] = []
        self._noise_i = 0
        self.initialised = False
        self.last_fix_t_s = -math.inf
        self.rejected_fixes = 0
        self._estimate: NavEstimate | None = None

    def predict(self, truth: VehicleTruth, dt_s: float) -> None:
        s = self.params.vel_sigma_mps
        if s > 0.0:
            # Exact discretisation of a Gauss-Markov process: stationary std s whatever dt is.
            a = math.exp(-dt_s / self.params.vel_tau_s)
            b = s * math.sqrt(1.0 - a * a)
            e = self._vel_err
            for i in range(3):
                e[i] = a * e[i] + b * self._normal()
            v = truth.vel_ned_mps
            self._vel = (v[0] + e[0], v[1] + e[1], v[2] + e[2])
        else:
            self._vel = truth.vel_ned_mps
        p = self._pos
        p[0] += self._vel[0] * dt_s
        p[1] += self._vel[1] * dt_s
        p[2] += self._vel[2] * dt_s
        roll, pitch, yaw = truth.euler_rad
        # JSBSim's psi runs 0..2pi; MAVLink's ATTITUDE.yaw is -pi..pi.
        euler = (roll, pitch, wrap_pi(yaw))
        self._estimate = NavEstimate((p[0], p[1], p[2]), self._vel, euler, truth.rates_body_rps)

    def _normal(self) -> float:
        # Drawn in blocks: one numpy call per step costs more than the filter itself.
        if self._noise_i >= len(self._noise):
            self._noise = self._rng.standard_normal(3000).tolist()
            self._noise_i = 0
        self._noise_i += 1
        return self._noise[self._noise_i - 1]

    def correct(self, fix: PositionFix) -> None:
        if fix.fix_type < 3:
            return
        if not self.initialised:
            self._pos = list(fix.pos_ned_m)
            self.initialised = True
            self.last_fix_t_s = fix.t_s
            return
        err = [f - p for f, p in zip(fix.pos_ned_m, self._pos, strict=True)]
        if math.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2) > self.params.pos_gate_m:
            self.rejected_fixes += 1
            return
        dt = max(fix.t_s - self.last_fix_t_s, 0.0)
        k = 1.0 - math.exp(-dt / self.params.pos_tau_s) if dt > 0.0 else 0.0
        for i in range(3):
            self._pos[i] += k * err[i]
        self.last_fix_t_s = fix.t_s

    def healthy(self, t_s: float) -> bool:
        return self.initialised and t_s - self.last_fix_t_s <= self.params.fix_timeout_s

    @property
    def estimate(self) -> NavEstimate:
        if self._estimate is None:
            z = (0.0, 0.0, 0.0)
            return NavEstimate((self._pos[0], self._pos[1], self._pos[2]), z, z, z)
        return self._estimate
