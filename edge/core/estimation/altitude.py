"""Height above the home ground from GPS, barometer, the downward rangefinder and the IMU, on a linear
Kalman filter (`edge.core.estimation.kalman.LinearKalman`: filterpy's `KalmanFilter` arithmetic,
bit-identical, without its per-call bookkeeping).

Model (linear, so the Kalman filter does all the Kalman maths):

    x = [h, v, b_gps, b_baro, b_acc, e]  height above home ground (up, m), climb rate (up, m/s), GPS
                                         altitude bias (m), barometer offset (m), vertical accelerometer
                                         bias (up, m/s^2), the held IMU sample's own error (m/s^2)
    predict:  x = F x + B u,  P = F P F' + Q,  u = measured vertical acceleration (up, m/s^2)
              F = I with F[h, v] = dt, F[h, b_acc] = F[h, e] = -dt^2/2, F[v, b_acc] = F[v, e] = -dt,
              F[b_gps, b_gps] = phi;  B = [dt^2/2, dt, 0, 0, 0, 0]'
              phi = exp(-dt / tau_gps): the GPS bias is a first-order Gauss-Markov process, so far from the
              ground (no range) the estimate returns slowly to the GPS mean rather than keeping a stale bias
              for ever; the baro offset and the accelerometer bias are random walks.
    GPS:      z = alt_msl - home_alt_msl = h + b_gps          H = [1, 0, 1, 0, 0, 0]
    baro:     z = isa(p) - isa(p_ref)    = h + b_baro         H = [1, 0, 0, 1, 0, 0]
    range:    z = d cos(roll) cos(pitch) - clearance = h      H = [1, 0, 0, 0, 0, 0]

u is the IMU's specific force rotated to the earth frame by the attitude, plus gravity; the true vertical
acceleration is u - b_acc - e (PX4 EKF2 estimates a delta-velocity bias the same way). Without a usable
IMU sample the predict is constant-velocity (u = 0, b_acc and e uncoupled) with a larger Q.

The IMU as it is delivered. A sample is the mean specific force over its integration time
(`ImuReading.integration_s`; a snapshot when unknown) and is held as the control input over the gap to
the next one. When the gap is much longer than the integration time (a PX4 log's `sensor_combined`
written at 8 Hz holds one 4 ms average per 116 ms), vibration is aliased: each sample is off the gap's
mean acceleration by a random amount that the sample rate cannot average out. The filter measures that
scatter as it flies (half the mean squared difference of consecutive vertical samples, an exponential
average over `imu_scatter_tau_s`) and models each sample's error as the state e, constant while the
sample is held and drawn anew with each sample: var(e) = scatter^2 * (1 - integration / interval).
So a reading in the middle of a hold sees the error the hold has built so far, and the next sample
starts a fresh one (the old e, already propagated into h and v, is marginalised out). A dense IMU (the
bench's 50 Hz stream) adds almost nothing; a sparse, vibrating one makes the height lean on GPS, baro
and range, as it must.

Bad vertical accelerometer (PX4 EKF2's `bad_acc_vertical`). While the IMU drives the predict, the
normalised innovations nu = y / sqrt(S) of every height measurement (gated or not) within
`innovation_window_s` are watched per source: a source is one-sided when sum(nu) / sqrt(n) is beyond
`one_sided_z` (its mean innovation is off zero by more than its noise explains). When the sources
one-sided in one direction hold at least `bad_accel_min_innovations` innovations, outnumber the sources
one-sided the other way, and are two or more (or the only source heard), the accelerometer is declared
unusable: the predict is constant-velocity for `bad_accel_probation_s`, then the IMU is tried again. A
range that disagrees alone (a table under the vehicle) does not trip it: the other sources are not
one-sided. A range that reads and agrees with the prediction vetoes it: GPS and baro that move together
then are biases moving (a GPS altitude step, baro drift), which their re-anchoring absorbs.

Never diverge while two height sources agree. When a reading is gated and another source is one-sided
on the same side over the window (gated itself, or consistently off by more than its noise) and its
latest reading agrees with this one within `reset_agreement_sigma` combined sigmas, the prediction is
what is wrong: height is reset to their weighted mean, climb rate to the slope of the recent readings
(the range's, else the GPS's vertical velocity or slope, else 0 with `init_climb_sigma_mps`), their
covariance restarted, the accelerometer bias restarted and the accelerometer put on probation. The
verdict is `RESET`, the log says so, and `events` records it. GPS and baro never reset the state
against a rangefinder that reads and agrees with the prediction.

The update is filterpy's `KalmanFilter.update` (as `LinearKalman.update`), which is the Joseph form
(filterpy `kalman_filter.py`: `P = (I-KH)P(I-KH)' + KRK'`, stable for any gain). It forms K with
`inv(S)`; every measurement here is a scalar, so that inverse is one exact division.

The baro offset is a state rather than a fixed calibration: the reference pressure `p_ref` is the first
reading after the filter starts (on the ground in a normal start, in the air after a daemon restart), and
the offset state absorbs both where that reference was and its slow drift (weather, temperature). It is
started from the filter's own height, so the baro first adds relative information only; its offset is
learned whenever the rangefinder or the GPS pin the height. Only the 3x3 of (h, v, b_gps) is published
in `AltitudeEstimate`.

Near the ground the range's R (1.5 cm) is far below the GPS's (0.22 m), so below the sensor's maximum
the fused height follows the rangefinder, and the GPS bias is learned from it.

A height reading stamped tau before the state time (its sample time: the ultrasonic's is 80 ms old when
it arrives, a GPS fix's 50 ms) measured the height it was, h(T) - v(T) tau: its H gets -tau in the
climb column, so a climbing vehicle's height does not lag by climb * latency.

Every input returns a `Verdict` and is counted; nothing raises on bad data. Time stamps are checked by
`InputClock` (monotonic per source, at most `max_lag_s` behind the state). A forward gap longer than
`max_predict_dt_s` is predicted with that capped dt (a stale climb rate is not extrapolated across the
gap), the covariance still grows by the constant-velocity Q of the whole gap, and `uncertain` stays set
until a height measurement is accepted. What the filter decided about its sources (the accelerometer
distrusted and trusted again, resets, re-anchored biases, a stuck rangefinder) is in `events`.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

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
from edge.core.estimation.rangefinder import StuckDetector, in_valid_range, tilt_cosine
from edge.core.types import (
    AltitudeEstimate,
    AttitudeReading,
    BaroReading,
    GpsFix,
    ImuReading,
    RangeReading,
)

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

G_MPS2 = 9.80665
# ICAO standard atmosphere, troposphere.
ISA_T0_K = 288.15
ISA_P0_PA = 101_325.0
ISA_LAPSE_K_PER_M = 0.0065
ISA_EXPONENT = 8.3144598 * ISA_LAPSE_K_PER_M / (G_MPS2 * 0.0289644)  # R L / (g M) = 0.190263
# A pressure outside this cannot come from a working sensor below 9 km.
BARO_PLAUSIBLE_PA = (30_000.0, 110_000.0)

IH, IV, IBG, IBB, IBA, IE = 0, 1, 2, 3, 4, 5  # state indices
DIM_X: Final = 6
_H_GPS = np.array([[1.0, 0.0, 1.0, 0.0, 0.0, 0.0]])
_H_BARO = np.array([[1.0, 0.0, 0.0, 1.0, 0.0, 0.0]])
_H_RANGE = np.array([[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
# Height measurements kept for the reset's agreement test and climb-rate slope (per source).
_HISTORY_S: Final = 1.5
_MAX_EVENTS: Final = 1000


def isa_altitude_m(pressure_pa: float) -> float:
    """Pressure altitude in the ICAO standard atmosphere, metres."""
    # h = T0/L * (1 - (p/P0)^(R L / (g M)))
    return ISA_T0_K / ISA_LAPSE_K_PER_M * (1.0 - math.pow(pressure_pa / ISA_P0_PA, ISA_EXPONENT))


def isa_pressure_pa(altitude_m: float) -> float:
    """The inverse of `isa_altitude_m`: static pressure at a standard-atmosphere altitude, pascals."""
    # p = P0 * (1 - L h / T0)^(1 / exponent)
    return ISA_P0_PA * math.pow(1.0 - ISA_LAPSE_K_PER_M * altitude_m / ISA_T0_K, 1.0 / ISA_EXPONENT)


def vertical_accel_up_mps2(
    accel_body_mps2: tuple[float, float, float], roll_rad: float, pitch_rad: float
) -> float:
    """Earth-frame vertical acceleration (up) from a body-frame (FRD) specific force and the attitude."""
    fx, fy, fz = accel_body_mps2
    sr, cr = math.sin(roll_rad), math.cos(roll_rad)
    sp, cp = math.sin(pitch_rad), math.cos(pitch_rad)
    # f_down = third row of R_body_to_ned (ZYX Euler; yaw drops out) times f_body
    f_down = -sp * fx + sr * cp * fy + cr * cp * fz
    # a = f + g with g = [0, 0, +g] in NED; up is minus down
    return -(f_down + G_MPS2)


@dataclass(frozen=True, slots=True)
class AltitudeFilterParams:
    """Every tuning number of `AltitudeFilter`, with units in the names."""

    accel_sigma_imu_mps2: float = 0.5
    """White vertical-acceleration noise of the IMU-driven predict: accelerometer noise, vibration, the
    unestimated accelerometer bias and attitude error."""
    accel_sigma_no_imu_mps2: float = 3.0
    """The same for the constant-velocity predict used without a usable IMU sample: it must cover the
    vehicle's own vertical manoeuvres."""
    imu_timeout_s: float = 0.15
    """An IMU sample older than this is no longer used as the control input (a PX4 log's 8.6 Hz
    sensor_combined is held over its 116 ms gaps; a longer silence is constant-velocity)."""
    imu_scatter_tau_s: float = 2.0
    """Time constant of the running estimate of the vertical samples' scatter (aliased vibration)."""
    accel_bias_sigma_mps2: float = 0.5
    """Initial (and after a reset) sigma of the vertical accelerometer bias."""
    accel_bias_walk_mps2_per_sqrt_s: float = 0.003
    """Random-walk density of the accelerometer bias (temperature drift, vibration rectification); PX4
    EKF2's ACC_B_NOISE default, 3e-3 m/s^3."""
    innovation_window_s: float = 0.5
    """Each height source's normalised innovations within this are judged for one-sidedness."""
    one_sided_z: float = 4.0
    """A source is one-sided when the sum of its window's normalised innovations, over the square root
    of their number (the mean in units of its standard error), is beyond this: 4 is a 3e-5 chance per
    look for a filter that is right."""
    bad_accel_min_innovations: int = 5
    """The sources one-sided in one direction must hold at least this many innovations between them to
    declare the accelerometer unusable."""
    bad_accel_probation_s: float = 10.0
    """How long a distrusted accelerometer stays out of the predict (PX4 EKF2 BADACC_PROBATION 10 s)."""
    reset_agreement_sigma: float = 3.0
    """A gated reading and another source's latest reading that agree within this many combined sigmas
    (the other one-sided on the same side) reset the state."""
    attitude_timeout_s: float = 0.2
    """An attitude older than this cannot rotate the IMU or tilt-compensate a range."""
    gps_sigma_m: float = 0.22
    """GPS vertical noise when the fix reports no epv (the bench's GPS: 0.22 m vertical)."""
    gps_sigma_floor_m: float = 0.05
    """Smallest GPS vertical sigma believed from a reported epv (receivers are optimistic)."""
    use_reported_epv: bool = True
    """Use the fix's epv as its sigma when known; else `gps_sigma_m` always."""
    gps_bias_sigma_m: float = 1.0
    """Steady-state (and initial) sigma of the GPS altitude bias relative to the home altitude."""
    gps_bias_tau_s: float = 300.0
    """Correlation time of the GPS bias: minutes, like the satellite-geometry errors that cause it."""
    baro_sigma_m: float = 0.3
    """Barometer altitude noise (sensor noise plus prop-wash pressure changes)."""
    baro_offset_walk_m_per_sqrt_s: float = 0.01
    """Random-walk density of the baro offset (weather and temperature drift, ~0.6 m per hour)."""
    range_sigma_m: float = 0.015
    """Ultrasonic noise (MB1242-like: 1 cm resolution and about 1 cm noise)."""
    range_margin_m: float = 0.02
    """Readings within this of the sensor's own min/max are refused (it clamps at its limits)."""
    range_max_tilt_rad: float = math.radians(45.0)
    """Largest tilt for which a downward range is used (PX4 EKF2 `range_cos_max_tilt` 0.7071)."""
    range_ground_clearance_m: float = 0.0
    """Tilt-compensated range when standing on flat ground; subtracted so the height is 0 on the ground,
    as for the GPS and home altitude. 0 puts the height reference at the sensor."""
    range_stuck_band_m: float = 0.005
    """Readings within this of a run's first value count as "the same value" (below the 1 cm step)."""
    range_stuck_min_readings: int = 5
    """A run must have this many readings before the sensor can be judged stuck (0.5 s at 10 Hz)."""
    range_stuck_min_duration_s: float = 0.5
    """... and last this long."""
    range_stuck_min_motion_m: float = 0.15
    """... while the vehicle moved at least this far vertically (10x the range noise, well above the
    dead-reckoning drift over half a second)."""
    range_recent_s: float = 0.5
    """`range_used` is set while a range was accepted within this (5 periods of a 10 Hz ultrasonic)."""
    gate_sigma: float = 5.0
    """Innovation gate for every measurement: rejected when y^2 > gate^2 (H P H' + R) (PX4 ekf2_rng_gate:
    5)."""
    reanchor_after_rejections: int = 10
    """After this many consecutive gate rejections a GPS fix or baro reading moves its bias to itself
    (the height is kept: IMU, baro or range agreed that it did not jump). 1 s of GPS at 10 Hz."""
    init_climb_sigma_mps: float = 1.0
    """Climb-rate sigma at start (the filter may start in the air after a daemon restart)."""
    height_timeout_s: float = 1.0
    """Unhealthy when no height measurement has been accepted for this long."""
    max_height_sigma_m: float = 2.0
    """Unhealthy when the height's sigma grows past this."""
    max_predict_dt_s: float = 0.5
    """A forward gap longer than this is predicted with this dt and marks the estimate uncertain."""
    max_lag_s: float = 0.5
    """An input up to this far behind the state time is fused at the state time; older ones are refused."""

    def __post_init__(self) -> None:
        validate_params(
            self,
            non_negative=frozenset({"range_margin_m", "range_ground_clearance_m"}),
        )
        if not self.range_max_tilt_rad < math.pi / 2:
            raise EstimationError(
                f"AltitudeFilterParams.range_max_tilt_rad must be < pi/2, got {self.range_max_tilt_rad!r}"
            )


@dataclass(frozen=True, slots=True)
class _HeightReading:
    """One height measurement as the filter judged it: its normalised innovation and the height it says."""

    t_ns: int
    nu: float  # y / sqrt(S)
    h_m: float  # z less its bias: the height this reading implies
    var_m2: float  # its variance (R plus the bias's)
    gated: bool


@dataclass(frozen=True, slots=True)
class AltitudeEvent:
    """Something the filter decided about its sources, for the flight log and the replay report.

    kind: "imu_distrusted", "imu_trusted", "reset", "reanchored_gps", "reanchored_baro", "range_stuck".
    """

    t_ns: int
    kind: str
    detail: str


class AltitudeFilter(TimedKalmanFilter):
    """The altitude Kalman filter of the pure core: time-stamped readings in, `AltitudeEstimate` out.

    Call the `update_*` methods as readings arrive and `estimate(t_ns)` on the core's tick. The filter
    starts on the first usable GPS fix or valid range; the baro reference is the first reading after
    that. `AltitudeEstimate.range_used` means a range was accepted within `range_recent_s`; `healthy`
    means started, a height source accepted within `height_timeout_s` and a height sigma under
    `max_height_sigma_m`. A range that keeps disagreeing with the other sources (a table under the
    vehicle, a raised landing pad) stays rejected by the gate: the state is height above the home ground.
    """

    name = "altitude"
    _log = log

    def __init__(self, params: AltitudeFilterParams, home_alt_msl_m: float) -> None:
        if not math.isfinite(home_alt_msl_m):
            raise EstimationError(f"AltitudeFilter: home_alt_msl_m must be finite, got {home_alt_msl_m!r}")
        super().__init__(DIM_X, max_lag_s=params.max_lag_s, max_predict_dt_s=params.max_predict_dt_s)
        self.p = params
        self.home_alt_msl_m = home_alt_msl_m
        self._stuck = StuckDetector(
            params.range_stuck_band_m,
            params.range_stuck_min_readings,
            round(params.range_stuck_min_duration_s * NS_PER_S),
            params.range_stuck_min_motion_m,
        )
        self._cos_max_tilt = math.cos(params.range_max_tilt_rad)
        self._baro_ref_pa: float | None = None
        # (t_ns, vertical acceleration up) of the last IMU sample: the control input, held
        self._accel_up: tuple[int, float] | None = None
        self._imu_interval_s: float | None = None  # running mean of the sample interval
        self._imu_scatter_var: float | None = None  # running estimate of the samples' aliased scatter
        self._accel_bad_until_ns: int | None = None
        self._attitude: AttitudeReading | None = None
        self._last_range_ns: int | None = None
        self._rejections = {Source.GPS: 0, Source.BARO: 0}
        # recent height readings per source, gated or not: what the one-sidedness, reset and slope use
        self._recent: dict[Source, deque[_HeightReading]] = {
            Source.GPS: deque(),
            Source.BARO: deque(),
            Source.RANGE: deque(),
        }
        self._gps_climb: tuple[int, float] | None = None  # (t_ns, climb up) from the fix's velocity
        # Height and (h, v) covariance when the current run of equal ranges began (for the stuck reset).
        self._run_start: tuple[float, FloatArray] | None = None
        self.events: deque[AltitudeEvent] = deque(maxlen=_MAX_EVENTS)
        self.event_counts: dict[str, int] = {}
        self._transitions = KeptMatrices(self._build_transition)

    # ------------------------------------------------------------------------------------------ inputs
    def update_attitude(self, reading: AttitudeReading) -> Verdict:
        if (refused := self._admit(Source.ATTITUDE, reading.t_ns)) is not None:
            return refused
        if not is_finite(reading.euler_rad[0], reading.euler_rad[1]):
            return self._counts.add(Source.ATTITUDE, Verdict.INVALID)
        self._attitude = reading
        return self._counts.add(Source.ATTITUDE, Verdict.STORED)

    def update_imu(self, reading: ImuReading) -> Verdict:
        """Predict up to the sample with the previous one held, then hold this one as the control input."""
        if (refused := self._admit(Source.IMU, reading.t_ns)) is not None:
            return refused
        if not is_finite(*reading.accel_body_mps2):
            return self._counts.add(Source.IMU, Verdict.INVALID)
        att = self._fresh_attitude(reading.t_ns)
        if att is None:
            return self._counts.add(Source.IMU, Verdict.NO_ATTITUDE)
        self._advance(reading.t_ns)
        a_up = vertical_accel_up_mps2(reading.accel_body_mps2, att.euler_rad[0], att.euler_rad[1])
        self._learn_imu_statistics(reading.t_ns, a_up)
        self._accel_up = (reading.t_ns, a_up)
        if self._initialised and self._imu_usable(reading.t_ns):
            self._start_sample_error(reading.integration_s)
        return self._counts.add(Source.IMU, Verdict.STORED)

    def update_gps(self, fix: GpsFix) -> Verdict:
        if (refused := self._admit(Source.GPS, fix.t_ns)) is not None:
            return refused
        if fix.fix_type < 3:
            return self._counts.add(Source.GPS, Verdict.NO_FIX)
        if not math.isfinite(fix.alt_msl_m):
            return self._counts.add(Source.GPS, Verdict.INVALID)
        self._advance(fix.t_ns)
        z = fix.alt_msl_m - self.home_alt_msl_m
        sigma = self.p.gps_sigma_m
        epv = fix.epv_m
        if self.p.use_reported_epv and epv is not None and math.isfinite(epv) and epv > 0.0:
            sigma = max(epv, self.p.gps_sigma_floor_m)
        R = sigma * sigma
        if fix.vel_ned_mps is not None and math.isfinite(fix.vel_ned_mps[2]):
            self._gps_climb = (fix.t_ns, -fix.vel_ned_mps[2])
        if not self._initialised:
            self._start(z, R, from_gps=True)
            self._measured(fix.t_ns)
            return self._counts.add(Source.GPS, Verdict.INITIALISED)
        verdict = self._fuse(Source.GPS, fix.t_ns, z, _H_GPS, R, bias_index=IBG)
        if verdict in (Verdict.ACCEPTED, Verdict.RESET):
            self._measured(fix.t_ns)
        return self._counts.add(Source.GPS, verdict)

    def update_baro(self, reading: BaroReading) -> Verdict:
        if (refused := self._admit(Source.BARO, reading.t_ns)) is not None:
            return refused
        p_pa = reading.pressure_pa
        if not (math.isfinite(p_pa) and BARO_PLAUSIBLE_PA[0] <= p_pa <= BARO_PLAUSIBLE_PA[1]):
            return self._counts.add(Source.BARO, Verdict.INVALID)
        self._advance(reading.t_ns)
        if not self._initialised:
            return self._counts.add(Source.BARO, Verdict.NOT_INITIALISED)
        R = self.p.baro_sigma_m**2
        if self._baro_ref_pa is None:
            # The reference reads 0 m; the offset state starts at (0 - h), correlated with h.
            self._baro_ref_pa = p_pa
            self._reanchor(IBB, 0.0, _H_BARO, R)
            return self._counts.add(Source.BARO, Verdict.INITIALISED)
        z = isa_altitude_m(p_pa) - isa_altitude_m(self._baro_ref_pa)
        verdict = self._fuse(Source.BARO, reading.t_ns, z, _H_BARO, R, bias_index=IBB)
        if verdict in (Verdict.ACCEPTED, Verdict.RESET):
            self._measured(reading.t_ns)
        return self._counts.add(Source.BARO, verdict)

    def update_range(self, reading: RangeReading) -> Verdict:
        if (refused := self._admit(Source.RANGE, reading.t_ns)) is not None:
            return refused
        d = reading.distance_m
        if (
            d is None
            or not is_finite(d, reading.min_m, reading.max_m)
            or d < 0.0
            or reading.min_m >= reading.max_m
        ):
            return self._counts.add(Source.RANGE, Verdict.INVALID)
        if not in_valid_range(d, reading.min_m, reading.max_m, self.p.range_margin_m):
            return self._counts.add(Source.RANGE, Verdict.OUT_OF_RANGE)
        self._advance(reading.t_ns)
        att = self._fresh_attitude(reading.t_ns)
        if att is None:
            return self._counts.add(Source.RANGE, Verdict.NO_ATTITUDE)
        cos_tilt = tilt_cosine(att.euler_rad[0], att.euler_rad[1])
        if not cos_tilt > self._cos_max_tilt:
            return self._counts.add(Source.RANGE, Verdict.TILT)
        climb = float(self._kf.x[IV, 0]) if self._initialised else 0.0
        stuck = self._stuck.observe(d, reading.t_ns, climb)
        if self._stuck.run_started and self._initialised:
            self._run_start = (float(self._kf.x[IH, 0]), self._kf.P[0:2, 0:2].copy())
        if stuck:
            if self._stuck.newly_stuck:
                self._reset_to_dead_reckoning(reading.t_ns)
            return self._counts.add(Source.RANGE, Verdict.STUCK)
        z = d * cos_tilt - self.p.range_ground_clearance_m
        R = self.p.range_sigma_m**2
        if not self._initialised:
            self._start(z, R, from_gps=False)
            verdict = Verdict.INITIALISED
        else:
            verdict = self._fuse(Source.RANGE, reading.t_ns, z, _H_RANGE, R, bias_index=None)
        if verdict is not Verdict.GATE:
            self._measured(reading.t_ns)
            self._last_range_ns = reading.t_ns
        return self._counts.add(Source.RANGE, verdict)

    # ------------------------------------------------------------------------------------------ output
    def estimate(self, t_ns: int) -> AltitudeEstimate:
        """Advance to `t_ns` (refused and counted if it is in the past) and return the estimate."""
        self.predict_to(t_ns)
        t = self._clock.state_t_ns if self._clock.state_t_ns is not None else t_ns
        x = self._kf.x
        P = self._kf.P
        cov = (
            (float(P[0, 0]), float(P[0, 1]), float(P[0, 2])),
            (float(P[1, 0]), float(P[1, 1]), float(P[1, 2])),
            (float(P[2, 0]), float(P[2, 1]), float(P[2, 2])),
        )
        range_used = self._last_range_ns is not None and t - self._last_range_ns <= round(
            self.p.range_recent_s * NS_PER_S
        )
        return AltitudeEstimate(
            t_ns=t,
            height_m=float(x[IH, 0]),
            climb_mps=float(x[IV, 0]),
            gps_bias_m=float(x[IBG, 0]),
            covariance=cov,
            healthy=self._healthy(t),
            range_used=range_used,
        )

    @property
    def baro_offset_m(self) -> float:
        return float(self._kf.x[IBB, 0])

    @property
    def accel_bias_mps2(self) -> float:
        return float(self._kf.x[IBA, 0])

    @property
    def baro_ref_pa(self) -> float | None:
        return self._baro_ref_pa

    @property
    def imu_scatter_mps2(self) -> float | None:
        """The running estimate of the vertical samples' scatter (None before two samples)."""
        return None if self._imu_scatter_var is None else math.sqrt(self._imu_scatter_var)

    def imu_in_use(self, t_ns: int) -> bool:
        """Whether the accelerometer drives the predict at `t_ns` (not on probation)."""
        return self._imu_usable(t_ns)

    def state_vector(self) -> FloatArray:
        """A copy of x = [h, v, b_gps, b_baro, b_acc, e] (for logs and the differential test)."""
        return np.array(self._kf.x[:, 0], dtype=np.float64)

    def state_covariance(self) -> FloatArray:
        """A copy of the 6x6 P."""
        return np.array(self._kf.P, dtype=np.float64)

    # ------------------------------------------------------------------------------------------ internals
    def _event(self, t_ns: int, kind: str, detail: str) -> None:
        self.events.append(AltitudeEvent(t_ns, kind, detail))
        self.event_counts[kind] = self.event_counts.get(kind, 0) + 1
        log.warning("altitude: %s at %.3f s: %s", kind, t_ns / NS_PER_S, detail)

    def _fresh_attitude(self, t_ns: int) -> AttitudeReading | None:
        att = self._attitude
        if att is None or abs(t_ns - att.t_ns) > self.p.attitude_timeout_s * NS_PER_S:
            return None
        return att

    def _healthy(self, t_ns: int) -> bool:
        if not self._measured_within(t_ns, self.p.height_timeout_s):
            return False
        var_h = float(self._kf.P[IH, IH])
        h = float(self._kf.x[IH, 0])
        return math.isfinite(h) and math.isfinite(var_h) and var_h <= self.p.max_height_sigma_m**2

    def _start(self, z: float, R: float, *, from_gps: bool) -> None:
        kf = self._kf
        p = self.p
        sb2 = p.gps_bias_sigma_m**2
        kf.x = np.zeros((DIM_X, 1))
        kf.x[IH, 0] = z
        P = np.zeros((DIM_X, DIM_X))
        P[IV, IV] = p.init_climb_sigma_mps**2
        P[IBG, IBG] = sb2
        # The baro offset is inert (no H uses it) until the first baro reading re-anchors it.
        P[IBB, IBB] = 1.0
        P[IBA, IBA] = p.accel_bias_sigma_mps2**2
        if from_gps:
            # h = z assumes b_gps = 0, so the height error is minus the bias error plus the fix noise.
            P[IH, IH] = R + sb2
            P[IH, IBG] = P[IBG, IH] = -sb2
        else:
            P[IH, IH] = R
        kf.P = P
        self._initialised = True
        log.info("altitude: started at %.2f m from %s", z, "GPS" if from_gps else "range")

    # --- the IMU as delivered
    def _learn_imu_statistics(self, t_ns: int, a_up: float) -> None:
        """Update the running sample interval and the scatter of consecutive vertical samples."""
        prev = self._accel_up
        if prev is None:
            return
        gap = (t_ns - prev[0]) / NS_PER_S
        if not 0.0 < gap <= self.p.max_predict_dt_s:
            return
        w = 1.0 - math.exp(-gap / self.p.imu_scatter_tau_s)
        self._imu_interval_s = (
            gap if self._imu_interval_s is None else self._imu_interval_s + w * (gap - self._imu_interval_s)
        )
        # Half the squared difference of two samples: each sample's own variance, when the vehicle's
        # acceleration changes slowly between them.
        half_sq = 0.5 * (a_up - prev[1]) ** 2
        self._imu_scatter_var = (
            half_sq
            if self._imu_scatter_var is None
            else self._imu_scatter_var + w * (half_sq - self._imu_scatter_var)
        )

    def _start_sample_error(self, integration_s: float | None) -> None:
        """The new sample's own error e: zero mean, variance scatter^2 * (1 - integration / interval),
        held with the sample. The previous sample's error, already propagated into h and v, is
        marginalised out (its row and column dropped)."""
        var = 0.0
        if self._imu_interval_s is not None and self._imu_scatter_var is not None:
            interval = self._imu_interval_s
            covered = 0.0 if integration_s is None or not math.isfinite(integration_s) else integration_s
            var = self._imu_scatter_var * min(1.0, max(0.0, 1.0 - covered / interval))
        kf = self._kf
        kf.x[IE, 0] = 0.0
        kf.P[IE, :] = 0.0
        kf.P[:, IE] = 0.0
        kf.P[IE, IE] = var

    def _imu_usable(self, t_ns: int) -> bool:
        until = self._accel_bad_until_ns
        if until is None:
            return True
        if t_ns < until:
            return False
        self._accel_bad_until_ns = None
        self._event(t_ns, "imu_trusted", "accelerometer back in the predict after its probation")
        return True

    def _held_accel(self, state_t_ns: int) -> float | None:
        """The measured vertical acceleration to drive a predict from `state_t_ns`, None for CV."""
        held = self._accel_up
        if held is None or state_t_ns - held[0] > self.p.imu_timeout_s * NS_PER_S:
            return None
        if not self._imu_usable(state_t_ns):
            return None
        return held[1]

    def _process_noise(self, dt: float, imu: bool) -> FloatArray:
        p = self.p
        sigma_a = p.accel_sigma_imu_mps2 if imu else p.accel_sigma_no_imu_mps2
        q = sigma_a * sigma_a
        Q = np.zeros((DIM_X, DIM_X))
        # piecewise-constant white acceleration, as filterpy's Q_discrete_white_noise(dim=2) (whose scipy
        # block_diag costs 70 us a call): sigma_a^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]
        Q[0, 0] = 0.25 * dt**4 * q
        Q[0, 1] = Q[1, 0] = 0.5 * dt**3 * q
        Q[1, 1] = dt * dt * q
        # Gauss-Markov bias: var(w) = sigma_b^2 (1 - phi^2) keeps the steady-state sigma at sigma_b
        phi = math.exp(-dt / p.gps_bias_tau_s)
        Q[IBG, IBG] = p.gps_bias_sigma_m**2 * (1.0 - phi * phi)
        Q[IBB, IBB] = p.baro_offset_walk_m_per_sqrt_s**2 * dt
        Q[IBA, IBA] = p.accel_bias_walk_mps2_per_sqrt_s**2 * dt
        return Q

    def _transition(self, dt: float, imu: bool) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(F, Q, B) of a predict over `dt`, with the IMU's acceleration as the input or without (kept)."""
        return self._transitions((dt, imu))

    def _build_transition(self, key: tuple[float, bool]) -> tuple[FloatArray, FloatArray, FloatArray]:
        dt, imu = key
        p = self.p
        phi = math.exp(-dt / p.gps_bias_tau_s)
        F = np.eye(DIM_X)
        F[IH, IV] = dt
        F[IBG, IBG] = phi
        Q = self._process_noise(dt, imu=imu)
        B = np.zeros((DIM_X, 1))
        if imu:
            # the true acceleration is u - b_acc - e: the bias and the held sample's own error
            F[IH, IBA] = F[IH, IE] = -0.5 * dt * dt
            F[IV, IBA] = F[IV, IE] = -dt
            B[IH, 0] = 0.5 * dt * dt
            B[IV, 0] = dt
        return F, Q, B

    def _predict(self, state_t_ns: int, dt_ns: int) -> None:
        dt, excess = self._capped_dt(dt_ns)
        a_up = self._held_accel(state_t_ns)
        F, Q, B = self._transition(dt, a_up is not None)
        kf = self._kf
        if a_up is None:
            # x = F x ; P = F P F' + Q
            kf.predict(F=F, Q=Q)
        else:
            # x = F x + B u ; P = F P F' + Q
            kf.predict(u=np.array([[a_up]]), B=B, F=F, Q=Q)
        if excess > 0.0:
            # The covariance still owns the whole gap: P += Q_cv(excess).
            kf.P = kf.P + self._process_noise(excess, imu=False)
        self._stuck.advance(dt, 0.0 if a_up is None else a_up - float(kf.x[IBA, 0]))

    # --- measurements
    def _fuse(
        self, source: Source, t_ns: int, z: float, H: FloatArray, R: float, *, bias_index: int | None
    ) -> Verdict:
        kf = self._kf
        state_t = self._clock.state_t_ns
        tau = (state_t - t_ns) / NS_PER_S if state_t is not None else 0.0
        if tau > 0.0:
            # Sampled tau before the state time (a sensor's latency): it measured h(T) - v(T) tau.
            H = H.copy()
            H[0, IV] -= tau
        # y = z - H x
        y = z - float((H @ kf.x)[0, 0])
        # S = H P H' + R
        S = float((H @ kf.P @ H.T)[0, 0]) + R
        gated = y * y > self.p.gate_sigma**2 * S  # normalised innovation squared y S^-1 y against the gate
        # What this reading says of the height, and how sure: z - b for GPS and baro.
        reading = _HeightReading(
            t_ns,
            y / math.sqrt(S),
            z if bias_index is None else z - float(kf.x[bias_index, 0]),
            R if bias_index is None else R + float(kf.P[bias_index, bias_index]),
            gated,
        )
        self._remember(source, reading)
        self._judge_accelerometer(t_ns)
        if gated:
            if self._reset_if_another_source_agrees(source, reading):
                return Verdict.RESET
            if bias_index is None:
                return Verdict.GATE
            self._rejections[source] += 1
            if self._rejections[source] < self.p.reanchor_after_rejections:
                return Verdict.GATE
            self._rejections[source] = 0
            self._event(
                t_ns,
                f"reanchored_{source.value}",
                f"bias moved after repeated rejections (innovation {y:.2f} m)",
            )
            self._reanchor(bias_index, z, H, R)
            return Verdict.REANCHORED
        if bias_index is not None:
            self._rejections[source] = 0
        # filterpy, Joseph form: K = P H' S^-1 ; x = x + K y ; P = (I - K H) P (I - K H)' + K R K'
        kf.update(np.array([[z]]), R=R, H=H)
        return Verdict.ACCEPTED

    def _remember(self, source: Source, reading: _HeightReading) -> None:
        recent = self._recent[source]
        recent.append(reading)
        horizon = reading.t_ns - round(max(_HISTORY_S, self.p.innovation_window_s) * NS_PER_S)
        while recent and recent[0].t_ns < horizon:
            recent.popleft()

    def _window(self, source: Source, t_ns: int) -> list[_HeightReading]:
        horizon = t_ns - round(self.p.innovation_window_s * NS_PER_S)
        return [r for r in self._recent[source] if r.t_ns >= horizon]

    def _range_consistent(self, t_ns: int) -> bool:
        """The rangefinder read recently and agrees with the prediction (its readings pass the gate and
        are not one-sided): the direct measurement outranks the biased ones."""
        window = self._window(Source.RANGE, t_ns)
        return len(window) >= 2 and not window[-1].gated and self._one_sided(window) == 0.0

    def _one_sided(self, readings: list[_HeightReading]) -> float:
        """+1 or -1 when the readings' mean innovation is off zero by more than `one_sided_z` standard
        errors on that side (the prediction is off by more than this source's noise explains), else 0."""
        if not readings:
            return 0.0
        z = sum(r.nu for r in readings) / math.sqrt(len(readings))
        return math.copysign(1.0, z) if abs(z) > self.p.one_sided_z else 0.0

    def _judge_accelerometer(self, t_ns: int) -> None:
        """Declare the accelerometer unusable when the height innovations stay large and one-sided.

        Per source over the window: one-sided up, one-sided down, or neither. The accelerometer is judged
        bad when the sources one-sided in one direction hold at least `bad_accel_min_innovations`
        innovations, outnumber those one-sided the other way (a drifting baro does not outvote the range
        and the GPS), and are either two or more sources or the only source heard: a range that disagrees
        alone while GPS and baro do not (a table under the vehicle) never trips it.
        """
        p = self.p
        held = self._accel_up
        if held is None or t_ns - held[0] > p.imu_timeout_s * NS_PER_S or not self._imu_usable(t_ns):
            return
        if self._range_consistent(t_ns):
            return  # the direct measurement agrees with the prediction: GPS and baro are what moved
        windows = {s: w for s in self._recent if (w := self._window(s, t_ns))}
        sides = {s: self._one_sided(w) for s, w in windows.items()}
        for d in (1.0, -1.0):
            with_d = [s for s, side in sides.items() if side == d]
            against = [s for s, side in sides.items() if side == -d]
            count = sum(len(windows[s]) for s in with_d)
            if count < p.bad_accel_min_innovations or len(with_d) <= len(against):
                continue
            if len(with_d) < 2 and len(windows) > 1:
                continue
            mean = sum(r.nu for s in with_d for r in windows[s]) / count
            names = ", ".join(sorted(s.value for s in with_d))
            self._distrust_accelerometer(
                t_ns,
                f"{count} height innovations ({names}) in {p.innovation_window_s:g} s "
                f"{'above' if d > 0 else 'below'} the prediction (mean {mean:+.1f} sigma)",
            )
            # The velocity the accelerometer built is suspect: give it room to be corrected.
            self._kf.P[IV, IV] += p.init_climb_sigma_mps**2
            return

    def _distrust_accelerometer(self, t_ns: int, why: str) -> None:
        self._accel_bad_until_ns = t_ns + round(self.p.bad_accel_probation_s * NS_PER_S)
        self._event(
            t_ns, "imu_distrusted", f"{why}; constant-velocity predict for {self.p.bad_accel_probation_s:g} s"
        )

    def _reset_if_another_source_agrees(self, source: Source, reading: _HeightReading) -> bool:
        """A gated reading resets height and climb when another source says the same of the prediction.

        The other source must be one-sided on the same side over the window (gated itself or just
        consistently off: a noisy GPS is rarely gated, yet five fixes in a row 2 sigma above the
        prediction say as much), and its latest reading must agree with this one within
        `reset_agreement_sigma` combined sigmas.
        """
        p = self.p
        sign = math.copysign(1.0, reading.nu)
        for other in self._recent:
            if other is source:
                continue
            if Source.RANGE not in (source, other) and self._range_consistent(reading.t_ns):
                continue  # GPS and baro moved together while the rangefinder agrees: their biases moved
            window = self._window(other, reading.t_ns)
            if not window or self._one_sided(window) != sign:
                continue
            last = window[-1]
            if (reading.h_m - last.h_m) ** 2 > p.reset_agreement_sigma**2 * (reading.var_m2 + last.var_m2):
                continue
            self._reset_state(
                reading.t_ns, (source, reading.h_m, reading.var_m2), (other, last.h_m, last.var_m2)
            )
            return True
        return False

    def _climb_for_reset(self, t_ns: int) -> tuple[float, float]:
        """Climb rate and its variance from recent readings, not from the state that went wrong."""
        p = self.p
        for src in (Source.RANGE, Source.GPS, Source.BARO):
            if src is Source.GPS and self._gps_climb is not None and t_ns - self._gps_climb[0] <= NS_PER_S:
                return self._gps_climb[1], 0.3**2
            horizon = t_ns - round(_HISTORY_S * NS_PER_S)
            pts = [(r.t_ns, r.h_m) for r in self._recent[src] if r.t_ns >= horizon]
            if len(pts) >= 3 and (pts[-1][0] - pts[0][0]) >= 0.3 * NS_PER_S:
                ts = np.array([(t - pts[0][0]) / NS_PER_S for t, _ in pts])
                hs = np.array([h for _, h in pts])
                slope, intercept = np.polyfit(ts, hs, 1)
                resid = hs - (slope * ts + intercept)
                spread = float(np.sum((ts - ts.mean()) ** 2))
                var = float(np.sum(resid**2) / max(1, len(ts) - 2)) / spread if spread > 0 else 1.0
                return float(slope), max(var, 0.05**2)
        return 0.0, p.init_climb_sigma_mps**2

    def _reset_state(self, t_ns: int, a: tuple[Source, float, float], b: tuple[Source, float, float]) -> None:
        p = self.p
        kf = self._kf
        (sa, ha, va), (sb, hb, vb) = a, b
        var_h = 1.0 / (1.0 / va + 1.0 / vb)
        h = var_h * (ha / va + hb / vb)
        climb, var_v = self._climb_for_reset(t_ns)
        old_h, old_v = float(kf.x[IH, 0]), float(kf.x[IV, 0])
        x = kf.x.copy()
        x[IH, 0] = h
        x[IV, 0] = climb
        x[IBA, 0] = 0.0
        P = kf.P.copy()
        var_e = float(P[IE, IE])
        for i in (IH, IV, IBA, IE):
            P[i, :] = 0.0
            P[:, i] = 0.0
        P[IE, IE] = var_e  # the held sample's error is still unknown, now uncorrelated
        x[IE, 0] = 0.0
        P[IH, IH] = var_h
        P[IV, IV] = var_v
        P[IBA, IBA] = p.accel_bias_sigma_mps2**2
        kf.x = x
        kf.P = P
        for recent in self._recent.values():
            recent.clear()  # their innovations were against the state that went wrong
        self._rejections = {Source.GPS: 0, Source.BARO: 0}
        self._event(
            t_ns,
            "reset",
            f"{sa.value} and {sb.value} agree ({ha:.2f} m, {hb:.2f} m) and both disagree with the "
            f"prediction: height {old_h:.2f} -> {h:.2f} m, climb {old_v:.2f} -> {climb:.2f} m/s",
        )
        if self._imu_usable(t_ns):
            self._distrust_accelerometer(t_ns, "the prediction was wrong")

    def _reset_to_dead_reckoning(self, t_ns: int) -> None:
        """Undo what a stuck run's readings did to height and climb: restart them from the run's start."""
        if self._run_start is None:
            return
        h0, P0 = self._run_start
        T = (t_ns - self._stuck.run_t0_ns) / NS_PER_S
        F = np.array([[1.0, T], [0.0, 1.0]])
        kf = self._kf
        x = kf.x.copy()
        x[IH, 0] = h0 + self._stuck.motion_m
        x[IV, 0] = self._stuck.climb_mps
        P = kf.P.copy()
        # The dead reckoning owes nothing to the biases: no cross terms; P = F P0 F' + Q over the run.
        P[0:2, :] = 0.0
        P[:, 0:2] = 0.0
        imu = self._accel_up is not None and t_ns - self._accel_up[0] <= self.p.imu_timeout_s * NS_PER_S
        P[0:2, 0:2] = F @ P0 @ F.T + self._process_noise(T, imu=imu)[0:2, 0:2]
        self._event(
            t_ns,
            "range_stuck",
            f"rangefinder stuck at {self._stuck.run_value_m:.2f} m, height reset by "
            f"{x[IH, 0] - kf.x[IH, 0]:.2f} m to dead reckoning",
        )
        kf.x = x
        kf.P = P

    def _reanchor(self, b: int, z: float, H: FloatArray, R: float) -> None:
        """Restart bias state b as b = z - (H without b) x, with its exact covariance with the others."""
        kf = self._kf
        Hb = H.copy()
        Hb[0, b] = 0.0
        P = kf.P
        # cov(b, x_i) = -(Hb P)_i ; var(b) = Hb P Hb' + R
        row = -(Hb @ P)[0]
        row[b] = float((Hb @ P @ Hb.T)[0, 0]) + R
        x = kf.x.copy()
        x[b, 0] = z - float((Hb @ kf.x)[0, 0])
        P = P.copy()
        P[b, :] = row
        P[:, b] = row
        kf.x = x
        kf.P = P
