"""Horizontal filter tests on seeded synthetic flights: hover accuracy, GPS glitches, time, health."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from edge.core.estimation import (
    EstimationError,
    GeodeticOrigin,
    HorizontalFilter,
    HorizontalFilterParams,
    Source,
    Verdict,
    fix_to_ne,
    geodetic_to_ned,
)
from edge.core.types import AutopilotPosition, GpsFix, HorizontalEstimate

NS = 1_000_000_000
FloatArray = npt.NDArray[np.float64]
FIX_SIGMA_M = 0.117
VEL_SIGMA_MPS = 0.02

Truth = Callable[[float], tuple[tuple[float, float], tuple[float, float]]]


def hover_truth(t: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """Hovering at (8, 8) with a few centimetres of wander, as a position-held multicopter does."""
    n = 8.0 + 0.05 * math.sin(0.4 * t) + 0.02 * math.sin(1.3 * t)
    e = 8.0 + 0.04 * math.cos(0.3 * t) + 0.02 * math.sin(0.9 * t + 1.0)
    vn = 0.05 * 0.4 * math.cos(0.4 * t) + 0.02 * 1.3 * math.cos(1.3 * t)
    ve = -0.04 * 0.3 * math.sin(0.3 * t) + 0.02 * 0.9 * math.cos(0.9 * t + 1.0)
    return (n, e), (vn, ve)


def circle_truth(t: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """A 10 m circle at 1.5 m/s (0.225 m/s^2 centripetal)."""
    w = 1.5 / 10.0
    return (10.0 * math.cos(w * t), 10.0 * math.sin(w * t)), (-1.5 * math.sin(w * t), 1.5 * math.cos(w * t))


FIX, VEL, TICK = range(3)
Event = tuple[int, int, object]


def make_events(
    truth: Truth,
    seed: int,
    duration_s: float,
    *,
    glitch: tuple[float, float, float] | None = None,  # (start_s, end_s, north jump m)
    fixes: bool = True,
) -> list[Event]:
    rng = np.random.default_rng(seed)
    events: list[Event] = []
    for k in range(round(duration_s * 10) + 1):
        t_ns = k * 100_000_000 + 2_000_000
        (n, e), _ = truth(t_ns / NS)
        if glitch is not None and glitch[0] * NS <= t_ns < glitch[1] * NS:
            n += glitch[2]
        pos = (n + rng.normal(0, FIX_SIGMA_M), e + rng.normal(0, FIX_SIGMA_M))
        if fixes:
            events.append((t_ns, FIX, (GpsFix(t_ns, 0.0, 0.0, 300.0, 3, 14, None, None), pos)))
    for k in range(round(duration_s * 10) + 1):
        t_ns = k * 100_000_000 + 7_000_000
        _, (vn, ve) = truth(t_ns / NS)
        vel = (vn + rng.normal(0, VEL_SIGMA_MPS), ve + rng.normal(0, VEL_SIGMA_MPS), 0.0)
        events.append((t_ns, VEL, AutopilotPosition(t_ns, (0.0, 0.0, -3.0), vel)))
    for k in range(round(duration_s * 50) + 1):
        events.append((k * 20_000_000, TICK, k * 20_000_000))
    events.sort(key=lambda ev: (ev[0], ev[1]))
    return events


def feed(f: HorizontalFilter, event: Event) -> Verdict | HorizontalEstimate:
    _, kind, item = event
    if kind == FIX:
        assert isinstance(item, tuple)
        return f.update_fix(item[0], item[1])
    if kind == VEL:
        assert isinstance(item, AutopilotPosition)
        return f.update_velocity(item)
    assert isinstance(item, int)
    return f.estimate(item)


# The synthetic velocity here is truth + white 0.02 m/s noise at 10 Hz, so the filter is told exactly
# that (the defaults are tuned for the bench autopilot's correlated velocity error at 50 Hz).
SYNTHETIC = HorizontalFilterParams(vel_sigma_mps=0.02, accel_sigma_mps2=1.0)


def run(
    events: list[Event], params: HorizontalFilterParams | None = None
) -> tuple[HorizontalFilter, list[HorizontalEstimate]]:
    f = HorizontalFilter(params or SYNTHETIC)
    return f, [out for ev in events if isinstance(out := feed(f, ev), HorizontalEstimate)]


def position_error_m(est: HorizontalEstimate, truth: Truth) -> float:
    (n, e), _ = truth(est.t_ns / NS)
    return math.hypot(est.pos_ne_m[0] - n, est.pos_ne_m[1] - e)


def raw_fix_errors(events: list[Event], truth: Truth, after_s: float) -> FloatArray:
    errs = []
    for t_ns, kind, item in events:
        if kind == FIX and t_ns >= after_s * NS and isinstance(item, tuple):
            (n, e), _ = truth(t_ns / NS)
            errs.append(math.hypot(item[1][0] - n, item[1][1] - e))
    return np.array(errs)


def rms(a: FloatArray) -> float:
    return float(np.sqrt(np.mean(a * a)))


def hover_accuracy_ratio(seed: int) -> float:
    """rms error of one raw fix over rms error of the fused hover estimate (both horizontal, 2D)."""
    events = make_events(hover_truth, seed, 60.0)
    _, estimates = run(events)
    fused = np.array([position_error_m(e, hover_truth) for e in estimates if e.t_ns >= 5 * NS])
    return rms(raw_fix_errors(events, hover_truth, 5.0)) / rms(fused)


# ----------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_hovering_estimate_is_several_times_better_than_one_raw_fix(seed: int) -> None:
    # Measured with the defaults, seeds 1-5: 7.0x to 9.1x (raw fix 0.164-0.170 m rms 2D, fused 0.018-0.024 m).
    assert hover_accuracy_ratio(seed) > 4.0


def test_the_hover_estimate_is_healthy_and_its_covariance_matches_its_error() -> None:
    events = make_events(hover_truth, 4, 60.0)
    _, estimates = run(events)
    late = [e for e in estimates if e.t_ns >= 5 * NS]
    assert all(e.healthy for e in late)
    err_n = np.array([e.pos_ne_m[0] - hover_truth(e.t_ns / NS)[0][0] for e in late])
    sigma_n = float(np.sqrt(np.mean([e.covariance[0] for e in late])))
    # A consistent filter: the claimed sigma and the real error agree within a factor of two.
    assert 0.5 < rms(err_n) / sigma_n < 2.0


def test_a_moving_vehicle_is_tracked_with_the_velocity_fused() -> None:
    events = make_events(circle_truth, 5, 60.0)
    _, estimates = run(events)
    fused = np.array([position_error_m(e, circle_truth) for e in estimates if e.t_ns >= 5 * NS])
    assert rms(fused) < 0.05
    vel_err = [
        math.hypot(
            e.vel_ne_mps[0] - circle_truth(e.t_ns / NS)[1][0],
            e.vel_ne_mps[1] - circle_truth(e.t_ns / NS)[1][1],
        )
        for e in estimates
        if e.t_ns >= 5 * NS
    ]
    assert rms(np.array(vel_err)) < 0.05


# ----------------------------------------------------------------------------- glitches
def test_a_5_m_gps_jump_is_rejected() -> None:
    events = make_events(hover_truth, 6, 30.0, glitch=(10.0, 10.5, 5.0))
    f, estimates = run(events)
    assert f.count(Source.GPS, Verdict.GATE) == 5
    assert f.resets == 0
    assert max(position_error_m(e, hover_truth) for e in estimates if e.t_ns >= 5 * NS) < 0.12


def test_a_persisting_5_m_jump_is_followed_after_k_rejections() -> None:
    events = make_events(hover_truth, 7, 30.0, glitch=(10.0, 31.0, 5.0))
    f, estimates = run(events)
    k = HorizontalFilterParams().reset_after_rejections
    assert f.count(Source.GPS, Verdict.GATE) == k - 1
    assert f.count(Source.GPS, Verdict.REANCHORED) == 1
    shifted: Truth = lambda t: ((hover_truth(t)[0][0] + 5.0, hover_truth(t)[0][1]), hover_truth(t)[1])  # noqa: E731
    # Before the reset the glitch is ignored; from one second after it the new position is followed.
    before = [e for e in estimates if 5 * NS <= e.t_ns < 10 * NS + (k - 1) * 100_000_000 + 2_000_000]
    assert max(position_error_m(e, hover_truth) for e in before) < 0.12
    settled = [e for e in estimates if e.t_ns >= 12 * NS]
    assert max(position_error_m(e, shifted) for e in settled) < 0.3
    assert rms(np.array([position_error_m(e, shifted) for e in settled if e.t_ns >= 15 * NS])) < 0.05
    assert all(e.healthy for e in settled)


def test_a_glitch_on_one_axis_of_many_sigma_but_small_in_metres_is_still_rejected() -> None:
    f, _ = run(make_events(hover_truth, 8, 10.0))
    t = f.state_t_ns
    assert t is not None
    est = f.estimate(t)
    fix = GpsFix(t + 1, 0.0, 0.0, 300.0, 3, 14, None, None)
    assert f.update_fix(fix, (est.pos_ne_m[0] + 1.0, est.pos_ne_m[1])) is Verdict.GATE


# ----------------------------------------------------------------------------- bad inputs and time
def hovering_filter() -> tuple[HorizontalFilter, int]:
    events = make_events(hover_truth, 9, 10.0)
    f, _ = run(events)
    return f, events[-1][0]


def assert_same_estimate(f: HorizontalFilter, before: HorizontalEstimate) -> None:
    assert f.estimate(before.t_ns) == before


def test_time_stamps_going_backwards_are_refused_without_touching_the_state() -> None:
    f, t = hovering_filter()
    before = f.estimate(t)
    old = t - 2 * NS
    fix = GpsFix(old, 0.0, 0.0, 300.0, 3, 14, None, None)
    assert f.update_fix(fix, (8.0, 8.0)) is Verdict.OUT_OF_ORDER
    assert f.update_velocity(AutopilotPosition(old, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0))) is Verdict.OUT_OF_ORDER
    assert f.predict_to(old) is Verdict.OUT_OF_ORDER
    assert f.count(Source.GPS, Verdict.OUT_OF_ORDER) == 1
    assert_same_estimate(f, before)


def test_nan_fixes_bad_fix_types_and_implausible_velocities_are_rejected() -> None:
    f, t = hovering_filter()
    before = f.estimate(t)
    assert f.update_fix(GpsFix(t, 0.0, 0.0, 300.0, 3, 14, None, None), (float("nan"), 8.0)) is Verdict.INVALID
    assert f.update_fix(GpsFix(t, 0.0, 0.0, 300.0, 2, 5, None, None), (8.0, 8.0)) is Verdict.NO_FIX
    assert (
        f.update_velocity(AutopilotPosition(t, (0.0, 0.0, 0.0), (float("inf"), 0.0, 0.0))) is Verdict.INVALID
    )
    assert f.update_velocity(AutopilotPosition(t, (0.0, 0.0, 0.0), (100.0, 0.0, 0.0))) is Verdict.INVALID
    nan_fix = GpsFix(t, float("nan"), 0.0, 300.0, 3, 14, None, None)
    assert f.update_gps(nan_fix, GeodeticOrigin(44.7258, -93.0759, 285.2)) is Verdict.INVALID
    assert_same_estimate(f, before)


def test_a_large_forward_jump_is_predicted_with_a_capped_dt_and_marked_uncertain() -> None:
    f, t = hovering_filter()
    f.update_velocity(AutopilotPosition(t + 1, (0.0, 0.0, 0.0), (2.0, 0.0, 0.0)))
    before = f.estimate(t + 1)
    after = f.estimate(t + 1 + 10 * NS)
    assert f.uncertain and f.time_jumps == 1
    # 10 s at 2 m/s would be 20 m; the capped predict moves 0.5 s worth, and P owns the whole gap.
    assert abs(after.pos_ne_m[0] - before.pos_ne_m[0]) < 1.5
    assert after.covariance[0] > 100.0 * before.covariance[0]
    assert not after.healthy


def test_the_velocity_before_the_first_fix_starts_the_filter_moving() -> None:
    f = HorizontalFilter(HorizontalFilterParams())
    assert f.update_velocity(AutopilotPosition(0, (0.0, 0.0, 0.0), (1.0, -0.5, 0.0))) is Verdict.STORED
    assert f.update_fix(GpsFix(1000, 0.0, 0.0, 300.0, 3, 14, None, None), (2.0, 3.0)) is Verdict.INITIALISED
    est = f.estimate(1000)
    assert est.vel_ne_mps == (1.0, -0.5)
    assert est.pos_ne_m == (2.0, 3.0)


# ----------------------------------------------------------------------------- health and determinism
def test_health_is_false_before_the_first_fix_and_after_fixes_stop() -> None:
    f = HorizontalFilter(HorizontalFilterParams())
    assert not f.estimate(0).healthy
    events = make_events(hover_truth, 10, 10.0, fixes=True)
    for ev in events:
        feed(f, ev)
    assert f.estimate(10 * NS).healthy
    # Velocities keep coming but no fix does.
    for k in range(1, 21):
        f.update_velocity(AutopilotPosition(10 * NS + k * 100_000_000, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    assert not f.estimate(12 * NS).healthy


def test_health_goes_false_when_the_position_covariance_passes_the_threshold() -> None:
    f = HorizontalFilter(HorizontalFilterParams(max_pos_sigma_m=0.05))
    f.update_fix(GpsFix(0, 0.0, 0.0, 300.0, 3, 14, 0.5, None), (0.0, 0.0))
    assert not f.estimate(1000).healthy


def test_a_reported_eph_sets_the_fix_noise_above_its_floor() -> None:
    f = HorizontalFilter(HorizontalFilterParams())
    f.update_fix(GpsFix(0, 0.0, 0.0, 300.0, 3, 14, 0.5, None), (0.0, 0.0))
    assert f.estimate(0).covariance[0] == pytest.approx(0.25)
    g = HorizontalFilter(HorizontalFilterParams())
    g.update_fix(GpsFix(0, 0.0, 0.0, 300.0, 3, 14, 0.001, None), (0.0, 0.0))
    assert g.estimate(0).covariance[0] == pytest.approx(0.02**2)


def test_the_same_inputs_give_identical_outputs() -> None:
    events = make_events(circle_truth, 11, 20.0, glitch=(5.0, 7.0, 5.0))
    assert run(events)[1] == run(events)[1]


# ----------------------------------------------------------------------------- geodetic helper and parameters
def test_a_fix_at_the_origin_is_at_zero_and_a_thousandth_of_a_degree_north_is_111_m() -> None:
    origin = GeodeticOrigin(44.725801, -93.075866, 285.2111)
    assert fix_to_ne(GpsFix(0, 44.725801, -93.075866, 285.2111, 3, 10, None, None), origin) == pytest.approx(
        (0.0, 0.0), abs=1e-6
    )
    n, e, d = geodetic_to_ned(44.726801, -93.075866, 285.2111, origin)
    assert n == pytest.approx(111.1, abs=0.3)
    assert e == pytest.approx(0.0, abs=1e-3)
    assert d == pytest.approx(0.0, abs=1e-3)
    _, e_east, _ = geodetic_to_ned(44.725801, -93.074866, 285.2111, origin)
    assert e_east == pytest.approx(111.3 * math.cos(math.radians(44.7258)), abs=0.3)


def test_update_gps_converts_with_the_origin() -> None:
    origin = GeodeticOrigin(44.725801, -93.075866, 285.2111)
    f = HorizontalFilter(HorizontalFilterParams())
    assert (
        f.update_gps(GpsFix(0, 44.725901, -93.075866, 285.2, 3, 10, None, None), origin)
        is Verdict.INITIALISED
    )
    assert f.estimate(0).pos_ne_m[0] == pytest.approx(11.11, abs=0.05)


@pytest.mark.parametrize("lat, lon", [(91.0, 0.0), (0.0, 181.0), (float("nan"), 0.0)])
def test_a_bad_origin_is_refused_with_its_value(lat: float, lon: float) -> None:
    with pytest.raises(EstimationError, match="GeodeticOrigin"):
        GeodeticOrigin(lat, lon, 0.0)


@pytest.mark.parametrize(
    "field, value", [("gate_sigma", 0.0), ("fix_sigma_m", -1.0), ("max_lag_s", float("inf"))]
)
def test_bad_parameters_are_refused_with_their_name_and_value(field: str, value: float) -> None:
    changes: dict[str, Any] = {field: value}
    with pytest.raises(EstimationError, match=field):
        replace(HorizontalFilterParams(), **changes)


def straight_truth(t: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """North at 2 m/s (swarm_crossing's speed)."""
    return (2.0 * t, 0.0), (2.0, 0.0)


def late_fix_events(seed: int, latency_s: float, *, stamped_at_sample: bool) -> list[Event]:
    """Fixes sampled at t that arrive latency_s later, stamped with their sample time or their arrival."""
    events: list[Event] = []
    for t_ns, kind, item in make_events(straight_truth, seed, 30.0):
        if kind == FIX:
            assert isinstance(item, tuple)
            arrival = t_ns + round(latency_s * NS)
            stamp = t_ns if stamped_at_sample else arrival
            events.append((arrival, kind, (replace(item[0], t_ns=stamp), item[1])))
        else:
            events.append((t_ns, kind, item))
    events.sort(key=lambda ev: (ev[0], ev[1]))
    return events


@pytest.mark.parametrize("seed", [1, 2])
def test_a_fix_stamped_with_its_sample_time_is_fused_as_the_position_it_was(seed: int) -> None:
    """A 50 ms old fix fused as if it were now puts the estimate behind a vehicle at 2 m/s; stamped with
    its sample time (the endpoint's TIMESYNC-mapped time_usec) the filter moves it on by v tau."""

    def along_track_bias(events: list[Event]) -> float:
        _, estimates = run(events)
        return float(np.mean([e.pos_ne_m[0] - 2.0 * e.t_ns / NS for e in estimates if e.t_ns >= 5 * NS]))

    on_time = along_track_bias(late_fix_events(seed, 0.0, stamped_at_sample=True))  # the noise's own
    lagging = along_track_bias(late_fix_events(seed, 0.05, stamped_at_sample=False))
    compensated = along_track_bias(late_fix_events(seed, 0.05, stamped_at_sample=True))
    assert lagging < on_time - 0.08  # behind by about 2 m/s * 50 ms = 0.10 m (the velocity is pinned)
    assert abs(compensated - on_time) < 0.002


def test_the_kept_transition_matrices_give_the_estimates_of_matrices_built_for_every_predict(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # HorizontalFilter keeps (F, Q) per predict interval: the same estimates as building them every time.
    events = make_events(circle_truth, 5, 8.0)
    kept, kept_estimates = run(events)
    fresh = HorizontalFilter(SYNTHETIC)
    build = fresh._transition

    def built_afresh(dt: float) -> tuple[Any, Any]:
        fresh._transitions.clear()
        return build(dt)

    monkeypatch.setattr(fresh, "_transition", built_afresh)
    fresh_estimates = [out for ev in events if isinstance(out := feed(fresh, ev), HorizontalEstimate)]
    assert kept_estimates == fresh_estimates and len(kept_estimates) > 300
    assert np.array_equal(kept._kf.x, fresh._kf.x) and np.array_equal(kept._kf.P, fresh._kf.P)
    assert 1 <= len(kept._transitions) <= 64
    for k in range(500):
        kept._transition(0.001 + 1e-6 * k)
    assert len(kept._transitions) <= 64
