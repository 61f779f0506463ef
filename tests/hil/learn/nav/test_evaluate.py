"""The evaluation's figures: the extra distance ratio and the share of it flown in the terminal zone."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from edge.policy.observation import N_RAYS
from hil.learn.nav.evaluate import TERMINAL_ZONE_C, EvalResult, evaluate
from hil.learn.nav.maps import eval_seeds
from hil.learn.nav.presets import PAPER

F32 = npt.NDArray[np.float32]
OPEN = PAPER.with_overrides(gap_probability=0.999999)  # no cylinders: the straight line is flyable
ZONE_M = PAPER.success_radius_m * (1.0 + TERMINAL_ZONE_C)


def _goal(obs: F32) -> tuple[F32, F32]:
    """Bearing of the goal from the heading (rad) and its distance (m), as the observation carries them."""
    bearing = np.arctan2(obs[:, N_RAYS + 2], obs[:, N_RAYS + 1])
    g = obs[:, N_RAYS + 3].astype(np.float64)
    return bearing, (PAPER.goal_scale_m * g / (1.0 - g)).astype(np.float32)


class Straight:
    """Turn to the goal and hold 20 m/s (a turn of pi/4 a step is then a circle of some 26 m radius)."""

    def reset(self, n: int) -> None:
        del n

    def act(self, obs: F32) -> F32:
        bearing, _ = _goal(obs)
        turn = np.clip(bearing / PAPER.max_heading_change_rad, -1.0, 1.0)
        speed = obs[:, N_RAYS] * PAPER.max_speed_mps
        throttle = np.clip((20.0 - speed) / PAPER.max_accel_mps2, -1.0, 1.0)
        throttle[np.abs(bearing) > 0.3] = -1.0  # face the goal first
        return np.stack([turn, throttle], axis=1).astype(np.float32)


class Orbiting(Straight):
    """Straight, except that inside the terminal zone it first flies one full circle (which, starting
    tangent to the line to the goal, stays out of the success circle)."""

    def reset(self, n: int) -> None:
        self.circling = np.zeros(n, dtype=np.int64)

    def act(self, obs: F32) -> F32:
        out = super().act(obs)
        _, dist = _goal(obs)
        self.circling[(dist < ZONE_M - 10.0) & (self.circling == 0)] = 1
        busy = (self.circling >= 1) & (self.circling <= 8)  # 8 full turns of pi/4: once round
        out[busy, 0] = 1.0
        self.circling[self.circling >= 1] += 1
        return out


def test_a_straight_flight_has_almost_no_extra_distance_and_none_of_it_terminal():
    res = evaluate(Straight(), OPEN, eval_seeds(20))
    assert res.success_rate == 1.0
    assert res.mean_extra_ratio < 0.02  # the turn to the goal from rest
    assert abs(res.mean_terminal_extra_ratio) < 0.01
    assert res.summary()["extra_distance_ratio_terminal"] == res.mean_terminal_extra_ratio


def test_a_circle_near_the_goal_is_extra_distance_and_all_of_it_terminal():
    res = evaluate(Orbiting(), OPEN, eval_seeds(20))
    assert res.success_rate == 1.0
    total = np.array(res.extra_ratio)
    terminal = np.array(res.terminal_extra_ratio)
    assert np.all(total > 0.2)  # a circle of some 160 m on flights of 115-585 m
    assert np.all(terminal <= total + 1e-9)
    assert total - terminal == pytest.approx(np.zeros(20), abs=0.02)


def test_episodes_that_fail_have_no_figures():
    class Stop(Straight):
        def act(self, obs: F32) -> F32:
            return np.tile(np.array([0.0, -1.0], np.float32), (obs.shape[0], 1))

    res = evaluate(Stop(), OPEN.with_overrides(max_steps=5), eval_seeds(3))
    assert res.success_rate == 0.0
    assert np.all(np.isnan(res.extra_ratio)) and np.all(np.isnan(res.terminal_extra_ratio))
    assert np.isnan(res.mean_terminal_extra_ratio)


def test_the_weave_is_the_mean_step_to_step_change_of_the_heading_command():
    class Zigzag(Straight):
        """Full left, full right, ... at a steady speed."""

        def act(self, obs: F32) -> F32:
            self.k = getattr(self, "k", -1) + 1
            turn = 1.0 if self.k % 2 == 0 else -1.0
            return np.tile(np.array([turn, 0.0], np.float32), (obs.shape[0], 1))

    capped = OPEN.with_overrides(max_steps=5)
    res = evaluate(Zigzag(), capped, eval_seeds(3))
    assert res.steps == [5, 5, 5]
    assert res.heading_change == pytest.approx([8.0, 8.0, 8.0])  # 4 changes of 2 each
    assert res.mean_heading_change == pytest.approx(2.0)
    assert res.summary()["mean_heading_change"] == pytest.approx(2.0)

    class Steady(Zigzag):
        def act(self, obs: F32) -> F32:
            return np.tile(np.array([0.3, 0.0], np.float32), (obs.shape[0], 1))

    assert evaluate(Steady(), capped, eval_seeds(3)).mean_heading_change == pytest.approx(0.0)


def test_the_timeout_rate_is_counted_so_none_reads_exactly_zero():
    all_reached = EvalResult([1, 2, 3], success=[True] * 3, collision=[False] * 3, steps=[5] * 3)
    assert all_reached.summary()["timeout_rate"] == 0.0  # not 1 - 0.995 - 0.005 in floating point
    mixed = EvalResult([1, 2, 3], success=[True, False, False], collision=[False, True, False], steps=[5] * 3)
    assert mixed.summary()["timeout_rate"] == pytest.approx(1 / 3)
    many = EvalResult(list(range(200)), success=[True] * 199 + [False], collision=[False] * 199 + [True])
    assert many.timeout_rate == 0.0 and many.success_rate + many.collision_rate == pytest.approx(1.0)
