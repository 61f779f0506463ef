"""The potential-field controller: reads only the arrays, avoids what is ahead, tunes on its own maps."""

from __future__ import annotations

import math

import numpy as np

from edge.policy.observation import NavObservation, observation_to_array
from hil.learn.nav.maps import TUNE_SEED_BASE
from hil.learn.nav.planner import PRIOR, FieldParams, field_actions, tune_planner
from hil.learn.nav.presets import PAPER, QUAD


def array(ranges: tuple[float, ...], goal: tuple[float, float], speed: float = 10.0):
    o = NavObservation(ranges, speed, 0.0, (0.0, 0.0), goal)
    return observation_to_array(o, PAPER.obs_spec)[None, :]


def test_with_nothing_in_reach_it_turns_to_the_goal_and_speeds_up():
    a = field_actions(array((100.0,) * 9, (0.0, 300.0)), PAPER.obs_spec, FieldParams())
    assert a[0, 0] == 1.0  # goal 90 deg right: the largest right turn
    a = field_actions(array((100.0,) * 9, (300.0, 0.0)), PAPER.obs_spec, FieldParams())
    assert a[0, 0] == 0.0 and a[0, 1] > 0


def test_an_obstacle_ahead_left_pushes_it_right():
    ranges = (100.0, 100.0, 100.0, 20.0, 30.0, 100.0, 100.0, 100.0, 100.0)
    a = field_actions(array(ranges, (300.0, 0.0)), PAPER.obs_spec, FieldParams())
    assert a[0, 0] > 0.2


def test_actions_stay_in_range_on_random_arrays():
    rng = np.random.default_rng(0)
    obs = rng.uniform(0, 1, (500, 13)).astype(np.float32)
    ang = rng.uniform(-math.pi, math.pi, 500)
    obs[:, 10], obs[:, 11] = np.cos(ang), np.sin(ang)
    for fp in (FieldParams(), PRIOR):
        a = field_actions(obs, QUAD.obs_spec, fp)
        assert np.all(np.abs(a) <= 1.0) and np.all(np.isfinite(a))


def test_tuning_uses_the_tuning_maps_and_keeps_the_best(monkeypatch):
    import hil.learn.nav.planner as planner

    seen: list[list[int]] = []
    real = planner.evaluate

    def spy(policy, preset, seeds):  # type: ignore[no-untyped-def]
        seen.append(list(seeds))
        return real(policy, preset, seeds)

    monkeypatch.setattr(planner, "evaluate", spy)
    best, trials = tune_planner(QUAD, maps=3, candidates=3, seed=0)
    assert all(s == [TUNE_SEED_BASE, TUNE_SEED_BASE + 1, TUNE_SEED_BASE + 2] for s in seen)
    assert len(trials) == 3 and best in [fp for fp, _ in trials]
