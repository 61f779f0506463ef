"""Sequence replay for the recurrent learners: whole episodes per worker, sampled as windows with burn-in.

Storage: one ring of `capacity` transitions per worker, written in step order, so an episode is a run of
consecutive slots. Each transition keeps obs_t, a_{t-1}, a_t, obs_{t+1} (the true last observation at an
episode's end, terminal or truncated), the rewards, `terminated` (no bootstrap), `last` (the episode
ended here, terminated or truncated) and the Integrated network's choice.

Sampling rule (documented for the report):

* A window is anchored at a transition k drawn uniformly from everything stored.
* Its LSTM input starts at s = max(k - burn_in, start of k's episode) from a zero state. When s is the
  episode's start this is exactly the state the policy acted from (a_{-1} = 0, zero (h, c)); otherwise the
  burn_in steps before k rebuild the state from zeros (R2D2's burn-in; no stored hidden states, so no
  stale states either). A ring that overwrote an episode's start counts the oldest slot kept as s.
* Losses are taken on steps k .. k + train_len - 1 that lie in the same episode and are stored: mask 1
  there, 0 on the burn-in and on padding after the episode's end.
* Input sequence x (length burn_in + train_len + 1): x_0 = [obs_s, a_{s-1}], x_{i+1} = [obs_{s+i+1},
  a_{s+i}], so step i's history h_i ends at x_i and its successor's h_{i+1} at x_{i+1}.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from hil.errors import ConfigError

F32 = npt.NDArray[np.float32]


@dataclass
class SequenceBatch:
    x: F32
    """[B, L + 1, obs + act] inputs, L = burn_in + train_len."""
    act: F32
    """[B, L, act] a_i taken at step i."""
    rew: F32
    """[B, L, n_rewards]."""
    term: F32
    """[B, L] 1 where step i terminated the episode (no bootstrap)."""
    mask: F32
    """[B, L] 1 on the steps the losses use."""
    choice: npt.NDArray[np.int64]
    """[B, L] the Integrated network's choice at step i (0 evade, 1 approach)."""


class SequenceReplay:
    def __init__(
        self,
        num_envs: int,
        capacity: int,
        obs_dim: int,
        act_dim: int,
        n_rewards: int,
        *,
        burn_in: int,
        train_len: int,
        seed: int,
    ) -> None:
        if capacity < burn_in + train_len + 1:
            raise ConfigError(f"replay capacity {capacity} per worker is shorter than a window")
        if train_len < 1 or burn_in < 0:
            raise ConfigError(
                f"replay window burn_in {burn_in}, train_len {train_len}: expected >= 0 and >= 1"
            )
        e, c = num_envs, capacity
        self.num_envs, self.capacity = e, c
        self.obs_dim, self.act_dim, self.n_rewards = obs_dim, act_dim, n_rewards
        self.burn_in, self.train_len = burn_in, train_len
        self.obs = np.zeros((e, c, obs_dim), np.float32)
        self.prev_act = np.zeros((e, c, act_dim), np.float32)
        self.act = np.zeros((e, c, act_dim), np.float32)
        self.next_obs = np.zeros((e, c, obs_dim), np.float32)
        self.rew = np.zeros((e, c, n_rewards), np.float32)
        self.term = np.zeros((e, c), bool)
        self.last = np.zeros((e, c), bool)
        self.choice = np.zeros((e, c), np.int8)
        self.ep_start = np.zeros((e, c), np.int64)
        self.written = np.zeros(e, np.int64)  # absolute count per worker; slot = index % capacity
        self.cur_start = np.zeros(e, np.int64)
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return int(np.minimum(self.written, self.capacity).sum())

    def add(
        self,
        obs: F32,
        prev_act: F32,
        act: F32,
        next_obs: F32,
        rew: F32,
        term: npt.NDArray[np.bool_],
        last: npt.NDArray[np.bool_],
        choice: npt.NDArray[np.int64] | None = None,
    ) -> None:
        """One vector step: row w of each array is worker w's transition."""
        slot = self.written % self.capacity
        rows = np.arange(self.num_envs)
        self.obs[rows, slot] = obs
        self.prev_act[rows, slot] = prev_act
        self.act[rows, slot] = act
        self.next_obs[rows, slot] = next_obs
        self.rew[rows, slot] = rew
        self.term[rows, slot] = term
        self.last[rows, slot] = last
        self.choice[rows, slot] = 0 if choice is None else choice
        self.ep_start[rows, slot] = self.cur_start
        self.written += 1
        self.cur_start = np.where(last, self.written, self.cur_start)

    def sample(self, batch: int) -> SequenceBatch:
        """`batch` windows by the sampling rule (module docstring), gathered for all rows at once."""
        b_in, t_len = self.burn_in, self.train_len
        L = b_in + t_len
        kept = np.minimum(self.written, self.capacity)
        if kept.sum() == 0:
            raise ConfigError("sampling an empty replay buffer")
        w = self.rng.choice(self.num_envs, size=batch, p=kept / kept.sum())
        end = self.written[w]
        oldest = end - kept[w]
        k = self.rng.integers(oldest, end)  # one draw per row, in row order
        s = np.maximum(np.maximum(k - b_in, self.ep_start[w, k % self.capacity]), oldest)
        steps = np.arange(L)
        idx = s[:, None] + steps  # [batch, L] absolute indices from each window's start
        slots = idx % self.capacity
        stored = idx < end[:, None]
        wc = w[:, None]
        # Cut at the first episode end at or after k (and never run into the next episode).
        ends = self.last[wc, slots] & stored
        n = np.where(ends.any(axis=1), ends.argmax(axis=1) + 1, stored.sum(axis=1))
        keep = steps < n[:, None]
        keep3 = keep[..., None]
        x = np.zeros((batch, L + 1, self.obs_dim + self.act_dim), np.float32)
        o = self.obs_dim
        x[:, 0, :o] = self.obs[w, slots[:, 0]]
        x[:, 0, o:] = self.prev_act[w, slots[:, 0]]
        act = np.where(keep3, self.act[wc, slots], np.float32(0.0))
        x[:, 1:, :o] = np.where(keep3, self.next_obs[wc, slots], np.float32(0.0))
        x[:, 1:, o:] = act
        rew = np.where(keep3, self.rew[wc, slots], np.float32(0.0))
        term = np.where(keep, self.term[wc, slots], False).astype(np.float32)
        choice = np.where(keep, self.choice[wc, slots], 0).astype(np.int64)
        first = (k - s)[:, None]
        mask = ((steps >= first) & (steps < np.minimum(n[:, None], first + t_len))).astype(np.float32)
        return SequenceBatch(x, act, rew, term, mask, choice)

    def state_arrays(self) -> dict[str, npt.NDArray[np.generic]]:
        """Everything needed to restore the buffer (saved with np.savez, loaded without pickle)."""
        return {
            "obs": self.obs,
            "prev_act": self.prev_act,
            "act": self.act,
            "next_obs": self.next_obs,
            "rew": self.rew,
            "term": self.term,
            "last": self.last,
            "choice": self.choice,
            "ep_start": self.ep_start,
            "written": self.written,
            "cur_start": self.cur_start,
        }

    def load_arrays(self, arrays: dict[str, npt.NDArray[np.generic]]) -> None:
        for name, value in arrays.items():
            cur = getattr(self, name)
            if cur.shape != value.shape:
                raise ConfigError(f"replay checkpoint {name}: shape {value.shape}, expected {cur.shape}")
            setattr(self, name, value.astype(cur.dtype))
