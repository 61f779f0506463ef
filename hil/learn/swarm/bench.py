"""Swarm navigation speed figures (`bench_swarm_nav`), each next to what it is compared with in the same run.

Agent-steps per second (one UAV flying one step) of the numpy vector env on one core (torch and numpy
single-threaded; the paper-scaled preset, N = 4, random actions with forward acceleration, finished
environments restarting as in training), against the single-agent vector env in the same run; the
PettingZoo env; the MAPPO trainer's whole loop (collection, critic, PPO updates) in agent-steps per
second; the multi-agent Layered-RSAC trainer's loop (acting with the prior, env, team replay, one
update of the three layers per vector step) the same way, on one thread and with its layers' updates
on two (learner_threads=2, by the wall clock: the "2 cores" of the aim); and the radio model's cost
per link sample.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import numpy.typing as npt
import torch

from hil.benchmarks import Row
from hil.learn.nav.env import VecNavEnv
from hil.learn.nav.maps import generate_episode
from hil.learn.nav.presets import PAPER
from hil.learn.swarm.env import VecSwarmEnv
from hil.learn.swarm.layered_rsac import Args as RsacArgs
from hil.learn.swarm.layered_rsac import MaLayeredRsac
from hil.learn.swarm.mappo import Args, Mappo
from hil.learn.swarm.parallel import SwarmParallelEnv
from hil.learn.swarm.presets import SWARM_PAPER
from hil.sim.radio import RADIO_PAPER, RadioField, generate_radio_map

T = TypeVar("T")


def _actions(shape: tuple[int, ...], k: int) -> npt.NDArray[np.float64]:
    rng = np.random.default_rng(0)
    a = rng.uniform(-1, 1, (k, *shape, 2))
    a[..., 1] = np.abs(a[..., 1])
    return a


@dataclass
class Clock:
    """Wall and CPU seconds of this process (one torch thread, numpy single-threaded: one core's work
    whatever else the machine runs)."""

    wall_s: float = 0.0
    cpu_s: float = 0.0

    def time(self, fn: Callable[[], T]) -> T:
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        self.wall_s += time.perf_counter() - w
        self.cpu_s += time.process_time() - c
        return out

    def rates(self, count: float) -> tuple[float, float]:
        """count per CPU second and per wall second."""
        return count / max(self.cpu_s, 1e-9), count / max(self.wall_s, 1e-9)


def vector_rate(num_envs: int, steps: int, n_agents: int = 4) -> tuple[Clock, int]:
    """VecSwarmEnv's time for `steps` vector steps and the agent-steps flown (UAVs that flew a step)."""
    env = VecSwarmEnv(SWARM_PAPER.with_agents(n_agents), num_envs, seed=0)
    env.reset()
    acts = _actions((num_envs, n_agents), steps)
    clock, flown = Clock(), 0
    for k in range(steps):
        flown += int(clock.time(lambda k=k: env.step(acts[k])).acting.sum())  # type: ignore[misc]
    return clock, flown


def single_agent_rate(num_envs: int, steps: int) -> float:
    """VecNavEnv env steps per CPU second."""
    env = VecNavEnv(PAPER, num_envs, seed=0)
    env.reset()
    acts = _actions((num_envs,), steps)
    clock = Clock()
    for k in range(steps):
        clock.time(lambda k=k: env.step(acts[k]))  # type: ignore[misc]
    return clock.rates(steps * num_envs)[0]


def parallel_rate(steps: int) -> float:
    """SwarmParallelEnv agent-steps per CPU second."""
    env = SwarmParallelEnv(SWARM_PAPER)
    env.reset(seed=0)
    acts = _actions((4,), steps)
    clock, flown = Clock(), 0
    for k in range(steps):
        if not env.agents:
            clock.time(env.reset)
        flown += len(env.agents)
        step = {a: acts[k, int(a.split("_")[1])] for a in env.agents}
        clock.time(lambda step=step: env.step(step))  # type: ignore[misc]
    return clock.rates(flown)[0]


def trainer_rate(batches: int) -> tuple[Clock, int, float]:
    """MAPPO (16 envs, N = 4, paper scale) over update batches of collection and PPO updates (evaluation
    and checkpoints left out): its time, the agent-steps collected, the CPU share of the updates."""
    with tempfile.TemporaryDirectory() as d:
        m = Mappo(Args(preset="paper", root=d))
        collect, update = Clock(), Clock()
        steps0 = m.env_steps
        for _ in range(batches):
            batch = collect.time(m.collect)
            update.time(lambda batch=batch: m.update(batch))  # type: ignore[misc]
        agent_steps = (m.env_steps - steps0) * m.sp.n_agents
    total = Clock(collect.wall_s + update.wall_s, collect.cpu_s + update.cpu_s)
    return total, agent_steps, update.cpu_s / max(total.cpu_s, 1e-9)


def layered_rate(vector_steps: int, learner_threads: int = 1) -> tuple[Clock, int, float]:
    """Multi-agent Layered-RSAC (its defaults: 32 envs, N = 4; paper scale) over vector steps of acting
    and one update each, after 8 untimed steps of collection: its time, the agent-steps flown, the CPU
    share of the updates (evaluation and checkpoints left out). learner_threads 2: the three layers'
    updates side by side on two threads (one torch thread each; the same weights)."""
    with tempfile.TemporaryDirectory() as d:
        m = MaLayeredRsac(RsacArgs(preset="paper", root=d, learner_threads=learner_threads))
        for _ in range(8):
            m.collect_step()
        collect, update = Clock(), Clock()
        flown = 0
        for _ in range(vector_steps):
            flown += collect.time(m.collect_step)
            update.time(m.learn_step)
    total = Clock(collect.wall_s + update.wall_s, collect.cpu_s + update.cpu_s)
    return total, flown, update.cpu_s / max(total.cpu_s, 1e-9)


def radio_rate(count: int) -> float:
    """Link samples per CPU second (4 stations, 64 cylinders, one environment, one batch)."""
    ep = generate_episode(PAPER, 0)
    f = RadioField(RADIO_PAPER, PAPER.arena_half_m, 1)
    radio_map = generate_radio_map(RADIO_PAPER, 1000.0, ep.centers_ne_m, ep.radii_m, ep.present, 0)
    f.load(0, radio_map, ep.centers_ne_m, ep.radii_m, ep.present)
    pos = np.random.default_rng(0).uniform(-700, 700, (count, 2))
    clock = Clock()
    clock.time(lambda: f.sample(np.zeros(count, dtype=np.int64), pos))
    return clock.rates(count)[0]


def bench_swarm_nav(quick: bool) -> list[Row]:
    torch.set_num_threads(1)
    steps = 100 if quick else 500
    load0 = os.getloadavg()[0]
    single = single_agent_rate(16, steps)
    vec = {e: vector_rate(e, steps if e <= 16 else steps // 4) for e in (16, 64)}
    cpu = {e: c.rates(flown) for e, (c, flown) in vec.items()}
    pz = parallel_rate(steps)
    clock, agent_steps, update_share = trainer_rate(1 if quick else 4)
    train_cpu, train_wall = clock.rates(agent_steps)
    lclock, l_steps, l_share = layered_rate(10 if quick else 60)
    l_cpu, l_wall = lclock.rates(l_steps)
    l2clock, l2_steps, _ = layered_rate(10 if quick else 60, learner_threads=2)
    l2_cpu, l2_wall = l2clock.rates(l2_steps)
    radio = radio_rate(4096)
    load1 = os.getloadavg()[0]
    load = f"load average {load0:.1f} at the start, {load1:.1f} at the end on {os.cpu_count()} cores"
    return [
        Row(
            "swarm env agent-steps per CPU second, numpy vector env, N = 4, paper: 16 / 64 envs",
            f"{cpu[16][0]:,.0f} / {cpu[64][0]:,.0f} (by the wall clock {cpu[16][1]:,.0f} / "
            f"{cpu[64][1]:,.0f}; {load})",
            f"single-agent VecNavEnv(16) {single:,.0f} env steps per CPU second; PettingZoo SwarmParallelEnv "
            f"{pz:,.0f} agent-steps per CPU second (same run)",
            ">= 1,000 agent-steps/s for the trainer on 2 cores",
        ),
        Row(
            "MAPPO trainer agent-steps per CPU second (16 envs, N = 4, paper, DeepSets 64/128 on the newest "
            "step's slots, rollout 64, 4 epochs x 4 minibatches), one torch thread",
            f"{train_cpu:,.0f} ({100 * update_share:.0f} % in the PPO updates; by the wall clock "
            f"{train_wall:,.0f})",
            f"the env alone {cpu[16][0]:,.0f} agent-steps per CPU second (same run)",
            ">= 1,000 agent-steps/s on 2 cores",
        ),
        Row(
            "multi-agent Layered-RSAC trainer agent-steps per CPU second (32 envs, N = 4, paper, DeepSets "
            "actors 64, LSTM 64, head 128, critics on every UAV's newest step; one update of batch 32 x 16 "
            "steps per vector step), one torch thread",
            f"{l_cpu:,.0f} ({100 * l_share:.0f} % in the updates; by the wall clock {l_wall:,.0f})",
            f"MAPPO {train_cpu:,.0f} agent-steps per CPU second (same run)",
            ">= 1,000 agent-steps/s on 2 cores",
        ),
        Row(
            "multi-agent Layered-RSAC trainer on two cores (as above, learner_threads=2: the three layers' "
            "updates side by side on two threads), agent-steps per wall second",
            f"{l2_wall:,.0f} ({l2_cpu:,.0f} per CPU second of both threads)",
            f"one thread {l_wall:,.0f} by the wall clock (same run; {load})",
            ">= 1,000 agent-steps/s on 2 cores",
        ),
        Row(
            "radio link samples per CPU second (4 stations, 64 cylinders, one batch of 4,096)",
            f"{radio:,.0f}",
            f"one sample per UAV per env step: {cpu[16][0]:,.0f} for the env's rate",
            "-",
        ),
    ]
