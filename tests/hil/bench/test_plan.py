"""The run plan: resolved once per run from one reading of the scenario, immutable, recorded as run.toml,
read back equal, and a run flown again from it alone flies the same flight."""

from __future__ import annotations

import dataclasses
import json
import pickle
from pathlib import Path

import pytest

import hil.bench.runconfig as runconfig
import hil.bench.scenario as scenario_module
from hil.bench.cli import main
from hil.bench.plan import PlanError, parse_plan, parse_run_config, plan_toml
from hil.bench.runconfig import plan_runs
from hil.bench.scenario import load_scenario
from hil.bench.trace import RunTrace
from hil.replay.flight import build_core

TWO_RUNS = """
name = "two_runs"
kind = "landing"
runs = 2
variants = ["fused", "raw"]
world = "arena"
[start]
n_m = [6.0, 7.0]
e_m = [6.0, 7.0]
[mission]
arrive_radius_m = 0.2
[[faults]]
kind = "packet_loss"
trigger = "airborne"
probability = 0.1
duration_s = 2.0
[[expect]]
check = "no_crash"
[[thresholds]]
metric = "runs.failed"
max = 0
"""


def test_the_scenario_is_read_once_and_each_run_is_resolved_once(
    tiny_scenario: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    tiny_scenario.write_text(tiny_scenario.read_text().replace("runs = 1", "runs = 2"))
    reads: list[Path] = []
    resolved: list[str] = []
    parse, resolve = scenario_module.parse_scenario, runconfig.resolve_run

    def counting_parse(data: object, path: Path, text: str) -> object:
        reads.append(path)
        return parse(data, path, text)  # type: ignore[arg-type]

    def counting_resolve(*args: object, **kwargs: object) -> object:
        resolved.append(f"{kwargs['index']}-{kwargs['variant']}")
        return resolve(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(scenario_module, "parse_scenario", counting_parse)
    monkeypatch.setattr(runconfig, "resolve_run", counting_resolve)
    assert main(["bench", "run", str(tiny_scenario), "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    assert reads == [tiny_scenario]
    assert resolved == ["0-fused", "1-fused"]


def test_a_plan_is_immutable_and_crosses_process_boundaries_unchanged(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text(TWO_RUNS)
    plan = plan_runs(load_scenario(p), "lockstep", tmp_path / "out")[1]
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.seed = 3  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.vehicles[0].start_ned_m = (0.0, 0.0, 0.0)  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.vehicles[0].core.safety.max_speed_mps = 9.0  # type: ignore[misc]
    assert all(isinstance(x, tuple) for x in (plan.vehicles, plan.faults, plan.expect, plan.world.obstacles))
    assert isinstance(plan.expect[0].params, tuple)
    assert pickle.loads(pickle.dumps(plan)) == plan


def test_a_plan_round_trips_through_its_run_toml_and_its_flight_log_config(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text(TWO_RUNS)
    for plan in plan_runs(load_scenario(p), "lockstep", tmp_path / "out"):
        text = plan_toml(plan)
        again, vehicle = parse_plan(text, "run.toml", plan.out_dir)
        assert again == plan and vehicle is None
        assert plan_toml(again) == text
        logged, vehicle = parse_plan(plan_toml(plan, "uav1"), "flight config", plan.out_dir)
        assert logged == plan and vehicle == "uav1"
        cfg = parse_run_config(text, "run.toml")
        assert cfg.core == plan.vehicles[0].core and cfg.mission == plan.vehicles[0].mission
        assert cfg.bench["rerun"].endswith(f"--only {plan.index + 1} --mode lockstep")
        core, _, source, bench = build_core(plan_toml(plan, "uav1"), "flight config")
        assert source == "bench" and core.config == plan.vehicles[0].core and bench["sysid"] == 1


def test_a_run_toml_with_an_unknown_key_or_a_bad_value_is_refused_naming_the_key(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text(TWO_RUNS)
    text = plan_toml(plan_runs(load_scenario(p), "lockstep", tmp_path / "out")[0])
    with pytest.raises(
        PlanError,
        match=r"run.toml: vehicles\[0\]\.core\.safety\.fence_max_hight_m: unknown key "
        r"\(did you mean .fence_max_height_m.\?\)",
    ):
        parse_plan(text.replace("fence_max_height_m", "fence_max_hight_m"), "run.toml")
    with pytest.raises(PlanError, match=r"run.toml: vehicles\[0\]\.sysid: expected an integer, got a string"):
        parse_plan(text.replace("sysid = 1", 'sysid = "one"'), "run.toml")
    with pytest.raises(PlanError, match=r"not a hil\.bench\.plan/1 run plan"):
        parse_plan("[bench]\nschema = 'x'\n", "run.toml")
    with pytest.raises(PlanError, match=r"run.toml: extra: unknown table \(a newer or older bench\?\)"):
        parse_plan(text + "\n[extra]\nx = 1\n", "run.toml")


def test_a_run_toml_with_several_problems_names_every_one_at_once(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text(TWO_RUNS)
    text = plan_toml(plan_runs(load_scenario(p), "lockstep", tmp_path / "out")[0])
    bad = (
        text.replace("sysid = 1", 'sysid = "one"')
        .replace('kind = "fixed_point_landing"', 'kind = "fixed_point_landin"')
        .replace("vel_sigma_mps = ", "vel_sigma_mps = -")
        .replace('kind = "packet_loss"', "kind = 3")
        .replace("tick_hz = ", "tick_hz = true\nold_tick_hz = ")
    )
    with pytest.raises(PlanError) as info:
        parse_plan(bad, "run.toml")
    lines = str(info.value).splitlines()
    assert all(line.startswith("run.toml: ") for line in lines)
    problems = "\n".join(lines)
    assert "vehicles[0].sysid: expected an integer, got a string 'one'" in problems
    assert "vehicles[0].mission.kind: unknown mission kind 'fixed_point_landin' (did you mean" in problems
    assert "vehicles[0].core.horizontal: HorizontalFilterParams.vel_sigma_mps must be > 0" in problems
    assert "faults[0].kind: expected a string, got an integer 3" in problems
    assert "run.tick_hz: expected a number, got a boolean True" in problems
    assert "run.old_tick_hz: unknown key (did you mean 'tick_hz'?)" in problems
    assert len(lines) == 6, problems


def test_a_run_flown_again_from_its_recorded_plan_flies_the_same_truth(
    tiny_scenario: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(["bench", "run", str(tiny_scenario), "--out", str(out), "--no-progress"]) == 0
    run = out / "runs" / "001-fused"
    # The scenario file is not needed any more: the plan holds everything the run flew.
    tiny_scenario.unlink()
    again = tmp_path / "again"
    assert main(["bench", "rerun", str(run / "run.toml"), "--out", str(again)]) == 0
    assert "tiny_landing run 001-fused (lockstep): OK" in capsys.readouterr().out
    a, b = RunTrace.read(run / "trace.json"), RunTrace.read(again / "trace.json")
    assert a.samples == b.samples and a.touchdown_ned_m == b.touchdown_ned_m and a.phases == b.phases
    assert (again / "run.toml").read_text() == (run / "run.toml").read_text()
    assert (again / "flight.tlog").read_bytes() == (run / "flight.tlog").read_bytes()
    m = json.loads((out / "metrics.json").read_text())
    assert m["per_run"][0]["dir"] == "runs/001-fused"


def test_rerun_refuses_what_is_not_a_plan_and_an_existing_output(tmp_path: Path) -> None:
    bad = tmp_path / "run.toml"
    bad.write_text("[run]\nschema = 'hil.bench.plan/1'\n")
    assert main(["bench", "rerun", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert main(["bench", "rerun", str(tmp_path / "absent.toml"), "--out", str(tmp_path / "o")]) == 2
