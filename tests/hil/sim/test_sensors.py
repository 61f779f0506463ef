"""Simulated sensors: rates, latency, determinism, the paper's noise statistics, sonar limits and faults."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import pymap3d
import pytest

from hil.errors import ConfigError
from hil.sim.samples import BaroSample, ImuSample, PositionFix, RangeSample, RangingScan
from hil.sim.sensors import (
    IMU_PAPER,
    POSITIONING_PAPER,
    RANGING_OFFSETS_RAD,
    RANGING_STEP_RAD,
    SENSORS_IDEAL,
    SENSORS_PAPER,
    ULTRASONIC_IDEAL,
    ULTRASONIC_PAPER,
    Barometer,
    BaroParams,
    Imu,
    ImuParams,
    PositioningParams,
    PositioningSensor,
    RangingArray,
    RangingParams,
    SensorSuite,
    UltrasonicParams,
    UltrasonicSensor,
    isa_altitude_m,
    isa_pressure_pa,
    sensor_profile,
)
from hil.sim.state import Vec3, VehicleTruth
from hil.sim.world import builtin_world

DT = 0.004  # the physics step
WORLD = builtin_world("obstacles")


def truth(
    t_s: float,
    pos: Vec3 = (0.0, 0.0, -2.0),
    vel: Vec3 = (0.0, 0.0, 0.0),
    euler: Vec3 = (0.0, 0.0, 0.0),
    force: Vec3 = (0.0, 0.0, -9.80665),
    rates: Vec3 = (0.0, 0.0, 0.0),
) -> VehicleTruth:
    return VehicleTruth(t_s, pos, vel, force, euler, rates, False, (0.4, 0.4, 0.4, 0.4))


def steps(seconds: float) -> list[float]:
    return [k * DT for k in range(round(seconds / DT))]


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def sonar_reading(
    params: UltrasonicParams, pos: Vec3 = (0.0, 0.0, -2.0), euler: Vec3 = (0.0, 0.0, 0.0)
) -> RangeSample:
    # Latency would hold the sample back; these tests are about what is measured.
    params = dataclasses.replace(params, latency_s=0.0)
    sample = UltrasonicSensor(params, rng()).sample(truth(0.0, pos=pos, euler=euler))
    assert sample is not None
    return sample


# --- profiles and parameters -------------------------------------------------------------------------------


def test_profiles_are_found_by_name_and_a_typo_gets_a_suggestion() -> None:
    assert sensor_profile("paper") is SENSORS_PAPER
    assert sensor_profile("ideal") is SENSORS_IDEAL
    with pytest.raises(
        ConfigError, match=r"unknown sensor profile 'papr' \(did you mean 'paper'\?\); known: ideal"
    ):
        sensor_profile("papr")


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (
            lambda: PositioningParams(sigma_h_m=-0.1),
            r"PositioningParams\.sigma_h_m: expected a number >= 0, got -0\.1",
        ),
        (
            lambda: PositioningParams(rate_hz=0.0),
            r"PositioningParams\.rate_hz: expected a positive rate, got 0\.0",
        ),
        (
            lambda: PositioningParams(bias_tau_s=0.0),
            r"PositioningParams\.bias_tau_s: expected a positive time",
        ),
        (
            lambda: PositioningParams(fix_type=9),
            r"PositioningParams\.fix_type: expected a GPS_FIX_TYPE 0\.\.8, got 9",
        ),
        (
            lambda: UltrasonicParams(dropout_probability=1.5),
            r"UltrasonicParams\.dropout_probability: expected a prob",
        ),
        (
            lambda: UltrasonicParams(max_m=0.1),
            r"UltrasonicParams\.max_m: expected more than min_m \(0\.2\), got 0\.1",
        ),
        (
            lambda: RangingParams(latency_s=-1.0),
            r"RangingParams\.latency_s: expected a number >= 0, got -1\.0",
        ),
        (lambda: BaroParams(sigma_pa=math.nan), r"BaroParams\.sigma_pa: expected a finite number, got nan"),
        (
            lambda: ImuParams(gyro_bias_sigma_rps=-1.0),
            r"ImuParams\.gyro_bias_sigma_rps: expected a number >= 0",
        ),
    ],
)
def test_a_bad_parameter_is_refused_naming_the_class_and_the_field(
    make: Callable[[], object], message: str
) -> None:
    with pytest.raises(ConfigError, match=message):
        make()


def test_the_ideal_profile_has_no_noise_no_latency_and_no_dropouts() -> None:
    for params in (
        getattr(SENSORS_IDEAL, f.name) for f in dataclasses.fields(SENSORS_IDEAL) if f.name != "name"
    ):
        for f in dataclasses.fields(params):
            if "sigma" in f.name or "latency" in f.name or "probability" in f.name:
                assert getattr(params, f.name) == 0.0, (type(params).__name__, f.name)


# --- scheduling and latency --------------------------------------------------------------------------------


def test_each_sensor_publishes_at_its_rate_when_stepped_at_the_physics_rate() -> None:
    suite = SensorSuite(WORLD, SENSORS_PAPER, seed=1)
    counts: dict[type, list[float]] = {}
    for t in steps(10.0):
        for s in suite.step(truth(t)):
            counts.setdefault(type(s), []).append(s.t_s)
    assert {k: len(v) for k, v in counts.items()} == {
        PositionFix: 100,
        RangeSample: 100,
        RangingScan: 100,
        BaroSample: 200,
        ImuSample: 1000,
    }
    gaps = np.diff(counts[PositionFix])
    assert gaps == pytest.approx(0.1, abs=1e-9)
    # 100 Hz on a 250 Hz physics grid: each sample is at most one physics step late, none drift.
    imu_t = np.array(counts[ImuSample])
    assert np.all(imu_t - np.arange(1000) * 0.01 >= -1e-9)
    assert np.all(imu_t - np.arange(1000) * 0.01 < DT)


def test_a_late_sample_carries_the_time_and_the_truth_it_was_measured_at() -> None:
    params = PositioningParams(latency_s=0.05)
    gps = PositioningSensor(params, WORLD, rng())
    published = []
    for t in steps(2.0):
        # Fly north at 1 m/s, so the position tells the time.
        fix = gps.sample(truth(t, pos=(t, 0.0, -2.0)))
        if fix is not None:
            published.append((t, fix))
    assert len(published) == 20
    for t_pub, fix in published:
        assert t_pub - fix.t_s == pytest.approx(0.05, abs=DT)
        assert t_pub - fix.t_s >= 0.05 - 1e-9
        assert fix.pos_ned_m[0] == pytest.approx(fix.t_s, abs=1e-12)


def test_the_paper_sonar_publishes_80_ms_after_it_measures() -> None:
    sonar = UltrasonicSensor(ULTRASONIC_PAPER, rng())
    delays = []
    for t in steps(3.0):
        s = sonar.sample(truth(t))
        if s is not None:
            delays.append(t - s.t_s)
    assert len(delays) == 30
    assert np.all(np.array(delays) >= 0.08 - 1e-9)
    assert np.all(np.array(delays) < 0.08 + DT)


def test_a_pause_in_the_steps_gives_one_sample_not_a_burst() -> None:
    gps = PositioningSensor(PositioningParams(), WORLD, rng())
    assert gps.sample(truth(0.0)) is not None
    assert gps.sample(truth(5.0)) is not None
    assert gps.sample(truth(5.004)) is None
    assert gps.sample(truth(5.1)) is not None


def test_the_suite_returns_nothing_between_events() -> None:
    suite = SensorSuite(WORLD, SENSORS_PAPER, seed=1)
    assert suite.step(truth(0.0))
    assert suite.step(truth(0.004)) == []


# --- determinism -------------------------------------------------------------------------------------------


def run_suite(seed: int, seconds: float = 5.0) -> list[object]:
    suite = SensorSuite(WORLD, SENSORS_PAPER, seed=seed)
    out: list[object] = []
    for t in steps(seconds):
        out.extend(suite.step(truth(t, pos=(0.5 * t, 0.2 * t, -2.0 - 0.1 * t), euler=(0.02, -0.03, 0.1 * t))))
    return out


def test_the_same_seed_gives_the_same_samples() -> None:
    assert run_suite(42) == run_suite(42)


def test_a_different_seed_gives_different_samples() -> None:
    a, b = run_suite(42), run_suite(43)
    assert len(a) == len(b)
    assert a != b


def test_each_sensor_draws_from_its_own_child_of_the_seed() -> None:
    # Child k of SeedSequence(seed).spawn() belongs to sensor k whatever else the suite holds, so a sensor
    # added later (spawn grows at the end) leaves these streams as they are.
    suite = SensorSuite(WORLD, SENSORS_PAPER, seed=5)
    children = np.random.SeedSequence(5).spawn(8)
    alone = PositioningSensor(POSITIONING_PAPER, WORLD, np.random.default_rng(children[0]))
    imu_alone = Imu(IMU_PAPER, np.random.default_rng(children[4]))
    for t in steps(2.0):
        tr = truth(t)
        samples = suite.step(tr)
        fixes = [s for s in samples if isinstance(s, PositionFix)]
        imus = [s for s in samples if isinstance(s, ImuSample)]
        assert fixes == [f for f in [alone.sample(tr)] if f is not None]
        assert imus == [s for s in [imu_alone.sample(tr)] if s is not None]


def test_a_fault_does_not_shift_the_noise_of_later_samples() -> None:
    a = PositioningSensor(POSITIONING_PAPER, WORLD, rng(3))
    b = PositioningSensor(POSITIONING_PAPER, WORLD, rng(3))
    b.outage(until_t_s=1.0)
    b.glitch((5.0, 0.0, 0.0), until_t_s=1.5)
    fa = [a.sample(truth(t)) for t in steps(3.0)]
    fb = [b.sample(truth(t)) for t in steps(3.0)]
    late = [(x, y) for x, y in zip(fa, fb, strict=True) if x is not None and x.t_s >= 1.5]
    assert late
    assert all(x == y for x, y in late)


# --- positioning -------------------------------------------------------------------------------------------


def test_an_ideal_fix_is_the_truth_in_both_frames() -> None:
    gps = PositioningSensor(PositioningParams(), WORLD, rng())
    fix = gps.sample(truth(0.0, pos=(120.0, -35.0, -12.5), vel=(1.0, 2.0, -0.5)))
    assert fix is not None
    assert fix.pos_ned_m == (120.0, -35.0, -12.5)
    assert fix.vel_ned_mps == (1.0, 2.0, -0.5)
    lat, lon, alt = pymap3d.ned2geodetic(
        120.0, -35.0, -12.5, WORLD.origin_lat_deg, WORLD.origin_lon_deg, 285.2111
    )
    assert (fix.lat_deg, fix.lon_deg, fix.alt_msl_m) == pytest.approx((lat, lon, alt), abs=1e-12)
    # 125 m away the ground curves away by about 1 mm: the height above the ellipsoid grows that much.
    assert fix.alt_msl_m == pytest.approx(285.2111 + 12.5, abs=2e-3)
    assert fix.fix_type == 6


def test_a_fix_at_the_origin_is_the_world_origin() -> None:
    fix = PositioningSensor(PositioningParams(), WORLD, rng()).sample(truth(0.0, pos=(0.0, 0.0, 0.0)))
    assert fix is not None
    assert (fix.lat_deg, fix.lon_deg, fix.alt_msl_m) == pytest.approx(
        (44.725801, -93.075866, 285.2111), abs=1e-9
    )


def test_the_paper_profile_matches_the_papers_mean_absolute_errors() -> None:
    gps = PositioningSensor(dataclasses.replace(POSITIONING_PAPER, latency_s=0.0), WORLD, rng(2024))
    errors = []
    # 1200 s of fixes (20 bias correlation times), sampled only at the fix times to keep the test quick.
    for k in range(12_000):
        fix = gps.sample(truth(k * 0.1, pos=(10.0, 20.0, -3.0)))
        assert fix is not None
        errors.append(np.subtract(fix.pos_ned_m, (10.0, 20.0, -3.0)))
    err = np.abs(np.array(errors)) * 100
    mae_cm = err.mean(axis=0)
    # One horizontal sigma serves x and y: it aims at their mean, 9.29 cm.
    assert err[:, :2].mean() == pytest.approx((9.35 + 9.23) / 2, rel=0.03)
    assert mae_cm[0] == pytest.approx(9.35, rel=0.04)
    assert mae_cm[1] == pytest.approx(9.23, rel=0.04)
    assert mae_cm[2] == pytest.approx(17.59, rel=0.03)


def test_the_positioning_bias_wanders_slowly_with_its_stated_std() -> None:
    # Bias only, at 2 Hz over 10,000 s (170 correlation times).
    params = PositioningParams(rate_hz=2.0, bias_sigma_m=0.02, bias_tau_s=60.0)
    gps = PositioningSensor(params, WORLD, rng(9))
    north = []
    for k in range(20_000):
        fix = gps.sample(truth(k * 0.5, pos=(0.0, 0.0, 0.0)))
        assert fix is not None
        north.append(fix.pos_ned_m[0])
    x = np.array(north)
    assert x.std() == pytest.approx(0.02, rel=0.15)
    lag_10s = np.corrcoef(x[:-20], x[20:])[0, 1]
    assert lag_10s == pytest.approx(math.exp(-10.0 / 60.0), abs=0.08)


def test_a_glitch_offsets_fixes_until_it_ends() -> None:
    gps = PositioningSensor(PositioningParams(), WORLD, rng())
    gps.glitch((3.0, -4.0, 1.0), until_t_s=0.5)
    fixes = [f for f in (gps.sample(truth(t)) for t in steps(1.0)) if f is not None]
    before = [f for f in fixes if f.t_s < 0.5]
    after = [f for f in fixes if f.t_s >= 0.5]
    assert {f.pos_ned_m for f in before} == {(3.0, -4.0, -1.0)}
    assert {f.pos_ned_m for f in after} == {(0.0, 0.0, -2.0)}


def test_an_outage_publishes_no_fix_until_it_ends() -> None:
    gps = PositioningSensor(PositioningParams(), WORLD, rng())
    gps.outage(until_t_s=0.55)
    times = [f.t_s for f in (gps.sample(truth(t)) for t in steps(1.0)) if f is not None]
    assert times == pytest.approx([0.6, 0.7, 0.8, 0.9], abs=1e-9)


# --- ultrasonic --------------------------------------------------------------------------------------------


def test_a_level_sonar_reads_the_height() -> None:
    s = sonar_reading(ULTRASONIC_IDEAL, pos=(0.0, 0.0, -3.0))
    assert s.distance_m == 3.0
    assert s.signal_quality == 100
    assert (s.min_m, s.max_m) == (0.20, 7.65)
    assert s.fov_rad == pytest.approx(math.radians(30.0))


def test_below_its_minimum_range_the_sonar_reads_the_minimum() -> None:
    for height in (0.19, 0.05, 0.0):
        s = sonar_reading(ULTRASONIC_PAPER, pos=(0.0, 0.0, -height))
        assert s.distance_m == 0.20
        assert s.signal_quality == 1


def test_beyond_its_maximum_range_the_sonar_reads_the_maximum() -> None:
    s = sonar_reading(ULTRASONIC_PAPER, pos=(0.0, 0.0, -12.0))
    assert s.distance_m == 7.65
    assert s.signal_quality == 1


def test_sonar_readings_come_in_whole_centimetres() -> None:
    sonar = UltrasonicSensor(
        dataclasses.replace(ULTRASONIC_PAPER, dropout_probability=0.0, latency_s=0.0), rng(4)
    )
    readings = []
    for k in range(500):
        s = sonar.sample(truth(k * 0.1, pos=(0.0, 0.0, -(1.0 + 0.0037 * k))))
        assert s is not None and s.distance_m is not None
        readings.append(s.distance_m)
    cm = np.array(readings) * 100
    assert np.all(np.abs(cm - np.round(cm)) < 1e-6)
    truth_m = 1.0 + 0.0037 * np.arange(500)
    # 1 cm of noise and 1 cm steps (a uniform error of 1/sqrt(12) cm): about 1.04 cm in all.
    assert (np.array(readings) - truth_m).std() == pytest.approx(0.0104, rel=0.1)


def test_tilt_lengthens_the_sonar_range_along_the_body_axis() -> None:
    roll, pitch = math.radians(10.0), math.radians(5.0)
    s = sonar_reading(ULTRASONIC_IDEAL, pos=(0.0, 0.0, -2.0), euler=(roll, pitch, 1.0))
    assert s.distance_m == pytest.approx(2.0 / (math.cos(roll) * math.cos(pitch)), abs=1e-12)


def test_tilt_beyond_the_half_cone_loses_the_echo() -> None:
    assert sonar_reading(ULTRASONIC_IDEAL, euler=(math.radians(14.0), 0.0, 0.0)).distance_m is not None
    lost = sonar_reading(ULTRASONIC_IDEAL, euler=(math.radians(16.0), 0.0, 0.0))
    assert lost.distance_m is None
    assert lost.signal_quality == 1
    assert sonar_reading(ULTRASONIC_IDEAL, euler=(0.0, math.radians(-16.0), 0.0)).distance_m is None
    # Upside down.
    assert sonar_reading(ULTRASONIC_IDEAL, euler=(math.pi, 0.0, 0.0)).distance_m is None


def test_sonar_dropouts_happen_at_the_injected_rate_and_stop_when_the_fault_ends() -> None:
    sonar = UltrasonicSensor(ULTRASONIC_IDEAL, rng(8))
    sonar.dropouts(0.3, until_t_s=300.0)
    samples = [sonar.sample(truth(k * 0.1)) for k in range(4000)]
    during = [s for s in samples if s is not None and s.t_s < 300.0]
    after = [s for s in samples if s is not None and s.t_s >= 300.0]
    lost = sum(s.distance_m is None for s in during) / len(during)
    assert lost == pytest.approx(0.3, abs=0.03)
    assert all(s.distance_m == 2.0 for s in after)


def test_the_paper_sonar_loses_about_one_echo_in_a_hundred() -> None:
    sonar = UltrasonicSensor(dataclasses.replace(ULTRASONIC_PAPER, latency_s=0.0), rng(1))
    samples = [sonar.sample(truth(k * 0.1)) for k in range(20_000)]
    lost = sum(s is not None and s.distance_m is None for s in samples)
    assert lost / 20_000 == pytest.approx(0.01, abs=0.003)


def test_a_stuck_sonar_repeats_its_value_whatever_the_height_until_released() -> None:
    sonar = UltrasonicSensor(ULTRASONIC_IDEAL, rng())
    sonar.stuck(1.23, until_t_s=1.0)
    out = [sonar.sample(truth(t, pos=(0.0, 0.0, -(2.0 + t)))) for t in steps(2.0)]
    readings = [(s.t_s, s.distance_m) for s in out if s is not None]
    assert {d for t, d in readings if t < 1.0} == {1.23}
    assert all(d == pytest.approx(2.0 + t) for t, d in readings if t >= 1.0)


def test_dropouts_refuse_a_probability_outside_zero_to_one() -> None:
    with pytest.raises(ConfigError, match=r"probability must be in \[0, 1\], got 2"):
        UltrasonicSensor(ULTRASONIC_IDEAL, rng()).dropouts(2, until_t_s=1.0)


# --- horizontal ranging ------------------------------------------------------------------------------------


def scan_at(height_m: float, yaw_rad: float, params: RangingParams | None = None) -> RangingScan:
    array = RangingArray(params or RangingParams(), WORLD, rng())
    scan = array.sample(truth(0.0, pos=(0.0, 0.0, -height_m), euler=(0.0, 0.0, yaw_rad)))
    assert scan is not None
    return scan


def test_nine_beams_span_minus_to_plus_half_pi_around_the_heading() -> None:
    assert len(RANGING_OFFSETS_RAD) == 9
    assert RANGING_OFFSETS_RAD[0] == pytest.approx(-math.pi / 2)
    assert RANGING_OFFSETS_RAD[4] == 0.0
    assert RANGING_OFFSETS_RAD[8] == pytest.approx(math.pi / 2)
    scan = scan_at(1.0, 0.0)
    assert scan.angle_step_rad == RANGING_STEP_RAD == pytest.approx(0.125 * math.pi)
    assert len(scan.distances_m) == 9


def test_the_ranging_beams_see_the_obstacles_of_the_world() -> None:
    scan = scan_at(1.0, 0.0)
    # Centre beam north: pole at 10 m, radius 1. First beam west: the 45-degree cube's corner.
    # Last beam east: the wall's face at e = 8.
    assert scan.distances_m[4] == pytest.approx(9.0)
    assert scan.distances_m[0] == pytest.approx(12.0 - 2.0 * math.sqrt(2.0))
    assert scan.distances_m[8] == pytest.approx(8.0)
    assert scan.yaw_rad == 0.0


def test_turning_the_vehicle_turns_the_beams() -> None:
    scan = scan_at(1.0, math.pi)
    assert scan.distances_m[4] == pytest.approx(5.5)  # the stump, 6 m south, radius 0.5
    assert scan.distances_m[0] == pytest.approx(8.0)  # heading south, the first beam looks east
    assert scan_at(1.0, math.pi / 2).distances_m[4] == pytest.approx(8.0)


def test_ranging_above_a_short_obstacle_does_not_see_it() -> None:
    assert scan_at(3.0, math.pi).distances_m[4] == 20.0


def test_a_beam_with_nothing_in_reach_reads_max_range() -> None:
    scan = scan_at(25.0, 0.0)
    assert scan.distances_m == (20.0,) * 9
    assert (scan.min_m, scan.max_m) == (0.1, 20.0)


def test_paper_ranging_is_noisy_quantised_and_sometimes_drops_a_beam() -> None:
    array = RangingArray(dataclasses.replace(SENSORS_PAPER.ranging, dropout_probability=0.05), WORLD, rng(6))
    centre, dropped = [], 0
    for k in range(2000):
        scan = array.sample(truth(k * 0.1, pos=(0.0, 0.0, -1.0)))
        assert scan is not None
        dropped += sum(d is None for d in scan.distances_m)
        if scan.distances_m[4] is not None:
            centre.append(scan.distances_m[4])
    assert dropped / (2000 * 9) == pytest.approx(0.05, abs=0.01)
    c = np.array(centre)
    assert np.all(np.abs(c * 100 - np.round(c * 100)) < 1e-6)
    assert c.mean() == pytest.approx(9.0, abs=0.005)
    assert c.std() == pytest.approx(0.02, rel=0.15)


def test_injected_ranger_dropouts_lose_beams_at_their_rate_until_the_fault_ends() -> None:
    array = RangingArray(RangingParams(), WORLD, rng(9))
    array.dropouts(0.4, until_t_s=100.0)
    scans = [array.sample(truth(k * 0.1, pos=(0.0, 0.0, -1.0))) for k in range(2000)]
    during = [d for s in scans if s is not None and s.t_s < 100.0 for d in s.distances_m]
    after = [d for s in scans if s is not None and s.t_s >= 100.0 for d in s.distances_m]
    assert sum(d is None for d in during) / len(during) == pytest.approx(0.4, abs=0.03)
    assert None not in after
    with pytest.raises(
        ConfigError, match=r"RangingArray.dropouts: probability must be in \[0, 1\], got -0.1"
    ):
        array.dropouts(-0.1, until_t_s=1.0)


# --- barometer and IMU -------------------------------------------------------------------------------------


def test_the_isa_formulas_match_the_standard_table_and_invert_each_other() -> None:
    assert isa_pressure_pa(0.0) == pytest.approx(101325.0)
    assert isa_pressure_pa(1000.0) == pytest.approx(89874.6, abs=1.0)
    assert isa_pressure_pa(11000.0) == pytest.approx(22632.1, abs=2.0)
    for h in (-100.0, 0.0, 285.2111, 3000.0):
        assert isa_altitude_m(isa_pressure_pa(h)) == pytest.approx(h, abs=1e-6)


def test_an_ideal_barometer_reads_the_altitude_msl() -> None:
    baro = Barometer(BaroParams(), WORLD, rng())
    s = baro.sample(truth(0.0, pos=(0.0, 0.0, -10.0)))
    assert s is not None
    assert s.alt_msl_m == pytest.approx(295.2111, abs=1e-6)
    assert s.pressure_pa == pytest.approx(isa_pressure_pa(295.2111))
    assert s.temperature_c == pytest.approx(15.0 - 0.0065 * 295.2111)


def test_the_paper_barometer_has_centimetre_noise_and_a_slow_drift() -> None:
    def altitude_errors(params: BaroParams, period_s: float, n: int) -> npt.NDArray[np.float64]:
        baro = Barometer(params, WORLD, rng(12))
        out = []
        for k in range(n):
            s = baro.sample(truth(k * period_s, pos=(0.0, 0.0, -10.0)))
            assert s is not None
            out.append(s.alt_msl_m - 295.2111)
        return np.array(out)

    # Near the ground 1 Pa is 8.6 cm of altitude (1 / (rho g) with rho 1.19 kg/m^3).
    m_per_pa = 1.0 / 11.6
    fast = altitude_errors(SENSORS_PAPER.baro, 0.05, 20_000)
    # White part from consecutive differences (the drift hardly moves in 50 ms).
    white_m = np.diff(fast).std() / math.sqrt(2)
    assert white_m == pytest.approx(1.2 * m_per_pa, rel=0.05)
    # The drift, over 100 correlation times sampled once a second, has its stationary std of 6 Pa.
    slow = altitude_errors(dataclasses.replace(SENSORS_PAPER.baro, rate_hz=1.0), 1.0, 30_000)
    drift_m = math.sqrt(slow.var() - white_m**2)
    assert drift_m == pytest.approx(6.0 * m_per_pa, rel=0.15)


def test_an_ideal_imu_measures_the_specific_force_and_rates() -> None:
    imu = Imu(ImuParams(), rng())
    s = imu.sample(truth(0.0, force=(0.1, -0.2, -9.7), rates=(0.01, 0.02, -0.03)))
    assert s is not None
    assert s.accel_mps2 == (0.1, -0.2, -9.7)
    assert s.gyro_rps == (0.01, 0.02, -0.03)


def test_a_paper_imu_has_a_constant_bias_and_white_noise() -> None:
    imu = Imu(IMU_PAPER, rng(21))
    acc, gyro = [], []
    for k in range(20_000):
        s = imu.sample(truth(k * 0.01, force=(0.0, 0.0, -9.80665)))
        assert s is not None
        acc.append(np.subtract(s.accel_mps2, (0.0, 0.0, -9.80665)))
        gyro.append(s.gyro_rps)
    acc_err, gyro_err = np.array(acc), np.array(gyro)
    assert acc_err.std(axis=0) == pytest.approx([0.03] * 3, rel=0.05)
    assert gyro_err.std(axis=0) == pytest.approx([0.003] * 3, rel=0.05)
    # The bias is the same for the whole run: the first and second halves agree on it.
    assert acc_err[:10_000].mean(axis=0) == pytest.approx(acc_err[10_000:].mean(axis=0), abs=0.002)
    assert np.any(np.abs(acc_err.mean(axis=0)) > 0.002)
