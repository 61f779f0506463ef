"""Navigation over the whole arena: the arena preset, distance-first maps, and nav-eval per distance band."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from edge.policy.observation import features
from hil.cli import main
from hil.errors import ConfigError
from hil.learn.nav.maps import eval_seeds, generate_episode
from hil.learn.nav.presets import ARENA, PAPER, PAPER_BANDS_M, band_presets, with_env

MODELS = Path(__file__).parents[4] / "models" / "policy"


def sha_of(name: str) -> str:
    for line in (MODELS / "SHA256SUMS").read_text().splitlines():
        sha, file = line.split()
        if file == name:
            return sha
    raise AssertionError(name)


def test_distance_first_maps_spread_the_distance_over_the_band_and_keep_start_and_goal_in_the_square():
    top = band_presets(ARENA, (1900.0, 2600.0))[0]
    eps = [generate_episode(top, s) for s in eval_seeds(60)]
    d = np.array([e.straight_m for e in eps])
    assert d.min() >= 1900.0 and d.max() <= 2600.0 and d.mean() > 2100.0  # start-first: mean 2,015
    for e in eps:
        assert np.all(np.abs(e.start_ne_m) <= ARENA.spawn_half_m) and np.all(np.abs(e.goal_ne_m) <= 960.0)
    # The same seed is the same map; presets without the flag draw exactly what they drew before.
    assert generate_episode(top, 7).straight_m == generate_episode(top, 7).straight_m
    assert not PAPER.uniform_distance and generate_episode(PAPER, 1_000_000_000).straight_m == pytest.approx(
        generate_episode(with_env(PAPER, [("uniform_distance", 0.0)]), 1_000_000_000).straight_m
    )


def test_the_arena_goal_feature_does_not_saturate_at_the_diagonal():
    diagonal = 2.0 * math.sqrt(2.0) * ARENA.arena_half_m
    obs = features(
        np.full((3, 9), 100.0),
        np.zeros(3),
        np.zeros(3),
        np.zeros((3, 2)),
        np.array([[15.0, 0.0], [1000.0, 0.0], [diagonal, 0.0]]),
        spec=ARENA.obs_spec,
    )
    g = obs[:, 12]
    assert g[2] < 0.9 and g[2] - g[1] > 0.15 and g[0] > 0.03


def test_bands_must_increase_and_fit_the_preset():
    assert [(q.min_start_goal_m, q.max_start_goal_m) for q in band_presets(ARENA, (130, 600, 1000))] == [
        (130.0, 600.0),
        (600.0, 1000.0),
    ]
    with pytest.raises(ConfigError, match="at least two increasing"):
        band_presets(ARENA, (600.0, 130.0))
    with pytest.raises(ConfigError, match=r"band 600-2600 m on preset 'paper'.*max_start_goal_m"):
        band_presets(PAPER, (600.0, 2600.0))  # paper's spawn square is +-720 m
    assert PAPER_BANDS_M[-1] < 2.0 * math.sqrt(2.0) * ARENA.spawn_half_m


def test_nav_eval_reports_each_band_and_refuses_a_file_on_other_scales(capsys: pytest.CaptureFixture[str]):
    name = "layered-rsac_paper.safetensors"
    args = ["nav-eval", "--policy", str(MODELS / name), "--sha256", sha_of(name), "--maps", "2"]
    wide = ["--env", "spawn_half_m=960", "--env", "uniform_distance=1", "--bands", "130,600,2600"]
    assert main([*args, "--preset", "paper", *wide]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [(b["min_start_goal_m"], b["max_start_goal_m"], b["episodes"]) for b in out["bands"]] == [
        (130.0, 600.0, 2),
        (600.0, 2600.0, 2),
    ]
    assert all(0.0 <= b["success_rate"] <= 1.0 for b in out["bands"])
    # The paper file read 100 m of goal scale; the arena preset's is 400 m.
    assert main([*args, "--preset", "arena"]) == 2
    assert "goal_scale_m: file 100.0, preset 400.0" in capsys.readouterr().err
    assert main([*args, "--preset", "paper", "--env", "uniform_distanc=1"]) == 2
    assert "did you mean 'uniform_distance'" in capsys.readouterr().err


def test_a_run_trains_on_the_arena_with_env_changes_recorded_and_evaluates_per_band(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    argv = ["train", "layered-rsac", "--preset", "arena", "--seed", "3", "--steps", "60", "--no-progress"]
    argv += ["--run-root", str(tmp_path), "--env", "ranger_dropout_probability=0.01"]
    for item in ("workers=4", "eval_every=60", "eval_maps=2", "learning_starts=40", "replay_size=400"):
        argv += ["--set", item]
    for item in ("hidden=8", "head=8", "burn_in=2", "train_len=3", "batch=4", "updates_per_step=1"):
        argv += ["--set", item]
    assert main(argv) == 0
    run = next(tmp_path.iterdir())
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["preset"]["name"] == "arena" and cfg["preset"]["ranger_dropout_probability"] == 0.01
    assert cfg["args"]["env"] == [["ranger_dropout_probability", 0.01]]
    capsys.readouterr()
    assert main(["nav-eval", "--run", str(run), "--maps", "2", "--bands", "130,1000,2600"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["preset"] == "arena" and [b["episodes"] for b in out["bands"]] == [2, 2]
    assert main(["train", "rsac", "--preset", "arena", "--env", "ranger_dropout=0.1"]) == 2
    assert "did you mean 'ranger_dropout_probability'" in capsys.readouterr().err
    assert main(["train", "planner", "--preset", "quad", "--env", "ranger_sigma_m=0.1"]) == 2
    assert "--env: planner is tuned on the preset itself" in capsys.readouterr().err


def test_the_committed_arena_file_holds_the_far_band_where_the_paper_file_flies_longer(
    capsys: pytest.CaptureFixture[str],
):
    # The first 10 held-out maps of the 1,900-2,600 m band, both files on the same maps (deterministic:
    # fixed maps, fixed files). Measured over 200 maps a band: the arena file 0.995 / 0.068 here, the
    # paper file 0.980 / 0.230 (models/policy/MODEL_CARD.md, "Whole arena").
    far = ["--bands", "1900,2600", "--maps", "10"]
    flown = {}
    for name, preset in (
        ("layered-rsac_arena.safetensors", ["--preset", "arena"]),
        (
            "layered-rsac_paper.safetensors",
            ["--preset", "paper", "--env", "spawn_half_m=960", "--env", "uniform_distance=1"],
        ),
    ):
        assert (
            main(["nav-eval", "--policy", str(MODELS / name), "--sha256", sha_of(name), *preset, *far]) == 0
        )
        (flown[name],) = json.loads(capsys.readouterr().out)["bands"]
    arena, paper = flown["layered-rsac_arena.safetensors"], flown["layered-rsac_paper.safetensors"]
    assert arena["success_rate"] == 1.0 and arena["extra_distance_ratio"] <= 0.12
    assert arena["extra_distance_ratio"] < paper["extra_distance_ratio"]
