"""`hil bench`: exit codes, the output directory, re-running one run alone, and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.bench.cli import main
from hil.bench.trace import RunTrace


def test_bench_list_names_every_shipped_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "list"]) == 0
    out = capsys.readouterr().out
    assert "landing" in out and "localization" in out and "fault_edge_kill" in out


def test_a_passing_run_writes_a_complete_output_directory_and_exits_0(
    tiny_scenario: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(["bench", "run", str(tiny_scenario), "--out", str(out), "--no-progress"]) == 0
    assert "tiny_landing: PASS" in capsys.readouterr().out
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] and m["verdict"] == "pass" and m["schema"] == "hil.bench.metrics/1"
    for key in ("landing_deviation_mean_abs_m", "landing_table", "runs", "per_run", "thresholds", "paper"):
        assert key in m
    # The error budget's three terms add up to the landing deviation, run by run and so in the rms.
    budget = m["landing_error_budget_m"]["fused"]
    row = m["landing_table"]["fused"][0]
    for i, axis in enumerate(("x", "y")):
        total = budget["total"][axis]["rms"]
        assert total == pytest.approx(abs(row["signed_deviation_m"][i]), abs=1e-9)
        parts = [budget[k][axis]["rms"] for k in ("steering", "estimate_error", "handover_drift")]
        assert max(parts) <= sum(parts) and total <= sum(parts) + 1e-9
    report = (out / "report.md").read_text()
    assert "touchdown.png" in report and (out / "touchdown.png").stat().st_size > 1000
    assert "Where the touchdown error comes from" in report
    run = out / "runs" / "001-fused"
    for name in ("run.toml", "trace.json", "flight.tlog", "flight/metadata.yaml", "flight/flight.mcap"):
        assert (run / name).is_file(), name
    assert not (out / "INCOMPLETE").exists()
    assert (out / "scenario.toml").read_text() == tiny_scenario.read_text()
    assert not list(tmp_path.glob(".out.incomplete-*"))


def test_one_run_re_run_alone_flies_the_same_flight(tiny_scenario: Path, tmp_path: Path) -> None:
    text = tiny_scenario.read_text().replace("runs = 1", "runs = 2")
    tiny_scenario.write_text(text)
    both, alone = tmp_path / "both", tmp_path / "alone"
    assert main(["bench", "run", str(tiny_scenario), "--out", str(both), "--no-progress"]) == 0
    assert (
        main(["bench", "run", str(tiny_scenario), "--out", str(alone), "--only", "2", "--no-progress"]) == 0
    )
    a = RunTrace.read(both / "runs" / "002-fused" / "trace.json")
    b = RunTrace.read(alone / "runs" / "002-fused" / "trace.json")
    assert a.touchdown_ned_m == b.touchdown_ned_m and a.samples == b.samples
    assert not (alone / "runs" / "001-fused").exists()
    rerun = json.loads((both / "metrics.json").read_text())["per_run"][1]["rerun"]
    assert rerun.endswith("--seed 11 --only 2 --mode lockstep")


def test_a_failing_threshold_exits_1(
    tiny_scenario: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tiny_scenario.write_text(tiny_scenario.read_text().replace("max = 0.25", "max = 0.0"))
    assert main(["bench", "run", str(tiny_scenario), "--out", str(tmp_path / "o"), "--no-progress"]) == 1
    out = capsys.readouterr().out
    assert "FAIL landing_deviation_mean_abs_m.fused.x" in out
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["verdict"] == "fail"


def test_a_bad_scenario_exits_2_naming_file_and_key_and_writes_nothing(
    tiny_scenario: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tiny_scenario.write_text(tiny_scenario.read_text().replace("settle_s = 1.0", "settle_s = true"))
    out = tmp_path / "o"
    assert main(["bench", "run", str(tiny_scenario), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert str(tiny_scenario) in err and "mission.settle_s: expected a number, got a boolean True" in err
    assert list(tmp_path.iterdir()) == [tiny_scenario]


def test_a_ray_address_that_does_not_answer_exits_2_at_once(
    tiny_scenario: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["bench", "run", str(tiny_scenario), "--ray", "127.0.0.1:9", "--out", str(tmp_path / "o")])
    assert code == 2
    err = capsys.readouterr().err
    assert "--ray 127.0.0.1:9: no Ray cluster answers at 127.0.0.1:9" in err
    assert not (tmp_path / "o").exists() and not list(tmp_path.glob(".o.incomplete-*"))
    assert main(["bench", "run", str(tiny_scenario), "--ray", "nohost", "--out", str(tmp_path / "o")]) == 2


def test_an_existing_output_directory_is_never_overwritten(tiny_scenario: Path, tmp_path: Path) -> None:
    (tmp_path / "o").mkdir()
    assert main(["bench", "run", str(tiny_scenario), "--out", str(tmp_path / "o")]) == 2
    assert main(["bench", "run", str(tiny_scenario), "--only", "5", "--out", str(tmp_path / "p")]) == 2


def test_a_bench_run_that_dies_midway_leaves_only_a_directory_marked_incomplete(
    tiny_scenario: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import hil.bench.runner as runner

    def dies(spec: object) -> object:
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "execute_run", dies)
    out = tmp_path / "o"
    with pytest.raises(KeyboardInterrupt):
        main(["bench", "run", str(tiny_scenario), "--out", str(out), "--no-progress"])
    assert not out.exists()
    (staging,) = tmp_path.glob(".o.incomplete-*")
    assert (staging / "INCOMPLETE").is_file() and not (staging / "metrics.json").exists()
