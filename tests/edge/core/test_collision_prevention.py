"""Collision prevention (`[safety] collision_prevention_m`, PX4's CP_DIST): the commanded velocity towards
a ranger return is slowed so the vehicle stops short of it, whatever the mission (on the JSBSim bench the
navigation policy flew run 53 of 100 into the pole beside its goal at 1.3 m/s)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from edge.core.safety import SafetyLayer, SafetyParams, SafetyView, scan_obstacles
from edge.core.separation import brake_for_obstacles
from edge.core.types import ObstacleScan, Setpoint
from edge.service.config import ConfigError, parse_config
from tests.edge.service.configs import MINIMAL

NS = 1_000_000_000
T_NS = 50 * NS
ON = SafetyParams(collision_prevention_m=0.5)  # gain 1 per second, the default
NINE = tuple(math.radians(a) for a in (-90, -67.5, -45, -22.5, 0, 22.5, 45, 67.5, 180))


def scan(hits: dict[float, float], t_ns: int = T_NS) -> ObstacleScan:
    """Nine rangers round the nose (degrees clockwise from forward -> distance); the others see nothing."""
    distances = tuple(hits.get(round(math.degrees(a), 1)) for a in NINE)
    return ObstacleScan(t_ns, NINE, distances, 8.0)


def view(obstacles: tuple[tuple[float, float, float], ...]) -> SafetyView:
    return SafetyView(T_NS, True, (0.0, 0.0), 3.0, True, True, None, 0.0, (), obstacles)


def vel(layer: SafetyLayer, obstacles: tuple[tuple[float, float, float], ...], want: tuple[float, ...]):
    d = layer.apply(view(obstacles), Setpoint(T_NS, (want[0], want[1], want[2])))
    assert d.setpoint is not None and d.setpoint.vel_ned_mps is not None
    return d.setpoint.vel_ned_mps, d.reason


def stop(room_m: float) -> float:
    """The speed allowed towards a return with room_m left beyond the stop distance."""
    return 1.0 * max(room_m, 0.0)


def test_flying_at_a_pole_ahead_is_slowed_to_gain_times_the_room_left() -> None:
    ahead = scan_obstacles(scan({0.0: 1.4}), 0.0, T_NS)  # facing north, a pole 1.4 m ahead
    v, reason = vel(SafetyLayer(ON), ahead, (2.0, 0.0, 0.3))
    assert v[0] == pytest.approx(stop(1.4 - 0.5))
    assert v[0] < 1.5
    assert v[1] == pytest.approx(0.0, abs=1e-9) and v[2] == 0.3  # the climb is kept
    assert reason == "collision prevention: obstacle 1.4 m"
    inside = scan_obstacles(scan({0.0: 0.4}), 0.0, T_NS)
    v, _ = vel(SafetyLayer(ON), inside, (2.0, 0.0, 0.0))
    assert v[0] == pytest.approx(0.0, abs=1e-9)  # within the stop distance: nothing more towards it


def test_along_or_away_from_an_obstacle_is_free_and_an_oblique_course_keeps_its_tangential_part() -> None:
    left = scan_obstacles(scan({-90.0: 0.7}), 0.0, T_NS)  # a wall 0.7 m to the west
    assert vel(SafetyLayer(ON), left, (2.0, 0.0, 0.0)) == ((2.0, 0.0, 0.0), "")  # along it
    assert vel(SafetyLayer(ON), left, (0.0, 1.5, 0.0)) == ((0.0, 1.5, 0.0), "")  # away from it
    v, _ = vel(SafetyLayer(ON), left, (1.5, -1.5, 0.0))  # north-west, into it
    assert v[1] == pytest.approx(-stop(0.7 - 0.5))  # towards it: what stops within 0.2 m
    assert v[0] == pytest.approx(1.5)  # the nearest velocity keeps the northward part


def test_several_returns_are_all_kept_by_the_one_answer() -> None:
    """A corner: a return ahead and one 45 degrees right; the answer meets both rows exactly."""
    corner = scan_obstacles(scan({0.0: 1.0, 45.0: 0.9}), 0.0, T_NS)
    out = brake_for_obstacles((2.0, 2.0, 0.0), corner, 0.5, 1.0)
    assert out.changed and out.binding_m in (1.0, 0.9)
    for nn, ne, d in corner:
        toward = nn * out.filtered_ned_mps[0] + ne * out.filtered_ned_mps[1]
        assert toward <= stop(d - 0.5) + 1e-9


def test_off_by_default_and_stale_or_missing_scans_do_not_brake() -> None:
    ahead = scan_obstacles(scan({0.0: 1.0}), 0.0, T_NS)
    assert vel(SafetyLayer(SafetyParams()), ahead, (2.0, 0.0, 0.0)) == ((2.0, 0.0, 0.0), "")
    stale = scan_obstacles(scan({0.0: 1.0}, t_ns=T_NS - NS), 0.0, T_NS)  # a second old: not a return
    assert stale == ()
    assert vel(SafetyLayer(ON), stale, (2.0, 0.0, 0.0)) == ((2.0, 0.0, 0.0), "")
    dropped = scan_obstacles(scan({}), 0.0, T_NS)  # every ranger out of reach or dropped
    assert vel(SafetyLayer(ON), dropped, (2.0, 0.0, 0.0)) == ((2.0, 0.0, 0.0), "")


def test_non_finite_returns_are_skipped_and_never_raise() -> None:
    junk = ((math.nan, 0.0, 1.0), (1.0, 0.0, math.inf), (0.0, 0.0, 0.5), (1.0, 0.0, 1.5))
    out = brake_for_obstacles((2.0, 0.0, 0.0), junk, 0.5, 1.0)
    assert out.filtered_ned_mps[0] == pytest.approx(stop(1.0))  # only the finite return 1.5 m ahead counts
    assert out.binding_m == 1.5


def test_the_separation_filter_then_adds_nothing_towards_the_obstacle() -> None:
    """Collision prevention runs first; the peer filter's walls rows (max(n . u_des, ...)) take its answer
    as the desired velocity, so a peer cannot undo the brake."""
    ahead = scan_obstacles(scan({0.0: 1.0}), 0.0, T_NS)
    layer = SafetyLayer(replace(ON, separation_keep_right=0.0))
    v, reason = vel(layer, ahead, (2.0, 0.0, 0.0))
    assert v[0] == pytest.approx(stop(0.5))
    assert reason.startswith("collision prevention")


def test_the_keys_reach_the_core_and_bad_values_are_named() -> None:
    cfg = parse_config(
        MINIMAL + "\n[safety]\ncollision_prevention_m = 0.8\ncollision_prevention_gain_per_s = 1.5\n"
    )
    p = cfg.core_config().safety
    assert (p.collision_prevention_m, p.collision_prevention_gain_per_s) == (0.8, 1.5)
    assert parse_config(MINIMAL).core_config().safety.collision_prevention_m == 0.0
    for line, key in (
        ("collision_prevention_m = -1.0", "collision_prevention_m"),
        ("collision_prevention_m = nan", "collision_prevention_m"),
        ('collision_prevention_m = "near"', "collision_prevention_m"),
        ("collision_prevention_gain_per_s = 0.0", "collision_prevention_gain_per_s"),
        ("collision_prevention_gain_per_s = inf", "collision_prevention_gain_per_s"),
    ):
        with pytest.raises(ConfigError, match=key):
            parse_config(MINIMAL + f"\n[safety]\n{line}\n")
