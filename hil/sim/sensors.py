"""Simulated sensors of the virtual vehicle: seeded noise models sampled from the truth at their own rates.

Every sensor follows the same timing rule. It measures when its next measurement is due (the first physics
step at or after it; rate_hz apart, no catch-up burst after a pause), taking the truth of that step, and
publishes the result latency_s later (the first step at or after it). So a sample published at t carries
t_s = t - latency_s (to within one physics step) and the truth of that earlier time, without keeping a ring
buffer of every truth. Between events, sample() is one float compare.

Every random draw comes from the numpy Generator a sensor was given, and a measurement always draws the same
numbers whatever its outcome (dropout, fault, tilt), so injecting a fault does not shift later noise.
"""

from __future__ import annotations

import difflib
import math
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Final, Generic, TypeVar

import numpy as np

from hil.errors import ConfigError
from hil.sim.geodetic import ned_to_geodetic
from hil.sim.samples import BaroSample, ImuSample, PositionFix, RangeSample, RangingScan
from hil.sim.state import Vec3, VehicleTruth
from hil.sim.world import World

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

# Slack when comparing a step time with a due time: the physics accumulates t += dt, which after an hour
# is off k * dt by about 1e-7 s. 1 us is far below any physics step, so no sample moves by a step.
_EPS_S: Final = 1e-6

#: The horizontal ranging sensors point at yaw + i * RANGING_STEP_RAD for i = -4..4 (the paper's theta_s).
RANGING_STEP_RAD: Final = 0.125 * math.pi
RANGING_OFFSETS_RAD: Final = tuple(i * RANGING_STEP_RAD for i in range(-4, 5))

# GPS_FIX_TYPE values a PositionFix may carry (MAVLink common.xml).
_FIX_TYPES: Final = range(9)


def _check(owner: DataclassInstance, name: str, ok: bool, expected: str) -> None:
    if not ok:
        value = getattr(owner, name)
        raise ConfigError(f"{type(owner).__name__}.{name}: expected {expected}, got {value!r}")


def _check_common(owner: DataclassInstance) -> None:
    """Rates positive; latencies, sigmas and probabilities in range; every float finite."""
    for f in fields(owner):
        value = getattr(owner, f.name)
        if isinstance(value, float):
            _check(owner, f.name, math.isfinite(value), "a finite number")
        if f.name == "rate_hz":
            _check(owner, f.name, value > 0, "a positive rate")
        elif f.name.endswith("_tau_s"):
            _check(owner, f.name, value > 0, "a positive time constant")
        elif (
            f.name.startswith(("sigma_", "latency_"))
            or "_sigma_" in f.name
            or f.name.endswith("resolution_m")
        ):
            _check(owner, f.name, value >= 0, "a number >= 0")
        elif f.name.endswith("probability"):
            _check(owner, f.name, 0 <= value <= 1, "a probability in [0, 1]")


@dataclass(frozen=True, slots=True)
class PositioningParams:
    """A GNSS/RTK-like receiver: white noise on top of a slowly wandering bias, published late.

    The bias is a first-order Gauss-Markov process per axis (stationary std bias_sigma_m, correlation time
    bias_tau_s), which is what makes a stationary receiver's fix wander; the white part is per fix.
    """

    rate_hz: float = 10.0
    latency_s: float = 0.0
    sigma_h_m: float = 0.0  # white noise std, north and east each
    sigma_v_m: float = 0.0  # white noise std, down
    bias_sigma_m: float = 0.0  # stationary std of the bias, each axis
    bias_tau_s: float = 60.0
    sigma_vel_mps: float = 0.0  # white noise std of the velocity, each axis
    fix_type: int = 6  # GPS_FIX_TYPE: 3 3D, 5 RTK float, 6 RTK fixed
    satellites: int = 20
    eph_m: float = 0.01  # the accuracy the receiver reports (1 sigma), not the noise it has
    epv_m: float = 0.01

    def __post_init__(self) -> None:
        _check_common(self)
        _check(self, "fix_type", self.fix_type in _FIX_TYPES, "a GPS_FIX_TYPE 0..8")
        _check(self, "satellites", 0 <= self.satellites <= 255, "a count in 0..255")
        _check(self, "eph_m", self.eph_m >= 0, "a number >= 0")
        _check(self, "epv_m", self.epv_m >= 0, "a number >= 0")


@dataclass(frozen=True, slots=True)
class UltrasonicParams:
    """A downward sonar like the MaxBotix MB1242 (I2CXL-MaxSonar-EZ4).

    Datasheet facts it follows: 20-765 cm, 1 cm resolution; objects closer than the minimum range as the
    minimum (so the dead zone reads min_m, not "no echo"); about 100 ms between readings for the echo to die
    down, and a reading commanded about 80 ms before it is read. Modelled, not from the datasheet: beyond
    max_m it reads max_m (no echo in its window), the beam is a cone of full angle cone_full_angle_rad, and
    the range is measured along the body-down axis to flat ground, slant = h / (cos(roll) cos(pitch)); when
    that axis is tilted beyond the half-cone the echo is lost (distance None). A real sonar's first echo comes
    from the nearest point inside its cone, which reads h rather than the slant; the slant model is the
    bench's choice because it is what a tilt-correcting altitude filter assumes of a rangefinder.
    """

    rate_hz: float = 10.0
    latency_s: float = 0.0
    min_m: float = 0.20
    max_m: float = 7.65
    resolution_m: float = 0.0  # 0: no quantisation
    cone_full_angle_rad: float = math.radians(30.0)
    sigma_m: float = 0.0
    dropout_probability: float = 0.0

    def __post_init__(self) -> None:
        _check_common(self)
        _check(self, "min_m", self.min_m >= 0, "a number >= 0")
        _check(self, "max_m", self.max_m > self.min_m, f"more than min_m ({self.min_m})")
        _check(self, "cone_full_angle_rad", 0 < self.cone_full_angle_rad < math.pi, "an angle in (0, pi)")


@dataclass(frozen=True, slots=True)
class RangingParams:
    """The nine horizontal rangers (paper: virtual sensors at yaw + i pi/8, i = -4..4).

    The rays stay horizontal whatever the attitude (the paper's navigation model is planar). A beam with
    nothing within max_m reads max_m; a hit reads its distance plus noise, quantised, clamped to
    [min_m, max_m]; a dropout reads None.
    """

    rate_hz: float = 10.0
    latency_s: float = 0.0
    min_m: float = 0.10
    max_m: float = 20.0  # the paper gives no range; 20 m is several seconds of flight at navigation speeds
    resolution_m: float = 0.0
    sigma_m: float = 0.0
    dropout_probability: float = 0.0

    def __post_init__(self) -> None:
        _check_common(self)
        _check(self, "min_m", self.min_m >= 0, "a number >= 0")
        _check(self, "max_m", self.max_m > self.min_m, f"more than min_m ({self.min_m})")


@dataclass(frozen=True, slots=True)
class BaroParams:
    """A barometer (MS5611-like): ISA pressure of the true altitude, white noise and a slow drift in pascal.

    1 Pa is about 8.3 cm of altitude at sea level (8.6 cm at the arena's 285 m). The drift is a first-order
    Gauss-Markov process (weather and self-heating), stationary std drift_sigma_pa, time constant drift_tau_s.
    """

    rate_hz: float = 20.0
    latency_s: float = 0.0
    sigma_pa: float = 0.0
    drift_sigma_pa: float = 0.0
    drift_tau_s: float = 300.0
    temperature_offset_c: float = 0.0  # sensor temperature above the ISA air temperature (board heating)

    def __post_init__(self) -> None:
        _check_common(self)


@dataclass(frozen=True, slots=True)
class ImuParams:
    """Accelerometer and gyro triads: truth, plus a turn-on bias drawn once per seed, plus white noise.

    Sigmas are per sample at rate_hz (a noise density times sqrt(rate_hz / 2) for a sensor filtered at its
    Nyquist band). The physics truth is already the specific force and body rates, so no gravity is added.
    """

    rate_hz: float = 100.0
    latency_s: float = 0.0
    accel_sigma_mps2: float = 0.0
    gyro_sigma_rps: float = 0.0
    accel_bias_sigma_mps2: float = 0.0
    gyro_bias_sigma_rps: float = 0.0
    temperature_c: float = 35.0

    def __post_init__(self) -> None:
        _check_common(self)


# --- profiles ----------------------------------------------------------------------------------------------

POSITIONING_IDEAL: Final = PositioningParams()

# The paper's localisation test: mean absolute error 9.35 cm (x), 9.23 cm (y), 17.59 cm (z). For a zero-mean
# Gaussian E|x| = sigma sqrt(2/pi), so the total per-axis std is 0.1172 / 0.1157 / 0.2205 m. Of that total a
# slow bias takes 2 cm (so a stationary fix wanders visibly over a minute or so), and
# the white part is sqrt(sigma_total^2 - 0.02^2): 0.1147 m horizontally (x and y averaged, MAE 9.29 cm)
# and 0.2196 m vertically (MAE 17.59 cm). The paper gives only the mean errors: the bias split, its 60 s
# correlation time, the 50 ms latency and the velocity noise are assumptions.
POSITIONING_PAPER: Final = PositioningParams(
    rate_hz=10.0,
    latency_s=0.05,
    sigma_h_m=0.1147,
    sigma_v_m=0.2196,
    bias_sigma_m=0.02,
    bias_tau_s=60.0,
    sigma_vel_mps=0.05,
    fix_type=5,
    satellites=16,
    eph_m=0.12,
    epv_m=0.22,
)

ULTRASONIC_IDEAL: Final = UltrasonicParams()

# MB1242 as the datasheet has it (see UltrasonicParams); the 1 cm noise and 1 % lost echoes are assumed.
ULTRASONIC_PAPER: Final = UltrasonicParams(
    rate_hz=10.0,
    latency_s=0.08,
    min_m=0.20,
    max_m=7.65,
    resolution_m=0.01,
    cone_full_angle_rad=math.radians(30.0),
    sigma_m=0.01,
    dropout_probability=0.01,
)

RANGING_IDEAL: Final = RangingParams()
RANGING_PAPER: Final = RangingParams(
    rate_hz=10.0,
    latency_s=0.0,
    min_m=0.10,
    max_m=20.0,
    resolution_m=0.01,
    sigma_m=0.02,
    dropout_probability=0.005,
)

BARO_IDEAL: Final = BaroParams()
BARO_PAPER: Final = BaroParams(
    rate_hz=20.0, latency_s=0.0, sigma_pa=1.2, drift_sigma_pa=6.0, drift_tau_s=300.0, temperature_offset_c=5.0
)

IMU_IDEAL: Final = ImuParams()
# An ICM-20602-class IMU sampled at 100 Hz. Its datasheet noise at that rate is about 0.007 m/s^2 and
# 0.0005 rad/s; the white noise here is several times that, standing in for motor vibration.
IMU_PAPER: Final = ImuParams(
    rate_hz=100.0,
    latency_s=0.0,
    accel_sigma_mps2=0.03,
    gyro_sigma_rps=0.003,
    accel_bias_sigma_mps2=0.05,
    gyro_bias_sigma_rps=0.002,
    temperature_c=35.0,
)


@dataclass(frozen=True, slots=True)
class SensorProfile:
    """One parameter set per sensor: what a SensorSuite builds."""

    name: str
    positioning: PositioningParams
    ultrasonic: UltrasonicParams
    ranging: RangingParams
    baro: BaroParams
    imu: ImuParams


SENSORS_IDEAL: Final = SensorProfile(
    "ideal", POSITIONING_IDEAL, ULTRASONIC_IDEAL, RANGING_IDEAL, BARO_IDEAL, IMU_IDEAL
)
SENSORS_PAPER: Final = SensorProfile(
    "paper", POSITIONING_PAPER, ULTRASONIC_PAPER, RANGING_PAPER, BARO_PAPER, IMU_PAPER
)

#: Profiles by the name a scenario or the command line gives.
SENSOR_PROFILES: Final = {p.name: p for p in (SENSORS_IDEAL, SENSORS_PAPER)}


def sensor_profile(name: str) -> SensorProfile:
    """The profile called name ("ideal", "paper"); an unknown name raises ConfigError with the closest one."""
    try:
        return SENSOR_PROFILES[name]
    except KeyError:
        close = difflib.get_close_matches(name, list(SENSOR_PROFILES), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        known = ", ".join(sorted(SENSOR_PROFILES))
        raise ConfigError(f"unknown sensor profile {name!r}{hint}; known: {known}") from None


# --- the sensors -------------------------------------------------------------------------------------------

S_co = TypeVar("S_co", covariant=True)


class _Sensor(ABC, Generic[S_co]):
    """Measurement schedule and latency queue shared by every sensor; subclasses say how to measure."""

    __slots__ = (
        "_grid_n",
        "_grid_t0_s",
        "_latency_s",
        "_next_measure_s",
        "_pending",
        "_period_s",
        "next_event_s",
    )

    def __init__(self, rate_hz: float, latency_s: float) -> None:
        self._period_s = 1.0 / rate_hz
        self._latency_s = latency_s
        # Due times are t0 + n * period, not a running sum, so they do not drift from the physics clock.
        self._grid_t0_s = -math.inf
        self._grid_n = 0
        self._next_measure_s = -math.inf
        self._pending: deque[tuple[float, S_co]] = deque()
        #: The earliest step time at which sample() can return something (already less the float slack).
        self.next_event_s = -math.inf

    def sample(self, truth: VehicleTruth) -> S_co | None:
        """The sample published at truth.t_s, or None when none is due."""
        if truth.t_s < self.next_event_s:
            return None
        return self._event(truth)

    def _event(self, truth: VehicleTruth) -> S_co | None:
        t = truth.t_s
        if t >= self._next_measure_s - _EPS_S:
            self._grid_n += 1
            following = self._grid_t0_s + self._grid_n * self._period_s
            if following <= t + _EPS_S:
                # The first measurement, or one after a pause in the steps: restart the grid at t, no burst.
                self._grid_t0_s, self._grid_n = t, 1
                following = t + self._period_s
            self._next_measure_s = following
            measured = self._measure(truth)
            if measured is not None:
                self._pending.append((t + self._latency_s, measured))
        out: S_co | None = None
        pending = self._pending
        if pending and pending[0][0] <= t + _EPS_S:
            out = pending.popleft()[1]
        # Several samples due at once (latency longer than the period after a pause) come out one per step.
        if pending and pending[0][0] <= t + _EPS_S:
            self.next_event_s = t
        else:
            head = pending[0][0] if pending else math.inf
            self.next_event_s = min(self._next_measure_s, head) - _EPS_S
        return out

    @abstractmethod
    def _measure(self, truth: VehicleTruth) -> S_co | None:
        """The sample measured from this truth (published latency_s later), or None when nothing is sent."""


def _gauss_markov_gain(dt_s: float, tau_s: float, sigma: float) -> tuple[float, float]:
    """(a, noise gain) of the exact discretisation b' = a b + gain w of a first-order Gauss-Markov process."""
    a = math.exp(-dt_s / tau_s)
    return a, sigma * math.sqrt(max(1.0 - a * a, 0.0))


def _quantise(value: float, step: float) -> float:
    if step <= 0.0:
        return value
    # round() to 9 decimals removes the binary residue of k * step (1.2300000000000002 -> 1.23).
    return round(math.floor(value / step + 0.5) * step, 9)


class PositioningSensor(_Sensor[PositionFix]):
    """GNSS/RTK-like fixes: lat/lon/alt (ned_to_geodetic, from the world origin) and NED, with faults."""

    __slots__ = (
        "_bias",
        "_glitch_m",
        "_glitch_until_s",
        "_last_t_s",
        "_origin",
        "_outage_until_s",
        "_rng",
        "p",
    )

    def __init__(self, params: PositioningParams, world: World, rng: np.random.Generator) -> None:
        super().__init__(params.rate_hz, params.latency_s)
        self.p = params
        self._rng = rng
        self._origin = (world.origin_lat_deg, world.origin_lon_deg, world.origin_alt_msl_m)
        # The bias starts from its stationary distribution, so the statistics hold from the first fix.
        self._bias = [params.bias_sigma_m * w for w in rng.standard_normal(3).tolist()]
        self._last_t_s = math.nan
        self._glitch_m: Vec3 = (0.0, 0.0, 0.0)
        self._glitch_until_s = -math.inf
        self._outage_until_s = -math.inf

    def glitch(self, offset_ned_m: Vec3, until_t_s: float) -> None:
        """From the next fix on, and until until_t_s, every fix jumps by offset_ned_m (a multipath glitch)."""
        self._glitch_m = offset_ned_m
        self._glitch_until_s = until_t_s

    def outage(self, until_t_s: float) -> None:
        """No fix is published until until_t_s (the receiver goes silent, as when its link is lost)."""
        self._outage_until_s = until_t_s

    def _measure(self, truth: VehicleTruth) -> PositionFix | None:
        p = self.p
        t = truth.t_s
        w = self._rng.standard_normal(9).tolist()
        dt_s = t - self._last_t_s
        self._last_t_s = t
        if dt_s > 0.0:
            a, gain = _gauss_markov_gain(dt_s, p.bias_tau_s, p.bias_sigma_m)
            self._bias = [a * b + gain * wi for b, wi in zip(self._bias, w[3:6], strict=True)]
        n, e, d = truth.pos_ned_m
        n += p.sigma_h_m * w[0] + self._bias[0]
        e += p.sigma_h_m * w[1] + self._bias[1]
        d += p.sigma_v_m * w[2] + self._bias[2]
        if t < self._glitch_until_s:
            n, e, d = n + self._glitch_m[0], e + self._glitch_m[1], d + self._glitch_m[2]
        if t < self._outage_until_s:
            return None
        vn, ve, vd = truth.vel_ned_mps
        sv = p.sigma_vel_mps
        lat, lon, alt = ned_to_geodetic(n, e, d, *self._origin)
        return PositionFix(
            t_s=t,
            lat_deg=float(lat),
            lon_deg=float(lon),
            alt_msl_m=float(alt),
            pos_ned_m=(n, e, d),
            vel_ned_mps=(vn + sv * w[6], ve + sv * w[7], vd + sv * w[8]),
            fix_type=p.fix_type,
            satellites=p.satellites,
            eph_m=p.eph_m,
            epv_m=p.epv_m,
        )


# DISTANCE_SENSOR signal_quality: 100 for a real range, 1 ("invalid") when the reading says nothing of the
# height (dead zone, beyond max, lost echo).
_QUALITY_GOOD: Final = 100
_QUALITY_INVALID: Final = 1


class UltrasonicSensor(_Sensor[RangeSample]):
    """Downward sonar range to flat ground along the body-down axis (see UltrasonicParams), with faults."""

    __slots__ = (
        "_cos_half_cone",
        "_dropout_p",
        "_dropout_until_s",
        "_rng",
        "_stuck_m",
        "_stuck_until_s",
        "p",
    )

    def __init__(self, params: UltrasonicParams, rng: np.random.Generator) -> None:
        super().__init__(params.rate_hz, params.latency_s)
        self.p = params
        self._rng = rng
        self._cos_half_cone = math.cos(params.cone_full_angle_rad / 2)
        self._stuck_m = 0.0
        self._stuck_until_s = -math.inf
        self._dropout_p = 0.0
        self._dropout_until_s = -math.inf

    def stuck(self, value_m: float, until_t_s: float) -> None:
        """Every reading is value_m until until_t_s (a frozen driver, or a sensor seeing its own housing)."""
        self._stuck_m = value_m
        self._stuck_until_s = until_t_s

    def dropouts(self, probability: float, until_t_s: float) -> None:
        """Lose each echo with this probability (instead of the profile's) until until_t_s."""
        if not 0.0 <= probability <= 1.0:
            raise ConfigError(
                f"UltrasonicSensor.dropouts: probability must be in [0, 1], got {probability!r}"
            )
        self._dropout_p = probability
        self._dropout_until_s = until_t_s

    def _measure(self, truth: VehicleTruth) -> RangeSample:
        p = self.p
        t = truth.t_s
        noise = float(self._rng.standard_normal())
        lost = float(self._rng.random()) < (
            self._dropout_p if t < self._dropout_until_s else p.dropout_probability
        )
        if t < self._stuck_until_s:
            return self._sample(t, self._stuck_m, _QUALITY_GOOD)
        roll, pitch, _ = truth.euler_rad
        cos_tilt = math.cos(roll) * math.cos(pitch)
        if cos_tilt < self._cos_half_cone or lost:
            return self._sample(t, None, _QUALITY_INVALID)
        slant = truth.alt_agl_m / cos_tilt
        if slant > p.max_m:
            return self._sample(t, p.max_m, _QUALITY_INVALID)
        reading = _quantise(slant + p.sigma_m * noise, p.resolution_m)
        if reading <= p.min_m:
            return self._sample(t, p.min_m, _QUALITY_INVALID)
        return self._sample(t, min(reading, p.max_m), _QUALITY_GOOD)

    def _sample(self, t_s: float, distance_m: float | None, quality: int) -> RangeSample:
        p = self.p
        return RangeSample(
            t_s=t_s,
            distance_m=distance_m,
            min_m=p.min_m,
            max_m=p.max_m,
            fov_rad=p.cone_full_angle_rad,
            signal_quality=quality,
        )


class RangingArray(_Sensor[RangingScan]):
    """Nine horizontal rangers at yaw + i pi/8 (i = -4..4), ray-cast against the world's obstacles."""

    __slots__ = ("_dropout_p", "_dropout_until_s", "_rng", "_world", "p")

    def __init__(self, params: RangingParams, world: World, rng: np.random.Generator) -> None:
        super().__init__(params.rate_hz, params.latency_s)
        self.p = params
        self._world = world
        self._rng = rng
        self._dropout_p = 0.0
        self._dropout_until_s = -math.inf

    def dropouts(self, probability: float, until_t_s: float) -> None:
        """Lose each ray's reading with this probability (instead of the profile's) until until_t_s."""
        if not 0.0 <= probability <= 1.0:
            raise ConfigError(f"RangingArray.dropouts: probability must be in [0, 1], got {probability!r}")
        self._dropout_p = probability
        self._dropout_until_s = until_t_s

    def _measure(self, truth: VehicleTruth) -> RangingScan:
        p = self.p
        noise = self._rng.standard_normal(len(RANGING_OFFSETS_RAD)).tolist()
        drop_p = self._dropout_p if truth.t_s < self._dropout_until_s else p.dropout_probability
        lost = (self._rng.random(len(RANGING_OFFSETS_RAD)) < drop_p).tolist()
        n, e, d = truth.pos_ned_m
        yaw = truth.euler_rad[2]
        true_m = self._world.ray_distances(n, e, d, [yaw + o for o in RANGING_OFFSETS_RAD], p.max_m)
        readings: list[float | None] = []
        for dist, w, drop in zip(true_m, noise, lost, strict=True):
            if drop:
                readings.append(None)
            elif dist >= p.max_m:
                readings.append(p.max_m)
            else:
                readings.append(min(max(_quantise(dist + p.sigma_m * w, p.resolution_m), p.min_m), p.max_m))
        return RangingScan(
            t_s=truth.t_s,
            yaw_rad=yaw,
            angle_step_rad=RANGING_STEP_RAD,
            distances_m=tuple(readings),
            min_m=p.min_m,
            max_m=p.max_m,
        )


# International Standard Atmosphere, troposphere (below 11 km).
ISA_P0_PA: Final = 101325.0
ISA_T0_K: Final = 288.15
ISA_LAPSE_K_PER_M: Final = 0.0065
# g M / (R L) with g 9.80665, M 0.0289644 kg/mol, R 8.3144598 J/(mol K).
ISA_EXPONENT: Final = 9.80665 * 0.0289644 / (8.3144598 * ISA_LAPSE_K_PER_M)


def isa_pressure_pa(alt_msl_m: float) -> float:
    """ISA static pressure at an altitude above mean sea level: p0 (1 - L h / T0)^(g M / (R L))."""
    return float(ISA_P0_PA * (1.0 - ISA_LAPSE_K_PER_M * alt_msl_m / ISA_T0_K) ** ISA_EXPONENT)


def isa_altitude_m(pressure_pa: float) -> float:
    """The pressure altitude a barometer driver computes, the inverse of isa_pressure_pa."""
    return float(ISA_T0_K / ISA_LAPSE_K_PER_M * (1.0 - (pressure_pa / ISA_P0_PA) ** (1.0 / ISA_EXPONENT)))


class Barometer(_Sensor[BaroSample]):
    """Static pressure of the true altitude MSL (world origin altitude minus down), with noise and drift."""

    __slots__ = ("_drift_pa", "_last_t_s", "_origin_alt_m", "_rng", "p")

    def __init__(self, params: BaroParams, world: World, rng: np.random.Generator) -> None:
        super().__init__(params.rate_hz, params.latency_s)
        self.p = params
        self._rng = rng
        self._origin_alt_m = world.origin_alt_msl_m
        self._drift_pa = params.drift_sigma_pa * float(rng.standard_normal())
        self._last_t_s = math.nan

    def _measure(self, truth: VehicleTruth) -> BaroSample:
        p = self.p
        t = truth.t_s
        w_noise, w_drift = self._rng.standard_normal(2).tolist()
        dt_s = t - self._last_t_s
        self._last_t_s = t
        if dt_s > 0.0:
            a, gain = _gauss_markov_gain(dt_s, p.drift_tau_s, p.drift_sigma_pa)
            self._drift_pa = a * self._drift_pa + gain * w_drift
        alt_m = self._origin_alt_m - truth.pos_ned_m[2]
        pressure = isa_pressure_pa(alt_m) + self._drift_pa + p.sigma_pa * w_noise
        air_k = ISA_T0_K - ISA_LAPSE_K_PER_M * alt_m
        return BaroSample(
            t_s=t,
            pressure_pa=pressure,
            temperature_c=air_k - 273.15 + p.temperature_offset_c,
            alt_msl_m=isa_altitude_m(pressure),
        )


class Imu(_Sensor[ImuSample]):
    """Accelerometer and gyro from the truth's specific force and body rates, with bias and white noise."""

    __slots__ = ("_accel_bias", "_gyro_bias", "_rng", "p")

    def __init__(self, params: ImuParams, rng: np.random.Generator) -> None:
        super().__init__(params.rate_hz, params.latency_s)
        self.p = params
        self._rng = rng
        bias = rng.standard_normal(6).tolist()
        self._accel_bias = [params.accel_bias_sigma_mps2 * b for b in bias[:3]]
        self._gyro_bias = [params.gyro_bias_sigma_rps * b for b in bias[3:]]

    def _measure(self, truth: VehicleTruth) -> ImuSample:
        p = self.p
        w = self._rng.standard_normal(6).tolist()
        fx, fy, fz = truth.specific_force_body_mps2
        gx, gy, gz = truth.rates_body_rps
        ba, bg = self._accel_bias, self._gyro_bias
        sa, sg = p.accel_sigma_mps2, p.gyro_sigma_rps
        return ImuSample(
            t_s=truth.t_s,
            accel_mps2=(fx + ba[0] + sa * w[0], fy + ba[1] + sa * w[1], fz + ba[2] + sa * w[2]),
            gyro_rps=(gx + bg[0] + sg * w[3], gy + bg[1] + sg * w[4], gz + bg[2] + sg * w[5]),
            temperature_c=p.temperature_c,
        )


Sample = PositionFix | RangeSample | RangingScan | BaroSample | ImuSample


class SensorSuite:
    """All the sensors of one vehicle, built from one seed and stepped with the physics truth.

    Each sensor gets its own Generator from SeedSequence(seed).spawn(): child k always goes to the k-th
    sensor in the order below, and a new sensor is appended at the end, so adding one leaves the others'
    streams unchanged. The sensors are attributes, for fault injection (suite.positioning.glitch(...)).
    """

    __slots__ = (
        "_next_event_s",
        "_sensors",
        "baro",
        "imu",
        "positioning",
        "profile",
        "ranging",
        "ultrasonic",
    )

    def __init__(self, world: World, profile: SensorProfile, seed: int) -> None:
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ConfigError(f"SensorSuite: seed must be an integer >= 0, got {seed!r}")
        self.profile = profile
        rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(5)]
        self.positioning = PositioningSensor(profile.positioning, world, rngs[0])
        self.ultrasonic = UltrasonicSensor(profile.ultrasonic, rngs[1])
        self.ranging = RangingArray(profile.ranging, world, rngs[2])
        self.baro = Barometer(profile.baro, world, rngs[3])
        self.imu = Imu(profile.imu, rngs[4])
        self._sensors: tuple[_Sensor[Sample], ...] = (
            self.positioning,
            self.ultrasonic,
            self.ranging,
            self.baro,
            self.imu,
        )
        self._next_event_s = -math.inf

    def step(self, truth: VehicleTruth) -> list[Sample]:
        """The samples published at truth.t_s (often none): positioning, sonar, ranging, baro, IMU order."""
        if truth.t_s < self._next_event_s:
            return []
        out: list[Sample] = []
        for sensor in self._sensors:
            s = sensor.sample(truth)
            if s is not None:
                out.append(s)
        self._next_event_s = min(s.next_event_s for s in self._sensors)
        return out
