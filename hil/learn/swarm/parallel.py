"""The swarm navigation environment as a PettingZoo ParallelEnv (one environment of env.SwarmBatch).

Agents are "uav_0" .. "uav_{N-1}". A UAV leaves `agents` after the step it took a target, crashed (an
obstacle, a wall or another UAV: a collision between two ends both) or was truncated at max_steps; a
parked UAV stays in the world. Rewards are env.SwarmBatch's total (the approach and evade parts are in
the infos). `reset(seed=s)` seeds the episode draw and the ranger and peer-track noise; `options=
{"episode_seed": k}` plays swarm episode k.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from pettingzoo import ParallelEnv

from edge.policy.observation import ACT_DIM
from hil.errors import ConfigError
from hil.learn.nav.maps import TRAIN_SEED_LIMIT
from hil.learn.swarm.env import SwarmBatch, generate_swarm_episode, observation_bounds
from hil.learn.swarm.presets import SwarmPreset

F32 = npt.NDArray[np.float32]


class SwarmParallelEnv(ParallelEnv[str, F32, F32]):  # type: ignore[misc]
    """N UAVs and N targets (hil.learn.swarm.env) for PettingZoo."""

    metadata: dict[str, Any] = {"name": "swarm_navigation_v0", "render_modes": []}  # noqa: RUF012

    def __init__(self, preset: SwarmPreset, render_mode: str | None = None) -> None:
        if render_mode is not None:
            raise ConfigError(f"render_mode {render_mode!r}: the swarm env does not render")
        self.preset = preset
        self.render_mode = render_mode
        self.possible_agents = [f"uav_{i}" for i in range(preset.n_agents)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        low, high = observation_bounds(preset)
        self._obs_space = {a: spaces.Box(low, high, dtype=np.float32) for a in self.possible_agents}
        self._act_space = {
            a: spaces.Box(-1.0, 1.0, shape=(ACT_DIM,), dtype=np.float32) for a in self.possible_agents
        }
        self._seed(0)

    def _seed(self, seed: int) -> None:
        self.batch = SwarmBatch(self.preset, 1, sensor_seed=seed + 7_777_777, track_seed=seed + 8_888_888)
        self._rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._act_space[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, F32], dict[str, dict[str, Any]]]:
        if seed is not None:
            self._seed(seed)
        if options and "episode_seed" in options:
            ep_seed = int(options["episode_seed"])
        else:
            ep_seed = int(self._rng.integers(0, TRAIN_SEED_LIMIT))
        self.batch.load(0, generate_swarm_episode(self.preset, ep_seed))
        self.agents = list(self.possible_agents)
        obs = self.batch.observe()[0]
        return (
            {a: obs[i] for i, a in enumerate(self.agents)},
            {a: {"episode_seed": ep_seed} for a in self.agents},
        )

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, F32],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """One step; every agent in `agents` needs an action of shape (2,) with finite values."""
        n = self.preset.n_agents
        a = np.zeros((1, n, ACT_DIM))
        for agent in self.agents:
            if agent not in actions:
                raise ConfigError(f"step: no action for {agent} (acting: {', '.join(self.agents)})")
        for agent, act in actions.items():
            if agent not in self._index:
                raise ConfigError(f"step: unknown agent {agent!r} (known: {', '.join(self.possible_agents)})")
            if agent not in self.agents:
                continue
            v = np.asarray(act, dtype=np.float64)
            if v.shape != (ACT_DIM,):
                raise ConfigError(f"step: action of {agent} has shape {v.shape}: expected ({ACT_DIM},)")
            if not np.all(np.isfinite(v)):
                raise ConfigError(f"step: action of {agent} {v.tolist()!r} is not finite")
            a[0, self._index[agent]] = v
        res = self.batch.advance(a)
        live = list(self.agents)
        obs, rew, term, trunc, info = {}, {}, {}, {}, {}
        for agent in live:
            i = self._index[agent]
            obs[agent] = res.obs[0, i]
            rew[agent] = float(res.reward_total[0, i])
            term[agent] = bool(res.terminated[0, i])
            trunc[agent] = bool(res.truncated[0, i])
            info[agent] = {
                "reward_approach": float(res.reward_approach[0, i]),
                "reward_evade": float(res.reward_evade[0, i]),
                "took_target": bool(res.took_target[0, i]),
                "obstacle_collision": bool(res.obstacle_collision[0, i]),
                "peer_collision": bool(res.peer_collision[0, i]),
                "outage": bool(res.outage[0, i]),
                "team_success": bool(res.team_success[0]),
            }
        self.agents = [a for a in live if not (term[a] or trunc[a])]
        return obs, rew, term, trunc, info

    def state(self) -> F32:
        """Every UAV's observation, concatenated in agent order (the centralised critic's input)."""
        return np.asarray(self.batch.observe()[0].reshape(-1), dtype=np.float32)
