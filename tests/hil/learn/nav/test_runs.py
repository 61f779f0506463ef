"""Run directories keep the curves' columns a run began with, across code versions and resumes."""

from __future__ import annotations

from pathlib import Path

from hil.learn.nav.runs import CURVE_FIELDS, RunDir, read_curves

OLD_HEADER = "env_steps,success_rate,extra_distance_ratio,episodes"


def test_a_run_begun_by_older_code_goes_on_in_its_columns_and_resumes_in_them(tmp_path: Path):
    run = RunDir(tmp_path)
    run.curves_path.write_text(f"{OLD_HEADER}\n0,0.0,nan,4\n100,0.5,0.2,4\n")
    row = {f: 1.0 for f in CURVE_FIELDS} | {"env_steps": 200.0, "success_rate": 0.75}
    run.append_curve(row)
    lines = run.curves_path.read_text().splitlines()
    assert lines[0] == OLD_HEADER and lines[-1] == "200.0,0.75,1.0,1.0"
    run.truncate_curves(100)
    assert run.curves_path.read_text().splitlines() == [OLD_HEADER, "0,0.0,nan,4", "100,0.5,0.2,4"]
    assert [r["env_steps"] for r in read_curves(run.curves_path)] == [0.0, 100.0]


def test_a_new_run_writes_every_column(tmp_path: Path):
    run = RunDir(tmp_path)
    run.append_curve({f: 0.0 for f in CURVE_FIELDS})
    assert run.curves_path.read_text().splitlines()[0] == ",".join(CURVE_FIELDS)
    assert "extra_distance_ratio_terminal" in CURVE_FIELDS
