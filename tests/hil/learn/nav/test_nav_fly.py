"""`nav-fly` flies a policy file through the bench's `navigation` scenario and sums it up as JSON."""

from __future__ import annotations

import json
from pathlib import Path

from hil.learn.nav.cli import main

MODELS = Path(__file__).resolve().parents[4] / "models" / "policy"


def test_nav_fly_runs_the_navigation_scenario_for_the_file_and_writes_the_summary(tmp_path: Path) -> None:
    sums = dict(reversed(line.split()) for line in (MODELS / "SHA256SUMS").read_text().splitlines())
    policy = MODELS / "layered-rsac_quad.onnx"
    out, bench = tmp_path / "fly.json", tmp_path / "bench" / "fly"
    argv = ["nav-fly", "--policy", str(policy), "--sha256", sums[policy.name], "--runs", "1"]
    argv += ["--first-map", "1000000019"]  # a short held-out map
    assert main([*argv, "--out", str(out), "--bench-out", str(bench)]) == 0
    r = json.loads(out.read_text())
    assert r["runs"] == 1 and r["verdict"] == "pass" and r["bench_success_rate"] == 1.0
    assert r["kinematic_success_rate"] == 1.0 and r["episodes"][0]["seed"] == 1_000_000_019
    assert r["bench_report"] == str(bench / "report.md") and (bench / "paths.png").is_file()
    scenario = (tmp_path / "bench" / "fly.toml").read_text()
    assert 'kind = "navigation"' in scenario and 'sensor_profile = "ideal"' in scenario


def test_nav_fly_with_an_unknown_preset_is_a_usage_error(tmp_path: Path) -> None:
    argv = ["nav-fly", "--policy", "p.onnx", "--sha256", "0" * 64, "--preset", "qaud"]
    assert main([*argv, "--bench-out", str(tmp_path / "b")]) == 2
    assert not (tmp_path / "b").exists()
