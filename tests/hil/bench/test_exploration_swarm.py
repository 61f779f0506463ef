"""Swarm exploration: N vehicles sharing map diffs and splitting the frontiers, scored against the truth."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest

from hil.bench.exploration import _Truth, fly_exploration
from hil.bench.exploration_swarm import SwarmSetup, fly_swarm
from hil.cli import main
from tests.hil.bench.test_exploration import ROOM_TOML, _setup

STARTS = ((2.0, 2.0), (2.0, 5.0), (5.0, 2.0))


def test_one_vehicle_of_the_swarm_loop_is_the_single_vehicle_flight() -> None:
    base = dataclasses.replace(_setup("tour", 8.0), sample_s=2.0)
    single = fly_exploration(base)
    swarm = fly_swarm(SwarmSetup(base=base, starts_ne_m=STARTS[:1]))
    assert swarm.completion == pytest.approx(single.completion)
    assert swarm.path_m[0] == pytest.approx(single.path_m)
    assert swarm.diff_bytes == [0]


@pytest.mark.slow
def test_three_vehicles_share_their_maps_keep_apart_and_explore_faster() -> None:
    base = dataclasses.replace(_setup("tour", 12.0), sample_s=2.0)
    truth = _Truth(base)
    one = fly_swarm(SwarmSetup(base=base, starts_ne_m=STARTS[:1]), truth)
    three = fly_swarm(SwarmSetup(base=base, starts_ne_m=STARTS), truth)
    assert three.collisions == 0 and three.near_misses == 0 and three.min_separation_m >= 2.0
    assert all(b > 0 for b in three.diff_bytes) and all(not c.dropped for c in three.diff_counters)
    assert all(c.applied > 0 for c in three.diff_counters)
    # with the diffs every vehicle's own map is nearly the union, and the vehicles agree on what both know
    assert min(three.own_completion) >= three.completion[-1] - 0.03
    assert three.agreement >= 0.97
    # the room is small (the walls are within the sensors' reach of every start): compare early on
    # (8 s: the vehicles have left their starts; with dropped depth pixels no longer cleared through the
    # walls, one vehicle's map at 4 s is 0.53 and three's 0.60, at 8 s 0.62 and 0.87)
    t1, t3 = one.time_to(0.6), three.time_to(0.6)
    assert t1 is not None and t3 is not None and t3 < t1
    at = three.t_s.index(8.0)
    assert three.completion[at] > one.completion[at] + 0.1


def test_the_swarm_setup_refuses_no_vehicle_and_a_bad_diff_period() -> None:
    base = _setup("tour", 5.0)
    with pytest.raises(ValueError, match="starts_ne_m is empty"):
        SwarmSetup(base=base, starts_ne_m=())
    with pytest.raises(ValueError, match="diff_period_s = 0"):
        SwarmSetup(base=base, starts_ne_m=STARTS, diff_period_s=0.0)
    for bad in (-1.0, math.nan, 50.0):  # 50 B/s buys no run a second
        with pytest.raises(ValueError, match="refresh_bytes_per_s"):
            SwarmSetup(base=base, starts_ne_m=STARTS, refresh_bytes_per_s=bad)
    assert SwarmSetup(base=base, starts_ne_m=STARTS, refresh_bytes_per_s=2000.0).refresh_bytes_per_s == 2000.0


def test_hil_explore_swarm_writes_the_report_and_refuses_bad_arguments(tmp_path: Path) -> None:
    world = tmp_path / "room.toml"
    world.write_text(ROOM_TOML)
    out = tmp_path / "out"
    args = ["explore-swarm", "--world", str(world), "--seconds", "4", "--seeds", "1", "--altitude", "1.5"]
    assert main([*args, "--vehicles", "1,2", "--starts", "2,2;2,5", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert [r["vehicles"] for r in metrics["runs"]] == [1, 2]
    assert metrics["runs"][1]["bytes_per_s"][0] > 0
    assert (out / "completion.png").is_file() and "time to 85 %" in (out / "report.md").read_text()
    assert main([*args, "--vehicles", "3", "--starts", "2,2;2,5", "--out", str(tmp_path / "a")]) == 2
    assert main([*args, "--stop-at", "1.5", "--out", str(tmp_path / "c")]) == 2
    assert main([*args, "--refresh-bytes", "-5", "--out", str(tmp_path / "d")]) == 2
    assert main([*args, "--refresh-bytes", "50", "--out", str(tmp_path / "e")]) == 2
    assert main([*args, "--starts", "2,2;x", "--out", str(tmp_path / "b")]) == 2
    assert main([*args, "--out", str(out)]) == 2  # exists


@pytest.mark.slow
def test_the_shipped_swarm_keeps_every_vehicle_off_the_warehouse_walls() -> None:
    """The shipped exploration_swarm's seed 1, 15 s of exploring: on this flight the separation filter
    pushed vehicle 2, a peer inside its keep-out to the north, at 1.7 m/s into the south wall 8.47 s in
    (the filter knew no obstacle; edge.core.separation, "The walls")."""
    from hil.bench.exploration_scenario import load_exploration_scenario
    from hil.bench.exploration_swarm_lockstep import fly_lockstep_swarm

    setup = load_exploration_scenario("exploration_swarm").swarm_setup(1)
    single = dataclasses.replace(
        setup.single, base=dataclasses.replace(setup.single.base, max_s=15.0), land_budget_s=30.0
    )
    res = fly_lockstep_swarm(dataclasses.replace(setup, single=single))
    assert res.collisions == 0, [(v.sysid, v.crash) for v in res.per_vehicle]
    assert res.ok, [(v.sysid, v.crash, v.mission_failure, v.mission_phase) for v in res.per_vehicle]


def test_the_shipped_swarm_flies_the_one_vehicle_scenarios_mission_and_camera() -> None:
    """Its times are set against one vehicle's in the warehouse: the same mission (goal_margin_m among
    it: the walls lie outside the map's grid) and depth camera as the `exploration` scenario."""
    from hil.bench.exploration_scenario import load_exploration_scenario

    one, swarm = load_exploration_scenario("exploration"), load_exploration_scenario("exploration_swarm")
    assert swarm.world.name == one.world.name and swarm.box == one.box
    assert swarm.mission == one.mission and swarm.mission.goal_margin_m == 1.5
    assert swarm.map.resolution_m == one.map.resolution_m and swarm.depth == one.depth
    assert swarm.swarm_setup(1).single.base.mission.goal_margin_m == 1.5
