"""North/east position and velocity from positioning fixes and the autopilot's velocity, on a linear
Kalman filter (`edge.core.estimation.kalman.LinearKalman`: filterpy's `KalmanFilter` arithmetic,
bit-identical, without its per-call bookkeeping).

Model (linear; the Kalman filter's `update` is filterpy's Joseph form):

    x = [n, e, vn, ve]                      local NED frame, metres and m/s
    predict:  x = F x,  P = F P F' + Q      constant velocity, white acceleration sigma_a per axis
    fix:      z = [n, e]    H = [[1, 0, 0, 0], [0, 1, 0, 0]]    R = sigma_fix^2 I
    velocity: z = [vn, ve]  H = [[0, 0, 1, 0], [0, 0, 0, 1]]    R = sigma_vel^2 I

The velocity is the autopilot's LOCAL_POSITION_NED velocity (its EKF is IMU-aided, good to about 2 cm/s),
far better than a differentiated fix. With the velocity pinned, the position averages the fixes over a
long window, so a hovering vehicle's estimate is several times better than one fix (the test measures it).

Glitch rule: a fix whose Mahalanobis distance sqrt(y' S^-1 y) exceeds `gate_sigma` is rejected (a 5 m
jump is 40 sigma of a 0.117 m fix). After `reset_after_rejections` consecutive rejections the glitch is
taken to be the new truth (the receiver re-converged, the RTK base changed): the position is reset to the
fix with the fix's covariance, the velocity is kept. A short glitch is thus ignored, a lasting one is
followed after K fixes (1 s at 10 Hz), and a lasting glitch that then ends costs a second reset.

Delay. A fix stamped tau before the state time (its sample time: a receiver's fix is tens of
milliseconds old when it arrives, `edge.links.mavlink_endpoint`) is fused there as the position it was,

    z = p(T) - v(T) tau     H = [[1, 0, -tau, 0], [0, 1, 0, -tau]]     R += sigma_a^2 tau^3 / 3 I

(the acceleration since), so a moving vehicle's estimate does not lag by speed * latency.

Time stamps, forward gaps and verdicts work as in `altitude.py` (`filterbase.TimedKalmanFilter`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pymap3d

from edge.core.estimation.common import (
    NS_PER_S,
    EstimationError,
    Source,
    Verdict,
    is_finite,
    validate_params,
)
from edge.core.estimation.filterbase import TimedKalmanFilter
from edge.core.estimation.kalman import KeptMatrices
from edge.core.types import AutopilotPosition, GpsFix, HorizontalEstimate

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

_H_POS = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
_H_VEL = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


@dataclass(frozen=True, slots=True)
class GeodeticOrigin:
    """The local frame's origin (the arena's localization point 1, or home)."""

    lat_deg: float
    lon_deg: float
    alt_msl_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -90.0 <= self.lat_deg <= 90.0):
            raise EstimationError(f"GeodeticOrigin.lat_deg must be in [-90, 90], got {self.lat_deg!r}")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise EstimationError(f"GeodeticOrigin.lon_deg must be in [-180, 180], got {self.lon_deg!r}")
        if not math.isfinite(self.alt_msl_m):
            raise EstimationError(f"GeodeticOrigin.alt_msl_m must be finite, got {self.alt_msl_m!r}")


def geodetic_to_ned(
    lat_deg: float, lon_deg: float, alt_msl_m: float, origin: GeodeticOrigin
) -> tuple[float, float, float]:
    """WGS-84 geodetic to local NED about `origin`, by pymap3d (MSL on both sides: the geoid cancels)."""
    n, e, d = pymap3d.geodetic2ned(
        lat_deg, lon_deg, alt_msl_m, origin.lat_deg, origin.lon_deg, origin.alt_msl_m, deg=True
    )
    return float(n), float(e), float(d)


def fix_to_ne(fix: GpsFix, origin: GeodeticOrigin) -> tuple[float, float]:
    """The north/east position of a fix in the local frame."""
    n, e, _ = geodetic_to_ned(fix.lat_deg, fix.lon_deg, fix.alt_msl_m, origin)
    return n, e


@dataclass(frozen=True, slots=True)
class HorizontalFilterParams:
    """Every tuning number of `HorizontalFilter`, with units in the names."""

    accel_sigma_mps2: float = 0.5
    """White horizontal acceleration of the constant-velocity predict, per axis (a multicopter's
    manoeuvres between two velocity samples; 0.5 measured best on the bench's 18-run landing)."""
    fix_sigma_m: float = 0.117
    """Fix noise per axis when it reports no eph: the paper's 9.35 cm mean absolute error is a 0.117 m
    sigma (mean |x| = sigma sqrt(2/pi))."""
    fix_sigma_floor_m: float = 0.02
    """Smallest fix sigma believed from a reported eph (RTK-like receivers report a few cm)."""
    use_reported_eph: bool = True
    """Use the fix's eph as its sigma when known; else `fix_sigma_m` always."""
    vel_sigma_mps: float = 0.2
    """Noise of the autopilot's velocity per axis, as white noise at its message rate. An IMU-aided EKF's
    velocity error is about 2 cm/s but correlated over ~1 s; fused at 50 Hz as if white, its equivalent
    is 0.02 * sqrt(2 * 1 s * 50 Hz) = 0.2 m/s. Trusting 0.02 made the bench's landing 6.8/6.0 cm instead
    of 3.6/4.1 cm (hil bench run landing)."""
    max_speed_mps: float = 30.0
    """A reported velocity faster than this is implausible for the airframe and refused."""
    velocity_timeout_s: float = 0.5
    """A velocity older than this is not used to start the filter."""
    init_vel_sigma_mps: float = 1.0
    """Velocity sigma at start when no recent velocity was received."""
    gate_sigma: float = 5.0
    """A fix is rejected when sqrt(y' S^-1 y) exceeds this (as the altitude filter's gate)."""
    reset_after_rejections: int = 10
    """After this many consecutive rejected fixes the position is reset to the fix (1 s at 10 Hz)."""
    fix_timeout_s: float = 1.0
    """Unhealthy when no fix has been accepted for this long (the bench autopilot's own fix timeout)."""
    max_pos_sigma_m: float = 3.0
    """Unhealthy when either position sigma grows past this."""
    max_predict_dt_s: float = 0.5
    """A forward gap longer than this is predicted with this dt and marks the estimate uncertain."""
    max_lag_s: float = 0.5
    """An input up to this far behind the state time is fused at the state time; older ones are refused."""

    def __post_init__(self) -> None:
        validate_params(self)


class HorizontalFilter(TimedKalmanFilter):
    """The horizontal Kalman filter of the pure core: fixes and velocities in, `HorizontalEstimate` out."""

    name = "horizontal"
    _log = log

    def __init__(self, params: HorizontalFilterParams) -> None:
        super().__init__(4, max_lag_s=params.max_lag_s, max_predict_dt_s=params.max_predict_dt_s)
        self.p = params
        self._last_vel: AutopilotPosition | None = None
        self._rejections = 0
        self.resets = 0
        self._transitions = KeptMatrices(self._build_transition)
        self._R_vel = np.eye(2) * params.vel_sigma_mps**2
        self._R_vel.flags.writeable = False

    # ------------------------------------------------------------------------------------------ inputs
    def update_gps(self, fix: GpsFix, origin: GeodeticOrigin) -> Verdict:
        """Convert the fix with pymap3d about `origin`, then `update_fix`."""
        if not is_finite(fix.lat_deg, fix.lon_deg, fix.alt_msl_m):
            return self._counts.add(Source.GPS, Verdict.INVALID)
        return self.update_fix(fix, fix_to_ne(fix, origin))

    def update_fix(self, fix: GpsFix, pos_ne_m: tuple[float, float]) -> Verdict:
        """Fuse a fix whose local north/east position the caller has computed (`fix_to_ne`)."""
        if (refused := self._admit(Source.GPS, fix.t_ns)) is not None:
            return refused
        if fix.fix_type < 3:
            return self._counts.add(Source.GPS, Verdict.NO_FIX)
        if not is_finite(*pos_ne_m):
            return self._counts.add(Source.GPS, Verdict.INVALID)
        self._advance(fix.t_ns)
        sigma = self.p.fix_sigma_m
        eph = fix.eph_m
        if self.p.use_reported_eph and eph is not None and math.isfinite(eph) and eph > 0.0:
            sigma = max(eph, self.p.fix_sigma_floor_m)
        R = np.eye(2) * sigma * sigma
        z = np.array([[pos_ne_m[0]], [pos_ne_m[1]]])
        if not self._initialised:
            self._start(fix.t_ns, z, R)
            self._measured(fix.t_ns)
            return self._counts.add(Source.GPS, Verdict.INITIALISED)
        kf = self._kf
        H = _H_POS
        state_t = self._clock.state_t_ns
        tau = (state_t - fix.t_ns) / NS_PER_S if state_t is not None else 0.0
        if tau > 0.0:
            # Sampled tau before the state time: z = p(T) - v(T) tau (+ the acceleration since, in R).
            H = np.array([[1.0, 0.0, -tau, 0.0], [0.0, 1.0, 0.0, -tau]])
            R = R + np.eye(2) * (self.p.accel_sigma_mps2**2 * tau**3 / 3.0)
        # y = z - H x
        y = z - H @ kf.x
        # S = H P H' + R
        S = H @ kf.P @ H.T + R
        # squared Mahalanobis distance y' S^-1 y, by a solve
        d2 = float((y.T @ np.linalg.solve(S, y))[0, 0])
        if d2 > self.p.gate_sigma**2:
            self._rejections += 1
            if self._rejections < self.p.reset_after_rejections:
                return self._counts.add(Source.GPS, Verdict.GATE)
            self._reset_position(z + max(tau, 0.0) * kf.x[2:4], R)
            self._measured(fix.t_ns)
            return self._counts.add(Source.GPS, Verdict.REANCHORED)
        self._rejections = 0
        # filterpy, Joseph form: K = P H' S^-1 ; x = x + K y ; P = (I - K H) P (I - K H)' + K R K'
        kf.update(z, R=R, H=H)
        self._measured(fix.t_ns)
        return self._counts.add(Source.GPS, Verdict.ACCEPTED)

    def update_velocity(self, reading: AutopilotPosition) -> Verdict:
        """Fuse the north/east velocity of the autopilot's LOCAL_POSITION_NED (its position is not used)."""
        if (refused := self._admit(Source.VELOCITY, reading.t_ns)) is not None:
            return refused
        vn, ve = reading.vel_ned_mps[0], reading.vel_ned_mps[1]
        if not is_finite(vn, ve) or math.hypot(vn, ve) > self.p.max_speed_mps:
            return self._counts.add(Source.VELOCITY, Verdict.INVALID)
        self._last_vel = reading
        if not self._initialised:
            return self._counts.add(Source.VELOCITY, Verdict.STORED)
        self._advance(reading.t_ns)
        # filterpy, Joseph form (as above) with H selecting the velocities; R = vel_sigma^2 I
        self._kf.update(np.array([[vn], [ve]]), R=self._R_vel, H=_H_VEL)
        return self._counts.add(Source.VELOCITY, Verdict.ACCEPTED)

    # ------------------------------------------------------------------------------------------ output
    def estimate(self, t_ns: int) -> HorizontalEstimate:
        """Advance to `t_ns` (refused and counted if it is in the past) and return the estimate."""
        self.predict_to(t_ns)
        t = self._clock.state_t_ns if self._clock.state_t_ns is not None else t_ns
        x = self._kf.x
        return HorizontalEstimate(
            t_ns=t,
            pos_ne_m=(float(x[0, 0]), float(x[1, 0])),
            vel_ne_mps=(float(x[2, 0]), float(x[3, 0])),
            covariance=tuple(np.asarray(self._kf.P).reshape(16).tolist()),
            healthy=self._healthy(t),
        )

    # ------------------------------------------------------------------------------------------ internals
    def _healthy(self, t_ns: int) -> bool:
        if not self._measured_within(t_ns, self.p.fix_timeout_s):
            return False
        P = self._kf.P
        var_max = max(float(P[0, 0]), float(P[1, 1]))
        return all(map(math.isfinite, self._kf.x.ravel().tolist())) and var_max <= self.p.max_pos_sigma_m**2

    def _start(self, t_ns: int, z: FloatArray, R: FloatArray) -> None:
        p = self.p
        vel = self._last_vel
        x = np.zeros((4, 1))
        x[0:2] = z
        P = np.zeros((4, 4))
        P[0:2, 0:2] = R
        if vel is not None and abs(t_ns - vel.t_ns) <= p.velocity_timeout_s * NS_PER_S:
            x[2, 0], x[3, 0] = vel.vel_ned_mps[0], vel.vel_ned_mps[1]
            P[2, 2] = P[3, 3] = p.vel_sigma_mps**2
        else:
            P[2, 2] = P[3, 3] = p.init_vel_sigma_mps**2
        self._kf.x = x
        self._kf.P = P
        self._initialised = True
        log.info("horizontal: started at (%.2f, %.2f) m", z[0, 0], z[1, 0])

    def _reset_position(self, z: FloatArray, R: FloatArray) -> None:
        kf = self._kf
        self._rejections = 0
        self.resets += 1
        log.warning(
            "horizontal: %d fixes rejected in a row, position reset by (%.2f, %.2f) m",
            self.p.reset_after_rejections,
            z[0, 0] - kf.x[0, 0],
            z[1, 0] - kf.x[1, 0],
        )
        x = kf.x.copy()
        x[0:2] = z
        P = kf.P.copy()
        # The new position is the fix alone: no correlation with the kept velocity.
        P[0:2, :] = 0.0
        P[:, 0:2] = 0.0
        P[0:2, 0:2] = R
        kf.x = x
        kf.P = P

    def _process_noise(self, dt: float) -> FloatArray:
        q = self.p.accel_sigma_mps2**2
        Q = np.zeros((4, 4))
        # per axis, as filterpy's Q_discrete_white_noise(dim=2) without its scipy block_diag (70 us a call):
        # sigma_a^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]] on (pos, vel), state order (n, e, vn, ve)
        for i in (0, 1):
            Q[i, i] = 0.25 * dt**4 * q
            Q[i, i + 2] = Q[i + 2, i] = 0.5 * dt**3 * q
            Q[i + 2, i + 2] = dt * dt * q
        return Q

    def _transition(self, dt: float) -> tuple[FloatArray, FloatArray]:
        """(F, Q) of a predict over `dt` (kept, as the altitude filter's)."""
        return self._transitions(dt)

    def _build_transition(self, dt: float) -> tuple[FloatArray, FloatArray]:
        F = np.array(
            [
                [1.0, 0.0, dt, 0.0],
                [0.0, 1.0, 0.0, dt],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        return F, self._process_noise(dt)

    def _predict(self, state_t_ns: int, dt_ns: int) -> None:
        dt, excess = self._capped_dt(dt_ns)
        F, Q = self._transition(dt)
        # x = F x ; P = F P F' + Q
        self._kf.predict(F=F, Q=Q)
        if excess > 0.0:
            # The covariance still owns the whole gap: P += Q(excess).
            self._kf.P = self._kf.P + self._process_noise(excess)
