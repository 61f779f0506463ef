"""Tiny-budget runs of every algorithm: they train, evaluate, checkpoint, resume and export (seconds each)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file

from edge.policy.runtime import load_policy
from hil.cli import main
from hil.errors import ConfigError
from hil.learn.nav import train_layered_rsac, train_rsac, train_sb3
from hil.learn.nav.classical import planner_params_path, run_classical
from hil.learn.nav.evaluate import evaluate
from hil.learn.nav.maps import eval_seeds
from hil.learn.nav.presets import preset
from hil.learn.nav.runs import RunDir, read_curves

TINY = {
    "steps": 240,
    "workers": 4,
    "eval_every": 120,
    "eval_maps": 4,
    "learning_starts": 80,
    "progress": False,
    "replay_size": 600,
}
NET = {"hidden": 8, "head": (8,), "burn_in": 2, "train_len": 3, "batch": 4, "updates_per_step": 1}


def check_run(path: Path, steps: int) -> list[dict[str, float]]:
    rows = read_curves(path / "curves.csv")
    assert rows[0]["env_steps"] == 0 and rows[-1]["env_steps"] >= steps
    assert all(0.0 <= r["success_rate"] <= 1.0 and r["episodes"] == 4 for r in rows)
    cfg = json.loads((path / "config.json").read_text())
    assert cfg["seed"] == 3 and cfg["commits"] and "preset" in cfg
    assert (path / "checkpoint" / "tensors.safetensors").is_file()
    return rows


def check_policy(path: Path) -> None:
    for line in (path / "policy.sha256").read_text().splitlines():
        sha, name = line.split()
        rt = load_policy(path / name, sha)
        assert rt.step_array(np.zeros(13, np.float32)).shape == (2,)
    # Every evaluation left a snapshot of the policy file; the last one holds the exported weights.
    snaps = RunDir(path).snapshots()
    assert list(snaps) == [int(r["env_steps"]) for r in read_curves(path / "curves.csv")]
    last, final = load_file(str(snaps[max(snaps)])), load_file(str(path / "policy.safetensors"))
    assert last.keys() == final.keys() and all(np.array_equal(last[k], final[k]) for k in final)


@pytest.mark.parametrize(("selector", "prior"), [("learned", True), ("rule", False)])
def test_layered_rsac_trains_resumes_and_exports(tmp_path: Path, selector: str, prior: bool):
    a = train_layered_rsac.Args(
        preset="quad",
        seed=3,
        run_root=tmp_path,
        selector=selector,
        use_prior=prior,
        **TINY,
        **NET,  # type: ignore[arg-type]
    )
    half = train_layered_rsac.main(train_layered_rsac.Args(**{**a.__dict__, "steps": 120}))
    path = train_layered_rsac.main(a)
    assert path == half  # the second call resumed the first run
    rows = check_run(path, 240)
    assert [r["env_steps"] for r in rows] == [0, 120, 240]
    assert rows[-1]["updates"] > 0
    check_policy(path)


def test_plain_rsac_trains_and_exports(tmp_path: Path):
    path = train_rsac.main(train_rsac.Args(preset="paper", seed=3, run_root=tmp_path, **TINY, **NET))  # type: ignore[arg-type]
    check_run(path, 240)
    check_policy(path)
    # The same seed gives the same run: the same curves and bit-identical weights.
    again = train_rsac.main(
        train_rsac.Args(preset="paper", seed=3, run_root=tmp_path / "again", **TINY, **NET)  # type: ignore[arg-type]
    )
    assert (again / "policy.sha256").read_text() == (path / "policy.sha256").read_text()
    rows = [[v for k, v in r.items() if k != "wall_s"] for r in read_curves(path / "curves.csv")]
    np.testing.assert_equal(
        rows, [[v for k, v in r.items() if k != "wall_s"] for r in read_curves(again / "curves.csv")]
    )


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_sb3_baselines_train_resume_and_evaluate(tmp_path: Path, algo: str):
    args = {
        "algo": algo,
        "preset": "quad",
        "seed": 3,
        "run_root": tmp_path,
        "history": 3,
        "batch": 8,
        "updates_per_step": 1,
        **TINY,
    }
    first = train_sb3.main(train_sb3.Args(**{**args, "steps": 120}))  # type: ignore[arg-type]
    path = train_sb3.main(train_sb3.Args(**args))  # type: ignore[arg-type]
    assert path == first
    rows = check_run(path, 240)
    steps = [r["env_steps"] for r in rows]
    assert steps == sorted(set(steps))
    # The last checkpoint, evaluated again from the run directory, gives the run's last figures.
    policy, preset_name = train_sb3.policy_from_run(path)
    res = evaluate(policy, preset(preset_name), eval_seeds(4))
    assert res.success_rate == rows[-1]["success_rate"]
    np.testing.assert_equal(res.mean_extra_ratio, rows[-1]["extra_distance_ratio"])


def test_nav_eval_reads_a_run_directory_and_refuses_a_folder_that_is_not_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    path = train_rsac.main(train_rsac.Args(preset="quad", seed=3, run_root=tmp_path, **TINY, **NET))  # type: ignore[arg-type]
    assert main(["nav-eval", "--run", str(path), "--maps", "4"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["preset"] == "quad" and out["episodes"] == 4
    assert out["policy"] == str(path / "policy.safetensors")
    assert main(["nav-eval", "--run", str(tmp_path / "nothing")]) == 2
    assert "not a run directory" in capsys.readouterr().err
    (path / "policy.safetensors").unlink()  # as a run stopped before its end has it
    assert main(["nav-eval", "--run", str(path)]) == 2
    assert "a 'rsac' run without policy.safetensors" in capsys.readouterr().err
    # A policy file the edge runtime refuses is an error message, not a traceback.
    (tmp_path / "bad.safetensors").write_bytes(b"garbage")
    assert main(["nav-eval", "--policy", str(tmp_path / "bad.safetensors"), "--sha256", "00"]) == 2
    assert "sha256 '00' is not 64 hex digits" in capsys.readouterr().err
    assert main(["nav-eval", "--policy", str(tmp_path / "bad.safetensors"), "--sha256", "0" * 64]) == 2
    assert "bad.safetensors" in capsys.readouterr().err


@pytest.mark.parametrize("algo", ["prior", "planner"])
def test_the_classical_baselines_evaluate_once(tmp_path: Path, algo: str):
    path = run_classical(algo, "quad", seed=3, run_root=tmp_path, eval_maps=4, tune_maps=4, candidates=2)
    rows = read_curves(path / "curves.csv")
    assert len(rows) == 1 and rows[0]["episodes"] == 4
    if algo == "planner":
        assert json.loads((path / "planner.json").read_text())["field_params"]
        assert len(json.loads((path / "tuning.json").read_text())) == 2


def test_a_planner_file_guides_layered_rsac_in_behaviour_or_loss_and_a_bad_one_is_refused(tmp_path: Path):
    planner = planner_params_path("quad")
    common = {"preset": "quad", "seed": 3, "selector": "learned", **TINY, **NET, "steps": 120}
    hand_set = train_layered_rsac.main(train_layered_rsac.Args(run_root=tmp_path / "a", **common))  # type: ignore[arg-type]
    guided = train_layered_rsac.main(
        train_layered_rsac.Args(run_root=tmp_path / "b", prior_gains=str(planner), **common)  # type: ignore[arg-type]
    )
    assert json.loads((guided / "config.json").read_text())["args"]["prior_gains"] == str(planner)
    # Same seed, other prior: other behaviour actions, so other weights.
    assert (guided / "policy.sha256").read_text() != (hand_set / "policy.sha256").read_text()
    # The prior in the actors' loss as well: same behaviour at the first step, other gradients.
    pulled = train_layered_rsac.main(
        train_layered_rsac.Args(run_root=tmp_path / "d", prior_gains=str(planner), prior_kl=True, **common)  # type: ignore[arg-type]
    )
    assert json.loads((pulled / "config.json").read_text())["args"]["prior_kl"] is True
    assert (pulled / "policy.sha256").read_text() != (guided / "policy.sha256").read_text()
    bad = tmp_path / "planner.json"
    bad.write_text('{"gains": {}}')
    for path, why in (
        (bad, "'field_params'"),
        (tmp_path / "missing.json", "No such file"),
        (planner_params_path("paper"), "tuned for preset 'paper', not 'quad'"),
    ):
        with pytest.raises(ConfigError, match=rf"planner parameters {re.escape(str(path))}: .*{why}"):
            train_layered_rsac.main(
                train_layered_rsac.Args(run_root=tmp_path / "c", prior_gains=str(path), **common)  # type: ignore[arg-type]
            )
    assert not (tmp_path / "c").exists()


def test_reward_changes_apply_from_the_step_asked_and_a_switch_without_changes_is_refused(tmp_path: Path):
    common = {"preset": "quad", "seed": 3, "selector": "learned", **TINY, **NET, "run_root": tmp_path}
    path = train_layered_rsac.main(
        train_layered_rsac.Args(reward=(("step_cost", 3.0),), reward_from=120, tag="late", **common)  # type: ignore[arg-type]
    )
    _, _, replay = RunDir(path).load_checkpoint()
    approach = replay["rew"][:, : int(replay["written"][0]), 1]  # [workers, vector steps]
    assert approach.shape[1] == 60  # 240 env steps of 4 workers; the switch after 30 vector steps
    assert approach[:, 30:].mean() < approach[:, :30].mean() - 2.0  # paid 3 a step from then on, 0.01 before
    assert json.loads((path / "config.json").read_text())["args"]["reward_from"] == 120
    for bad, why in (({"reward_from": -5}, "reward_from -5"), ({"reward_from": 100}, "reward_from 100")):
        with pytest.raises(ConfigError, match=why):
            train_layered_rsac.main(train_layered_rsac.Args(**{**common, "run_root": tmp_path / "x", **bad}))  # type: ignore[arg-type]
    assert not (tmp_path / "x").exists()
