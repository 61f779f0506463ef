"""The `navigation` scenario: a policy flown by the core through held-out maps, judged next to the kinematic
environment; bad scenario files are named; bad input at run time makes the mission hold and say why."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from edge.core.types import ObstacleScan
from edge.service.bagcodec import MissionStateChange
from edge.service.flightlog import open_flight_log
from hil.bench.cli import main
from hil.bench.runner import run_scenario
from hil.bench.scenario import ScenarioError, load_scenario
from hil.learn.nav.presets import QUAD
from hil.replay.cli import main as replay_main
from hil.replay.flight import ReplayError, build_core
from tests.edge.policy.policy_files import constant_policy

ROOT = Path(__file__).resolve().parents[3]
SHIPPED = (ROOT / "hil" / "scenarios" / "navigation.toml").read_text()
QUAD_POLICY = ROOT / "models" / "policy" / "layered-rsac_quad.onnx"
# Maps of the quad preset (hil/learn/nav/maps.py) picked for what lies on the straight line start -> goal.
CLEAR_MAP = 1_000_000_011  # 6.9 m, nothing within 1.6 m of the line
POLE_MAP = 1_000_000_039  # a pole across the line 3 m from the start
SHORT_MAP = 1_000_000_019  # 5.9 m; the shipped scenario's run 20


def scenario(tmp_path: Path, policy: Path, sha: str, *, first_map: int, extra: str = "", **sub: str) -> Path:
    """The shipped scenario with one run on `first_map`, this policy, and the substitutions."""
    text = SHIPPED.replace("runs = 20", "runs = 1").replace(
        "first_map_seed = 1000000000", f"first_map_seed = {first_map}"
    )
    text = re.sub(r'policy_path = ".*"', f'policy_path = "{policy}"', text)
    text = re.sub(r'policy_sha256 = ".*"', f'policy_sha256 = "{sha}"', text)
    for old, new in sub.items():
        assert old in text, old
        text = text.replace(old, new)
    p = tmp_path / "nav.toml"
    p.write_text(text + extra)
    return p


@pytest.fixture
def straight(tmp_path: Path) -> tuple[Path, str]:
    """A policy that flies straight ahead at 1 m/s^2 (the bench then flies exactly the kinematic model)."""
    path = tmp_path / "straight.safetensors"
    return path, constant_policy(path, (0.0, 0.5), QUAD.obs_spec)


def test_hil_bench_run_navigation_flies_the_committed_policy_and_reports_it_beside_the_kinematic_env(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(["bench", "run", "navigation", "--only", "20", "--out", str(out), "--no-progress"]) == 0
    assert "navigation: PASS" in capsys.readouterr().out
    m = json.loads((out / "metrics.json").read_text())
    assert m["kind"] == "navigation" and m["verdict"] == "pass" and m["navigation_runs"] == 1
    assert m["navigation_success_rate"] == 1.0 and m["navigation_collisions"] == 0
    assert m["kinematic"]["success_rate"] == 1.0 and m["kinematic"]["policy_sha256"] == _quad_sha()
    (row,) = m["navigation_table"]
    assert row["map_seed"] == SHORT_MAP and row["success"] and row["kinematic_success"]
    # The bench lags its setpoints, but on a short open map it flies close to the model's path.
    assert 0.0 <= row["extra_ratio"] < 0.5 and row["kinematic_extra_ratio"] < 0.5
    assert row["path_m"] >= row["straight_m"] and len(row["path_ne_m"]) > 20
    assert m["navigation_extra_distance_ratio"] == row["extra_ratio"]
    assert m["per_run"][0]["map_seed"] == SHORT_MAP and "landing_deviation_mean_abs_m" not in m
    report = (out / "report.md").read_text()
    assert "## Navigation" in report and "![flown paths](paths.png)" in report
    assert (out / "paths.png").stat().st_size > 5000
    run_toml = (out / "runs" / "020-fused" / "run.toml").read_text()
    assert 'kind = "navigation"' in run_toml and f"map_seed = {SHORT_MAP}" in run_toml
    # The flight log replays through the current core: the policy's recurrent state, the scans and the
    # setpoints come out bit for bit, and it lands within C of the goal.
    capsys.readouterr()
    assert replay_main(["replay", str(out / "runs" / "020-fused"), "--out", str(tmp_path / "replay")]) == 0
    checks = {c["name"]: c for c in json.loads((tmp_path / "replay" / "replay.json").read_text())["checks"]}
    assert checks["bit_exact"]["passed"] is True and checks["landing_deviation"]["passed"] is True
    assert "arrival radius" in checks["landing_deviation"]["detail"]
    # A recorded navigation config whose policy file is gone is a clear replay error, not a crash.
    policy = re.search(r'policy_path = "([^"]+)"', run_toml)
    assert policy is not None
    with pytest.raises(ReplayError, match="policy"):
        build_core(run_toml.replace(policy.group(1), str(tmp_path / "gone.onnx")), "run.toml")


def test_a_straight_policy_on_a_clear_map_flies_the_straight_line_in_both_worlds(
    tmp_path: Path, straight: tuple[Path, str]
) -> None:
    p = scenario(tmp_path, *straight, first_map=CLEAR_MAP, **{'heading = "map"': 'heading = "goal"'})
    outcome = run_scenario(load_scenario(p), out_dir=tmp_path / "out")
    m = outcome.metrics
    (row,) = m["navigation_table"]
    assert outcome.passed and row["success"] and row["kinematic_success"]
    # Straight into the goal circle: the kinematic path is |goal - start| - C (up to rounding); the bench's
    # adds the JSBSim vehicle's drift and sway, a few per cent of the way (measured: 6.5 %).
    assert row["kinematic_extra_ratio"] == pytest.approx(0.0, abs=1e-9)
    assert 0.0 < row["extra_ratio"] < 0.1


def test_a_time_scale_flies_the_same_line_in_twice_the_time_within_a_budget_twice_as_long(
    tmp_path: Path, straight: tuple[Path, str]
) -> None:
    rows = []
    for scale in (1.0, 0.5):
        p = scenario(
            tmp_path,
            *straight,
            first_map=CLEAR_MAP,
            **{
                'heading = "map"': 'heading = "goal"',
                "time_scale = 0.75": f"time_scale = {scale}",
            },
        )
        outcome = run_scenario(load_scenario(p), out_dir=tmp_path / f"out{scale}")
        assert outcome.passed
        (row,) = outcome.metrics["navigation_table"]
        rows.append(row)
    plain, slow = rows
    assert slow["success"] and slow["kinematic_extra_ratio"] == plain["kinematic_extra_ratio"]
    # The model's path in space, flown at half the speed: as straight, about twice the time.
    assert slow["extra_ratio"] < 0.1 and slow["path_m"] == pytest.approx(plain["path_m"], rel=0.05)
    assert slow["navigate_s"] == pytest.approx(2.0 * plain["navigate_s"], rel=0.15)


def test_the_step_budget_is_counted_in_policy_steps_whatever_the_time_scale(tmp_path: Path) -> None:
    from hil.bench.navigation import run_outcome
    from hil.bench.trace import RunTrace

    tr = RunTrace("001-fused", "fused", 1, "lockstep", (0.0, 0.0, 0.0), (5.0, 0.0), 3.0)
    tr.phases = [(10.0, "navigate"), (10.0 + 120.0, "landing")]  # 120 s: over 400 x 0.2 s, under 400 x 0.4
    budgets = {}
    for scale in (1.0, 0.5):
        sub = {"time_scale = 0.75": f"time_scale = {scale}"}
        nav = load_scenario(
            scenario(tmp_path, QUAD_POLICY, _quad_sha(), first_map=SHORT_MAP, **sub)
        ).navigation
        assert nav is not None
        o = run_outcome(nav, tr, SHORT_MAP)
        budgets[scale] = (o.budget_s, o.in_budget)
    assert budgets == {1.0: (pytest.approx(80.0), False), 0.5: (pytest.approx(160.0), True)}


def test_flying_into_a_pole_is_a_collision_a_failed_run_and_exit_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Full throttle straight at a pole 3 m ahead, with the safety layer's collision prevention off."""
    path = tmp_path / "fast.safetensors"
    sha = constant_policy(path, (0.0, 0.99), QUAD.obs_spec)
    off = {
        'heading = "map"': 'heading = "goal"',
        "collision_prevention_m = 0.5": "collision_prevention_m = 0.0",
    }
    p = scenario(tmp_path, path, sha, first_map=POLE_MAP, **off)
    assert main(["bench", "run", str(p), "--out", str(tmp_path / "out"), "--no-progress"]) == 1
    out = capsys.readouterr().out
    assert "FAIL navigation_collisions = 1" in out and "crash: hit obstacle" in out
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    (row,) = m["navigation_table"]
    assert row["collision"] and not row["success"] and row["extra_ratio"] is None
    assert m["navigation_success_rate"] == 0.0 and m["kinematic"]["collisions"] == 1


def test_collision_prevention_holds_a_policy_flying_at_a_pole_off_it(tmp_path: Path) -> None:
    """The same policy and pole with the shipped scenario's collision prevention (0.5 m): the safety layer
    brakes the velocity towards the pole, so the vehicle stops short of it and never touches it (the
    policy never turns, so the mission does not arrive either), and the flight log says why."""
    path = tmp_path / "fast.safetensors"
    sha = constant_policy(path, (0.0, 0.99), QUAD.obs_spec)
    p = scenario(tmp_path, path, sha, first_map=POLE_MAP, **{'heading = "map"': 'heading = "goal"'})
    assert "max_sim_s = 125.0" in p.read_text()
    text = p.read_text().replace("max_sim_s = 125.0", "max_sim_s = 30.0")
    p.write_text(text)
    outcome = run_scenario(load_scenario(p), out_dir=tmp_path / "out")
    (row,) = outcome.metrics["navigation_table"]
    assert not row["collision"] and not row["crash"] and not row["success"]
    assert outcome.metrics["navigation_collisions"] == 0
    run = outcome.metrics["per_run"][0]
    trace = json.loads((tmp_path / "out" / "runs" / run["run_id"] / "trace.json").read_text())
    assert any(why.startswith("collision prevention: obstacle") for _, why in trace["safety"])


def test_ranger_dropouts_make_the_mission_hold_log_why_and_fly_on(tmp_path: Path) -> None:
    # Every ray lost for 0.6 s, 1 s into the flight towards the goal: OBSTACLE_DISTANCE says "unknown"
    # for all nine, the mission holds and says which rangers; then the rays are back and it flies on.
    fault = """
[[faults]]
kind = "ranger_dropouts"
trigger = "moving"
after_s = 1.0
duration_s = 0.6
probability = 1.0

[[expect]]
check = "mission_hold"
contains = "rangers [0, 1, 2, 3, 4, 5, 6, 7, 8]"
why = "missing rays: the mission holds position and says which"

[[expect]]
check = "no_crash"
"""
    p = scenario(tmp_path, QUAD_POLICY, _quad_sha(), first_map=SHORT_MAP, extra=fault)
    outcome = run_scenario(load_scenario(p), out_dir=tmp_path / "out")
    run = outcome.metrics["per_run"][0]
    assert outcome.passed, run["reason"]
    assert all(c["passed"] for c in run["checks"]), run["checks"]
    (row,) = outcome.metrics["navigation_table"]
    assert row["success"] and any("have no valid reading" in r for r in row["hold_reasons"])
    # The reason is in the flight log too, as the mission's phase.
    with open_flight_log(tmp_path / "out" / "runs" / "001-fused" / "flight") as flight:
        phases = [r.phase for r in flight.records() if isinstance(r, MissionStateChange)]
    held = [ph for ph in phases if "rangers [0, 1, 2, 3, 4, 5, 6, 7, 8]" in ph]
    assert held and held[0].startswith("navigate (hold: OBSTACLE_DISTANCE: ")
    assert phases[-1] == "done"


BAD_SCANS = [
    ({"value": math.nan, "ray": 4}, "ranger 4 distance nan is not finite"),
    ({"value": math.inf, "ray": 0}, "ranger 0 distance inf is not finite"),
    ({"value": -math.inf, "ray": 8}, "ranger 8 distance -inf is not finite"),
    # A lost reading (None) is no longer held on at once: the mission flies it on that ranger's last valid
    # reading for ranger_bridge_s (tests/edge/policy/test_navigation_mission.py tests the bridge and the
    # hold after it).
    ({"angle": math.nan}, "angle nan is not finite"),
]


def test_a_non_finite_or_missing_ray_through_the_core_holds_position_says_why_and_flying_resumes(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The core, flying the policy against the lockstep vehicle, is handed bad scans before a tick."""
    from edge.core.pipeline import Core
    from hil.bench.lockstep_daemon import LockstepDaemon
    from hil.bench.runconfig import plan_runs
    from hil.lockstep import LockstepWorld
    from hil.sim.vehicle import VehicleConfig

    sc = load_scenario(scenario(tmp_path, QUAD_POLICY, _quad_sha(), first_map=SHORT_MAP))
    (plan,) = plan_runs(sc, "lockstep", tmp_path / "out")
    (v,) = plan.vehicles
    bench = LockstepWorld(plan.world, [VehicleConfig(1, start_ned_m=v.start_ned_m, seed=1)])
    mission = v.build_mission()
    core = Core(v.core, mission)
    daemon = LockstepDaemon(bench, 1, core)
    while mission.phase != "navigate" or mission.policy_steps < 5:
        bench.step()
        daemon.step()
        assert bench.t_s < 30.0
    good = core.last_scan
    assert good is not None
    t = daemon.t_ns()
    for bad, why in BAD_SCANS:
        angles, dists = list(good.angles_rad), list(good.distances_m)
        if "angle" in bad:
            angles[2] = float(bad["angle"])  # type: ignore[arg-type]
        else:
            dists[int(bad["ray"])] = bad["value"]  # type: ignore[call-overload]
        t += mission.step_ns  # a policy step is due at every tick here (0.2 s over the time scale)
        core.handle(ObstacleScan(t, tuple(angles), tuple(dists), good.max_m))
        steps, state = mission.policy_steps, mission.policy.state.copy()
        out = core.tick(t)
        assert out.setpoint is not None and out.setpoint.vel_ned_mps is not None
        assert out.setpoint.vel_ned_mps[:2] == (0.0, 0.0) and "hold:" in out.phase
        assert re.search(why, out.phase), out.phase
        assert mission.policy_steps == steps and (mission.policy.state == state).all()
        assert any("holding position" in r.message and re.search(why, r.message) for r in caplog.records)
        t += mission.step_ns
        core.handle(ObstacleScan(t, good.angles_rad, good.distances_m, good.max_m))
        out = core.tick(t)
        assert out.phase == "navigate" and mission.policy_steps == steps + 1


@pytest.mark.parametrize(
    ("sub", "extra", "message"),
    [
        (
            {'policy_path = "': 'policy_path = "missing/'},
            "",
            r"mission\.policy_path: policy file .*: no such file",
        ),
        (
            {'policy_sha256 = "71': 'policy_sha256 = "81'},
            "",
            r"mission\.policy_sha256: policy file .* does not match",
        ),
        ({"[navigation]": "[navigation]\npreset_name = 1"}, "", r"navigation\.preset_name: unknown key"),
        (
            {'preset = "quad"': 'preset = "qaud"'},
            "",
            r"navigation\.preset: unknown preset 'qaud' \(did you mean 'quad'\?\)",
        ),
        (
            {'preset = "quad"': 'preset = "paper"'},
            "",
            r"mission\.policy_path: .* trained with .* preset 'paper'",
        ),
        ({'heading = "map"': 'heading = "north"'}, "", r"navigation\.heading: unknown heading 'north'"),
        (
            {"altitude_m = 3.0": "altitude_m = -3.0"},
            "",
            r"mission\.altitude_m: expected a value > 0, got -3\.0",
        ),
        ({"altitude_m = 3.0": "goal_n_m = 3.0"}, "", r"mission\.goal_n_m: set by each run's map"),
        (
            {"time_scale = 0.75": "time_scale = 0.0"},
            "",
            r"mission\.time_scale: expected a value in \[0\.001, 1\], got 0\.0",
        ),
        ({'world = "empty"': 'world = "arena"'}, "", r"world: a navigation scenario's world is the site"),
        (
            {'variants = ["fused"]': 'variants = ["fused", "raw"]'},
            "",
            r"variants: a navigation scenario flies one variant",
        ),
        ({}, "\n[start]\nn_m = [0.0, 1.0]\n", r"start: not used by a navigation scenario"),
        ({}, '\n[[faults]]\nkind = "ranger_dropouts"\n', r"faults\[0\]: ranger_dropouts needs probability"),
    ],
)
def test_a_bad_navigation_scenario_is_named_with_its_file_and_key(
    tmp_path: Path, sub: dict[str, str], extra: str, message: str
) -> None:
    text = SHIPPED
    for old, new in sub.items():
        assert old in text, old
        text = text.replace(old, new)
    p = tmp_path / "bad.toml"
    p.write_text(text.replace('"../../models/', f'"{ROOT}/models/') + extra)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    assert str(p) in str(exc.value) and re.search(message, str(exc.value)), str(exc.value)


def test_a_navigation_table_in_another_kind_of_scenario_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text(
        'kind = "landing"\n[navigation]\npreset = "quad"\n[[thresholds]]\nmetric = "runs.failed"\nmax = 0\n'
    )
    with pytest.raises(
        ScenarioError, match=r"navigation: only a navigation scenario has a \[navigation\] table"
    ):
        load_scenario(p)


def _quad_sha() -> str:
    sums = (ROOT / "models" / "policy" / "SHA256SUMS").read_text().splitlines()
    return next(line.split()[0] for line in sums if line.endswith("layered-rsac_quad.onnx"))


def test_the_mission_hold_check_says_what_holds_it_saw_when_none_matches() -> None:
    from hil.bench.checks import CHECKS
    from hil.bench.trace import RunTrace

    tr = RunTrace("001-fused", "fused", 1, "lockstep", (0.0, 0.0, 0.0), (5.0, 0.0), 3.0)
    tr.phases = [(1.0, "navigate"), (2.0, "navigate (hold: OBSTACLE_DISTANCE is 0.80 s old (limit 0.5 s))")]
    ok, detail = CHECKS["mission_hold"].fn(tr, {"contains": "no valid reading"})
    assert (
        not ok
        and "no mission hold with a reason containing 'no valid reading'" in detail
        and "0.80 s old" in detail
    )
    ok, detail = CHECKS["mission_hold"].fn(tr, {"contains": "s old"})
    assert ok and "2.00 s after the fault" in detail


def test_the_loop_supervisors_recoveries_are_counted_per_run_apart_from_holds(tmp_path: Path) -> None:
    from hil.bench.navigation import run_outcome
    from hil.bench.trace import RunTrace

    nav = load_scenario(scenario(tmp_path, QUAD_POLICY, _quad_sha(), first_map=SHORT_MAP)).navigation
    assert nav is not None
    tr = RunTrace("001-fused", "fused", 1, "lockstep", (0.0, 0.0, 0.0), (5.0, 0.0), 3.0)
    tr.phases = [
        (10.0, "navigate"),
        (14.0, "navigate (recover: loop)"),
        (16.0, "navigate"),
        (17.0, "navigate (hold: OBSTACLE_DISTANCE is 0.80 s old (limit 0.5 s))"),
        (17.2, "navigate"),
        (21.0, "navigate (recover: loop)"),
        (23.0, "navigate"),
        (25.0, "landing"),
    ]
    o = run_outcome(nav, tr, SHORT_MAP)
    assert (o.loop_recoveries, o.holds) == (2, 1)
    assert o.navigate_t_s == 10.0 and o.arrive_t_s == 25.0
