"""Held-out evaluation of a swarm policy: one episode on each of the first `episodes` evaluation maps.

Figures (one dict): team success (every target taken), targets taken, episodes with an inter-UAV
collision, obstacle collisions per UAV, the fraction of flying steps in outage, the mean over episodes of
the UAVs' mean longest outage (s), and the mean path flown per UAV (m).
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from hil.learn.nav.maps import eval_seeds
from hil.learn.swarm.env import VecSwarmEnv
from hil.learn.swarm.presets import SwarmPreset

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

#: A policy for evaluation: (the env, its observation [E, N, D]) -> actions [E, N, 2].
SwarmPolicy = Callable[[VecSwarmEnv, F32], F32 | F64]


def evaluate(sp: SwarmPreset, policy: SwarmPolicy, episodes: int, seed: int = 1) -> dict[str, float]:
    """The policy on the held-out maps (module docstring); `seed` seeds the sensor and track noise."""
    env = VecSwarmEnv(sp, 0, seed=seed, episode_seeds=eval_seeds(episodes))
    obs = env.reset()
    n = sp.n_agents
    team = taken = obstacle = outage = flown = steps_alive = longest = 0.0
    peer_hit = np.zeros(env.num_envs, dtype=bool)
    while not env.all_done:
        act = policy(env, obs)
        active = env.active.copy()
        res = env.step(act)
        peer_hit |= res.peer_collision.any(axis=1) & active
        obstacle += float(res.obstacle_collision[active].sum())
        outage += float(res.outage.sum())
        steps_alive += float(res.acting.sum())
        for done in np.flatnonzero(res.done):
            team += float(res.team_success[done])
            taken += float(res.targets_taken[done]) / n
            flown += float(res.path_length_m[done].sum())
            longest += float(res.longest_outage_steps[done].mean()) * sp.nav.step_s
        obs = res.obs
    k = float(env.num_envs)
    return {
        "team_success_rate": team / k,
        "targets_taken_rate": taken / k,
        "peer_collision_episode_rate": float(peer_hit.sum()) / k,
        "obstacle_collision_rate": obstacle / (k * n),
        "outage_fraction": outage / max(steps_alive, 1.0),
        "longest_outage_s": longest / k,
        "mean_path_m": flown / (k * n),
        "episodes": k,
    }


def append_curve(path: Path, row: Mapping[str, float], fields: Sequence[str]) -> None:
    """Append one row to a curves CSV with these columns (the header first when the file is new)."""
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(fields), extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerow(row)
