"""The safety layer clips what the mission asks for, holds on a bad horizontal estimate, lands on worse."""

from __future__ import annotations

import math

import pytest

from edge.core.safety import SafetyLayer, SafetyParams, SafetyView
from edge.core.types import CommandKind, Setpoint

S = 1_000_000_000


def view(t: int = 0, **kw: object) -> SafetyView:
    base = dict(
        t_ns=t, flying=True, pos_ne_m=(0.0, 0.0), height_m=3.0, altitude_healthy=True, horizontal_healthy=True
    )
    base.update(kw)
    return SafetyView(**base)  # type: ignore[arg-type]


def test_speed_and_climb_limits_clip_a_setpoint_keeping_its_direction():
    s = SafetyLayer(SafetyParams(max_speed_mps=2.0, max_climb_mps=1.0, max_descent_mps=0.5))
    d = s.apply(view(), Setpoint(0, (3.0, 4.0, -3.0)))
    vn, ve, vd = d.setpoint.vel_ned_mps  # type: ignore[union-attr]
    assert math.hypot(vn, ve) == pytest.approx(2.0) and vn / ve == pytest.approx(0.75)
    assert vd == -1.0
    assert s.apply(view(), Setpoint(0, (0.0, 0.0, 2.0))).setpoint.vel_ned_mps[2] == 0.5  # type: ignore[union-attr,index]


def test_a_non_finite_setpoint_becomes_a_hold():
    d = SafetyLayer(SafetyParams()).apply(view(), Setpoint(0, (math.nan, 0.0, 0.0)))
    assert d.setpoint is not None and d.setpoint.vel_ned_mps == (0.0, 0.0, 0.0)


def test_no_velocity_towards_a_fence_less_than_a_second_away():
    s = SafetyLayer(SafetyParams(fence_n_max_m=10.0))
    d = s.apply(view(pos_ne_m=(9.5, 0.0)), Setpoint(0, (1.0, 0.5, 0.0)))
    assert d.setpoint is not None and d.setpoint.vel_ned_mps == (0.0, 0.5, 0.0)


def test_leaving_the_fence_commands_land_and_streams_nothing_more():
    s = SafetyLayer(SafetyParams(fence_n_max_m=10.0))
    d = s.apply(view(pos_ne_m=(10.5, 0.0)), Setpoint(0, (1.0, 0.0, 0.0)))
    assert d.land and d.setpoint is None and [c.kind for c in d.commands] == [CommandKind.LAND]
    assert "geofence" in d.reason
    later = s.apply(view(t=S), Setpoint(S, (1.0, 0.0, 0.0)))
    assert later.setpoint is None and later.commands == ()


def test_an_unhealthy_horizontal_estimate_holds_then_lands_after_the_hold_time():
    s = SafetyLayer(SafetyParams(unhealthy_hold_s=3.0))
    d = s.apply(view(horizontal_healthy=False), Setpoint(0, (1.0, 0.0, 0.0)))
    assert d.setpoint is not None and d.setpoint.vel_ned_mps == (0.0, 0.0, 0.0) and not d.land
    d = s.apply(view(t=4 * S, horizontal_healthy=False), Setpoint(4 * S, (1.0, 0.0, 0.0)))
    assert d.land and [c.kind for c in d.commands] == [CommandKind.LAND]


def test_an_unhealthy_altitude_estimate_holds_then_lands_if_it_lasts():
    s = SafetyLayer(SafetyParams(unhealthy_hold_s=3.0))
    d = s.apply(view(altitude_healthy=False), Setpoint(0, (1.0, 0.0, -0.5)))
    assert not d.land and d.setpoint is not None and d.setpoint.vel_ned_mps == (0.0, 0.0, 0.0)
    assert "altitude" in d.reason
    d = s.apply(view(t=4 * S, altitude_healthy=False), Setpoint(4 * S, (0.0, 0.0, 0.0)))
    assert d.land and "altitude" in d.reason


def test_on_the_ground_the_layer_passes_setpoints_through():
    sp = Setpoint(0, (9.0, 0.0, 0.0))
    d = SafetyLayer(SafetyParams()).apply(view(flying=False, altitude_healthy=False), sp)
    assert d.setpoint is sp and not d.land


def test_a_mission_hold_stops_horizontal_motion_and_says_why(caplog: pytest.LogCaptureFixture) -> None:
    s = SafetyLayer(SafetyParams(max_climb_mps=1.0))
    why = "OBSTACLE_DISTANCE rangers [1] missing"
    for t in (0, S // 10):  # logged once however long it lasts
        d = s.apply(view(t), Setpoint(t, (2.0, -1.0, -3.0), yaw_rad=0.5), mission_hold=why)
        assert d.setpoint is not None and d.setpoint.vel_ned_mps == (0.0, 0.0, -1.0)  # climb still clipped
        assert d.setpoint.yaw_rad == 0.5 and d.reason == f"mission hold: {why}" and not d.land
    assert sum("mission holds position" in r.message for r in caplog.records) == 1
    d = s.apply(view(2 * S), Setpoint(2 * S, (2.0, 0.0, 0.0)))
    assert d.reason == "" and d.setpoint is not None and d.setpoint.vel_ned_mps == (2.0, 0.0, 0.0)
    # Without a setpoint the hold is a zero-velocity one; an unhealthy estimate takes precedence.
    assert s.apply(view(), None, mission_hold=why).setpoint.vel_ned_mps == (0.0, 0.0, 0.0)  # type: ignore[union-attr]
    d = s.apply(view(horizontal_healthy=False), None, mission_hold=why)
    assert d.reason == "horizontal estimate unhealthy: hold"
