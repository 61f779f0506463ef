"""A policy file flies a JSBSim F450 through the edge core in lockstep, fed by OBSTACLE_DISTANCE."""

from __future__ import annotations

import math
from pathlib import Path

from hil.learn.nav.flight import fly_episode
from hil.learn.nav.presets import QUAD
from tests.edge.policy.policy_files import constant_policy


def test_a_straight_policy_flies_to_the_goal_and_lands_in_an_open_field(tmp_path: Path):
    open_field = QUAD.with_overrides(gap_probability=0.999, max_start_goal_m=10.0)
    sha = constant_policy(tmp_path / "straight.safetensors", (0.0, 0.5), open_field.obs_spec)
    seed = next(s for s in range(400) if abs(_bearing_error(open_field, s)) < 0.2)
    r = fly_episode(open_field, seed, tmp_path / "straight.safetensors", sha)
    assert r.success and not r.crashed and r.phase == "landing"
    assert r.policy_steps > 10
    assert 0.0 <= r.extra_ratio < 0.05 and math.isfinite(r.path_length_m)


def test_flying_into_a_pole_is_a_crash_not_a_success(tmp_path: Path):
    # Straight ahead, fast, on a dense map: the constant policy does not avoid anything.
    sha = constant_policy(tmp_path / "straight.safetensors", (0.0, 0.99), QUAD.obs_spec)
    results = [fly_episode(QUAD, s, tmp_path / "straight.safetensors", sha) for s in (11, 12, 13)]
    crashed = [r for r in results if r.crashed]
    assert crashed and all(not r.success and "obstacle" in r.crashed for r in crashed)


def test_bench_figures_come_next_to_the_kinematic_ones_on_the_same_maps(tmp_path: Path):
    from hil.learn.nav.flight import compare_bench_and_kinematic

    open_field = QUAD.with_overrides(gap_probability=0.999, max_start_goal_m=8.0)
    sha = constant_policy(tmp_path / "straight.safetensors", (0.0, 0.5), open_field.obs_spec)
    seeds = [s for s in range(400) if abs(_bearing_error(open_field, s)) < 0.2][:2]
    r = compare_bench_and_kinematic(open_field, seeds, tmp_path / "straight.safetensors", sha)
    assert r["runs"] == 2 and r["bench_success_rate"] == 1.0 and r["kinematic_success_rate"] == 1.0
    assert abs(r["bench_extra_distance_ratio"] - r["kinematic_extra_distance_ratio"]) < 0.05  # type: ignore[operator]


def _bearing_error(p: object, seed: int) -> float:
    """How far the episode's initial heading is from the goal bearing (a straight policy needs ~0)."""
    from hil.learn.nav.maps import generate_episode

    ep = generate_episode(p, seed)  # type: ignore[arg-type]
    d = ep.goal_ne_m - ep.start_ne_m
    return math.remainder(math.atan2(d[1], d[0]) - ep.heading_rad, 2 * math.pi)
