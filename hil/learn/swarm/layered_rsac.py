"""Multi-agent Layered-RSAC: centralised training, decentralised execution on the swarm env (env.py).

The actor side is the single-agent Layered-RSAC's (hil.learn.nav.train_layered_rsac.LayeredCore, the same
code): Evade and Approach recurrent actors, the Integrated selector and the Prior-Policy, shared by every
UAV and run on its own history x_t = [obs_t, a_{t-1}] (obs_t: its rangers, speed, SINR history and its
joint state, env.py), each network reading obs_t through its own peer encoding first (encoder.py:
DeepSets by default, so the same weights fly any N; `--encoder flat` is the fixed-slot layout). The
Prior-Policy is the tuned-by-hand potential field (hil.learn.nav.planner.PRIOR) toward the target the
Hungarian allocation of flying UAVs to free targets gives each UAV that step (independent.py).

The critics are centralised (training only): Q_i(s, a) of UAV i reads every UAV's observation (each of
which holds the last joint_history joint-state steps) and every UAV's action. UAV i's own encoding and
action go in as they are; each other UAV j enters as phi([enc(obs_j), a_j, flying_j]), pooled over j != i
by masked mean and max, so the critic is invariant to the order of the others and takes any N. The
Integrated network's critic gives Q_i(s, a_-i, k) for both choices k. Each layer's twin critics learn
its own joint reward (env.py: evade, approach with team progress and team success, total) with the
updates of hil.learn.nav.rsac (eqs. 12-15), the same code as the single-agent trainer's; in the
targets, UAV i's next action is sampled from the current policy, the others' are the ones they flew
(their recorded next actions: MADDPG's target-policy actions would need every other UAV's LSTM history).

Replay (`TeamReplay`): per environment a ring of env steps holding every UAV's observation, action,
rewards and flags; a window is one UAV's stream (its flight in one episode) with the replay.py rule
(anchored uniformly over stored flying UAV-steps, burn-in from at most burn_in steps before, cut at its
stream's end, losses masked to train_len steps), plus the team's observations, actions and flying flags
at the same steps for the critics.

Runs: hil.learn.nav.runs.RunDir under runs/swarm (config with arguments, seed, commits; curves.csv;
checkpoint of every network, optimiser, generator, the replay and the environments' generators). Every
eval_every env steps (one step of one environment, all its UAVs, as MAPPO counts) the deterministic
policy (argmax choice, tanh of the chosen mean, no prior) flies the held-out maps (evaluate.py) and a
checkpoint follows; the environments then start fresh episodes (the in-flight streams end there as
truncated), so a run resumed from that checkpoint continues exactly as the uninterrupted run does.
The end: policy.onnx and policy.safetensors (export.py) with the joint-state layout and N, which
edge.policy.swarm_runtime runs per vehicle.

`python -m hil.learn.swarm.layered_rsac --preset quad --n-agents 4 --steps 100000 --seed 1`.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from edge.policy.observation import ACT_DIM, OBS_DIM
from hil.errors import ConfigError
from hil.learn.nav.networks import mlp
from hil.learn.nav.planner import PRIOR, field_actions
from hil.learn.nav.prior import prior_std
from hil.learn.nav.rsac import (
    LayeredPolicy,
    learners_checkpoint,
    restore_learners,
    restore_rng,
    rng_tensors,
)
from hil.learn.nav.runs import RunDir
from hil.learn.nav.train_layered_rsac import LayeredCore, build_layered
from hil.learn.swarm.encoder import ENCODERS, DeepSetsEncoder, SwarmObsLayout, make_encoder, pool
from hil.learn.swarm.env import VecSwarmEnv, obs_dim
from hil.learn.swarm.evaluate import append_curve, evaluate
from hil.learn.swarm.export import export_swarm_policy, spec_of, swarm_tensors
from hil.learn.swarm.independent import hungarian_targets, single_agent_obs
from hil.learn.swarm.presets import SwarmPreset, swarm_preset, with_radio, with_shaping

F32 = npt.NDArray[np.float32]
B = npt.NDArray[np.bool_]
I64 = npt.NDArray[np.int64]
ROOT = Path("runs/swarm")
ALGO = "ma-layered-rsac"
CURVE_FIELDS = (
    "env_steps",
    "agent_steps",
    "team_success_rate",
    "targets_taken_rate",
    "peer_collision_episode_rate",
    "obstacle_collision_rate",
    "outage_fraction",
    "longest_outage_s",
    "mean_path_m",
    "episodes",
    "wall_s",
    "updates",
    "prior_std",
)


@dataclass
class Args:
    preset: str = "quad"
    """Swarm preset (presets.SWARM_PRESETS)."""
    n_agents: int = 4
    seed: int = 1
    """Seeds torch, the environments (env b: seed + b), the noise, the replay sampler."""
    steps: int = 200_000
    """Env steps (one step of one environment, all its UAVs) to train for, as MAPPO counts."""
    num_envs: int = 32
    """Environments stepped together; with batch and train_len it sets the replay ratio: batch *
    train_len / (num_envs * n_agents) = 3 replayed UAV-steps per UAV-step flown (MAPPO's 4 epochs: 4)."""
    lr: float = 3e-4
    batch: int = 32
    """Replayed UAV windows per gradient step."""
    gamma: float = 0.99
    tau: float = 0.005
    hidden: int = 64
    """LSTM width of every actor."""
    head: tuple[int, ...] = (128,)
    """Hidden layers of every actor's and critic's head."""
    encoder: str = "deepsets"
    """Peer encoding of every actor (encoder.ENCODERS): DeepSets flies any N."""
    critic_encoder: str = "flat"
    """How the critics read each UAV's observation: the critics are for training only, at the trained
    N, so the default is the fixed-slot MLP (a tenth of DeepSets' cost on the team's windows); the team
    itself is pooled over UAVs either way."""
    critic_history: int = 1
    """Joint-state steps (the newest) of each UAV's observation the critics read: the newest step has
    every UAV's velocity, and each step more costs the critics as much again."""
    enc_hidden: int = 64
    enc_width: int = 64
    burn_in: int = 4
    """Replay window: steps that rebuild the LSTM state before the trained steps (the joint state
    already holds joint_history steps)."""
    train_len: int = 12
    updates_per_step: int = 1
    """Gradient steps per vector step (num_envs env steps, num_envs * n_agents UAV steps): SB3's
    gradient_steps at train_freq 1 (its train_freq counts vector steps too)."""
    utd: float = 0.0
    """Update-to-data ratio: gradient steps per env step, fractions carried over (`utd_updates`), in
    place of updates_per_step when > 0; updates_per_step / num_envs is the same schedule. SB3's ratio
    is gradient_steps / (train_freq * n_envs) per transition (gradient_steps -1: 1); CleanRL's SAC, one
    environment, makes 1. Each gradient step replays batch * train_len UAV-steps."""
    replay_size: int = 25_000
    """Replay capacity in env steps over all environments (each holds every UAV's step)."""
    learning_starts: int = 2_000
    """Env steps collected before the first gradient step."""
    init_alpha: float = 0.1
    smooth_approach: float = 0.2
    smooth_evade: float = 0.2
    selector_entropy_frac: float = 0.3
    use_prior: bool = True
    prior_std0: float = 0.15
    prior_rate: float = 0.00005
    """The prior's std growth per env step (prior.py)."""
    selector: str = "learned"
    """'learned' (the Integrated network) or 'rule' (evade when a ray < rule_evade_below)."""
    rule_evade_below: float = 0.3
    progress: str = "assigned"
    """The reward's progress term (presets.SwarmRewardParams.progress): 'assigned' or 'team'."""
    target_order: str = "assigned"
    """The joint state's target slots (presets.SwarmPreset.target_order): 'assigned' or 'nearest'."""
    radio: bool = False
    radio_history: int = 0
    outage_weight: float = 0.0
    eval_every: int = 5_000
    eval_episodes: int = 20
    tag: str = ""
    root: str = str(ROOT)
    threads: int = 1
    """torch threads."""
    learner_threads: int = 1
    """1, 2 or 3: the three layers' updates of a gradient step side by side on threads (LayeredCore;
    the same weights as one thread's, bit for bit), for a machine with that many free cores."""


class TeamReplay:
    """Per environment a ring of `capacity` env steps of every UAV (module docstring)."""

    def __init__(
        self,
        num_envs: int,
        capacity: int,
        n_agents: int,
        obs_dim: int,
        n_rewards: int,
        *,
        burn_in: int,
        train_len: int,
        seed: int,
        team_cols: I64 | None = None,
    ) -> None:
        if train_len < 1 or burn_in < 0:
            raise ConfigError(
                f"replay window burn_in {burn_in}, train_len {train_len}: expected >= 0 and >= 1"
            )
        if capacity < burn_in + train_len + 2:
            raise ConfigError(
                f"replay capacity {capacity} env steps per environment is shorter than a window"
            )
        e, c, n = num_envs, capacity, n_agents
        self.num_envs, self.capacity, self.n_agents, self.obs_dim = e, c, n, obs_dim
        self.burn_in, self.train_len = burn_in, train_len
        self.obs = np.zeros((e, c, n, obs_dim), np.float32)
        self.next_obs = np.zeros((e, c, n, obs_dim), np.float32)
        self.prev_act = np.zeros((e, c, n, ACT_DIM), np.float32)
        self.act = np.zeros((e, c, n, ACT_DIM), np.float32)
        self.rew = np.zeros((e, c, n, n_rewards), np.float32)
        self.term = np.zeros((e, c, n), bool)
        self.last = np.zeros((e, c, n), bool)
        """The UAV's stream ends at this step (took a target, crashed, truncated, or cut)."""
        self.acting = np.zeros((e, c, n), bool)
        self.choice = np.zeros((e, c, n), np.int8)
        self.ep_start = np.zeros((e, c), np.int64)
        self.written = np.zeros(e, np.int64)
        self.cur_start = np.zeros(e, np.int64)
        self.rng = np.random.default_rng(seed)
        self.team_cols = team_cols
        """The observation columns the team arrays keep (the critics' view; None: all)."""

    def __len__(self) -> int:
        """Flying UAV-steps stored."""
        return int(self.acting.sum())

    def add(
        self,
        obs: F32,
        prev_act: F32,
        act: F32,
        next_obs: F32,
        rew: F32,
        term: B,
        last: B,
        acting: B,
        env_done: B,
        choice: npt.NDArray[np.int64],
    ) -> None:
        """One vector step: [E, N, ...] arrays (env_done [E])."""
        slot = self.written % self.capacity
        rows = np.arange(self.num_envs)
        self.obs[rows, slot] = obs
        self.next_obs[rows, slot] = next_obs
        self.prev_act[rows, slot] = prev_act
        self.act[rows, slot] = np.where(acting[..., None], act, 0.0)
        self.rew[rows, slot] = rew
        self.term[rows, slot] = term & acting
        self.last[rows, slot] = last & acting
        self.acting[rows, slot] = acting
        self.choice[rows, slot] = choice
        self.ep_start[rows, slot] = self.cur_start
        self.written += 1
        self.cur_start = np.where(env_done, self.written, self.cur_start)

    def cut(self) -> None:
        """End every stream in flight at the last step written (truncated: the environments restart)."""
        for e in np.flatnonzero(self.written > 0):
            slot = (self.written[e] - 1) % self.capacity
            self.last[e, slot] |= self.acting[e, slot]
        self.cur_start = self.written.copy()

    def _anchors(
        self, batch: int
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """(env, absolute step, UAV) of `batch` windows, uniform over the stored flying UAV-steps."""
        kept = np.minimum(self.written, self.capacity)
        if not np.any(self.acting):
            raise ConfigError("sampling a replay with no flying UAV-step stored")
        envs, ks, uavs = [], [], []
        got = 0
        while got < batch:
            m = 4 * batch
            e = self.rng.choice(self.num_envs, size=m, p=kept / kept.sum())
            k = self.written[e] - kept[e] + (self.rng.random(m) * kept[e]).astype(np.int64)
            i = self.rng.integers(0, self.n_agents, m)
            ok = self.acting[e, k % self.capacity, i]
            envs.append(e[ok])
            ks.append(k[ok])
            uavs.append(i[ok])
            got += int(ok.sum())
        return (np.concatenate(envs)[:batch], np.concatenate(ks)[:batch], np.concatenate(uavs)[:batch])

    def sample(self, batch: int) -> dict[str, npt.NDArray[Any]]:
        """`batch` windows (module docstring) as arrays: the keys rsac.py's updates read (x, act, rew, term,
        mask, choice) and the team's (team_obs at team_cols, team_act, team_acting [B, L + 1, N, ...],
        agent [B])."""
        b_in, t_len, c, d = self.burn_in, self.train_len, self.capacity, self.obs_dim
        L = b_in + t_len
        e, k, i = self._anchors(batch)
        oldest = self.written[e] - np.minimum(self.written[e], c)
        s = np.maximum.reduce([k - b_in, self.ep_start[e, k % c], oldest])
        idx = s[:, None] + np.arange(L + 1)[None, :]  # [B, L + 1] absolute steps
        inside = idx < self.written[e][:, None]
        slots = np.minimum(idx, self.written[e][:, None] - 1) % c
        ee, ii = e[:, None], i[:, None]
        ends = self.last[ee, slots[:, :L], ii] & inside[:, :L]
        n = np.where(ends.any(axis=1), ends.argmax(axis=1) + 1, inside[:, :L].sum(axis=1))
        valid = np.arange(L)[None, :] < n[:, None]  # [B, L]
        vf = valid.astype(np.float32)
        x = np.zeros((batch, L + 1, d + ACT_DIM), np.float32)
        x[:, 0, :d] = self.obs[e, slots[:, 0], i]
        x[:, 0, d:] = self.prev_act[e, slots[:, 0], i]
        x[:, 1:, :d] = self.next_obs[ee, slots[:, :L], ii] * vf[..., None]
        x[:, 1:, d:] = self.act[ee, slots[:, :L], ii] * vf[..., None]
        first = k - s
        steps = np.arange(L)[None, :]
        mask = (steps >= first[:, None]) & (steps < np.minimum(n, first + t_len)[:, None])
        # The team at input step t: t = 0 before the first step, t = j + 1 after step j.
        same = inside & (self.ep_start[ee, slots] == self.ep_start[e, slots[:, 0]][:, None])
        at = np.arange(L + 1)[None, :] <= n[:, None]
        live = (same & at).astype(np.float32)  # [B, L + 1]
        cols = np.arange(d) if self.team_cols is None else self.team_cols
        team_obs = np.empty((batch, L + 1, self.n_agents, len(cols)), np.float32)
        team_obs[:, 0] = self.obs[e, slots[:, 0]][..., cols]
        team_obs[:, 1:] = self.next_obs[ee, slots[:, :L]][..., cols]
        team_obs *= np.concatenate([np.ones((batch, 1), np.float32), vf], axis=1)[..., None, None]
        team_act = self.act[ee, slots] * live[..., None, None]
        team_acting = self.acting[ee, slots] & (live > 0)[..., None]
        return {
            "x": x,
            "act": self.act[ee, slots[:, :L], ii] * vf[..., None],
            "rew": self.rew[ee, slots[:, :L], ii] * vf[..., None],
            "term": (self.term[ee, slots[:, :L], ii] & valid).astype(np.float32),
            "mask": mask.astype(np.float32),
            "choice": np.where(valid, self.choice[ee, slots[:, :L], ii], 0).astype(np.int64),
            "team_obs": team_obs,
            "team_act": team_act.astype(np.float32),
            "team_acting": team_acting.astype(np.float32),
            "agent": i.astype(np.int64),
        }

    def sample_tensors(self, batch: int) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in self.sample(batch).items()}

    def state_arrays(self) -> dict[str, npt.NDArray[np.generic]]:
        names = ("obs", "next_obs", "prev_act", "act", "rew", "term", "last", "acting", "choice")
        arrays: dict[str, npt.NDArray[np.generic]] = {n: getattr(self, n) for n in names}
        arrays.update(ep_start=self.ep_start, written=self.written, cur_start=self.cur_start)
        return arrays

    def load_arrays(self, arrays: dict[str, npt.NDArray[np.generic]]) -> None:
        for name, value in arrays.items():
            cur = getattr(self, name)
            if cur.shape != value.shape:
                raise ConfigError(f"replay checkpoint {name}: shape {value.shape}, expected {cur.shape}")
            setattr(self, name, value.astype(cur.dtype))


def critic_view(sp: SwarmPreset, history: int) -> tuple[SwarmPreset, I64]:
    """The preset whose observation layout the critics' encoder reads (the newest `history` joint-state
    steps) and the columns of the full observation that make it."""
    spec = sp.joint_spec
    if not 1 <= history <= spec.history:
        raise ConfigError(f"--critic-history {history!r}: expected 1 to the joint history {spec.history}")
    layout = SwarmObsLayout.of(sp)
    start = layout.dim - history * spec.step_dim
    cols = np.concatenate([np.arange(layout.local_dim), np.arange(start, layout.dim)])
    return replace(sp, joint_history=history), cols


TeamRows = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]
_TEAM_KEYS = ("team_obs", "team_act", "team_acting", "agent")
_Entry = tuple[tuple[torch.Tensor, ...], tuple[int, ...], torch.Tensor | None, TeamRows]


class _TeamRowCache:
    """The team's inputs at a batch's loss steps, gathered once per batch and step set: the three layers'
    twin critics and targets (twelve calls per update of the three) read the same rows of one batch.
    An entry holds the batch's own tensors (matched by identity and in-place version, so a later batch
    never reads an earlier one's entry), the step count and the rows ([B, steps] bool, compared by
    value); the cache keeps the last few. Entries are replaced whole, so learner threads
    (LayeredCore's learner_threads) at worst gather a set twice."""

    def __init__(self, size: int = 4) -> None:
        self.size = size
        self.entries: list[_Entry] = []

    def get(self, b: dict[str, torch.Tensor], steps: int, rows: torch.Tensor | None) -> TeamRows:
        src = tuple(b[k] for k in _TEAM_KEYS)
        key = (steps, *(t._version for t in src))
        for tensors, k, r, got in self.entries:
            if k == key and all(x is y for x, y in zip(tensors, src, strict=True)) and _same_rows(r, rows):
                return got
        got = _gather_team(b, steps, rows)
        self.entries = [(src, key, rows, got), *self.entries[: self.size - 1]]
        return got


def _same_rows(a: torch.Tensor | None, b: torch.Tensor | None) -> bool:
    if a is None or b is None:
        return a is b
    return a is b or (a.shape == b.shape and bool(torch.equal(a, b)))


def _gather_team(b: dict[str, torch.Tensor], steps: int, rows: torch.Tensor | None) -> TeamRows:
    """(obs [..., N, C], act [..., N, 2], flying [..., N, 1], not_me [..., N] bool, the window's UAV
    [..., 1, 1]) at the first `steps` input steps, [B, steps] leading, or at `rows` of them ([R])."""
    obs, act = b["team_obs"][:, :steps], b["team_act"][:, :steps]
    flying = b["team_acting"][:, :steps].unsqueeze(-1)
    batch, n = obs.shape[0], obs.shape[2]
    agent = b["agent"].view(-1, 1).expand(batch, steps)
    if rows is not None:
        obs, act, flying, agent = obs[rows], act[rows], flying[rows], agent[rows]
    not_me = torch.arange(n) != agent.unsqueeze(-1)
    return obs, act, flying, not_me, agent.reshape(*agent.shape, 1, 1)


_TEAM_ROWS = _TeamRowCache()


class TeamFeatures(nn.Module):
    """Per replayed step: UAV i's own encoding and the pooled [enc(obs_j), a_j, flying_j] of every j != i
    (team_obs: the columns of each UAV's observation the critics read, critic_view)."""

    def __init__(self, make: Callable[[], nn.Module], width: int) -> None:
        super().__init__()
        self.enc = make()
        w = int(getattr(self.enc, "out_dim"))  # noqa: B009
        self.phi = nn.Sequential(nn.Linear(w + ACT_DIM + 1, width), nn.ReLU())
        self.out_dim = w + 2 * width

    def forward(self, b: dict[str, torch.Tensor], steps: int) -> torch.Tensor:
        """Features [B, steps, out_dim] of the first `steps` input steps. Only the steps a loss reads are
        computed (with the batch's mask: the trained steps, or their successors when steps is one more
        than the mask's length); the others are zeros."""
        need = self._needed(b, steps)
        if need is None:
            return self._features(_TEAM_ROWS.get(b, steps, None))
        feats = self.rows(b, steps, need)
        out = feats.new_zeros(b["team_obs"].shape[0], steps, self.out_dim)
        out[need] = feats
        return out

    def rows(self, b: dict[str, torch.Tensor], steps: int, rows: torch.Tensor) -> torch.Tensor:
        """forward(b, steps)[rows] ([R, out_dim], rows [B, steps] bool) computed on those steps only."""
        return self._features(_TEAM_ROWS.get(b, steps, rows))

    def _features(self, team: TeamRows) -> torch.Tensor:
        obs, act, flying, not_me, agent = team
        enc = self.enc(obs)  # [..., N, W]
        others = self.phi(torch.cat([enc, act, flying], dim=-1))  # ends in a ReLU: >= 0
        pooled = pool(others, not_me, nonneg=True)
        own = enc.gather(-2, agent.expand(*agent.shape[:-1], enc.shape[-1])).squeeze(-2)
        return torch.cat([own, pooled], dim=-1)

    @staticmethod
    def _needed(b: dict[str, torch.Tensor], steps: int) -> torch.Tensor | None:
        """[B, steps] the steps the losses read, or None (no mask in the batch, or another length)."""
        if "mask" not in b:
            return None
        mask = b["mask"] > 0
        if steps == mask.shape[1]:
            return mask
        if steps == mask.shape[1] + 1:
            return torch.cat([torch.zeros_like(mask[:, :1]), mask], dim=1)
        return None


class TeamCritic(nn.Module):
    """Q_i(s, a): a centralised critic of ContinuousSac (rsac.QNet) over the team's replayed steps."""

    def __init__(
        self,
        make: Callable[[], nn.Module],
        width: int,
        head: tuple[int, ...],
    ) -> None:
        super().__init__()
        self.team = TeamFeatures(make, width)
        self.head = mlp([self.team.out_dim + ACT_DIM, *head, 1])

    def seq_features(self, b: dict[str, torch.Tensor], steps: int) -> torch.Tensor:
        out: torch.Tensor = self.team(b, steps)
        return out

    def features_rows(self, b: dict[str, torch.Tensor], steps: int, rows: torch.Tensor) -> torch.Tensor:
        """seq_features(b, steps)[rows] ([R, F]), computed on those steps only."""
        return self.team.rows(b, steps, rows)

    def q(self, feats: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.head(torch.cat([feats, action], dim=-1))
        return out.squeeze(-1)


class TeamChoiceCritic(nn.Module):
    """Q_i(s, a_-i, k) for both choices k: the Integrated network's centralised critic (rsac.ChoiceQNet)."""

    def __init__(
        self,
        make: Callable[[], nn.Module],
        width: int,
        head: tuple[int, ...],
    ) -> None:
        super().__init__()
        self.team = TeamFeatures(make, width)
        self.head = mlp([self.team.out_dim, *head, 2])

    def qs_seq(self, b: dict[str, torch.Tensor], steps: int) -> torch.Tensor:
        out: torch.Tensor = self.head(self.team(b, steps))
        return out

    def qs_rows(self, b: dict[str, torch.Tensor], steps: int, rows: torch.Tensor) -> torch.Tensor:
        """qs_seq(b, steps)[rows] ([R, 2]) with the features and the head on those steps only."""
        out: torch.Tensor = self.head(self.team.rows(b, steps, rows))
        return out


def utd_updates(utd: float, env_steps: int, num_envs: int, learning_starts: int) -> int:
    """The gradient steps due after the vector step that brought the run to `env_steps`: the owed total
    floor(utd * env steps collected since learning began) less what the step before owed. A function of
    env_steps alone, so a resumed run makes the updates of an unbroken one. Learning begins at the first
    vector step that reaches learning_starts (MaLayeredRsac.train)."""
    first = max(1, math.ceil(learning_starts / num_envs)) * num_envs
    if env_steps < first:
        return 0

    def owed(steps: int) -> int:
        return max(0, math.floor(utd * (steps - first + num_envs) + 1e-9))

    return owed(env_steps) - owed(env_steps - num_envs)


def swarm_layered_preset(a: Args, n_agents: int | None = None) -> SwarmPreset:
    sp = swarm_preset(a.preset).with_agents(a.n_agents if n_agents is None else n_agents)
    sp = with_shaping(sp, a.progress, a.target_order)
    return with_radio(sp, a.radio, a.radio_history, a.outage_weight)


def point_at(policy: LayeredPolicy, sp: SwarmPreset) -> None:
    """Make the policy's DeepSets encoders read the preset's layout (its N); a flat one reads one N."""
    for actor in (policy.evade, policy.approach, policy.selector):
        if actor is not None and isinstance(actor.encoder, DeepSetsEncoder):
            actor.encoder.with_layout(SwarmObsLayout.of(sp))


def fly_policy(policy: LayeredPolicy, sp: SwarmPreset, episodes: int, seed: int) -> dict[str, float]:
    """The deterministic policy for every UAV on the held-out maps (evaluate.evaluate's figures)."""
    started = False

    def act(_env: VecSwarmEnv, obs: F32) -> F32:
        nonlocal started
        e, n, d = obs.shape
        if not started:
            policy.reset(e * n)
            started = True
        return policy.act(obs.reshape(e * n, d)).reshape(e, n, ACT_DIM)

    return evaluate(sp, act, episodes, seed)


class MaLayeredRsac:
    """The learner, its environments, replay and run directory (module docstring)."""

    def __init__(self, a: Args) -> None:
        for name in ("encoder", "critic_encoder"):
            if getattr(a, name) not in ENCODERS:
                flag = "--" + name.replace("_", "-")
                raise ConfigError(f"{flag} {getattr(a, name)!r}: expected one of {', '.join(ENCODERS)}")
        if a.selector not in ("learned", "rule"):
            raise ConfigError(f"--selector {a.selector!r}: expected learned or rule")
        for name in ("steps", "num_envs", "batch", "eval_every", "eval_episodes", "replay_size", "n_agents"):
            if getattr(a, name) < 1:
                raise ConfigError(f"--{name.replace('_', '-')} {getattr(a, name)!r}: expected >= 1")
        for name in ("updates_per_step", "learning_starts"):
            if getattr(a, name) < 0:
                raise ConfigError(f"--{name.replace('_', '-')} {getattr(a, name)!r}: expected >= 0")
        if a.learner_threads not in (1, 2, 3):
            raise ConfigError(f"--learner-threads {a.learner_threads!r}: expected 1, 2 or 3")
        if not (math.isfinite(a.utd) and a.utd >= 0.0):
            raise ConfigError(f"--utd {a.utd!r}: expected a finite number >= 0 (gradient steps per env step)")
        self.a = a
        torch.set_num_threads(a.threads)
        self.sp = swarm_layered_preset(a)
        self.obs_dim = obs_dim(self.sp)
        torch.manual_seed(a.seed)
        self.gen = torch.Generator().manual_seed(a.seed)
        sp = self.sp

        def enc() -> nn.Module:
            return make_encoder(a.encoder, sp, a.enc_hidden, a.enc_width)

        critic_sp, cols = critic_view(sp, a.critic_history)

        def critic_enc() -> nn.Module:
            return make_encoder(a.critic_encoder, critic_sp, a.enc_hidden, a.enc_width)

        self.nets = build_layered(
            a,
            self.obs_dim + ACT_DIM,
            enc,
            lambda: TeamCritic(critic_enc, a.enc_width, a.head),
            lambda: TeamChoiceCritic(critic_enc, a.enc_width, a.head),
        )
        self.env = VecSwarmEnv(sp, a.num_envs, seed=a.seed)
        self.core = LayeredCore(a, self.nets, self.gen, self._prior_actions, a.learner_threads)
        capacity = math.ceil(a.replay_size / a.num_envs) + a.burn_in + a.train_len + 2
        self.replay = TeamReplay(
            a.num_envs,
            capacity,
            sp.n_agents,
            self.obs_dim,
            3,
            burn_in=a.burn_in,
            train_len=a.train_len,
            seed=a.seed,
            team_cols=cols,
        )
        self.env_steps = self.agent_steps = self.updates = self.next_eval = 0
        self.wall_s = 0.0
        self._obs: F32 | None = None
        self._prev = np.zeros((a.num_envs, sp.n_agents, ACT_DIM), np.float32)
        cfg = {"algo": ALGO, "args": asdict(a), "preset": sp.to_dict()}
        self.run, resume = RunDir.find_or_create(
            Path(a.root), ALGO, f"{a.preset}-n{a.n_agents}", a.seed, a.tag, cfg
        )
        if resume:
            self._restore()

    def _prior_actions(self, _obs: F32) -> F32:
        """The Prior-Policy: the field toward each UAV's Hungarian target, for every UAV [E * N, 2]."""
        b, spec = self.env.batch, self.sp.nav.obs_spec
        single = single_agent_obs(b, spec, hungarian_targets(b)).reshape(-1, OBS_DIM)
        return field_actions(single, spec, PRIOR)

    @property
    def finished(self) -> bool:
        return self.env_steps >= self.a.steps

    def train(self) -> Path:
        """Train to a.steps env steps (module docstring); the run directory (with the exported policy)."""
        t0 = time.perf_counter()
        while True:
            if self.env_steps >= self.next_eval or self.finished:
                self.wall_s += time.perf_counter() - t0
                self._evaluate_row()
                self.replay.cut()
                self._checkpoint()
                t0 = time.perf_counter()
                self._obs = None
                if self.finished:
                    break
            self.collect_step()
            if self.env_steps >= self.a.learning_starts:
                self.learn_step()
        self.export()
        return self.run.path

    def collect_step(self) -> int:
        """One vector step of every environment (fresh episodes first after a checkpoint) into the
        replay; the UAV-steps flown."""
        e, n, d = self.a.num_envs, self.sp.n_agents, self.obs_dim
        if self._obs is None:
            self._obs = self.env.reset()
            self._prev = np.zeros((e, n, ACT_DIM), np.float32)
            self.core.start(e * n)
        obs, prev = self._obs, self._prev
        flat = obs.reshape(e * n, d)
        with torch.no_grad():
            hist = np.concatenate([flat, prev.reshape(e * n, ACT_DIM)], axis=1)
            action, choice = self.core.act(torch.from_numpy(hist).unsqueeze(1), flat, self.env_steps)
        act = action.reshape(e, n, ACT_DIM)
        res = self.env.step(act)
        ends = res.terminated | res.truncated
        rew = self.core.rewards(res)
        self.replay.add(
            obs,
            prev,
            act,
            res.final_obs,
            rew,
            res.terminated,
            ends,
            res.acting,
            res.done,
            choice.reshape(e, n),
        )
        self._prev = np.where(res.done[:, None, None], 0.0, act).astype(np.float32)
        self.core.reset_rows(np.repeat(res.done, n))
        self._obs = res.obs
        flown = int(res.acting.sum())
        self.env_steps += e
        self.agent_steps += flown
        return flown

    def learn_step(self) -> None:
        """The gradient steps due after this vector step (updates_per_step, or by --utd `utd_updates`),
        each of every layer from one replayed batch."""
        a = self.a
        due = (
            utd_updates(a.utd, self.env_steps, a.num_envs, a.learning_starts) if a.utd else a.updates_per_step
        )
        for _ in range(due):
            self.core.learn(self.replay.sample_tensors(self.a.batch))
            self.updates += 1

    def export(self) -> dict[str, str]:
        """policy.onnx + policy.safetensors (+ policy.sha256) in the run directory: the shared actor with
        the joint-state layout and N it was trained for (edge.policy.swarm_runtime); the file digests."""
        a = self.a
        evade, approach = self.nets["evade"].actor, self.nets["approach"].actor
        selector = self.nets["integrated"].actor
        info: dict[str, Any] = {
            "algo": ALGO,
            "preset": a.preset,
            "seed": a.seed,
            "env_steps": self.env_steps,
            "commit": self.run.config()["commits"][-1],
            "target_order": self.sp.target_order,
        }
        if self.core.note:
            info["note"] = self.core.note
        point_at(self.core.deterministic(), self.sp)
        spec = spec_of(evade, self.sp.n_agents, self.sp.nav.obs_spec, info)
        hashes = export_swarm_policy(self.run.path, "policy", spec, swarm_tensors(evade, approach, selector))
        self.run.write_policy_sums(hashes)
        return hashes

    def evaluate(self, n_agents: int | None = None) -> dict[str, float]:
        """The deterministic policy on the held-out maps, flown by n_agents UAVs (default: the trained N)."""
        policy = self.core.deterministic()
        point_at(policy, swarm_layered_preset(self.a, n_agents))
        try:
            return fly_policy(
                policy, swarm_layered_preset(self.a, n_agents), self.a.eval_episodes, self.a.seed
            )
        finally:
            point_at(policy, self.sp)

    def _evaluate_row(self) -> None:
        a = self.a
        sigma = prior_std(a.prior_std0, a.prior_rate, self.env_steps) if a.use_prior else float("nan")
        row = {
            "env_steps": self.env_steps,
            "agent_steps": self.agent_steps,
            **self.evaluate(),
            "wall_s": self.wall_s,
            "updates": self.updates,
            "prior_std": sigma,
        }
        append_curve(self.run.curves_path, row, CURVE_FIELDS)
        while self.next_eval <= self.env_steps:
            self.next_eval += a.eval_every

    def _checkpoint(self) -> None:
        tensors, meta = learners_checkpoint(self.nets)
        tensors.update(rng_tensors(self.gen))
        state = {
            "env_steps": self.env_steps,
            "agent_steps": self.agent_steps,
            "updates": self.updates,
            "next_eval": self.next_eval,
            "wall_s": self.wall_s,
            "optimizers": meta,
            "env": self.env.get_state(),
            "replay_rng": self.replay.rng.bit_generator.state,
        }
        self.run.save_checkpoint(tensors, state, self.replay.state_arrays())

    def _restore(self) -> None:
        tensors, state, arrays = self.run.load_checkpoint()
        restore_learners(self.nets, tensors, state["optimizers"])
        restore_rng(self.gen, tensors)
        self.replay.load_arrays(arrays)
        self.replay.rng.bit_generator.state = state["replay_rng"]
        self.env.set_state(state["env"])
        self.env_steps, self.agent_steps = int(state["env_steps"]), int(state["agent_steps"])
        self.updates, self.next_eval = int(state["updates"]), int(state["next_eval"])
        self.wall_s = float(state["wall_s"])
        self.run.truncate_curves(self.env_steps)


def evaluate_across_n(m: MaLayeredRsac, ns: list[int]) -> list[dict[str, float]]:
    """The trained policy flown by n UAVs for each n in ns without retraining (DeepSets only), written to
    the run directory's generalisation.csv."""
    rows = [{"n_agents": float(n), **m.evaluate(n)} for n in ns]
    path = m.run.path / "generalisation.csv"
    path.unlink(missing_ok=True)
    for row in rows:
        append_curve(path, row, tuple(rows[0]))
    return rows


def _ints(text: str) -> tuple[int, ...]:
    try:
        out = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected integers like 128,128") from None
    if not out or min(out) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected positive integers like 128,128")
    return out


def _bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes"):
        return True
    if text.lower() in ("0", "false", "no"):
        return False
    raise argparse.ArgumentTypeError(f"{text!r}: expected true or false")


def _eval_only(a: Args, eval_n: list[int]) -> int:
    """--eval-only: the checkpoint of the run these arguments name, evaluated and exported."""
    stem = f"{ALGO}_{a.preset}-n{a.n_agents}_s{a.seed}{('_' + a.tag) if a.tag else ''}_"
    runs = [p for p in Path(a.root).glob(stem + "*") if (p / "checkpoint" / "state.json").is_file()]
    if not runs:
        raise ConfigError(f"--eval-only: no run {stem}* with a checkpoint under {a.root}")
    m = MaLayeredRsac(a)
    row = m.evaluate()
    print(
        f"{m.run.path} at {m.env_steps} env steps, N {a.n_agents}: "
        + ", ".join(f"{k} {v:g}" for k, v in row.items())
    )
    for r in evaluate_across_n(m, eval_n) if eval_n else []:
        print(", ".join(f"{k} {v:g}" for k, v in r.items()))
    m.export()
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m hil.learn.swarm.layered_rsac", description=__doc__.split("\n")[0]
    )
    for f in fields(Args):
        default = getattr(Args(), f.name)
        flag = "--" + f.name.replace("_", "-")
        if isinstance(default, bool):
            ap.add_argument(flag, type=_bool, default=default, metavar="true|false")
        elif isinstance(default, tuple):
            ap.add_argument(flag, type=_ints, default=default)
        else:
            ap.add_argument(flag, type=type(default), default=default)
    ap.add_argument(
        "--eval-n", type=_ints, default=(), help="after training, evaluate at these N (e.g. 2,4,8)"
    )
    ap.add_argument(
        "--eval-only",
        action="store_true",
        help="train nothing: the run's last checkpoint flies --eval-episodes held-out maps at its N (and "
        "--eval-n), then its policy files are exported",
    )
    ns = vars(ap.parse_args(argv))
    eval_n = ns.pop("eval_n")
    eval_only = ns.pop("eval_only")
    try:
        if eval_n and ns["encoder"] != "deepsets":
            raise ConfigError(f"--eval-n needs --encoder deepsets (a {ns['encoder']} policy flies one N)")
        if eval_only:
            return _eval_only(Args(**ns), list(eval_n))
        m = MaLayeredRsac(Args(**ns))
        m.train()
        for row in evaluate_across_n(m, list(eval_n)) if eval_n else []:
            print(", ".join(f"{k} {v:g}" for k, v in row.items()))
    except ConfigError as exc:
        print(f"error: {exc}")
        return 2
    rate = m.agent_steps / max(m.wall_s, 1e-9)
    print(
        f"{m.run.path}: {m.env_steps} env steps, {m.agent_steps} UAV steps, {m.updates} updates, "
        f"{m.wall_s:.1f} s ({rate:.0f} UAV steps/s; evaluations and checkpoints left out)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
