"""The F450 physics: it rests on the ground, flies on motor commands, and reports crashes as crashes."""

from __future__ import annotations

import math

import pytest

from hil.errors import SimulationError
from hil.sim.control import CascadedController, ControlTarget, mix, throttle_for_thrust
from hil.sim.physics import F450Physics


def fly(phys: F450Physics, ctl: CascadedController, target: ControlTarget, seconds: float) -> None:
    for _ in range(round(seconds / phys.dt_s)):
        t = phys.truth
        phys.set_motors(ctl.update(target, t.pos_ned_m, t.vel_ned_mps, t, phys.dt_s))
        phys.step()
        assert phys.check_ground_crash() is None


def test_a_vehicle_with_motors_off_rests_on_its_gear():
    phys = F450Physics()
    for _ in range(500):
        phys.step()
    t = phys.truth
    assert t.on_ground
    assert abs(t.pos_ned_m[2]) < 0.01
    assert math.hypot(*t.vel_ned_mps) < 0.01


def test_a_physics_step_coarser_than_1_over_250_s_is_refused():
    with pytest.raises(SimulationError, match="dt_s"):
        F450Physics(dt_s=1 / 120)


def test_the_cascade_holds_a_3_m_hover_within_a_few_centimetres_in_still_air():
    phys, ctl = F450Physics(), CascadedController()
    hover = ControlTarget((0.0, 0.0), (0.0, 0.0), -3.0, 0.0, 0.0)
    fly(phys, ctl, hover, 8.0)
    errs = []
    for _ in range(round(5.0 / phys.dt_s)):
        t = phys.truth
        phys.set_motors(ctl.update(hover, t.pos_ned_m, t.vel_ned_mps, t, phys.dt_s))
        phys.step()
        n, e, d = phys.truth.pos_ned_m
        errs.append(n * n + e * e + (d + 3.0) ** 2)
    rms = math.sqrt(sum(errs) / len(errs))
    assert rms < 0.03, f"hover rms error {rms:.3f} m"


def test_the_cascade_follows_a_velocity_setpoint():
    phys, ctl = F450Physics(), CascadedController()
    fly(phys, ctl, ControlTarget((0.0, 0.0), (0.0, 0.0), -3.0, 0.0, 0.0), 6.0)
    fly(phys, ctl, ControlTarget(None, (2.0, -1.0), -3.0, 0.0, 0.0), 6.0)
    vn, ve, _ = phys.truth.vel_ned_mps
    assert vn == pytest.approx(2.0, abs=0.05)
    assert ve == pytest.approx(-1.0, abs=0.05)
    assert phys.truth.pos_ned_m[2] == pytest.approx(-3.0, abs=0.05)


def test_a_fall_from_height_is_reported_as_a_crash_not_a_landing():
    phys, ctl = F450Physics(), CascadedController()
    fly(phys, ctl, ControlTarget((0.0, 0.0), (0.0, 0.0), -8.0, 0.0, 0.0), 8.0)
    crash = None
    for _ in range(round(4.0 / phys.dt_s)):
        phys.set_motors((0.0, 0.0, 0.0, 0.0))
        phys.step()
        crash = crash or phys.check_ground_crash()
    assert crash is not None
    assert "hit the ground" in crash.reason
    # A crashed vehicle stays where it crashed and no longer takes motor commands.
    where = phys.truth.pos_ned_m
    phys.set_motors((1.0, 1.0, 1.0, 1.0))
    for _ in range(250):
        phys.step()
    assert phys.truth.pos_ned_m == where


def test_the_mixer_linearises_thrust_and_keeps_roll_authority_at_saturation():
    hover_n = 1.4 * 9.80665
    assert throttle_for_thrust(hover_n / 4) == pytest.approx(0.412, abs=0.01)
    fr, al, fl, ar = mix(4 * 8.7, 0.3, 0.0, 0.2)
    assert max(fr, al, fl, ar) <= 1.0 + 1e-9
    assert min(fr, al, fl, ar) >= -1e-9
    # Roll right: left motors (AL, FL) above right motors (FR, AR).
    assert al > fr and fl > ar
