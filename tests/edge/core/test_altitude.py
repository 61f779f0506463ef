"""Altitude filter tests on seeded synthetic flights: climb, hover at 3 m, descend to land."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from edge.core.estimation import (
    AltitudeFilter,
    AltitudeFilterParams,
    EstimationError,
    Source,
    Verdict,
    isa_altitude_m,
    isa_pressure_pa,
    vertical_accel_up_mps2,
)
from edge.core.types import (
    AltitudeEstimate,
    AttitudeReading,
    BaroReading,
    GpsFix,
    ImuReading,
    RangeReading,
)

NS = 1_000_000_000
FloatArray = npt.NDArray[np.float64]
G = 9.80665
HOME_ALT_MSL_M = 285.2111
MB1242_MIN_M, MB1242_MAX_M = 0.20, 7.65
RANGE_NOISE_M = 0.01
GPS_VERT_NOISE_M = 0.22

# (t0, t1, h0, h1): on the ground, climb to 3 m, hover, descend to land, on the ground.
SEGMENTS = ((0.0, 2.0, 0.0, 0.0), (2.0, 6.0, 0.0, 3.0), (6.0, 16.0, 3.0, 3.0), (16.0, 24.0, 3.0, 0.0))
FLIGHT_END_S = 26.0


def truth_vertical(t: float) -> tuple[float, float, float]:
    """Height, climb and vertical acceleration (up) of the synthetic flight."""
    for t0, t1, h0, h1 in SEGMENTS:
        if t0 <= t < t1:
            T = t1 - t0
            s = (t - t0) / T
            dh = h1 - h0
            h = h0 + dh * (1.0 - math.cos(math.pi * s)) / 2.0
            v = dh * math.pi / (2.0 * T) * math.sin(math.pi * s)
            a = dh * (math.pi / T) ** 2 / 2.0 * math.cos(math.pi * s)
            if h0 == h1 > 0.0:
                # A hover is never still: 3 cm of bob with zero climb at both ends.
                w = 2.0 * math.pi / 5.0
                h += 0.015 * (1.0 - math.cos(w * (t - t0)))
                v += 0.015 * w * math.sin(w * (t - t0))
                a += 0.015 * w * w * math.cos(w * (t - t0))
            return h, v, a
    return 0.0, 0.0, 0.0


def truth_attitude(t: float) -> tuple[float, float]:
    return 0.07 * math.sin(2 * math.pi * 0.23 * t), 0.05 * math.sin(2 * math.pi * 0.17 * t + 1.0)


def body_specific_force(a_up: float, roll: float, pitch: float) -> tuple[float, float, float]:
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    R_nb = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]]) @ np.array(
        [[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]]
    )
    f_ned = np.array([0.0, 0.0, -a_up - G])
    f = R_nb.T @ f_ned
    return float(f[0]), float(f[1]), float(f[2])


# Order at equal time stamps: the attitude first (the IMU and the range need it), the tick last.
ATT, IMU, GPS, BARO, RNG, TICK = range(6)
Event = tuple[int, int, object]


@dataclass
class Flight:
    events: list[Event]
    gps_bias_m: Callable[[int], float]  # the GPS bias walk at a time stamp


def make_flight(
    seed: int = 1,
    *,
    with_imu: bool = True,
    stuck_from_s: float | None = None,
    gps_jump_from_s: float | None = None,
    end_s: float = FLIGHT_END_S,
) -> Flight:
    """A seeded flight's sensor readings and 50 Hz ticks, merged in time order."""
    rng = np.random.default_rng(seed)
    events: list[Event] = []
    for k in range(round(end_s * 50) + 1):
        t_ns = k * 20_000_000
        roll, pitch = truth_attitude(t_ns / NS)
        noisy = (roll + rng.normal(0, 0.0035), pitch + rng.normal(0, 0.0035), 0.0)
        events.append((t_ns, ATT, AttitudeReading(t_ns, noisy, (0.0, 0.0, 0.0))))
        events.append((t_ns, TICK, t_ns))
    if with_imu:
        for k in range(round(end_s * 100) + 1):
            t_ns = k * 10_000_000 + 1_000_000
            t = t_ns / NS
            roll, pitch = truth_attitude(t)
            f = body_specific_force(truth_vertical(t)[2], roll, pitch)
            noisy_f = (
                f[0] + rng.normal(0, 0.05),
                f[1] + rng.normal(0, 0.05),
                f[2] + rng.normal(0, 0.05) + 0.02,
            )
            events.append((t_ns, IMU, ImuReading(t_ns, noisy_f, (0.0, 0.0, 0.0))))
    bias_ts: list[int] = []
    biases: list[float] = []
    bias = 0.3
    for k in range(round(end_s * 10) + 1):
        t_ns = k * 100_000_000 + 3_000_000
        bias += rng.normal(0, 0.02 * math.sqrt(0.1))
        bias_ts.append(t_ns)
        biases.append(bias)
        jump = 5.0 if gps_jump_from_s is not None and t_ns >= gps_jump_from_s * NS else 0.0
        alt = HOME_ALT_MSL_M + truth_vertical(t_ns / NS)[0] + bias + jump + rng.normal(0, GPS_VERT_NOISE_M)
        events.append((t_ns, GPS, GpsFix(t_ns, 44.7258, -93.0759, alt, 3, 12, None, None)))
    drift = -0.4
    for k in range(round(end_s * 25) + 1):
        t_ns = k * 40_000_000 + 5_000_000
        drift += rng.normal(0, 0.003 * math.sqrt(0.04))
        alt = HOME_ALT_MSL_M + truth_vertical(t_ns / NS)[0] + drift + rng.normal(0, 0.1)
        events.append((t_ns, BARO, BaroReading(t_ns, isa_pressure_pa(alt), 15.0)))
    frozen: float | None = None
    for k in range(round(end_s * 10) + 1):
        t_ns = k * 100_000_000 + 7_000_000
        t = t_ns / NS
        roll, pitch = truth_attitude(t)
        d_true = truth_vertical(t)[0] / (math.cos(roll) * math.cos(pitch))
        d = round((d_true + rng.normal(0, RANGE_NOISE_M)) / 0.01) * 0.01
        if stuck_from_s is not None and t >= stuck_from_s:
            frozen = d if frozen is None else frozen
            d = frozen
        reading = d if MB1242_MIN_M <= d <= MB1242_MAX_M else None
        events.append((t_ns, RNG, RangeReading(t_ns, reading, MB1242_MIN_M, MB1242_MAX_M, "mavlink")))
    events.sort(key=lambda e: (e[0], e[1]))

    def bias_at(t_ns: int) -> float:
        i = max(0, int(np.searchsorted(bias_ts, t_ns, side="right")) - 1)
        return biases[i]

    return Flight(events, bias_at)


def feed(f: AltitudeFilter, event: Event) -> Verdict | AltitudeEstimate:
    _, kind, item = event
    if kind == ATT:
        assert isinstance(item, AttitudeReading)
        return f.update_attitude(item)
    if kind == IMU:
        assert isinstance(item, ImuReading)
        return f.update_imu(item)
    if kind == GPS:
        assert isinstance(item, GpsFix)
        return f.update_gps(item)
    if kind == BARO:
        assert isinstance(item, BaroReading)
        return f.update_baro(item)
    if kind == RNG:
        assert isinstance(item, RangeReading)
        return f.update_range(item)
    assert isinstance(item, int)
    return f.estimate(item)


def run(
    flight: Flight, params: AltitudeFilterParams | None = None
) -> tuple[AltitudeFilter, list[AltitudeEstimate]]:
    f = AltitudeFilter(params or AltitudeFilterParams(), HOME_ALT_MSL_M)
    estimates = [out for e in flight.events if isinstance(out := feed(f, e), AltitudeEstimate)]
    return f, estimates


def errors_where(
    estimates: list[AltitudeEstimate], cond: Callable[[float, AltitudeEstimate], bool]
) -> FloatArray:
    errs = []
    for est in estimates:
        h_true = truth_vertical(est.t_ns / NS)[0]
        if cond(h_true, est):
            errs.append(est.height_m - h_true)
    return np.array(errs)


def rms(a: FloatArray) -> float:
    return float(np.sqrt(np.mean(a * a)))


def range_height_errors(flight: Flight) -> FloatArray:
    """Error of each valid tilt-compensated ultrasonic height against the truth: the sensor's own error."""
    errs = []
    for t_ns, kind, item in flight.events:
        if kind == RNG and isinstance(item, RangeReading) and item.distance_m is not None:
            roll, pitch = truth_attitude(t_ns / NS)
            errs.append(item.distance_m * math.cos(roll) * math.cos(pitch) - truth_vertical(t_ns / NS)[0])
    return np.array(errs)


NEAR_GROUND: Callable[[float, AltitudeEstimate], bool] = lambda h, est: 0.3 < h < 7.0 and est.range_used  # noqa: E731


# ----------------------------------------------------------------------------- accuracy
def test_fused_height_near_the_ground_is_about_as_good_as_the_ultrasonic() -> None:
    flight = make_flight(seed=1)
    _, estimates = run(flight)
    fused = errors_where(estimates, NEAR_GROUND)
    ultrasonic = rms(range_height_errors(flight))
    assert len(fused) > 500
    assert rms(fused) < 1.5 * ultrasonic
    assert rms(fused) < 0.1 * GPS_VERT_NOISE_M
    assert float(np.max(np.abs(fused))) < 0.06


@pytest.mark.parametrize("seed", [2, 3, 4])
def test_fused_height_follows_the_ultrasonic_for_other_seeds(seed: int) -> None:
    flight = make_flight(seed=seed)
    _, estimates = run(flight)
    assert rms(errors_where(estimates, NEAR_GROUND)) < 1.5 * rms(range_height_errors(flight))


def test_the_gps_bias_is_learned_while_the_ultrasonic_is_valid() -> None:
    flight = make_flight(seed=1)
    _, estimates = run(flight)
    end_of_hover = next(e for e in estimates if e.t_ns >= 15 * NS)
    assert end_of_hover.range_used
    assert abs(end_of_hover.gps_bias_m - flight.gps_bias_m(end_of_hover.t_ns)) < 0.15


def test_the_whole_flight_stays_healthy_and_within_gps_error() -> None:
    _, estimates = run(make_flight(seed=1))
    assert not estimates[0].healthy  # the first tick comes before the first fix
    assert all(e.healthy for e in estimates[1:])
    assert rms(errors_where(estimates, lambda h, e: True)) < GPS_VERT_NOISE_M


def test_without_an_imu_a_constant_velocity_predict_still_follows_the_ultrasonic() -> None:
    flight = make_flight(seed=1, with_imu=False)
    f, estimates = run(flight)
    assert f.count(Source.IMU, Verdict.STORED) == 0
    assert rms(errors_where(estimates, NEAR_GROUND)) < 3.0 * rms(range_height_errors(flight))


def test_a_gps_altitude_jump_is_gated_then_absorbed_by_the_bias_while_the_height_keeps_to_the_range() -> None:
    flight = make_flight(seed=1, gps_jump_from_s=8.0)
    f, estimates = run(flight)
    assert f.count(Source.GPS, Verdict.GATE) >= 9
    assert f.count(Source.GPS, Verdict.REANCHORED) >= 1
    late = [e for e in estimates if 10 * NS <= e.t_ns <= 15 * NS]
    assert all(abs(e.height_m - truth_vertical(e.t_ns / NS)[0]) < 0.05 for e in late)
    assert abs(late[-1].gps_bias_m - 5.3) < 0.5


# ----------------------------------------------------------------------------- the IMU as delivered
def with_imu_fault(flight: Flight, extra_up_mps2: Callable[[float], float]) -> Flight:
    """The same flight with extra_up(t) added to the vertical specific force the IMU reports (up)."""
    events: list[Event] = []
    for t_ns, kind, item in flight.events:
        if kind == IMU and isinstance(item, ImuReading):
            fx, fy, fz = item.accel_body_mps2
            roll, pitch = truth_attitude(t_ns / NS)
            # a_up = -(f_down + g): more "up" is less body-z force, divided by the tilt's cosines
            fz -= extra_up_mps2(t_ns / NS) / (math.cos(roll) * math.cos(pitch))
            events.append((t_ns, kind, replace(item, accel_body_mps2=(fx, fy, fz))))
        else:
            events.append((t_ns, kind, item))
    return Flight(events, flight.gps_bias_m)


def event_kinds(f: AltitudeFilter) -> list[str]:
    return [e.kind for e in f.events]


def test_a_constant_accelerometer_offset_is_learned_as_a_bias_and_the_height_keeps_to_the_range() -> None:
    f, estimates = run(with_imu_fault(make_flight(seed=1), lambda t: 0.4))
    assert abs(f.accel_bias_mps2 - 0.4) < 0.1
    assert rms(errors_where(estimates, NEAR_GROUND)) < 0.03
    assert not event_kinds(f)  # a bias is learned, not distrusted


def test_an_accelerometer_that_goes_bad_is_distrusted_then_tried_again_after_its_probation() -> None:
    # From 8 s the accelerometer reads 4 m/s^2 high (a saturating, vibrating mount), until 12 s.
    flight = with_imu_fault(make_flight(seed=1), lambda t: 4.0 if 8.0 <= t < 12.0 else 0.0)
    f, estimates = run(flight, AltitudeFilterParams(bad_accel_probation_s=5.0))
    kinds = event_kinds(f)
    assert "imu_distrusted" in kinds and "imu_trusted" in kinds
    distrusted = next(e for e in f.events if e.kind == "imu_distrusted")
    assert 8.0 < distrusted.t_ns / NS < 9.0
    # 4 m/s^2 builds 0.5 m in half a second: the height is off by less than a metre at worst, and on
    # the truth again once the accelerometer is out of the predict.
    assert np.max(np.abs(errors_where(estimates, lambda h, e: e.t_ns >= 8.0 * NS))) < 1.0
    assert rms(errors_where(estimates, lambda h, e: e.t_ns >= 14.0 * NS and 0.3 < h < 7.0)) < 0.03


def test_range_and_gps_that_agree_reset_a_prediction_that_ran_away() -> None:
    # A 0.4 s burst of 30 m/s^2 at 10 s (a knock on the accelerometer) throws the prediction off.
    flight = with_imu_fault(make_flight(seed=1), lambda t: 30.0 if 10.0 <= t < 10.4 else 0.0)
    f, estimates = run(flight)
    assert f.count(Source.RANGE, Verdict.RESET) + f.count(Source.GPS, Verdict.RESET) >= 1 or (
        "imu_distrusted" in event_kinds(f)
    )
    assert rms(errors_where(estimates, lambda h, e: e.t_ns >= 12.0 * NS and 0.3 < h < 7.0)) < 0.03


def test_without_the_reset_and_the_distrust_the_same_knock_leaves_the_range_gated() -> None:
    params = AltitudeFilterParams(reset_agreement_sigma=1e-9, one_sided_z=1e9)
    flight = with_imu_fault(make_flight(seed=1), lambda t: 30.0 if 10.0 <= t < 10.4 else 0.0)
    f, _ = run(flight, params)
    assert f.count(Source.RANGE, Verdict.GATE) > 5


def test_a_range_that_disagrees_alone_resets_nothing_and_distrusts_nothing() -> None:
    # A 0.6 m table under the vehicle for 4 s of the hover: the range reads short, GPS and baro do not.
    flight = make_flight(seed=1)
    events: list[Event] = []
    for t_ns, kind, item in flight.events:
        if kind == RNG and isinstance(item, RangeReading) and 9 * NS <= t_ns < 13 * NS and item.distance_m:
            events.append((t_ns, kind, replace(item, distance_m=item.distance_m - 0.6)))
        else:
            events.append((t_ns, kind, item))
    f, estimates = run(Flight(events, flight.gps_bias_m))
    assert f.count(Source.RANGE, Verdict.GATE) >= 30
    assert not {"reset", "imu_distrusted"} & set(event_kinds(f))
    assert np.max(np.abs(errors_where(estimates, lambda h, e: 9 * NS <= e.t_ns < 13 * NS))) < 0.15


def test_an_imu_sample_is_charged_for_the_gap_it_stands_for() -> None:
    """A sparse snapshot's scatter widens the height's uncertainty; the same sample averaged over its
    whole gap (a delta-velocity) does not."""

    def sigma_after(integration_s: float | None) -> float:
        f, t = hovering_filter()
        rng = np.random.default_rng(3)
        for k in range(1, 40):  # 8.6 Hz samples scattered by 9 m/s^2 of aliased vibration
            t_k = t + round(k * NS / 8.6)
            f.update_attitude(AttitudeReading(t_k, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
            f.update_imu(ImuReading(t_k, (0.0, 0.0, -G + rng.normal(0, 9.0)), (0.0, 0.0, 0.0), integration_s))
        est = f.estimate(t + round(39 * NS / 8.6) + 100_000_000)
        return math.sqrt(est.covariance[0][0])

    snapshot_sigma, integrated_sigma = sigma_after(0.004), sigma_after(1 / 8.6)
    assert snapshot_sigma > 3.0 * integrated_sigma
    assert snapshot_sigma > 1.0


# ----------------------------------------------------------------------------- range rejections
def hovering_filter(seconds: float = 8.0) -> tuple[AltitudeFilter, int]:
    """A filter after some seconds of level hover at 3 m (GPS, baro, IMU, range, all consistent)."""
    f = AltitudeFilter(AltitudeFilterParams(), HOME_ALT_MSL_M)
    rng = np.random.default_rng(7)
    t_ns = 0
    for k in range(round(seconds * 100)):
        t_ns = k * 10_000_000
        f.update_attitude(AttitudeReading(t_ns, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
        f.update_imu(ImuReading(t_ns, (0.0, 0.0, -G + rng.normal(0, 0.05)), (0.0, 0.0, 0.0)))
        if k % 10 == 0:
            f.update_gps(
                GpsFix(t_ns, 0.0, 0.0, HOME_ALT_MSL_M + 3.0 + rng.normal(0, 0.22), 3, 12, None, None)
            )
            f.update_range(rng_reading(t_ns, 3.0 + rng.normal(0, 0.01)))
        if k % 4 == 0:
            f.update_baro(BaroReading(t_ns, isa_pressure_pa(HOME_ALT_MSL_M + 3.0 + rng.normal(0, 0.1)), 15.0))
    return f, t_ns


def rng_reading(t_ns: int, d: float | None) -> RangeReading:
    return RangeReading(t_ns, d, MB1242_MIN_M, MB1242_MAX_M, "mavlink")


def snapshot(f: AltitudeFilter) -> tuple[FloatArray, FloatArray]:
    return f.state_vector(), f.state_covariance()


def assert_same_state(f: AltitudeFilter, before: tuple[FloatArray, FloatArray]) -> None:
    x, P = snapshot(f)
    np.testing.assert_array_equal(x, before[0])
    np.testing.assert_array_equal(P, before[1])


def test_hovering_filter_accepts_a_consistent_range() -> None:
    f, t = hovering_filter()
    assert f.update_range(rng_reading(t + 1_000_000, 3.0)) is Verdict.ACCEPTED
    assert abs(f.estimate(t + 1_000_000).height_m - 3.0) < 0.02


@pytest.mark.parametrize(
    "distance_m",
    [7.70, 0.19, 0.0, MB1242_MAX_M - 0.01, MB1242_MIN_M + 0.01, MB1242_MAX_M, MB1242_MIN_M],
)
def test_a_range_outside_the_sensor_limits_less_the_margin_is_rejected(distance_m: float) -> None:
    f, t = hovering_filter()
    before = snapshot(f)
    assert f.update_range(rng_reading(t + 1_000_000, distance_m)) is Verdict.OUT_OF_RANGE
    assert_same_state(f, before)
    assert f.count(Source.RANGE, Verdict.OUT_OF_RANGE) == 1


@pytest.mark.parametrize(
    "roll_deg, expected", [(40.0, Verdict.ACCEPTED), (46.0, Verdict.TILT), (60.0, Verdict.TILT)]
)
def test_a_range_is_used_only_under_45_degrees_of_tilt(roll_deg: float, expected: Verdict) -> None:
    f, t = hovering_filter()
    roll = math.radians(roll_deg)
    f.update_attitude(AttitudeReading(t + 1_000_000, (roll, 0.0, 0.0), (0.0, 0.0, 0.0)))
    # The slant range that a 3 m height gives at this roll: tilt compensation brings it back to 3 m.
    assert f.update_range(rng_reading(t + 2_000_000, 3.0 / math.cos(roll))) is expected
    if expected is Verdict.ACCEPTED:
        assert abs(f.estimate(t + 2_000_000).height_m - 3.0) < 0.02


def test_a_tilted_pitch_beyond_45_degrees_is_rejected_too() -> None:
    f, t = hovering_filter()
    f.update_attitude(
        AttitudeReading(t + 1_000_000, (math.radians(35), math.radians(35), 0.0), (0.0, 0.0, 0.0))
    )
    # cos(35)^2 = 0.67 < cos(45): the combined tilt is over 45 degrees.
    assert f.update_range(rng_reading(t + 2_000_000, 4.47)) is Verdict.TILT


def test_a_range_without_a_recent_attitude_is_not_used() -> None:
    f, t = hovering_filter()
    assert f.update_range(rng_reading(t + 500_000_000, 3.0)) is Verdict.NO_ATTITUDE


def test_a_range_spike_outside_the_5_sigma_gate_is_rejected_and_only_the_predict_happens() -> None:
    f, t = hovering_filter()
    twin, _ = hovering_filter()
    assert f.update_range(rng_reading(t + 1_000_000, 3.5)) is Verdict.GATE
    twin.predict_to(t + 1_000_000)
    assert_same_state(f, snapshot(twin))
    assert f.count(Source.RANGE, Verdict.GATE) == 1
    assert not np.isclose(f.estimate(t + 1_000_000).height_m, 3.5, atol=0.3)


def test_a_range_spike_inside_the_gate_is_accepted() -> None:
    f, t = hovering_filter()
    est = f.estimate(t)
    sigma = math.sqrt(est.covariance[0][0] + AltitudeFilterParams().range_sigma_m ** 2)
    assert f.update_range(rng_reading(t + 1_000_000, est.height_m + 3.0 * sigma)) is Verdict.ACCEPTED


def test_a_stuck_range_during_the_descent_is_rejected_and_the_height_keeps_to_the_truth() -> None:
    flight = make_flight(seed=1, stuck_from_s=18.0)
    f, estimates = run(flight)
    assert f.count(Source.RANGE, Verdict.STUCK) > 20
    during = [e for e in estimates if 18 * NS <= e.t_ns <= 24 * NS]
    after = [e for e in during if e.t_ns >= 19 * NS]
    assert not any(e.range_used for e in after)
    # The run fused before the verdict is undone by the reset to dead reckoning, then baro and GPS carry.
    assert max(abs(e.height_m - truth_vertical(e.t_ns / NS)[0]) for e in during) < 0.2
    assert max(abs(e.height_m - truth_vertical(e.t_ns / NS)[0]) for e in after) < 0.08


def test_without_the_stuck_check_the_same_fault_drags_the_height_away() -> None:
    params = AltitudeFilterParams(range_stuck_min_readings=10**9)
    _, estimates = run(make_flight(seed=1, stuck_from_s=18.0), params)
    after = [e for e in estimates if 19 * NS <= e.t_ns <= 24 * NS]
    assert max(abs(e.height_m - truth_vertical(e.t_ns / NS)[0]) for e in after) > 1.0


def test_a_still_hover_repeating_one_range_value_is_not_called_stuck() -> None:
    f, t = hovering_filter()
    verdicts = []
    for k in range(1, 31):
        tk = t + k * 100_000_000
        for j in range(10):
            f.update_attitude(AttitudeReading(tk + j * 10_000_000, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
            f.update_imu(ImuReading(tk + j * 10_000_000, (0.0, 0.0, -G), (0.0, 0.0, 0.0)))
        verdicts.append(f.update_range(rng_reading(tk + 95_000_000, 3.0)))
    assert verdicts == [Verdict.ACCEPTED] * 30


@pytest.mark.parametrize("bad", [None, float("nan"), -0.5, float("inf"), -float("inf")])
def test_nan_negative_and_unknown_ranges_are_rejected_and_counted(bad: float | None) -> None:
    f, t = hovering_filter()
    before = snapshot(f)
    assert f.update_range(rng_reading(t + 1_000_000, bad)) is Verdict.INVALID
    assert f.update_range(rng_reading(t + 2_000_000, bad)) is Verdict.INVALID
    assert_same_state(f, before)
    assert f.count(Source.RANGE, Verdict.INVALID) == 2


def test_a_range_with_nonsense_limits_is_rejected() -> None:
    f, t = hovering_filter()
    assert f.update_range(RangeReading(t + 1_000_000, 3.0, 7.65, 0.2, "dronecan")) is Verdict.INVALID
    assert f.update_range(RangeReading(t + 2_000_000, 3.0, float("nan"), 7.65, "dronecan")) is Verdict.INVALID


def test_bad_gps_baro_and_imu_values_are_rejected() -> None:
    f, t = hovering_filter()
    before = snapshot(f)
    assert f.update_gps(GpsFix(t + 1, 0.0, 0.0, float("nan"), 3, 10, None, None)) is Verdict.INVALID
    assert f.update_gps(GpsFix(t + 2, 0.0, 0.0, HOME_ALT_MSL_M, 2, 10, None, None)) is Verdict.NO_FIX
    assert f.update_baro(BaroReading(t + 3, float("nan"), 15.0)) is Verdict.INVALID
    assert f.update_baro(BaroReading(t + 4, 0.0, 15.0)) is Verdict.INVALID
    assert f.update_imu(ImuReading(t + 5, (0.0, float("nan"), -G), (0.0, 0.0, 0.0))) is Verdict.INVALID
    assert (
        f.update_attitude(AttitudeReading(t + 6, (float("nan"), 0.0, 0.0), (0.0, 0.0, 0.0)))
        is Verdict.INVALID
    )
    assert_same_state(f, before)


# ----------------------------------------------------------------------------- time
def test_time_stamps_going_backwards_are_refused_without_touching_the_state() -> None:
    f, t = hovering_filter()
    before = snapshot(f)
    old = t - 2 * NS
    assert f.update_range(rng_reading(old, 3.0)) is Verdict.OUT_OF_ORDER
    assert (
        f.update_gps(GpsFix(old, 0.0, 0.0, HOME_ALT_MSL_M + 3.0, 3, 10, None, None)) is Verdict.OUT_OF_ORDER
    )
    assert f.update_baro(BaroReading(old, 101_000.0, 15.0)) is Verdict.OUT_OF_ORDER
    assert f.update_imu(ImuReading(old, (0.0, 0.0, -G), (0.0, 0.0, 0.0))) is Verdict.OUT_OF_ORDER
    assert f.predict_to(old) is Verdict.OUT_OF_ORDER
    assert_same_state(f, before)
    assert f.state_t_ns == t
    assert f.count(Source.RANGE, Verdict.OUT_OF_ORDER) == 1
    assert sum(n for (_, v), n in f.counts().items() if v is Verdict.OUT_OF_ORDER) == 5
    # The filter goes on as if nothing happened.
    assert f.update_range(rng_reading(t + 1_000_000, 3.0)) is Verdict.ACCEPTED


def test_a_source_going_back_in_time_is_refused_even_within_the_lag_tolerance() -> None:
    f, t = hovering_filter()
    assert f.update_range(rng_reading(t + 50_000_000, 3.0)) is Verdict.ACCEPTED
    assert f.update_range(rng_reading(t + 40_000_000, 3.0)) is Verdict.OUT_OF_ORDER


def test_a_slightly_late_measurement_from_another_source_is_fused_at_the_state_time() -> None:
    f, t = hovering_filter()
    f.predict_to(t + 200_000_000)
    assert f.update_range(rng_reading(t + 100_000_000, 3.0)) is Verdict.ACCEPTED
    assert f.state_t_ns == t + 200_000_000


def test_a_large_forward_jump_is_predicted_with_a_capped_dt_and_marked_uncertain() -> None:
    f, t = hovering_filter()
    f.update_imu(
        ImuReading(t + 10_000_000, (0.0, 0.0, -G - 1.0), (0.0, 0.0, 0.0))
    )  # 1 m/s^2 up, then silence
    est0 = f.estimate(t + 10_000_000)
    est = f.estimate(t + 10_000_000 + 5 * NS)
    assert f.uncertain
    assert f.time_jumps == 1
    assert est.covariance[0][0] > est0.covariance[0][0] + 1.0  # the whole gap counts in P
    assert abs(est.height_m - est0.height_m) < 0.5  # a capped, held-acceleration-free extrapolation
    assert not est.healthy
    t2 = t + 10_000_000 + 5 * NS + 1_000_000
    f.update_attitude(AttitudeReading(t2, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    assert f.update_range(rng_reading(t2, 3.0)) is Verdict.ACCEPTED
    assert not f.uncertain


# ----------------------------------------------------------------------------- health
def test_health_is_false_before_initialisation() -> None:
    f = AltitudeFilter(AltitudeFilterParams(), HOME_ALT_MSL_M)
    assert not f.estimate(0).healthy
    f.update_attitude(AttitudeReading(1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    assert f.update_baro(BaroReading(2, 100_000.0, 15.0)) is Verdict.NOT_INITIALISED
    assert not f.estimate(3).healthy
    assert f.update_gps(GpsFix(4, 0.0, 0.0, HOME_ALT_MSL_M, 3, 10, None, None)) is Verdict.INITIALISED
    assert f.estimate(5).healthy


def test_health_goes_false_when_no_height_source_is_accepted_for_the_timeout() -> None:
    f, t = hovering_filter()
    assert f.estimate(t + NS // 2).healthy
    # IMU and attitude keep coming, but no height source does.
    for k in range(1, 200):
        tk = t + k * 10_000_000
        f.update_attitude(AttitudeReading(tk, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
        f.update_imu(ImuReading(tk, (0.0, 0.0, -G), (0.0, 0.0, 0.0)))
    assert not f.estimate(t + 2 * NS).healthy


def test_health_goes_false_when_the_height_covariance_passes_the_threshold() -> None:
    f = AltitudeFilter(AltitudeFilterParams(max_height_sigma_m=0.5), HOME_ALT_MSL_M)
    # GPS only: the height is as uncertain as the GPS bias (1 m), fresh or not.
    for k in range(20):
        f.update_gps(GpsFix(k * 100_000_000, 0.0, 0.0, HOME_ALT_MSL_M + 10.0, 3, 10, None, None))
    assert not f.estimate(19 * 100_000_000).healthy
    # The same fixes with the default threshold (2 m) are healthy.
    g = AltitudeFilter(AltitudeFilterParams(), HOME_ALT_MSL_M)
    for k in range(20):
        g.update_gps(GpsFix(k * 100_000_000, 0.0, 0.0, HOME_ALT_MSL_M + 10.0, 3, 10, None, None))
    assert g.estimate(19 * 100_000_000).healthy


# ----------------------------------------------------------------------------- determinism and reference
def test_the_same_inputs_give_identical_outputs() -> None:
    _, a = run(make_flight(seed=5, stuck_from_s=20.0))
    _, b = run(make_flight(seed=5, stuck_from_s=20.0))
    assert a == b


class ReferenceAltitudeKF:
    """The filter's equations written out in plain numpy, with the textbook covariance update P = (I-KH)P.

    It knows the flight only through the same readings and the same rules for starting, for capturing the
    baro reference, for the 5-sigma gate and for charging each IMU sample's measured scatter over the gap
    it stands for, and nothing of filterpy.
    """

    def __init__(self, p: AltitudeFilterParams) -> None:
        self.p = p
        self.x: FloatArray | None = None
        self.P = np.zeros((6, 6))
        self.t_ns: int | None = None
        self.accel: tuple[int, float] | None = None
        self.interval: float | None = None
        self.scatter: float | None = None
        self.att: tuple[int, float, float] | None = None
        self.p_ref: float | None = None

    def advance(self, t_ns: int) -> None:
        if self.t_ns is not None and t_ns > self.t_ns and self.x is not None:
            dt = (t_ns - self.t_ns) / NS
            p = self.p
            fresh = self.accel is not None and self.t_ns - self.accel[0] <= p.imu_timeout_s * NS
            a = self.accel[1] if fresh and self.accel is not None else 0.0
            sa = p.accel_sigma_imu_mps2 if fresh else p.accel_sigma_no_imu_mps2
            phi = math.exp(-dt / p.gps_bias_tau_s)
            F = np.eye(6)
            F[0, 1] = dt
            F[2, 2] = phi
            if fresh:
                F[0, 4] = F[0, 5] = -0.5 * dt * dt
                F[1, 4] = F[1, 5] = -dt
            self.x = F @ self.x + np.array([[0.5 * dt * dt], [dt], [0.0], [0.0], [0.0], [0.0]]) * a
            Q = np.diag(
                [
                    0.0,
                    0.0,
                    p.gps_bias_sigma_m**2 * (1 - phi * phi),
                    p.baro_offset_walk_m_per_sqrt_s**2 * dt,
                    p.accel_bias_walk_mps2_per_sqrt_s**2 * dt,
                    0.0,
                ]
            )
            Q[0:2, 0:2] = sa * sa * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
            self.P = F @ self.P @ F.T + Q
        if self.t_ns is None or t_ns > self.t_ns:
            self.t_ns = t_ns

    def update(self, z: float, H: FloatArray, R: float) -> bool:
        assert self.x is not None
        y = z - (H @ self.x).item()
        S = (H @ self.P @ H).item() + R
        if y * y > self.p.gate_sigma**2 * S:
            return False
        K = (self.P @ H / S).reshape(6, 1)
        self.x = self.x + K * y
        self.P = (np.eye(6) - K @ H.reshape(1, 6)) @ self.P
        return True

    def step(self, event: Event) -> Verdict | None:
        t_ns, kind, item = event
        p = self.p
        if kind == ATT and isinstance(item, AttitudeReading):
            self.att = (t_ns, item.euler_rad[0], item.euler_rad[1])
            return Verdict.STORED
        if kind == TICK:
            self.advance(t_ns)
            return None
        if kind == IMU and isinstance(item, ImuReading):
            assert self.att is not None
            self.advance(t_ns)
            a = vertical_accel_up_mps2(item.accel_body_mps2, self.att[1], self.att[2])
            if self.accel is not None:
                gap = (t_ns - self.accel[0]) / NS
                w = 1.0 - math.exp(-gap / p.imu_scatter_tau_s)
                half_sq = 0.5 * (a - self.accel[1]) ** 2
                self.interval = gap if self.interval is None else self.interval + w * (gap - self.interval)
                self.scatter = (
                    half_sq if self.scatter is None else self.scatter + w * (half_sq - self.scatter)
                )
            self.accel = (t_ns, a)
            if self.x is not None:
                # the new sample's own error: a snapshot, so all of the scatter is aliased
                self.x[5, 0] = 0.0
                self.P[5, :] = 0.0
                self.P[:, 5] = 0.0
                self.P[5, 5] = self.scatter if self.scatter is not None else 0.0
            return Verdict.STORED
        if kind == GPS and isinstance(item, GpsFix):
            self.advance(t_ns)
            z = item.alt_msl_m - HOME_ALT_MSL_M
            R = p.gps_sigma_m**2
            if self.x is None:
                sb2 = p.gps_bias_sigma_m**2
                self.x = np.array([[z], [0.0], [0.0], [0.0], [0.0], [0.0]])
                self.P = np.diag(
                    [R + sb2, p.init_climb_sigma_mps**2, sb2, 1.0, p.accel_bias_sigma_mps2**2, 0.0]
                )
                self.P[0, 2] = self.P[2, 0] = -sb2
                return Verdict.INITIALISED
            return (
                Verdict.ACCEPTED
                if self.update(z, np.array([1.0, 0.0, 1.0, 0.0, 0.0, 0.0]), R)
                else Verdict.GATE
            )
        if kind == BARO and isinstance(item, BaroReading):
            self.advance(t_ns)
            assert self.x is not None
            R = p.baro_sigma_m**2
            if self.p_ref is None:
                # b_baro = 0 - h: var P_hh + R, cov(b_baro, x_i) = -P_hi
                self.p_ref = item.pressure_pa
                self.x[3, 0] = -self.x[0, 0]
                row = -self.P[0].copy()
                row[3] = self.P[0, 0] + R
                self.P[3, :] = row
                self.P[:, 3] = row
                return Verdict.INITIALISED
            z = isa_altitude_m(item.pressure_pa) - isa_altitude_m(self.p_ref)
            return (
                Verdict.ACCEPTED
                if self.update(z, np.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0]), R)
                else Verdict.GATE
            )
        assert isinstance(item, RangeReading)
        d = item.distance_m
        if d is None:
            return Verdict.INVALID
        if not item.min_m + p.range_margin_m <= d <= item.max_m - p.range_margin_m:
            return Verdict.OUT_OF_RANGE
        self.advance(t_ns)
        assert self.att is not None
        z = d * math.cos(self.att[1]) * math.cos(self.att[2])
        ok = self.update(z, np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]), p.range_sigma_m**2)
        return Verdict.ACCEPTED if ok else Verdict.GATE


@pytest.mark.parametrize("with_imu", [True, False])
def test_the_filterpy_filter_matches_a_plain_numpy_implementation_of_the_same_equations(
    with_imu: bool,
) -> None:
    flight = make_flight(seed=11, with_imu=with_imu)
    params = AltitudeFilterParams()
    f = AltitudeFilter(params, HOME_ALT_MSL_M)
    ref = ReferenceAltitudeKF(params)
    compared = 0
    for event in flight.events:
        got = feed(f, event)
        want = ref.step(event)
        if want is not None:
            assert got is want, f"verdicts differ at {event}"
        if ref.x is not None:
            x, P = snapshot(f)
            np.testing.assert_allclose(x, ref.x[:, 0], rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(P, ref.P, rtol=1e-7, atol=1e-12)
            compared += 1
    assert compared > 2500
    assert f.count(Source.RANGE, Verdict.ACCEPTED) > 150
    assert not f.event_counts  # no distrust, reset or re-anchor: the reference knows none of them


# ----------------------------------------------------------------------------- helpers and parameters
def test_isa_altitude_is_zero_at_standard_pressure_and_round_trips() -> None:
    assert isa_altitude_m(101_325.0) == pytest.approx(0.0, abs=1e-9)
    for h in (0.0, 285.2, 1000.0, 3000.0):
        assert isa_altitude_m(isa_pressure_pa(h)) == pytest.approx(h, abs=1e-6)
    # About 12 Pa per metre near sea level.
    assert isa_pressure_pa(0.0) - isa_pressure_pa(1.0) == pytest.approx(12.0, abs=0.2)


@pytest.mark.parametrize("roll, pitch", [(0.0, 0.0), (0.3, 0.0), (0.0, -0.4), (0.5, 0.6)])
def test_vertical_acceleration_at_rest_is_zero_whatever_the_attitude(roll: float, pitch: float) -> None:
    assert vertical_accel_up_mps2(body_specific_force(0.0, roll, pitch), roll, pitch) == pytest.approx(
        0.0, abs=1e-12
    )
    assert vertical_accel_up_mps2(body_specific_force(1.5, roll, pitch), roll, pitch) == pytest.approx(1.5)


@pytest.mark.parametrize(
    "field, value",
    [
        ("gate_sigma", 0.0),
        ("range_sigma_m", -0.01),
        ("height_timeout_s", float("nan")),
        ("range_max_tilt_rad", 2.0),
    ],
)
def test_bad_parameters_are_refused_with_their_name_and_value(field: str, value: float) -> None:
    changes: dict[str, Any] = {field: value}
    with pytest.raises(EstimationError, match=field):
        replace(AltitudeFilterParams(), **changes)


def test_a_non_finite_home_altitude_is_refused() -> None:
    with pytest.raises(EstimationError, match="home_alt_msl_m"):
        AltitudeFilter(AltitudeFilterParams(), float("nan"))


def iter_verdicts(f: AltitudeFilter) -> Iterator[tuple[Source, Verdict, int]]:
    for (s, v), n in sorted(f.counts().items(), key=lambda kv: (kv[0][0].value, kv[0][1].value)):
        yield s, v, n


def test_every_input_of_a_flight_is_accounted_for_in_the_counters() -> None:
    flight = make_flight(seed=1)
    f, _ = run(flight)
    inputs = sum(1 for _, kind, _ in flight.events)
    assert sum(n for _, _, n in iter_verdicts(f)) == inputs


def late_ranges(flight: Flight, latency_s: float, *, stamped_at_sample: bool) -> Flight:
    """The ultrasonic's readings arrive latency_s after they were sampled, stamped with either."""
    lag = round(latency_s * NS)
    events: list[Event] = []
    for t_ns, kind, item in flight.events:
        if kind == RNG and isinstance(item, RangeReading):
            stamp = t_ns if stamped_at_sample else t_ns + lag
            events.append((t_ns + lag, kind, replace(item, t_ns=stamp)))
        else:
            events.append((t_ns, kind, item))
    events.sort(key=lambda e: (e[0], e[1]))
    return Flight(events, flight.gps_bias_m)


def test_a_range_stamped_with_its_sample_time_does_not_make_the_climb_lag() -> None:
    """80 ms old ranges (the MB1242 profile's latency) fused as if now put the height behind the climb by
    about climb * 80 ms; stamped with their sample time they are fused as the height they were."""

    def climbing(h: float, est: AltitudeEstimate) -> bool:
        return 0.5 < h < 2.5 and est.range_used and 2.0 * NS <= est.t_ns < 6.0 * NS

    flight = make_flight(seed=4)
    on_time = float(np.mean(errors_where(run(flight)[1], climbing)))
    lagging = float(
        np.mean(errors_where(run(late_ranges(flight, 0.08, stamped_at_sample=False))[1], climbing))
    )
    late = late_ranges(flight, 0.08, stamped_at_sample=True)
    compensated = float(np.mean(errors_where(run(late)[1], climbing)))
    # The climb peaks at 3 m * pi / 8 s = 1.18 m/s: 80 ms of it is 9 cm.
    assert lagging < on_time - 0.03
    assert abs(compensated - on_time) < 0.01


def test_the_kept_transition_matrices_give_the_estimates_of_matrices_built_for_every_predict(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # AltitudeFilter keeps (F, Q, B) per predict interval; a filter that builds them afresh for every
    # predict (its store emptied before each) must give the same estimates, bit for bit.
    flight = make_flight(4, end_s=8.0)
    kept, kept_estimates = run(flight)
    fresh = AltitudeFilter(AltitudeFilterParams(), HOME_ALT_MSL_M)
    build = fresh._transition

    def built_afresh(dt: float, imu: bool) -> tuple[Any, Any, Any]:
        fresh._transitions.clear()
        return build(dt, imu)

    monkeypatch.setattr(fresh, "_transition", built_afresh)
    fresh_estimates = [out for e in flight.events if isinstance(out := feed(fresh, e), AltitudeEstimate)]
    assert kept_estimates == fresh_estimates and len(kept_estimates) > 300
    assert np.array_equal(kept._kf.x, fresh._kf.x) and np.array_equal(kept._kf.P, fresh._kf.P)
    assert 1 <= len(kept._transitions) <= 64
    for F, Q, B in kept._transitions.values():
        assert not (F.flags.writeable or Q.flags.writeable or B.flags.writeable)
    # Irregular intervals never grow the store past its bound.
    for k in range(500):
        kept._transition(0.001 + 1e-6 * k, k % 2 == 0)
    assert len(kept._transitions) <= 64
