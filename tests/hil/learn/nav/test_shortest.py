"""The shortest-path floor under the extra distance ratio, and the nav-eval options beside it."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from hil.cli import main
from hil.errors import ConfigError
from hil.learn.nav.classical import classical_policy
from hil.learn.nav.evaluate import evaluate
from hil.learn.nav.maps import Episode, eval_seeds, generate_episode
from hil.learn.nav.presets import preset
from hil.learn.nav.shortest import SIDES, shortest_path

PAPER = preset("paper")


def field(
    centers: list[tuple[float, float]], start: tuple[float, float], goal: tuple[float, float]
) -> Episode:
    """A map of `paper` cylinders at the given centres (radius 60 m), start and goal."""
    n = len(centers)
    return replace(
        generate_episode(PAPER, 1),
        centers_ne_m=np.array(centers, dtype=np.float64).reshape(n, 2),
        radii_m=np.full(n, PAPER.obstacle_radius_m),
        present=np.ones(n, dtype=bool),
        start_ne_m=np.array(start, dtype=np.float64),
        goal_ne_m=np.array(goal, dtype=np.float64),
    )


def test_an_open_field_is_flown_straight():
    sp = shortest_path(PAPER, field([], (-200.0, 0.0), (200.0, 0.0)))
    assert sp.straight_m == pytest.approx(400.0 - PAPER.success_radius_m)
    assert sp.lower_extra_ratio == pytest.approx(0.0, abs=1e-12)
    assert sp.upper_extra_ratio == pytest.approx(0.0, abs=1e-12)


def test_one_cylinder_across_the_line_is_bracketed_by_the_tangent_and_arc_path():
    d, r = 200.0, PAPER.obstacle_radius_m + PAPER.collision_margin_m
    # Tangent from the start, the arc round the grown circle, tangent to the goal, less C at the end.
    exact = 2.0 * math.sqrt(d * d - r * r) + r * (math.pi - 2.0 * math.acos(r / d)) - PAPER.success_radius_m
    sp = shortest_path(PAPER, field([(0.0, 0.0)], (-d, 0.0), (d, 0.0)))
    assert sp.lower_m <= exact <= sp.upper_m
    assert sp.upper_m / sp.lower_m <= 1.0 / math.cos(math.pi / SIDES)
    coarse = shortest_path(PAPER, field([(0.0, 0.0)], (-d, 0.0), (d, 0.0)), sides=8)
    assert coarse.lower_m <= sp.lower_m and coarse.upper_m >= sp.upper_m  # finer polygons, tighter bounds


def test_no_flight_of_the_planner_beats_the_floor_on_held_out_maps():
    seeds = eval_seeds(12)
    res = evaluate(classical_policy("planner", PAPER), PAPER, seeds)
    floors = [shortest_path(PAPER, generate_episode(PAPER, s)) for s in seeds]
    assert sum(res.success) >= 8
    for ok, flown, sp in zip(res.success, res.extra_ratio, floors, strict=True):
        assert 0.0 <= sp.lower_extra_ratio <= sp.upper_extra_ratio
        if ok:
            assert flown >= sp.lower_extra_ratio - 1e-9


def test_a_goal_walled_in_and_a_polygon_of_two_sides_are_refused():
    ring = [(80.0 * math.cos(k * math.pi / 4), 80.0 * math.sin(k * math.pi / 4)) for k in range(8)]
    with pytest.raises(ConfigError, match="no path from the start into the success circle"):
        shortest_path(PAPER, field(ring, (-400.0, 0.0), (0.0, 0.0)))
    with pytest.raises(ConfigError, match="sides 2: a polygon needs at least 3"):
        shortest_path(PAPER, field([], (-200.0, 0.0), (200.0, 0.0)), sides=2)


def test_nav_eval_floor_reports_it_beside_the_policy(capsys: pytest.CaptureFixture[str]):
    assert main(["nav-eval", "--algo", "planner", "--maps", "6", "--floor"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert 0.0 <= out["extra_distance_ratio_floor"] <= out["extra_distance_ratio"]
    assert out["extra_distance_ratio_floor_all_maps"] >= 0.0


def test_nav_eval_can_start_every_flight_facing_its_goal(capsys: pytest.CaptureFixture[str]):
    assert field([], (0.0, 0.0), (0.0, 10.0)).goal_bearing_rad == pytest.approx(math.pi / 2)  # due east
    assert main(["nav-eval", "--algo", "planner", "--maps", "6", "--start", "goal"]) == 0
    out = json.loads(capsys.readouterr().out)
    seeds = eval_seeds(6)
    facing = [generate_episode(PAPER, s).goal_bearing_rad for s in seeds]
    expected = evaluate(classical_policy("planner", PAPER), PAPER, seeds, start_headings=facing).summary()
    assert out["start_heading"] == "goal"
    assert out["extra_distance_ratio"] == expected["extra_distance_ratio"]
    assert out["mean_steps"] == expected["mean_steps"]
