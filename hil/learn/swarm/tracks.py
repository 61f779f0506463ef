"""Simulated noisy peer tracks: what each UAV of a training swarm believes about the others.

The noise model is presets.PeerNoise (a Gauss-Markov position error per broadcaster, white velocity
noise, independent message loss per receiver, coasting between messages, an uncertainty that grows with
age). Arrays are per environment b, observer i, peer j: [E, N, N, ...]; the diagonal is unused. All draws
come from one generator (`seed`), in a fixed order, so a seeded run repeats exactly.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from hil.learn.swarm.presets import PeerNoise

F64 = npt.NDArray[np.float64]
B = npt.NDArray[np.bool_]


class PeerTracks:
    """E environments' N x N peer tracks in the plane (north, east)."""

    def __init__(self, noise: PeerNoise, num_envs: int, n_agents: int, step_s: float, seed: int) -> None:
        self.noise = noise
        self.step_s = step_s
        self.rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 0x7EE5])))
        e, n = num_envs, n_agents
        self.bias = np.zeros((e, n, 2))
        """Each broadcaster's position error (m)."""
        self.pos = np.zeros((e, n, n, 2))
        self.vel = np.zeros((e, n, n, 2))
        self.age_s = np.zeros((e, n, n))
        self._decay = math.exp(-step_s / noise.position_tau_s)

    def start(self, env: int, pos: F64, vel: F64) -> None:
        """A new episode in environment env (positions and velocities [N, 2]): fresh errors and tracks."""
        sigma = self.noise.position_sigma_m
        self.bias[env] = sigma * self.rng.standard_normal(self.bias[env].shape)
        msg_v = vel + self.noise.velocity_sigma_mps * self.rng.standard_normal(vel.shape)
        self.pos[env] = (pos + self.bias[env])[None, :, :]
        self.vel[env] = msg_v[None, :, :]
        self.age_s[env] = 0.0

    def step(self, pos: F64, vel: F64, sending: B) -> None:
        """One step: every UAV that is `sending` [E, N] broadcasts its true pos/vel [E, N, 2] with errors;
        each receiver gets each message with delivery_probability, else its track coasts and ages."""
        nz = self.noise
        shape = self.bias.shape
        self.bias = self._decay * self.bias + nz.position_sigma_m * math.sqrt(
            1.0 - self._decay**2
        ) * self.rng.standard_normal(shape)
        msg_pos = pos + self.bias
        msg_vel = vel + nz.velocity_sigma_mps * self.rng.standard_normal(vel.shape)
        got = (self.rng.random(self.age_s.shape) < nz.delivery_probability) & sending[:, None, :]
        coast_pos = self.pos + self.vel * self.step_s
        self.pos = np.where(got[..., None], msg_pos[:, None, :, :], coast_pos)
        self.vel = np.where(got[..., None], msg_vel[:, None, :, :], self.vel)
        self.age_s = np.where(got, 0.0, self.age_s + self.step_s)

    def sigma_m(self) -> F64:
        """Each track's reported position uncertainty [E, N, N] (PeerNoise)."""
        nz = self.noise
        return np.asarray(np.hypot(nz.position_sigma_m, self.age_s * nz.sigma_growth_mps), dtype=np.float64)

    def get_state(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state}

    def set_state(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
