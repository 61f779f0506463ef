"""The swarm navigation scenario: N daemons fly to N goals through a held-out map in lockstep, the learned
policy and the classical pipeline on the same map and seeds; the scenario refuses bad input by key, and
a run's score says what the truth says (distinct goals, arrivals, collisions, paths)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from hil.bench.cli import main as bench_main
from hil.bench.scenario import ScenarioError
from hil.bench.swarm import SeparationMonitor
from hil.bench.swarm_navigation import (
    VehicleResult,
    clopper_pearson,
    core_config,
    load_swarm_navigation_scenario,
    run_scenario,
    run_world,
    score_run,
    summarize,
    swarm_episode,
)
from hil.bench.swarm_navigation import main as module_main

SCENARIO = """
name = "swarm_navigation_test"
kind = "swarm_navigation"
runs = 1
seed = 6
variants = ["policy", "classical"]
max_sim_s = 70.0

[vehicles]
count = 2
"""


def _write(tmp_path: Path, text: str = SCENARIO) -> Path:
    path = tmp_path / "sn.toml"
    path.write_text(text)
    return path


def test_the_shipped_scenario_flies_four_vehicles_on_held_out_maps() -> None:
    sc = load_swarm_navigation_scenario("swarm_navigation")
    assert sc.vehicles.count == 4 and sc.runs == 20 and sc.variants == ("policy", "classical")
    assert sc.navigation.first_map_seed == 1_000_000_000 and sc.map_seed(19) == 1_000_000_019
    assert sc.mission.policy_path.name == "layered-rsac_quad.onnx" and sc.mission.policy_path.is_file()
    assert sc.mission.planner_path.name == "planner_quad.json" and sc.mission.planner_path.is_file()
    # The safety layer's collision prevention, as the single-vehicle navigation scenario flies it.
    assert core_config(sc, run_world(sc, sc.map_seed(0)), 1).safety.collision_prevention_m == 0.5
    ep = swarm_episode(sc, sc.map_seed(0))
    assert ep.starts_ne_m.shape == (4, 2) and ep.targets_ne_m.shape == (4, 2)


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("count = 2", "count = 1", "vehicles.count: 1: expected 2..8 vehicles"),
        ('"classical"]', '"mpc"]', "variants: unknown variant 'mpc'"),
        ("count = 2", "count = 2\ncollision_m = 3.0", "vehicles.collision_m: 3.0: expected 0 < collision_m"),
        (
            "count = 2",
            'count = 2\n[mission]\nplanner_path = "none.json"',
            "mission.planner_path: no such file",
        ),
        ("count = 2", 'count = 2\n[navigation]\npreset = "arena2"', "navigation.preset: "),
        ("runs = 1", "runz = 1", "runz: unknown key"),
        ("count = 2", "count = 2\n[peers]\nloss_probability = 1.0", "peers.loss_probability: 1.0"),
        ("count = 2", "count = 2\n[mission]\nland_within_m = 1.5", "mission.land_within_m: 1.5: expected"),
        (
            "count = 2",
            "count = 2\n[safety]\ncollision_prevention_m = -0.5",
            "safety.collision_prevention_m: SafetyParams.collision_prevention_m must be a number >= 0",
        ),
        (
            "count = 2",
            "count = 2\n[safety]\ncollision_prevention_gain_per_s = 0",
            "safety.collision_prevention_gain_per_s: SafetyParams.collision_prevention_gain_per_s must be",
        ),
        ("count = 2", "count = 2\n[safety]\nmin_separation_m = 3.0", "safety.min_separation_m: unknown key"),
    ],
)
def test_a_bad_scenario_is_refused_naming_its_key(tmp_path: Path, old: str, new: str, message: str) -> None:
    assert old in SCENARIO
    with pytest.raises(ScenarioError) as exc:
        load_swarm_navigation_scenario(_write(tmp_path, SCENARIO.replace(old, new)))
    assert message in str(exc.value), str(exc.value)


def test_hil_bench_lists_it_and_refuses_what_it_cannot_do(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert bench_main(["bench", "list"]) == 0
    assert "swarm_navigation " in capsys.readouterr().out
    path = _write(tmp_path)
    assert bench_main(["bench", "run", str(path), "--mode", "process", "--out", str(tmp_path / "o")]) == 2
    assert "--mode process: a swarm navigation scenario flies in lockstep" in capsys.readouterr().err
    assert bench_main(["bench", "run", str(path), "--workers", "0", "--out", str(tmp_path / "o")]) == 2
    assert "--workers 0: must be at least 1" in capsys.readouterr().err
    assert module_main([str(path), "--count", "9"]) == 2
    assert "--count: 9: expected 2..8 vehicles" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_collision_prevention_reaches_every_vehicles_core(tmp_path: Path) -> None:
    """`[safety]` sets the safety layer's collision prevention on each vehicle's core (off when absent),
    beside the bench's separation filter, fence and roster."""
    sc = load_swarm_navigation_scenario(_write(tmp_path))
    world = run_world(sc, sc.map_seed(0))
    assert core_config(sc, world, 1).safety.collision_prevention_m == 0.0
    text = SCENARIO + "\n[safety]\ncollision_prevention_m = 0.5\ncollision_prevention_gain_per_s = 2.0\n"
    sc = load_swarm_navigation_scenario(_write(tmp_path, text))
    for sysid, peers in ((1, (2,)), (2, (1,))):
        cfg = core_config(sc, world, sysid)
        assert cfg.safety.collision_prevention_m == 0.5 and cfg.safety.collision_prevention_gain_per_s == 2.0
        assert cfg.safety.separation_enabled and cfg.safety.min_separation_m == sc.vehicles.separation_m
        assert cfg.vehicle_id == sysid and cfg.peer_ids == peers


def _vehicle(sysid: int, goal: int | None, **kw: Any) -> VehicleResult:
    goals = [(10.0, 0.0), (0.0, 10.0)]
    v = VehicleResult(
        sysid,
        (0.0, 0.0),
        goal_index=goal,
        goal_ne_m=goals[goal] if goal is not None else None,
        navigate_t_s=5.0,
        arrive_t_s=12.0,
        path_m=10.0,
        landed=True,
        goal_miss_m=0.8,
    )
    for k, val in kw.items():
        setattr(v, k, val)
    return v


@pytest.mark.parametrize(
    ("vehicles", "success", "distinct"),
    [
        ([_vehicle(1, 0), _vehicle(2, 1)], True, True),
        ([_vehicle(1, 0), _vehicle(2, 0)], False, False),  # two daemons took one goal
        ([_vehicle(1, 0), _vehicle(2, None)], False, False),  # one never allocated
        ([_vehicle(1, 0), _vehicle(2, 1, crash="obstacle contact at t=9.00 s")], False, True),
        ([_vehicle(1, 0), _vehicle(2, 1, arrive_t_s=None)], False, True),  # never within C
        ([_vehicle(1, 0), _vehicle(2, 1, landed=False)], False, True),  # arrived, did not land
        ([_vehicle(1, 0), _vehicle(2, 1, arrive_t_s=85.5)], False, True),  # 80.5 s: over the budget
        ([_vehicle(1, 0), _vehicle(2, 1, arrive_t_s=85.0)], True, True),  # 80 s: the budget
    ],
)
def test_a_runs_score_follows_the_truth(vehicles: list[VehicleResult], success: bool, distinct: bool) -> None:
    sc = load_swarm_navigation_scenario("swarm_navigation").with_options(count=2)
    mon, contact = SeparationMonitor(["uav1", "uav2"], 2.0), SeparationMonitor(["uav1", "uav2"], 0.7)
    mon.step(0.0, [(0.0, 0.0, -3.0), (3.0, 0.0, -3.0)])
    contact.step(0.0, [(0.0, 0.0, -3.0), (3.0, 0.0, -3.0)])
    row = score_run(sc, "policy", 0, 1_000_000_000, 6, 30.0, 1.0, vehicles, mon, contact)
    assert row["team_success"] is success and row["distinct_goals"] is distinct
    assert row["obstacle_collisions"] == sum("obstacle" in v.crash for v in vehicles)
    if success:
        assert row["path_m"] == 20.0 and row["straight_m"] == 18.0
        # Two vehicles closer than 0.7 m: a collision, and no team success.
        contact.step(0.1, [(0.0, 0.0, -3.0), (0.5, 0.0, -3.0)])
        again = score_run(sc, "policy", 0, 1_000_000_000, 6, 30.0, 1.0, vehicles, mon, contact)
        assert again["uav_collisions"] == 1 and again["team_success"] is False


def test_the_team_success_interval_is_clopper_pearsons() -> None:
    assert clopper_pearson(0, 20) == pytest.approx((0.0, 0.16843), abs=1e-4)
    assert clopper_pearson(20, 20) == pytest.approx((0.83157, 1.0), abs=1e-4)
    lo, hi = clopper_pearson(18, 20)
    assert lo == pytest.approx(0.68302, abs=1e-4) and hi == pytest.approx(0.98765, abs=1e-4)
    sc = load_swarm_navigation_scenario("swarm_navigation").with_options(variants=["policy"])
    rows = [
        {
            "variant": "policy",
            "team_success": i < 18,
            "path_m": 50.0,
            "extra_ratio": 0.1,
            "uav_collisions": 0,
            "obstacle_collisions": 0,
            "distinct_goals": True,
            "team_touchdown_within_c": False,
            "min_separation_m": 3.0,
            "conflicts": 0,
            "run": i + 1,
        }
        for i in range(20)
    ]
    s = summarize(sc, rows)
    assert s["by_variant"]["policy"]["team_success"] == 18 and s["aims"]["policy_team_success"]["met"]
    rows[0]["obstacle_collisions"] = 1
    assert not summarize(sc, rows)["aims"]["policy_collisions"]["met"]


def test_two_daemons_fly_to_their_own_goals_in_lockstep_both_variants(tmp_path: Path) -> None:
    """Map 1e9 with two vehicles (about 20 s of wall time): every daemon allocates the same goals from
    its peer tracks, flies and lands; the learned policy and the planner each get the team there."""
    text = SCENARIO + "\n[mission]\nland_within_m = 0.3\n"
    sc = load_swarm_navigation_scenario(_write(tmp_path, text))
    m = run_scenario(sc, tmp_path / "out")
    rows = m["runs"]
    assert [(r["run"], r["variant"]) for r in rows] == [(1, "policy"), (1, "classical")]
    for r in rows:
        assert r["distinct_goals"] and r["at_goal"] == 2, r
        assert r["team_success"] and r["uav_collisions"] == 0 and r["obstacle_collisions"] == 0, r
        goals = sorted(v["goal_index"] for v in r["per_vehicle"])
        assert goals == [0, 1]
        for v in r["per_vehicle"]:
            phases = [p for _, p in v["phases"]]
            assert phases[0] == "allocate" and "navigate" in phases and phases[-1] in ("landing", "done")
            # land_within_m: the last of the way flown before LAND, the touchdown well inside C.
            assert phases.index("centre") < phases.index("landing")
            assert v["landed"] and v["goal_miss_m"] < 0.6, v
        assert r["touchdown_within_c"] == 2 and r["team_touchdown_within_c"]
        assert r["path_m"] > r["straight_m"] > 0
    # The same goals both ways: one allocation on the same starts.
    assert [v["goal_index"] for v in rows[0]["per_vehicle"]] == [
        v["goal_index"] for v in rows[1]["per_vehicle"]
    ]
    saved = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert saved["summary"]["by_variant"]["policy"]["team_success"] == 1
    assert "| policy | 1 | 1/1 |" in (tmp_path / "out" / "report.md").read_text()


@pytest.mark.slow
def test_hil_bench_run_flies_the_shipped_scenario_fanned_out(tmp_path: Path) -> None:
    """`hil bench run swarm_navigation --runs 1 --workers 2`: four vehicles, both variants in two
    worker processes (about 40 s of CPU)."""
    out = tmp_path / "o"
    code = bench_main(
        ["bench", "run", "swarm_navigation", "--runs", "1", "--workers", "2", "--out", str(out)]
    )
    m = json.loads((out / "metrics.json").read_text())
    assert [r["variant"] for r in m["runs"]] == ["policy", "classical"]
    assert all(r["vehicles"] == 4 and r["distinct_goals"] for r in m["runs"])
    assert code == (0 if all(a["met"] for a in m["summary"]["aims"].values()) else 1)


def test_a_swarm_policy_file_flies_each_vehicle_on_its_joint_state(tmp_path: Path) -> None:
    """An untrained DeepSets file (the trainer's export at N = 2): each daemon builds its joint state from
    its peer tracks every policy step and the policy flies on it; a joint state it could not build would
    hold the vehicle (`holds`). What it flies is not judged: nothing is trained."""
    import torch

    from hil.learn.swarm.layered_rsac import Args, MaLayeredRsac

    torch.manual_seed(0)
    torch.set_num_threads(1)
    trainer = MaLayeredRsac(
        Args(
            preset="quad",
            n_agents=2,
            num_envs=1,
            hidden=8,
            head=(8,),
            enc_hidden=8,
            enc_width=8,
            root=str(tmp_path / "runs"),
        )
    )
    sha = trainer.export()["policy.onnx"]
    path = trainer.run.path / "policy.onnx"
    text = SCENARIO.replace('variants = ["policy", "classical"]', 'variants = ["policy"]')
    text = text.replace("max_sim_s = 70.0", "max_sim_s = 14.0")
    text += f'\n[mission]\nswarm_policy_path = "{path}"\nswarm_policy_sha256 = "{sha}"\n'
    m = run_scenario(load_swarm_navigation_scenario(_write(tmp_path, text)), None)
    assert m["policy"] == {"file": str(path), "kind": "swarm (joint state)"}
    (row,) = m["runs"]
    assert row["distinct_goals"] and row["holds"] == 0
    for v in row["per_vehicle"]:
        assert "navigate" in [p for _, p in v["phases"]] and not v["failure"], v
