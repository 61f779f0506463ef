"""Multi-agent Layered-RSAC: the team replay's windows, the centralised critics, a learning check that can
fail, and a run that trains, evaluates, checkpoints and resumes to the same weights as an unbroken one."""

from __future__ import annotations

import csv
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np
import pytest
import torch

from edge.policy.observation import ACT_DIM
from hil.errors import ConfigError
from hil.learn.nav.networks import Actor, Selector
from hil.learn.nav.rsac import ContinuousSac, DiscreteSac, SacHyper
from hil.learn.swarm.encoder import make_encoder, pool
from hil.learn.swarm.env import VecSwarmEnv, obs_dim
from hil.learn.swarm.layered_rsac import (
    Args,
    MaLayeredRsac,
    TeamChoiceCritic,
    TeamCritic,
    TeamReplay,
    evaluate_across_n,
    main,
    utd_updates,
)
from hil.learn.swarm.presets import SWARM_QUAD
from tests.hil.learn.nav.test_rsac import _reference_continuous, _reference_discrete

SP2 = SWARM_QUAD.with_agents(2)
UPDATES = 300


def _args(tmp_path: Path, steps: int, tag: str = "") -> Args:
    return Args(
        preset="quad",
        n_agents=2,
        steps=steps,
        num_envs=2,
        batch=4,
        hidden=16,
        head=(16,),
        enc_hidden=16,
        enc_width=16,
        burn_in=2,
        train_len=4,
        replay_size=2_000,
        learning_starts=40,
        eval_every=60,
        eval_episodes=1,
        root=str(tmp_path),
        tag=tag,
    )


def _filled_replay(steps: int = 300, seed: int = 3) -> tuple[TeamReplay, VecSwarmEnv]:
    """A replay of random actions in the real env (2 environments, 2 UAVs)."""
    env = VecSwarmEnv(SP2, 2, seed=seed)
    d = obs_dim(SP2)
    rep = TeamReplay(2, 400, 2, d, 3, burn_in=3, train_len=5, seed=seed)
    rng = np.random.default_rng(seed)
    obs = env.reset()
    prev = np.zeros((2, 2, ACT_DIM), np.float32)
    for _ in range(steps):
        act = rng.uniform(-1, 1, (2, 2, ACT_DIM)).astype(np.float32)
        res = env.step(act)
        rew = np.stack([res.reward_evade, res.reward_approach, res.reward_total], -1).astype(np.float32)
        ends = res.terminated | res.truncated
        choice = rng.integers(0, 2, (2, 2))
        rep.add(obs, prev, act, res.final_obs, rew, res.terminated, ends, res.acting, res.done, choice)
        prev = np.where(res.done[:, None, None], 0.0, act).astype(np.float32)
        obs = res.obs
    return rep, env


def test_team_windows_follow_one_uav_stream_and_carry_the_team_at_the_same_steps() -> None:
    rep, _ = _filled_replay()
    b = rep.sample(64)
    d, L = rep.obs_dim, rep.burn_in + rep.train_len
    assert b["x"].shape == (64, L + 1, d + ACT_DIM)
    assert b["act"].shape == (64, L, ACT_DIM) and b["rew"].shape == (64, L, 3)
    assert b["team_obs"].shape == (64, L + 1, 2, d) and b["team_act"].shape == (64, L + 1, 2, ACT_DIM)
    assert b["team_acting"].shape == (64, L + 1, 2) and b["agent"].shape == (64,)
    rows = np.arange(64)
    # The UAV's own input is its slot of the team's observation at every step of the window.
    live = b["team_obs"][rows, :, b["agent"]].any(axis=-1)
    assert np.array_equal(b["x"][:, :, :d][live], b["team_obs"][rows, :, b["agent"]][live])
    # Each window trains 1..train_len steps, all before its stream's end; a terminal step is the last.
    trained = b["mask"].sum(axis=1)
    assert np.all(trained >= 1) and np.all(trained <= rep.train_len)
    for j in range(64):
        ends = np.flatnonzero(b["term"][j])
        assert len(ends) <= 1
        if len(ends):
            assert not b["mask"][j, ends[0] + 1 :].any()
            assert not b["x"][j, ends[0] + 2 :].any()  # nothing of the next episode
    # Actions the team took are stored only for UAVs flying then.
    assert not b["team_act"][b["team_acting"] == 0].any()


def test_the_replay_refuses_a_window_longer_than_its_ring_and_an_empty_sample() -> None:
    with pytest.raises(ConfigError, match="shorter than a window"):
        TeamReplay(1, 5, 2, 8, 3, burn_in=2, train_len=4, seed=0)
    with pytest.raises(ConfigError, match="no flying UAV-step"):
        TeamReplay(1, 50, 2, 8, 3, burn_in=2, train_len=4, seed=0).sample(4)


def _critic() -> TeamCritic:
    torch.manual_seed(0)
    return TeamCritic(lambda: make_encoder("flat", SP2.with_agents(3), 16, 16), 16, (16,))


def test_a_team_critic_depends_on_the_others_actions_but_not_on_their_order() -> None:
    sp3 = SP2.with_agents(3)
    d = obs_dim(sp3)
    g = torch.Generator().manual_seed(1)
    b = {
        "team_obs": torch.rand(5, 4, 3, d, generator=g),
        "team_act": torch.rand(5, 4, 3, ACT_DIM, generator=g) * 2 - 1,
        "team_acting": torch.ones(5, 4, 3),
        "agent": torch.zeros(5, dtype=torch.int64),
    }
    q = _critic()
    own = torch.zeros(5, 4, ACT_DIM)
    base = q.q(q.seq_features(b, 4), own)
    assert base.shape == (5, 4)
    swapped = {k: (v[:, :, [0, 2, 1]] if k.startswith("team") else v) for k, v in b.items()}
    assert torch.allclose(q.q(q.seq_features(swapped, 4), own), base, atol=1e-6)
    moved = dict(b, team_act=b["team_act"].clone())
    moved["team_act"][:, :, 2] = -moved["team_act"][:, :, 2]
    assert not torch.allclose(q.q(q.seq_features(moved, 4), own), base)
    # Whose window it is matters, and UAV 1's window is UAV 0's with the two swapped.
    as_1 = dict(b, agent=torch.ones(5, dtype=torch.int64))
    assert not torch.allclose(q.q(q.seq_features(as_1, 4), own), base)
    swap01 = {k: (v[:, :, [1, 0, 2]] if k.startswith("team") else v) for k, v in as_1.items()}
    assert torch.allclose(q.q(q.seq_features(swap01, 4), own), base, atol=1e-6)
    # UAV 0's own slot of team_act is not read: its action is the one q() is given.
    mine = dict(b, team_act=b["team_act"].clone())
    mine["team_act"][:, :, 0] = 0.7
    assert torch.allclose(q.q(q.seq_features(mine, 4), own), base, atol=1e-6)


def test_the_centralised_learner_learns_an_action_that_only_its_own_observation_gives() -> None:
    """A one-step task: UAV i is paid -(a_i,0 - c_i)^2, c_i = 2 s_i - 1 with s_i its speed reading (the
    rest of the observation zero). The shared actor (DeepSets) and the team critic learn it through rsac.py's
    updates from the team replay, from an error of 0.5 (the untrained actor's) to under 0.25."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    d = obs_dim(SP2)
    e, n = 64, 2
    rep = TeamReplay(e, 40, n, d, 3, burn_in=0, train_len=1, seed=0)
    for _ in range(30):
        obs = np.zeros((e, n, d), np.float32)
        obs[..., 9] = rng.uniform(0, 1, (e, n))
        act = rng.uniform(-1, 1, (e, n, ACT_DIM)).astype(np.float32)
        c = 2.0 * obs[..., 9:10] - 1.0
        r = -((act[..., :1] - c) ** 2).sum(-1)
        rew = np.repeat(r[..., None], 3, axis=-1).astype(np.float32)
        ones = np.ones((e, n), bool)
        rep.add(
            obs,
            np.zeros_like(act),
            act,
            obs,
            rew,
            ones,
            ones,
            ones,
            np.ones(e, bool),
            np.zeros((e, n), np.int64),
        )
    hp = SacHyper(3e-3, 0.0, 0.05, 16, (32,), -2.0, 0.02)
    actor_enc = make_encoder("deepsets", SP2, 16, 16)
    actor = Actor(d + ACT_DIM, ACT_DIM, 16, [32], encoder=actor_enc)
    learner = ContinuousSac(
        d + ACT_DIM,
        ACT_DIM,
        hp,
        actor,
        lambda: TeamCritic(lambda: make_encoder("flat", SP2, 32, 32), 16, (32,)),
    )
    probe = rep.sample_tensors(256)
    target = 2.0 * probe["x"][:, 0, 9] - 1.0

    def error() -> float:
        with torch.no_grad():
            mean, _, _ = learner.actor.dist(probe["x"][:, :1])
        return float((torch.tanh(mean[:, 0, 0]) - target).abs().mean())

    before = error()
    for _ in range(UPDATES):
        b = rep.sample_tensors(128)
        learner.update(b, b["rew"][..., 0])
    after = error()
    assert after < 0.25 < before, (before, after)


@pytest.mark.slow
def test_a_run_trains_evaluates_and_a_resumed_run_ends_with_the_weights_of_an_unbroken_one(
    tmp_path: Path,
) -> None:
    """With --utd 0.25 at 2 environments: a gradient step every other vector step, the run broken at 60
    env steps with half an update owed."""
    torch.set_num_threads(1)
    whole = MaLayeredRsac(replace(_args(tmp_path, 120, "whole"), utd=0.25))
    before = [p.detach().clone() for p in whole.nets["evade"].actor.parameters()]
    whole.train()
    assert whole.env_steps == 120 and whole.updates == 20  # floor(0.25 * (120 - 40 + 2)): from 40 on
    assert any(
        not torch.equal(a, b) for a, b in zip(before, whole.nets["evade"].actor.parameters(), strict=True)
    )
    rows = list(csv.DictReader(whole.run.curves_path.open()))
    assert [int(r["env_steps"]) for r in rows] == [0, 60, 120]
    assert all(0.0 <= float(r["team_success_rate"]) <= 1.0 for r in rows)
    files = {p.name for p in whole.run.path.iterdir()}
    assert {"policy.onnx", "policy.safetensors", "policy.sha256"} <= files
    # The trained DeepSets policy flies other N without retraining, into generalisation.csv.
    flown = evaluate_across_n(whole, [1, 3])
    assert [r["n_agents"] for r in flown] == [1.0, 3.0]
    table = list(csv.DictReader((whole.run.path / "generalisation.csv").open()))
    assert [int(float(r["n_agents"])) for r in table] == [1, 3]

    half = MaLayeredRsac(replace(_args(tmp_path, 60, "broken"), utd=0.25))
    half.train()
    assert half.updates == 5  # floor(0.25 * 22): the resumed run owes the half
    # --eval-only flies the checkpoint at its N and at --eval-n, and exports it, training nothing.
    (half.run.path / "policy.onnx").unlink()
    flags = ["--root", str(tmp_path), "--tag", "broken", "--n-agents", "2", "--num-envs", "2"]
    flags += ["--hidden", "16", "--head", "16", "--enc-hidden", "16", "--enc-width", "16"]
    flags += ["--batch", "4", "--burn-in", "2", "--train-len", "4", "--replay-size", "2000"]
    assert main([*flags, "--eval-episodes", "1", "--eval-only", "--eval-n", "3"]) == 0
    assert (half.run.path / "policy.onnx").is_file()
    table = list(csv.DictReader((half.run.path / "generalisation.csv").open()))
    assert [int(float(r["n_agents"])) for r in table] == [3]
    resumed = MaLayeredRsac(replace(_args(tmp_path, 120, "broken"), utd=0.25))
    assert resumed.run.path == half.run.path and resumed.env_steps == 60
    resumed.train()
    assert resumed.updates == whole.updates and resumed.agent_steps == whole.agent_steps
    for name in ("evade", "approach", "integrated"):
        a, b = whole.nets[name].state_dict(), resumed.nets[name].state_dict()
        assert a.keys() == b.keys()
        assert all(torch.equal(a[k], b[k]) for k in a), name
    rows = list(csv.DictReader(resumed.run.curves_path.open()))
    assert [int(r["env_steps"]) for r in rows] == [0, 60, 120]


def test_the_update_to_data_ratio_schedules_gradient_steps_per_env_step() -> None:
    """--utd: gradient steps per env step from the first vector step at learning_starts, fractions carried;
    updates_per_step k at E environments is --utd k / E; SB3's gradient_steps -1 (one per transition) is 1."""
    e, start = 16, 2_000

    def total(utd: float, to: int) -> int:
        return sum(utd_updates(utd, s, e, start) for s in range(e, to + 1, e))

    assert total(1 / 16, 10_000) == (10_000 - start) // e + 1  # --updates-per-step 1: one per vector step
    assert [utd_updates(1 / 16, s, e, start) for s in (1_984, 2_000, 2_016)] == [0, 1, 1]
    assert total(4 / 16, 10_000) == 4 * ((10_000 - start) // e + 1)
    assert total(1.0, 10_000) == 10_000 - start + e  # SB3 gradient_steps=-1: 16 per vector step
    # A ratio under one per vector step: 0.02 per env step, 0.32 per vector step, an update every 3 or 4.
    due = [utd_updates(0.02, s, e, start) for s in range(start, start + 50 * e, e)]
    assert set(due) == {0, 1} and sum(due) == 16
    assert total(0.0, 10_000) == 0
    # learning_starts 0: learning from the first vector step.
    assert utd_updates(0.5, 16, 16, 0) == 8


def test_bad_arguments_are_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--encoder 'mlp'"):
        MaLayeredRsac(replace(_args(tmp_path, 60), encoder="mlp"))
    with pytest.raises(ConfigError, match="--num-envs 0"):
        MaLayeredRsac(replace(_args(tmp_path, 60), num_envs=0))
    with pytest.raises(ConfigError, match="--selector 'best'"):
        MaLayeredRsac(replace(_args(tmp_path, 60), selector="best"))
    for threads in (0, 4):
        with pytest.raises(ConfigError, match=f"--learner-threads {threads}: expected 1, 2 or 3"):
            MaLayeredRsac(replace(_args(tmp_path, 60), learner_threads=threads))
    for bad in (-0.5, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="--utd"):
            MaLayeredRsac(replace(_args(tmp_path, 60), utd=bad))
    assert main(["--eval-n", "2,4", "--encoder", "flat", "--root", str(tmp_path)]) == 2
    assert main(["--eval-only", "--root", str(tmp_path / "none")]) == 2
    assert not (tmp_path / "none").exists()


def test_team_features_are_computed_only_on_the_steps_a_loss_reads_and_equal_the_full_ones_there() -> None:
    rep, _ = _filled_replay()
    b = rep.sample_tensors(32)
    torch.manual_seed(0)
    q = TeamCritic(lambda: make_encoder("flat", SP2, 16, 16), 16, (16,))
    L = b["mask"].shape[1]
    everything = {k: v for k, v in b.items() if k != "mask"}
    for steps, need in ((L, b["mask"] > 0), (L + 1, torch.cat([torch.zeros(32, 1), b["mask"]], 1) > 0)):
        full, part = q.seq_features(everything, steps), q.seq_features(b, steps)
        assert torch.equal(full[need], part[need])
        assert not part[~need].any() and full[~need].any()


def _team_maker(encoder: str) -> Callable[[], torch.nn.Module]:
    return lambda: make_encoder(encoder, SP2, 16, 16)


class _WholeWindowCritic(TeamCritic):
    """TeamCritic with its features over every step of the window (the batch's mask not read) and no
    row-restricted method: the form rsac.py's updates fall back to."""

    features_rows = None  # type: ignore[assignment]

    def seq_features(self, b: dict[str, torch.Tensor], steps: int) -> torch.Tensor:
        return super().seq_features({k: v for k, v in b.items() if k != "mask"}, steps)


class _WholeWindowChoiceCritic(TeamChoiceCritic):
    qs_rows = None  # type: ignore[assignment]

    def qs_seq(self, b: dict[str, torch.Tensor], steps: int) -> torch.Tensor:
        return super().qs_seq({k: v for k, v in b.items() if k != "mask"}, steps)


@pytest.mark.parametrize("encoder", ["flat", "deepsets"])
def test_the_team_critics_row_restricted_updates_equal_the_whole_window_ones(encoder: str) -> None:
    """Features and heads of the team critics on the steps a loss reads only (features_rows, qs_rows),
    the DeepSets actors' encoders on each window's steps up to its last read one: the same losses and,
    after three updates of each learner, the same weights as the masked whole-window form (everything
    on every step, test_rsac's reference updates), within 1e-6."""
    torch.set_num_threads(1)
    rep, _ = _filled_replay()
    b = rep.sample_tensors(16)
    in_dim = b["x"].shape[-1]
    make = _team_maker(encoder)
    q, qc = torch.rand(16, 8) < 0.5, torch.rand(16, 9) < 0.5
    critic, whole = TeamCritic(make, 16, (16,)), _WholeWindowCritic(make, 16, (16,))
    whole.load_state_dict(critic.state_dict())
    assert torch.allclose(critic.features_rows(b, 8, q), whole.seq_features(b, 8)[q], rtol=0.0, atol=1e-6)
    choice, whole_c = TeamChoiceCritic(make, 16, (16,)), _WholeWindowChoiceCritic(make, 16, (16,))
    whole_c.load_state_dict(choice.state_dict())
    assert torch.allclose(choice.qs_rows(b, 9, qc), whole_c.qs_seq(b, 9)[qc], rtol=0.0, atol=1e-6)

    hp = SacHyper(1e-3, 0.99, 0.05, 16, (16,), -2.0, 0.1, smooth_weight=0.3)
    learners = []
    for kind in (TeamCritic, _WholeWindowCritic):
        torch.manual_seed(4)
        actor = Actor(in_dim, ACT_DIM, 16, [16], encoder=make_encoder("deepsets", SP2, 16, 16))
        learners.append(ContinuousSac(in_dim, ACT_DIM, hp, actor, partial(kind, make, 16, (16,))))
    fast, ref = learners
    for _ in range(3):
        noise = fast.draw_noise(b)
        got = fast.update(b, b["rew"][..., 0], None, noise)
        want = _reference_continuous(ref, b, b["rew"][..., 0], None, noise)
        for key, value in want.items():
            assert abs(got[key] - value) < 1e-6 * max(1.0, abs(value)), key
    _close(fast, ref)
    discrete = []
    for kind_c in (TeamChoiceCritic, _WholeWindowChoiceCritic):
        torch.manual_seed(5)
        selector = Selector(in_dim, 16, [16], encoder=make_encoder("deepsets", SP2, 16, 16), raw_tail=ACT_DIM)
        discrete.append(DiscreteSac(in_dim, hp, selector, partial(kind_c, make, 16, (16,))))
    fast_d, ref_d = discrete
    for _ in range(3):
        got = fast_d.update(b, b["rew"][..., 2])
        want = _reference_discrete(ref_d, b, b["rew"][..., 2])
        for key, value in want.items():
            assert abs(got[key] - value) < 1e-6 * max(1.0, abs(value)), key
    _close(fast_d, ref_d)
    # The actor's restricted pass: the same outputs at and before each window's last read step.
    rows = b["mask"] > 0
    upto = rows.flip(-1).cummax(-1).values.flip(-1)
    assert not upto.all()  # some windows end early: their later steps are skipped
    full, part = fast.actor.dist(b["x"][:, :-1]), fast.actor.dist(b["x"][:, :-1], rows=rows)
    for f, g in zip(full[:2], part[:2], strict=True):
        assert torch.allclose(f[rows], g[rows], rtol=0.0, atol=1e-6)
    f_feat = fast.actor.features(b["x"][:, :-1])[0]
    assert torch.allclose(f_feat[upto], fast.actor.features(b["x"][:, :-1], rows=rows)[0][upto], atol=1e-6)


def _close(a: torch.nn.Module, b: torch.nn.Module) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.allclose(sa[k], sb[k], rtol=0.0, atol=1e-6), k


def test_the_pool_of_relu_outputs_equals_the_general_pool_in_values_and_gradients() -> None:
    g = torch.Generator().manual_seed(2)
    pre = torch.randn(6, 5, 4, 8, generator=g, requires_grad=True)
    mask = torch.rand(6, 5, 4, generator=g) < 0.5
    mask[0, 0] = False  # an empty set
    mask[1, 1] = True
    weights = torch.randn(6, 5, 16, generator=g)
    grads = []
    for nonneg in (False, True):
        out = pool(torch.relu(pre), mask, nonneg=nonneg)
        grads.append((out, torch.autograd.grad((out * weights).sum(), pre)[0]))
    (general, g_general), (fast, g_fast) = grads
    assert torch.equal(general, fast) and not general[0, 0].any()
    assert torch.equal(g_general, g_fast) and g_general.abs().sum() > 0


def test_the_team_row_cache_never_gives_another_batch_or_a_changed_one_its_rows() -> None:
    rep, _ = _filled_replay()
    torch.manual_seed(0)
    q = TeamCritic(_team_maker("flat"), 16, (16,))
    b1, b2 = rep.sample_tensors(32), rep.sample_tensors(32)
    rows = torch.ones(32, 8, dtype=torch.bool)
    f1 = q.features_rows(b1, 8, rows)
    f2 = q.features_rows(b2, 8, rows)  # another batch of the same shapes and rows
    assert not torch.equal(f1, f2)
    assert torch.equal(f2, q.seq_features({k: v for k, v in b2.items() if k != "mask"}, 8)[rows])
    b1["team_act"].neg_()  # changed in place: its rows are gathered again
    assert not torch.equal(q.features_rows(b1, 8, rows), f1)
    assert torch.equal(q.features_rows(b1, 8, ~rows), f1[:0])


def test_the_layers_updated_side_by_side_end_bit_identical_to_one_after_another(tmp_path: Path) -> None:
    weights = []
    for threads in (1, 3):
        torch.set_num_threads(1)
        m = MaLayeredRsac(replace(_args(tmp_path, 200, tag=f"t{threads}"), learner_threads=threads))
        for _ in range(20):
            m.collect_step()
        for _ in range(3):
            m.learn_step()
        weights.append({f"{n}.{k}": v for n, net in m.nets.items() for k, v in net.state_dict().items()})
        weights[-1]["next draw"] = torch.randn(4)
    assert weights[0].keys() == weights[1].keys()
    for k in weights[0]:
        assert torch.equal(weights[0][k], weights[1][k]), k
