"""MAPPO smoke: a short run trains, evaluates, checkpoints, and resumes where it stopped."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from hil.errors import ConfigError
from hil.learn.swarm.env import VecSwarmEnv
from hil.learn.swarm.mappo import Actor, Args, Mappo, evaluate_actor, main
from hil.learn.swarm.presets import SWARM_QUAD, with_radio


def _args(tmp_path: Path, steps: int) -> Args:
    return Args(
        preset="quad",
        n_agents=2,
        steps=steps,
        num_envs=4,
        rollout=32,
        epochs=1,
        minibatches=2,
        hidden=16,
        width=32,
        eval_every=128,
        eval_episodes=2,
        root=str(tmp_path),
    )


@pytest.mark.slow
def test_mappo_trains_checkpoints_and_resumes(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    m = Mappo(_args(tmp_path, 128))
    before = [p.detach().clone() for p in m.actor.parameters()]
    m.train()
    assert m.env_steps == 128 and m.updates == 1
    assert any(not torch.equal(a, b) for a, b in zip(before, m.actor.parameters(), strict=True))
    rows = list(csv.DictReader(m.run.curves_path.open()))
    assert [int(r["env_steps"]) for r in rows] == [128]
    assert 0.0 <= float(rows[-1]["team_success_rate"]) <= 1.0
    # Resuming continues from the checkpoint with the same weights, counters and generators.
    again = Mappo(_args(tmp_path, 256))
    assert again.run.path == m.run.path and again.env_steps == 128 and again.updates == 1
    assert all(torch.equal(a, b) for a, b in zip(m.actor.parameters(), again.actor.parameters(), strict=True))
    # The episodes in flight restart from the checkpoint's generators, as the single-agent trainer's do.
    fresh = VecSwarmEnv(again.sp, 4, seed=1)
    fresh.set_state(m.env.get_state())
    assert np.array_equal(fresh.reset(), again.obs)
    again.train()
    assert again.env_steps == 256
    rows = list(csv.DictReader(again.run.curves_path.open()))
    assert [int(r["env_steps"]) for r in rows] == [128, 256]


def test_bad_arguments_are_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--encoder"):
        Mappo(replace(_args(tmp_path, 10), encoder="gnn"))
    with pytest.raises(ConfigError, match="--num-envs"):
        Mappo(replace(_args(tmp_path, 10), num_envs=0))
    assert main(["--preset", "quadd", "--root", str(tmp_path)]) == 2


def test_a_deepsets_actor_flies_other_n_and_a_flat_one_does_not() -> None:
    torch.manual_seed(0)
    short = replace(SWARM_QUAD, nav=replace(SWARM_QUAD.nav, max_steps=15))
    actor = Actor(short, Args(hidden=16, width=32))
    for n in (2, 5):
        row = evaluate_actor(actor, short.with_agents(n), episodes=2, seed=1)
        assert row["episodes"] == 2 and 0.0 <= row["team_success_rate"] <= row["targets_taken_rate"] <= 1.0
        assert row["mean_path_m"] >= 0.0 and 0.0 <= row["outage_fraction"] <= 1.0
    flat = Actor(short, Args(hidden=16, width=32, encoder="flat"))
    with pytest.raises(ValueError, match="this layout has"):
        evaluate_actor(flat, short.with_agents(5), episodes=1, seed=1)


def test_radio_options_need_the_radio(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="need the radio model"):
        with_radio(SWARM_QUAD, False, history=2)
    sp = with_radio(SWARM_QUAD, True, history=2, outage_weight=0.5)
    assert sp.nav.radio is not None and sp.nav.radio_history == 2 and sp.nav.reward.outage_weight == 0.5
    assert main(["--eval-n", "2,4", "--encoder", "flat", "--root", str(tmp_path)]) == 2
    assert main(["--outage-weight", "1", "--root", str(tmp_path)]) == 2
