"""Scenario files: every shipped one loads, and every kind of mistake is named with its file and key."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.bench.plan import parse_run_config, plan_toml
from hil.bench.runconfig import plan_runs
from hil.bench.scenario import ScenarioError, builtin_scenario_names, load_scenario

GOOD = """
name = "tiny"
kind = "landing"
runs = 2
variants = ["fused", "raw"]
[start]
n_m = [0.0, 4.0]
e_m = [0.0, 4.0]
[mission]
settle_s = 1.0
[[thresholds]]
metric = "runs.failed"
max = 0
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_every_shipped_scenario_loads_and_plans() -> None:
    names = builtin_scenario_names()
    assert {"landing", "localization", "fault_edge_kill", "fault_link_loss_30s"} <= set(names)
    for name in names:
        sc = load_scenario(name)
        specs = plan_runs(sc, "lockstep", Path("/nonexistent"))
        assert len(specs) == sc.runs * len(sc.variants)
        assert sc.thresholds, f"{name} has no thresholds: it could never fail"


def test_the_paper_scenarios_have_the_papers_shape() -> None:
    landing = load_scenario("landing")
    assert (landing.runs, landing.variants) == (18, ("fused", "raw", "vision"))
    assert landing.vision is not None and Path(landing.vision.model_path).is_file()
    assert (landing.mission.target_n_m, landing.mission.target_e_m, landing.mission.climb_alt_m) == (8, 8, 3)
    assert landing.sensor_profile == "paper"
    loc = load_scenario("localization")
    assert loc.runs == 9 and loc.target_at_start


def test_an_unknown_key_is_named_with_its_file_and_a_suggestion(tmp_path: Path) -> None:
    p = write(tmp_path, GOOD.replace("settle_s", "setle_s"))
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    assert str(p) in str(exc.value)
    assert "mission.setle_s: unknown key (did you mean 'settle_s'?)" in str(exc.value)


def test_a_wrong_type_is_named_with_the_value(tmp_path: Path) -> None:
    p = write(tmp_path, GOOD.replace("runs = 2", 'runs = "two"'))
    with pytest.raises(ScenarioError, match=r"s\.toml: runs: expected an integer, got a string 'two'"):
        load_scenario(p)


def test_the_daemon_configs_value_rules_hold_in_a_scenario_and_every_top_level_key_is_checked(
    tmp_path: Path,
) -> None:
    text = GOOD.replace("settle_s = 1.0", "settle_s = -1.0\nclimb_alt_m = 0.0").replace(
        "runs = 2", 'runs = 2\nseed = "one"\ntarget_at_start = 1'
    )
    text = text.replace("n_m = [0.0, 4.0]", "n_m = [4.0, 0.0]") + "\n[core.safety]\nmax_speed_mps = 0\n"
    with pytest.raises(ScenarioError) as exc:
        load_scenario(write(tmp_path, text))
    msg = str(exc.value)
    for part in (
        "seed: expected an integer, got a string 'one'",
        "target_at_start: expected a boolean, got an integer 1",
        "start.n_m: expected [low, high] with low <= high, got [4.0, 0.0]",
        "mission.settle_s: expected a value >= 0, got -1.0",
        "mission.climb_alt_m: expected a value > 0, got 0.0",
        "core.safety.max_speed_mps: expected a value > 0, got 0",
    ):
        assert part in msg


def test_a_missing_world_file_is_named(tmp_path: Path) -> None:
    p = write(tmp_path, 'world = "worlds/nowhere.toml"\n' + GOOD)
    with pytest.raises(ScenarioError, match=r"world: world file '.*nowhere\.toml' does not exist"):
        load_scenario(p)


def test_every_problem_of_a_bad_world_file_is_a_line_under_world(tmp_path: Path) -> None:
    world = (Path(__file__).parents[3] / "hil" / "worlds" / "empty.toml").read_text()
    world = world.replace("[arena]", "colour = 1\n[arena]", 1) + '\n[wind]\ngust_tau_s = "long"\n'
    write(tmp_path, world, "mine.toml")
    with pytest.raises(ScenarioError) as exc:
        load_scenario(write(tmp_path, 'world = "mine.toml"\n' + GOOD))
    lines = str(exc.value).splitlines()
    assert len(lines) == 2 and all(line.startswith(f"{tmp_path / 's.toml'}: world: ") for line in lines)
    assert "mine.toml: colour: unknown key" in lines[0]
    assert "mine.toml: wind.gust_tau_s: expected a number, got a string 'long'" in lines[1]


def test_a_world_file_beside_the_scenario_is_found(tmp_path: Path) -> None:
    world = (Path(__file__).parents[3] / "hil" / "worlds" / "empty.toml").read_text()
    write(tmp_path, world, "mine.toml")
    sc = load_scenario(write(tmp_path, 'world = "mine.toml"\n' + GOOD))
    assert sc.world.name == "empty"


def test_every_problem_is_reported_at_once(tmp_path: Path) -> None:
    text = GOOD.replace('kind = "landing"', 'kind = "landng"').replace("[start]", "colour = 3\n[start]")
    text += '\n[[faults]]\nkind = "gps_glich"\n[[expect]]\ncheck = "no_crsh"\n'
    with pytest.raises(ScenarioError) as exc:
        load_scenario(write(tmp_path, text))
    msg = str(exc.value)
    for part in (
        "kind: unknown kind 'landng' (did you mean 'landing'?)",
        "colour: unknown key",
        "faults[0].kind: unknown fault 'gps_glich' (did you mean 'gps_glitch'?)",
        "expect[0].check: unknown check 'no_crsh' (did you mean 'no_crash'?)",
    ):
        assert part in msg


def test_a_fault_without_what_it_needs_is_refused(tmp_path: Path) -> None:
    text = GOOD + '\n[[faults]]\nkind = "link_loss"\n'
    with pytest.raises(ScenarioError, match=r"faults\[0\]: link_loss needs duration_s > 0"):
        load_scenario(write(tmp_path, text))


def test_a_bad_core_parameter_is_refused_by_its_own_validator(tmp_path: Path) -> None:
    text = GOOD + "\n[core.horizontal]\nvel_sigma_mps = -1.0\n"
    with pytest.raises(ScenarioError, match=r"core\.horizontal: .*vel_sigma_mps"):
        load_scenario(write(tmp_path, text))


def test_not_toml_and_no_file_are_config_errors(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(write(tmp_path, "runs = = 3"))
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "absent.toml")
    with pytest.raises(ScenarioError, match=r"no scenario 'landin' \(did you mean 'landing'\?\)"):
        load_scenario("landin")


def test_runs_share_a_seed_across_variants_and_the_run_config_rebuilds_the_core(tmp_path: Path) -> None:
    sc = load_scenario(write(tmp_path, GOOD))
    specs = plan_runs(sc, "lockstep", tmp_path / "out")
    assert [s.run_id for s in specs] == ["001-fused", "001-raw", "002-fused", "002-raw"]
    assert specs[0].seed == specs[1].seed != specs[2].seed
    assert specs[0].start_ned_m == specs[1].start_ned_m
    cfg = parse_run_config(plan_toml(specs[1]), "run.toml")
    assert cfg.core.position_source == "raw"
    assert cfg.mission.settle_s == 1.0
    assert cfg.bench["rerun"].endswith("--only 1 --mode lockstep")
    again = plan_runs(sc, "lockstep", tmp_path / "out", only=(2,))
    assert [s.run_id for s in again] == ["002-fused", "002-raw"] and again[0].seed == specs[2].seed
