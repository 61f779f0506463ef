"""The air-ground link of M vehicles in the navigation environments: SINR history, outage counters.

Both navigation environments use it (single-agent: one vehicle per environment; the swarm: N per
environment, vehicle slot m flying environment m // N). Each episode's radio map comes from its episode
seed (hil.sim.radio.generate_radio_map), so a map's coverage holes are the same whenever it is flown.

Per slot it keeps the last `history` SINR readings as observation features ((SINR - outage threshold) /
sinr_scale_db in [-1, 1], newest last; an episode's first reading fills the whole history), the steps
spent in outage this episode and the longest run of consecutive outage steps.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from hil.sim.radio import RadioField, RadioParams, generate_radio_map

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
B = npt.NDArray[np.bool_]


class LinkLog:
    """The radio maps of E environments and the link state of M = E * per_env vehicle slots."""

    def __init__(
        self, params: RadioParams, arena_half_m: float, num_envs: int, per_env: int, history: int
    ) -> None:
        self.field = RadioField(params, arena_half_m, num_envs)
        self.per_env = per_env
        m = num_envs * per_env
        self.env_of = np.repeat(np.arange(num_envs), per_env).astype(np.int64)
        self.history = np.zeros((m, max(history, 0)))
        self.outage = np.zeros(m, dtype=bool)
        self.outage_steps = np.zeros(m, dtype=np.int64)
        self.run = np.zeros(m, dtype=np.int64)
        self.longest = np.zeros(m, dtype=np.int64)
        self.sinr_db = np.zeros(m)

    def load_map(self, env: int, seed: int, centers: F64, radii: F64, present: B) -> None:
        """Environment env flies the radio map of episode `seed` among these obstacles."""
        p = self.field.params
        radio_map = generate_radio_map(p, self.field.arena_half_m, centers, radii, present, seed)
        self.field.load(env, radio_map, centers, radii, present)

    def start(self, slots: I64, pos_ne_m: F64) -> None:
        """New episodes in these slots at these positions: counters zero, history filled with the first."""
        s = self.field.sample(self.env_of[slots], pos_ne_m)
        self.sinr_db[slots] = s.sinr_db
        self.outage[slots] = False
        self.outage_steps[slots] = 0
        self.run[slots] = 0
        self.longest[slots] = 0
        self.history[slots] = self.field.sinr_feature(s.sinr_db)[:, None]

    def step(self, slots: I64, pos_ne_m: F64) -> B:
        """One step of these slots at their new positions; whether each is in outage."""
        s = self.field.sample(self.env_of[slots], pos_ne_m)
        self.sinr_db[slots] = s.sinr_db
        self.outage[slots] = s.outage
        self.outage_steps[slots] += s.outage
        self.run[slots] = np.where(s.outage, self.run[slots] + 1, 0)
        self.longest[slots] = np.maximum(self.longest[slots], self.run[slots])
        if self.history.shape[1]:
            self.history[slots] = np.concatenate(
                [self.history[slots, 1:], self.field.sinr_feature(s.sinr_db)[:, None]], axis=1
            )
        return np.asarray(s.outage)
