"""MAPPO (Yu et al. 2022, "The Surprising Effectiveness of PPO in Cooperative Multi-Agent Games") in one
file: centralised training, decentralised execution on the swarm env (hil.learn.swarm.env).

Actor (shared by every UAV, executed on its own observation alone): an encoder (encoder.py: DeepSets or
the fixed-slot MLP), a linear mean head and a state-independent log standard deviation; actions are the
Gaussian's samples, clipped to [-1, 1] by the environment (the log-probabilities are of the unclipped
samples). Critic (training only, centralised): each UAV's value from its own encoding and the masked mean
and max of every UAV's encoding in its environment (a DeepSets over the team: the joint state of all
UAVs, for any N). Rewards are the env's joint totals. Advantages by GAE per UAV stream: a UAV's stream
ends when it takes a target or crashes (no bootstrap) or is truncated (bootstrapped from the critic on
the final observation). PPO's clipped objective, value loss, minibatches over environment steps.

A run lives in hil.learn.nav.runs.RunDir (config with the arguments, seed and commits, curves.csv, a
checkpoint of the networks, optimiser, generators and counters written after every update batch and
resumed from): `python -m hil.learn.swarm.mappo --preset quad --steps 5000 --seed 1`. Every eval_every
env steps the deterministic policy (the mean action) flies the held-out swarm maps (hil.learn.nav.maps
eval seeds) and curves.csv gets team success, collision and outage rates, path length.
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from hil.errors import ConfigError
from hil.learn.nav.rsac import (
    load_module_tensors,
    module_tensors,
    restore_rng,
    rng_tensors,
    state_dict_tensors,
    tensors_state_dict,
)
from hil.learn.nav.runs import RunDir
from hil.learn.swarm.encoder import ENCODERS, DeepSetsEncoder, SwarmObsLayout, make_encoder, pool
from hil.learn.swarm.env import VecSwarmEnv
from hil.learn.swarm.evaluate import append_curve, evaluate
from hil.learn.swarm.presets import SwarmPreset, swarm_preset, with_radio, with_shaping

F32 = npt.NDArray[np.float32]
ROOT = Path("runs/swarm")
SWARM_CURVE_FIELDS = (
    "env_steps",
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
)


def _preset(a: Args, n: int) -> SwarmPreset:
    sp = with_shaping(swarm_preset(a.preset).with_agents(n), a.progress, a.target_order)
    return with_radio(sp, a.radio, a.radio_history, a.outage_weight)


@dataclass(frozen=True)
class Args:
    preset: str = "quad"
    n_agents: int = 4
    steps: int = 200_000
    """Env steps (one step of one environment, all its UAVs) to train for."""
    seed: int = 1
    num_envs: int = 16
    rollout: int = 64
    """Steps of every environment per update batch."""
    epochs: int = 4
    minibatches: int = 4
    lr: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    value_coef: float = 0.5
    entropy_coef: float = 0.0
    max_grad_norm: float = 0.5
    progress: str = "assigned"
    """The reward's progress term (presets.SwarmRewardParams.progress): 'assigned' or 'team'."""
    target_order: str = "assigned"
    """The joint state's target slots (presets.SwarmPreset.target_order): 'assigned' or 'nearest'."""
    radio: bool = False
    """Fly with the preset scale's radio model (hil.sim.radio.RADIO_PRESETS)."""
    radio_history: int = 0
    """SINR readings in the observation (needs --radio)."""
    outage_weight: float = 0.0
    """Reward charged per step in outage (needs --radio)."""
    encoder: str = "deepsets"
    hidden: int = 64
    width: int = 128
    eval_every: int = 5_000
    eval_episodes: int = 20
    tag: str = ""
    root: str = str(ROOT)


class Actor(nn.Module):
    def __init__(self, sp: SwarmPreset, a: Args) -> None:
        super().__init__()
        self.enc = make_encoder(a.encoder, sp, a.hidden, a.width)
        self.mean = nn.Linear(a.width, 2)
        with torch.no_grad():  # start accelerating: at a mean of 0 the deterministic UAV stays at rest
            self.mean.bias[1] = 0.5
        self.log_std = nn.Parameter(torch.full((2,), -0.5))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The mean action [..., 2] (the deterministic policy)."""
        mu: torch.Tensor = torch.tanh(self.mean(self.enc(obs)))
        return mu

    def log_prob(self, mu: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """The Gaussian's log density of actions [..., 2], summed over the two elements."""
        z = (act - mu) / self.log_std.exp()
        return (-0.5 * z * z - self.log_std - 0.5 * math.log(2.0 * math.pi)).sum(-1)

    def entropy(self) -> torch.Tensor:
        return (self.log_std + 0.5 * math.log(2.0 * math.pi * math.e)).sum()


class Critic(nn.Module):
    """Per-UAV values [..., N] from all UAVs' observations [..., N, D] (module docstring)."""

    def __init__(self, sp: SwarmPreset, a: Args) -> None:
        super().__init__()
        self.enc = make_encoder(a.encoder, sp, a.hidden, a.width)
        self.head = nn.Sequential(nn.Linear(3 * a.width, a.width), nn.ReLU(), nn.Linear(a.width, 1))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        e = self.enc(obs)  # [..., N, W]
        mask = torch.ones(e.shape[:-1], dtype=torch.bool)
        team = pool(e, mask).unsqueeze(-2).expand(*e.shape[:-1], 2 * e.shape[-1])
        out: torch.Tensor = self.head(torch.cat([e, team], dim=-1)).squeeze(-1)
        return out


def _gae(
    rew: F32,
    val: F32,
    next_val: F32,
    term: npt.NDArray[np.bool_],
    trunc: npt.NDArray[np.bool_],
    valid: npt.NDArray[np.bool_],
    gamma: float,
    lam: float,
) -> tuple[F32, F32]:
    """Advantages and returns [T, E, N] (module docstring); invalid steps get 0."""
    t_len = rew.shape[0]
    adv = np.zeros_like(rew)
    last = np.zeros(rew.shape[1:], dtype=np.float32)
    for t in reversed(range(t_len)):
        delta = rew[t] + gamma * (1.0 - term[t]) * next_val[t] - val[t]
        last = delta + gamma * lam * (1.0 - (term[t] | trunc[t])) * last
        last = np.where(valid[t], last, 0.0).astype(np.float32)
        adv[t] = last
    return adv, (adv + val).astype(np.float32)


_COLUMNS = ("obs", "act", "logp", "rew", "val", "next_val", "term", "trunc", "valid")


class Mappo:
    """The learner, its environments and its run directory."""

    def __init__(self, a: Args) -> None:
        if a.encoder not in ENCODERS:
            raise ConfigError(f"--encoder {a.encoder!r}: expected one of {', '.join(ENCODERS)}")
        for name in ("steps", "num_envs", "rollout", "epochs", "minibatches", "eval_every", "eval_episodes"):
            if getattr(a, name) < 1:
                raise ConfigError(f"--{name.replace('_', '-')} {getattr(a, name)!r}: expected >= 1")
        self.a = a
        self.sp = _preset(a, a.n_agents)
        torch.manual_seed(a.seed)
        self.gen = torch.Generator().manual_seed(a.seed)
        self.actor, self.critic = Actor(self.sp, a), Critic(self.sp, a)
        self.opt = torch.optim.Adam([*self.actor.parameters(), *self.critic.parameters()], lr=a.lr)
        self.env = VecSwarmEnv(self.sp, a.num_envs, seed=a.seed)
        self.env_steps = 0
        self.updates = 0
        self.wall_s = 0.0
        self.next_eval = a.eval_every
        cfg = {"algo": "mappo", "args": asdict(a), "preset": self.sp.to_dict()}
        self.run, resume = RunDir.find_or_create(
            Path(a.root), "mappo", f"{a.preset}-n{a.n_agents}", a.seed, a.tag, cfg
        )
        if resume:
            self._restore()
        self.obs = self.env.reset()
        self._next_values: F32 | None = None
        """The critic's values of self.obs, computed as the last step's next values."""

    def _checkpoint(self) -> None:
        tensors = {**module_tensors("actor", self.actor), **module_tensors("critic", self.critic)}
        t, meta = state_dict_tensors("opt", self.opt.state_dict())
        tensors.update(t)
        tensors.update(rng_tensors(self.gen))
        state = {
            "env_steps": self.env_steps,
            "updates": self.updates,
            "wall_s": self.wall_s,
            "next_eval": self.next_eval,
            "opt": meta,
            "env": self.env.get_state(),
        }
        self.run.save_checkpoint(tensors, state, {})

    def _restore(self) -> None:
        tensors, state, _ = self.run.load_checkpoint()
        load_module_tensors("actor", self.actor, tensors)
        load_module_tensors("critic", self.critic, tensors)
        self.opt.load_state_dict(tensors_state_dict("opt", tensors, state["opt"]))
        restore_rng(self.gen, tensors)
        self.env.set_state(state["env"])
        self.env_steps, self.updates = int(state["env_steps"]), int(state["updates"])
        self.wall_s, self.next_eval = float(state["wall_s"]), int(state["next_eval"])
        self.run.truncate_curves(self.env_steps)

    def _values(self, obs: F32) -> F32:
        with torch.no_grad():
            return np.asarray(self.critic(torch.as_tensor(obs)).numpy(), dtype=np.float32)

    def collect(self) -> dict[str, Any]:
        """One rollout of every environment: the arrays the update needs."""
        a, e = self.a, self.env.num_envs
        cols: dict[str, list[npt.NDArray[Any]]] = {k: [] for k in _COLUMNS}
        for _ in range(a.rollout):
            o = torch.as_tensor(self.obs)
            with torch.no_grad():
                mu = self.actor(o)
                act = mu + self.actor.log_std.exp() * torch.randn(mu.shape, generator=self.gen)
                logp = self.actor.log_prob(mu, act)
            val = self._values(self.obs) if self._next_values is None else self._next_values
            res = self.env.step(act.numpy())
            nxt = self._values(res.obs)
            self._next_values = nxt
            if np.any(res.done):
                final_v = self._values(res.final_obs)
                nxt = np.where(res.done[:, None], final_v, nxt)
            row = (
                self.obs,
                act.numpy(),
                logp.numpy(),
                res.reward_total.astype(np.float32),
                val,
                nxt,
                res.terminated,
                res.truncated,
                res.acting,
            )
            for k, v in zip(_COLUMNS, row, strict=True):
                cols[k].append(v)
            self.obs = res.obs
        self.env_steps += a.rollout * e
        stack = {k: np.stack(v) for k, v in cols.items()}
        adv, ret = _gae(
            stack["rew"],
            stack["val"],
            stack["next_val"],
            stack["term"],
            stack["trunc"],
            stack["valid"],
            a.gamma,
            a.gae_lambda,
        )
        stack.update(adv=adv, ret=ret)
        return stack

    def update(self, b: dict[str, Any]) -> dict[str, float]:
        """PPO epochs over minibatches of environment steps (every UAV of a sampled step)."""
        a = self.a
        t_len, e = b["obs"].shape[:2]
        flat = {k: torch.as_tensor(v.reshape(t_len * e, *v.shape[2:])) for k, v in b.items()}
        valid = flat["valid"].float()
        adv = flat["adv"]
        sel = valid > 0
        adv = (adv - adv[sel].mean()) / (adv[sel].std() + 1e-8)
        size = t_len * e
        stats: dict[str, float] = {}
        for _ in range(a.epochs):
            perm = torch.randperm(size, generator=self.gen)
            for mb in perm.chunk(a.minibatches):
                m = valid[mb]
                if m.sum() < 1:
                    continue
                logp = self.actor.log_prob(self.actor(flat["obs"][mb]), flat["act"][mb])
                ratio = (logp - flat["logp"][mb]).exp()
                a_mb = adv[mb]
                pg = -torch.min(ratio * a_mb, ratio.clamp(1 - a.clip, 1 + a.clip) * a_mb)
                v = self.critic(flat["obs"][mb])
                vl = (v - flat["ret"][mb]) ** 2
                ent = self.actor.entropy()
                denom = m.sum()
                loss = ((pg + a.value_coef * vl - a.entropy_coef * ent) * m).sum() / denom
                self.opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(
                    [*self.actor.parameters(), *self.critic.parameters()], a.max_grad_norm
                )
                self.opt.step()
                stats = {"loss": float(loss.detach()), "value_loss": float((vl * m).sum().detach() / denom)}
        self.updates += 1
        return stats

    def evaluate(self) -> dict[str, float]:
        """The deterministic policy on the held-out maps (one episode each)."""
        return evaluate_actor(self.actor, self.sp, self.a.eval_episodes, self.a.seed)

    def train(self) -> None:
        """Train to a.steps env steps: evaluate every eval_every and at the end, checkpoint every batch."""
        torch.set_num_threads(1)
        while self.env_steps < self.a.steps:
            t0 = time.perf_counter()
            self.update(self.collect())
            self.wall_s += time.perf_counter() - t0
            if self.env_steps >= self.next_eval or self.env_steps >= self.a.steps:
                self._evaluate_row()
            self._checkpoint()

    def _evaluate_row(self) -> None:
        row = {"env_steps": self.env_steps, **self.evaluate(), "wall_s": self.wall_s}
        row["updates"] = self.updates
        append_curve(self.run.curves_path, row, SWARM_CURVE_FIELDS)
        while self.next_eval <= self.env_steps:
            self.next_eval += self.a.eval_every


def evaluate_actor(actor: Actor, sp: SwarmPreset, episodes: int, seed: int) -> dict[str, float]:
    """The actor's mean action on held-out swarm maps (evaluate.evaluate's figures).

    A DeepSets actor flies any N (its encoder reads the preset's layout); a fixed-slot one only its own.
    """
    if isinstance(actor.enc, DeepSetsEncoder):
        actor.enc.with_layout(SwarmObsLayout.of(sp))

    def act(_env: VecSwarmEnv, obs: F32) -> F32:
        with torch.no_grad():
            return np.asarray(actor(torch.as_tensor(obs)).numpy(), dtype=np.float32)

    return evaluate(sp, act, episodes, seed)


def evaluate_across_n(m: Mappo, ns: list[int]) -> list[dict[str, float]]:
    """The trained actor flown by n UAVs for each n in ns without retraining (DeepSets only), written
    to the run directory's generalisation.csv."""
    a = m.a
    rows = []
    for n in ns:
        sp = _preset(a, n)
        rows.append({"n_agents": float(n), **evaluate_actor(m.actor, sp, a.eval_episodes, a.seed)})
    if isinstance(m.actor.enc, DeepSetsEncoder):
        m.actor.enc.with_layout(SwarmObsLayout.of(m.sp))
    with (m.run.path / "generalisation.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return rows


def _ns(text: str) -> list[int]:
    try:
        ns = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected UAV counts like 2,4,8") from None
    if not ns or min(ns) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected UAV counts >= 1 like 2,4,8")
    return ns


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.learn.swarm.mappo", description=__doc__.split("\n")[0])
    for name, default in asdict(Args()).items():
        flag = "--" + name.replace("_", "-")
        if isinstance(default, bool):
            ap.add_argument(flag, action="store_true", default=default)
        else:
            ap.add_argument(flag, type=type(default), default=default)
    ap.add_argument("--eval-n", type=_ns, default=[], help="after training, evaluate at these N (e.g. 2,4,8)")
    ns = vars(ap.parse_args(argv))
    eval_n = ns.pop("eval_n")
    try:
        if eval_n and ns["encoder"] != "deepsets":
            raise ConfigError(f"--eval-n needs --encoder deepsets (a {ns['encoder']} actor flies one N)")
        m = Mappo(Args(**ns))
        m.train()
        for row in evaluate_across_n(m, eval_n) if eval_n else []:
            print(", ".join(f"{k} {v:g}" for k, v in row.items()))
    except ConfigError as exc:
        print(f"error: {exc}")
        return 2
    print(f"{m.run.path}: {m.env_steps} env steps, {m.updates} updates, {m.wall_s:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
