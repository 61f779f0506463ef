"""Swarm navigation speed figures (`bench_swarm_nav`), each next to what it is compared with in the same run.

Agent-steps per second (one UAV flying one step) of the numpy vector env on one core (torch and numpy
single-threaded; the paper-scaled preset, N = 4, random actions with forward acceleration, finished
environments restarting as in training), against the single-agent vector env in the same run; the
PettingZoo env; the MAPPO trainer's whole loop (collection, critic, PPO updates) in agent-steps per
second; and the radio model's cost per link sample.
"""

from __future__ import annotations

import tempfile
import time

import numpy as np
import numpy.typing as npt
import torch

from hil.benchmarks import Row
from hil.learn.nav.env import VecNavEnv
from hil.learn.nav.maps import generate_episode
from hil.learn.nav.presets import PAPER
from hil.learn.swarm.env import VecSwarmEnv
from hil.learn.swarm.mappo import Args, Mappo
from hil.learn.swarm.parallel import SwarmParallelEnv
from hil.learn.swarm.presets import SWARM_PAPER
from hil.sim.radio import RADIO_PAPER, RadioField, generate_radio_map


def _actions(shape: tuple[int, ...], k: int) -> npt.NDArray[np.float64]:
    rng = np.random.default_rng(0)
    a = rng.uniform(-1, 1, (k, *shape, 2))
    a[..., 1] = np.abs(a[..., 1])
    return a


def vector_rate(num_envs: int, steps: int, n_agents: int = 4) -> tuple[float, float]:
    """(agent-steps/s, env steps/s) of VecSwarmEnv; agent-steps count the UAVs that flew."""
    env = VecSwarmEnv(SWARM_PAPER.with_agents(n_agents), num_envs, seed=0)
    env.reset()
    acts = _actions((num_envs, n_agents), steps)
    flown = 0
    t0 = time.perf_counter()
    for k in range(steps):
        flown += int(env.step(acts[k]).acting.sum())
    dt = time.perf_counter() - t0
    return flown / dt, steps * num_envs / dt


def single_agent_rate(num_envs: int, steps: int) -> float:
    env = VecNavEnv(PAPER, num_envs, seed=0)
    env.reset()
    acts = _actions((num_envs,), steps)
    t0 = time.perf_counter()
    for k in range(steps):
        env.step(acts[k])
    return steps * num_envs / (time.perf_counter() - t0)


def parallel_rate(steps: int) -> float:
    env = SwarmParallelEnv(SWARM_PAPER)
    env.reset(seed=0)
    acts = _actions((4,), steps)
    flown = 0
    t0 = time.perf_counter()
    for k in range(steps):
        if not env.agents:
            env.reset()
        flown += len(env.agents)
        env.step({a: acts[k, int(a.split("_")[1])] for a in env.agents})
    return flown / (time.perf_counter() - t0)


def trainer_rate(batches: int) -> tuple[float, float]:
    """MAPPO's agent-steps/s (16 envs, N = 4, paper scale) over update batches of collection and PPO
    updates (evaluation and checkpoints left out), and the share of the time spent updating."""
    with tempfile.TemporaryDirectory() as d:
        m = Mappo(Args(preset="paper", root=d))
        collect_s = update_s = 0.0
        steps0 = m.env_steps
        for _ in range(batches):
            t0 = time.perf_counter()
            b = m.collect()
            t1 = time.perf_counter()
            m.update(b)
            collect_s += t1 - t0
            update_s += time.perf_counter() - t1
        agent_steps = (m.env_steps - steps0) * m.sp.n_agents
    return agent_steps / (collect_s + update_s), update_s / (collect_s + update_s)


def radio_rate(count: int) -> float:
    """Link samples per second (4 stations, 64 cylinders, one environment)."""
    ep = generate_episode(PAPER, 0)
    f = RadioField(RADIO_PAPER, PAPER.arena_half_m, 1)
    radio_map = generate_radio_map(RADIO_PAPER, 1000.0, ep.centers_ne_m, ep.radii_m, ep.present, 0)
    f.load(0, radio_map, ep.centers_ne_m, ep.radii_m, ep.present)
    pos = np.random.default_rng(0).uniform(-700, 700, (count, 2))
    t0 = time.perf_counter()
    f.sample(np.zeros(count, dtype=np.int64), pos)
    return count / (time.perf_counter() - t0)


def bench_swarm_nav(quick: bool) -> list[Row]:
    torch.set_num_threads(1)
    steps = 100 if quick else 500
    single = single_agent_rate(16, steps)
    rates = {e: vector_rate(e, steps if e <= 16 else steps // 4) for e in (16, 64)}
    pz = parallel_rate(steps)
    train, update_share = trainer_rate(1 if quick else 4)
    radio = radio_rate(4096)
    return [
        Row(
            "swarm env agent-steps/s, numpy vector env, N = 4, paper, one core: 16 / 64 envs",
            f"{rates[16][0]:,.0f} / {rates[64][0]:,.0f} "
            f"({rates[16][1]:,.0f} / {rates[64][1]:,.0f} env steps/s)",
            f"single-agent VecNavEnv(16) {single:,.0f} env steps/s; PettingZoo SwarmParallelEnv {pz:,.0f} "
            "agent-steps/s (same run)",
            ">= 1,000 agent-steps/s for the trainer on 2 cores",
        ),
        Row(
            "MAPPO trainer agent-steps/s (16 envs, N = 4, paper, DeepSets 64/128 on the newest step's "
            "slots, rollout 64, 4 epochs x 4 minibatches), one torch thread",
            f"{train:,.0f} ({100 * update_share:.0f} % of the time in the PPO updates)",
            f"the env alone {rates[16][0]:,.0f} agent-steps/s (same run)",
            ">= 1,000 agent-steps/s on 2 cores",
        ),
        Row(
            "radio link samples/s (4 stations, 64 cylinders, one batch of 4,096)",
            f"{radio:,.0f}",
            f"one sample per UAV per env step: {rates[16][0]:,.0f} needed for the env's rate",
            "-",
        ),
    ]
