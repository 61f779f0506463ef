"""Lockstep and process mode reach the same verdict, and their metrics agree within stated tolerances.

Process mode runs the virtual autopilot and the real `edge run` daemon as two processes on UDP in real
time, so the two trajectories are not bit-identical (the daemon ticks on the wall clock and datagrams
cross the kernel): the tolerances below are what that timing jitter allows.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.bench.runner import run_scenario
from hil.bench.scenario import load_scenario

pytestmark = pytest.mark.realtime

# Stated tolerances (README "Lockstep vs process").
TOUCHDOWN_M = 0.10  # each axis, same run in both modes
DURATION_FRACTION = 0.2  # flight time, from arming to the disarm on the ground
FAULT_TIMING_S = 1.0  # the autopilot's failsafe LAND after the kill
NAV_PATH_FRACTION = 0.25  # navigation: the flown path (first policy step to the goal), same map


@pytest.mark.slow
def test_a_landing_gives_the_same_verdict_and_touchdown_in_both_modes(
    tiny_scenario: Path, tmp_path: Path
) -> None:
    scenario = load_scenario(tiny_scenario)
    lock = run_scenario(scenario, mode="lockstep", out_dir=tmp_path / "lockstep")
    proc = run_scenario(scenario, mode="process", out_dir=tmp_path / "process")
    assert lock.metrics["verdict"] == proc.metrics["verdict"] == "pass"
    a, b = lock.metrics["per_run"][0], proc.metrics["per_run"][0]
    assert a["mission_phase"] == b["mission_phase"] == "done"
    for axis in (0, 1):
        assert abs(a["touchdown_ned_m"][axis] - b["touchdown_ned_m"][axis]) <= TOUCHDOWN_M
    assert abs(a["flight_s"] - b["flight_s"]) <= DURATION_FRACTION * a["flight_s"]
    for m in (lock.metrics, proc.metrics):
        assert m["localization_mean_abs_error_m"]["fused"]["z"] < 0.03
    assert (tmp_path / "process" / "runs" / "001-fused" / "edge.toml").is_file()


@pytest.mark.slow
def test_an_edge_sigkill_is_survived_alike_in_both_modes_and_its_log_reads_back(tmp_path: Path) -> None:
    scenario = load_scenario("fault_edge_kill").with_runs(1, None)
    lock = run_scenario(scenario, mode="lockstep", out_dir=tmp_path / "lockstep")
    proc = run_scenario(scenario, mode="process", out_dir=tmp_path / "process")
    assert lock.metrics["verdict"] == proc.metrics["verdict"] == "pass", proc.metrics["per_run"][0]["reason"]
    land = []
    for m in (lock.metrics, proc.metrics):
        checks = {c["check"]: c["detail"] for c in m["per_run"][0]["checks"]}
        assert "recovered: True" in checks["log_reads_back"] or m is lock.metrics
        land.append(float(checks["mode_within"].split(" ")[3]))
    assert abs(land[0] - land[1]) <= FAULT_TIMING_S


@pytest.mark.slow
def test_a_navigation_run_gives_the_same_verdict_and_a_like_path_in_both_modes(tmp_path: Path) -> None:
    # The real `edge run` daemon loads the policy named in its generated config and flies it on the
    # vehicle process's OBSTACLE_DISTANCE over UDP.
    text = (Path(__file__).parents[3] / "hil" / "scenarios" / "navigation.toml").read_text()
    # Ideal sensors: no ranger dropouts, so no holds. The run ends 2 s after the disarm at the goal.
    text = text.replace('sensor_profile = "paper"', 'sensor_profile = "ideal"')
    text = text.replace('"../../models/', f'"{Path(__file__).parents[3]}/models/')
    p = tmp_path / "navigation.toml"
    p.write_text(text)
    scenario = load_scenario(p)
    lock = run_scenario(scenario, mode="lockstep", out_dir=tmp_path / "lockstep", only=(20,))
    proc = run_scenario(scenario, mode="process", out_dir=tmp_path / "process", only=(20,))
    assert lock.metrics["verdict"] == proc.metrics["verdict"] == "pass", proc.metrics["per_run"][0]["reason"]
    (a,), (b,) = lock.metrics["navigation_table"], proc.metrics["navigation_table"]
    assert a["success"] and b["success"] and a["holds"] == b["holds"] == 0
    assert abs(a["path_m"] - b["path_m"]) <= NAV_PATH_FRACTION * a["path_m"]
    assert a["crash"] == b["crash"] == "" and proc.metrics["per_run"][0]["mission_phase"] == "done"
    edge_toml = (tmp_path / "process" / "runs" / "020-fused" / "edge.toml").read_text()
    assert 'kind = "navigation"' in edge_toml and "layered-rsac_quad.onnx" in edge_toml
    assert "time_scale = 0.75" in edge_toml  # the scenario's mission keys reach the daemon's config
