"""`hil nav-select`: a run's snapshots flown on the tuning maps, the rule's choice written as selected.*."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file

from edge.policy.runtime import load_policy
from hil.cli import main
from hil.errors import ConfigError
from hil.learn.nav import train_rsac
from hil.learn.nav.evaluate import evaluate
from hil.learn.nav.maps import tune_seeds
from hil.learn.nav.presets import preset
from hil.learn.nav.runs import RunDir
from hil.learn.nav.runtime_policy import RuntimeBatchPolicy
from hil.learn.nav.selection import SelectionRule, choose

TINY = {"steps": 240, "workers": 4, "eval_every": 80, "eval_maps": 3, "learning_starts": 40}
NET = {"hidden": 8, "head": (8,), "burn_in": 2, "train_len": 3, "batch": 4, "updates_per_step": 1}


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("runs")
    return train_rsac.main(
        train_rsac.Args(preset="quad", seed=5, run_root=root, progress=False, replay_size=600, **TINY, **NET)  # type: ignore[arg-type]
    )


def row(step: int, success: float, ratio: float) -> dict[str, float]:
    return {"env_steps": step, "success_rate": success, "extra_distance_ratio": ratio}


def test_the_rule_takes_the_shortest_path_among_the_successful_else_the_most_successful():
    rows = [row(5, 1.0, 0.30), row(10, 0.99, 0.12), row(15, 0.97, 0.05), row(20, 1.0, 0.20)]
    assert choose(rows, 0.98)["env_steps"] == 10  # 15 is shorter but under the success bar
    assert choose(rows, 0.0)["env_steps"] == 15
    assert choose(rows, 1.0)["env_steps"] == 20
    # None at the bar: the most successful; a success-free snapshot (ratio NaN) never wins on its ratio.
    low = [row(5, 0.5, 0.1), row(10, 0.7, 0.4), row(15, 0.0, math.nan)]
    assert choose(low, 0.98)["env_steps"] == 10
    assert choose([row(5, 0.0, math.nan), row(10, 0.0, math.nan)], 0.98)["env_steps"] == 10
    with pytest.raises(ConfigError, match="no candidate"):
        choose([], 0.98)


def test_nav_select_writes_the_chosen_snapshot_and_nav_eval_flies_it(
    trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    run_dir = tmp_path / trained.name
    shutil.copytree(trained, run_dir)
    snaps = RunDir(run_dir).snapshots()
    assert list(snaps) == [0, 80, 160, 240]
    final_sums = (run_dir / "policy.sha256").read_text()

    assert (
        main(["nav-select", "--run", str(run_dir), "--last", "3", "--maps", "4", "--min-success", "0"]) == 0
    )
    out = capsys.readouterr().out
    record = json.loads((run_dir / "selection.json").read_text())
    assert [r["env_steps"] for r in record["rows"]] == [80, 160, 240]  # the last three
    assert record["chosen"] == choose(record["rows"], 0.0) and "<- chosen" in out
    chosen = record["env_steps"]

    # Each candidate's row is that snapshot flown on the tuning maps, never the held-out ones.
    pol = RuntimeBatchPolicy.load(snaps[chosen], record["chosen"]["sha256"])
    res = evaluate(pol, preset("quad"), tune_seeds(4))
    assert res.success_rate == record["chosen"]["success_rate"]
    np.testing.assert_equal(res.mean_extra_ratio, record["chosen"]["extra_distance_ratio"])

    # selected.* hold the chosen snapshot's weights, say why, and join (not replace) the run's digests.
    sums = (run_dir / "policy.sha256").read_text()
    assert sums.startswith(final_sums) and "selected.onnx" in sums and "selected.safetensors" in sums
    want = load_file(str(snaps[chosen]))
    got = load_file(str(run_dir / "selected.safetensors"))
    assert got.keys() == want.keys() and all(np.array_equal(got[k], want[k]) for k in want)
    for name in ("selected.onnx", "selected.safetensors"):
        rt = load_policy(run_dir / name, record["files"][name])
        assert rt.spec.info["selected"]["env_steps"] == chosen
        assert rt.spec.info["selected"]["maps"].startswith("tune_seeds(4)")

    assert main(["nav-eval", "--run", str(run_dir), "--selected", "--maps", "3"]) == 0
    flown = json.loads(capsys.readouterr().out)
    assert flown["policy"] == str(run_dir / "selected.safetensors") and flown["episodes"] == 3


def test_nav_select_refuses_what_it_cannot_choose_from(
    trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    run_dir = tmp_path / trained.name
    shutil.copytree(trained, run_dir)

    def refused(*argv: str) -> str:
        assert main(list(argv)) == 2
        return capsys.readouterr().err

    assert "not a run directory" in refused("nav-select", "--run", str(tmp_path / "nothing"))
    assert "--last 0: expected >= 1" in refused("nav-select", "--run", str(run_dir), "--last", "0")
    assert "--maps 0: expected >= 1" in refused("nav-select", "--run", str(run_dir), "--maps", "0")
    assert "--min-success 1.5: expected a rate" in refused(
        "nav-select", "--run", str(run_dir), "--min-success", "1.5"
    )
    # Before nav-select there is no selected file to fly; --selected means nothing without a run.
    assert "run `hil nav-select --run` on it first" in refused(
        "nav-eval", "--run", str(run_dir), "--selected"
    )
    assert "--selected needs --run" in refused("nav-eval", "--selected", "--algo", "planner")
    # A corrupt snapshot is named; nothing is written.
    snaps = RunDir(run_dir).snapshots()
    snaps[240].write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{not json")
    err = refused("nav-select", "--run", str(run_dir), "--last", "1", "--maps", "2")
    assert str(snaps[240]) in err and "corrupt snapshot" in err
    assert not (run_dir / "selection.json").exists() and not (run_dir / "selected.safetensors").exists()
    # A run without snapshots (SB3, or begun before they were written).
    shutil.rmtree(run_dir / "snapshots")
    assert "no snapshots/policy_*.safetensors" in refused("nav-select", "--run", str(run_dir))


def test_the_rule_refuses_bad_settings_directly():
    with pytest.raises(ConfigError, match="--last -2"):
        SelectionRule(last=-2)
