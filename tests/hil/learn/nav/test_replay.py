"""Sequence replay: windows stay inside one episode, burn-in is masked, inputs line up with their steps."""

from __future__ import annotations

import numpy as np
import pytest

from hil.errors import ConfigError
from hil.learn.nav.replay import SequenceReplay


def filled(
    episode_lengths: list[int], capacity: int = 200, burn_in: int = 3, train_len: int = 4
) -> SequenceReplay:
    """One worker; obs[0] of step t of episode e is 1000 e + t, the action is t, the reward -t."""
    r = SequenceReplay(1, capacity, 2, 1, 1, burn_in=burn_in, train_len=train_len, seed=0)
    for e, n in enumerate(episode_lengths):
        for t in range(n):
            o = np.array([[1000 * e + t, 0]], np.float32)
            r.add(
                o,
                np.array([[t - 1 if t else 0]], np.float32),
                np.array([[t]], np.float32),
                o + np.array([[1, 0]], np.float32),
                np.array([[-t]], np.float32),
                np.array([t == n - 1 and e % 2 == 0]),
                np.array([t == n - 1]),
            )
    return r


def test_windows_never_cross_an_episode_and_line_up_inputs_with_steps():
    r = filled([5, 9, 3, 12])
    for _ in range(200):
        b = r.sample(8)
        for j in range(8):
            obs0 = b.x[j, 0, 0]
            ep, t0 = divmod(int(obs0), 1000)
            valid = int((np.abs(b.x[j, 1:, 0]) > 0).sum())
            # x_{i+1} is the next obs of step i: one episode, consecutive steps.
            assert b.x[j, 1 : valid + 1, 0].tolist() == [1000 * ep + t0 + i + 1 for i in range(valid)]
            assert b.act[j, :valid, 0].tolist() == [t0 + i for i in range(valid)]
            assert (
                b.x[j, 1 : valid + 1, 2].tolist() == b.act[j, :valid, 0].tolist()
            )  # a_i rides with obs_{i+1}
            assert t0 + valid <= [5, 9, 3, 12][ep]


def test_the_burn_in_is_masked_and_starts_at_the_episode_start_when_it_is_near():
    r = filled([40], burn_in=3, train_len=4)
    for _ in range(100):
        b = r.sample(4)
        for j in range(4):
            t0 = int(b.x[j, 0, 0])
            first = int(np.argmax(b.mask[j]))
            anchor = t0 + first
            # Burn-in is min(3, steps since the episode start); a window from t = 0 has none to rebuild.
            assert first == min(3, anchor)
            assert b.mask[j].sum() == min(4, 40 - anchor)
            assert b.mask[j, :first].sum() == 0


def test_terminal_flags_stop_bootstrapping_only_where_the_episode_terminated():
    r = filled([3, 3], burn_in=0, train_len=3)
    seen = set()
    for _ in range(100):
        b = r.sample(4)
        for j in range(4):
            ep = int(b.x[j, 0, 0]) // 1000
            n = int(b.mask[j].sum())
            last = int(b.x[j, 0, 0]) % 1000 + n - 1
            if last == 2:
                assert b.term[j, n - 1] == (ep % 2 == 0)  # episode 0 terminated, 1 was truncated
                seen.add(ep)
    assert seen == {0, 1}


def test_the_ring_overwrites_the_oldest_and_keeps_windows_valid():
    r = filled([30, 30], capacity=25, burn_in=3, train_len=4)
    assert len(r) == 25
    for _ in range(50):
        b = r.sample(4)
        assert (b.x[:, 0, 0] >= 1005).all()  # only the last 25 of 60 steps remain: episode 1 from t = 5


def test_state_arrays_round_trip_and_bad_configs_are_refused():
    r = filled([7, 8])
    r2 = SequenceReplay(1, 200, 2, 1, 1, burn_in=3, train_len=4, seed=0)
    r2.load_arrays(r.state_arrays())
    assert len(r2) == len(r)
    with pytest.raises(ConfigError, match="shorter than a window"):
        SequenceReplay(1, 5, 2, 1, 1, burn_in=3, train_len=4, seed=0)
    with pytest.raises(ConfigError, match="empty"):
        SequenceReplay(1, 50, 2, 1, 1, burn_in=3, train_len=4, seed=0).sample(1)


def _one_window_at_a_time(r: SequenceReplay, batch: int) -> list[np.ndarray]:
    """The sampling rule written window by window (the sampler before it gathered all rows at once)."""
    b_in, t_len = r.burn_in, r.train_len
    L = b_in + t_len
    kept = np.minimum(r.written, r.capacity)
    x = np.zeros((batch, L + 1, r.obs_dim + r.act_dim), np.float32)
    act = np.zeros((batch, L, r.act_dim), np.float32)
    rew = np.zeros((batch, L, r.n_rewards), np.float32)
    term, mask = np.zeros((batch, L), np.float32), np.zeros((batch, L), np.float32)
    choice = np.zeros((batch, L), np.int64)
    o = r.obs_dim
    for j, w in enumerate(r.rng.choice(r.num_envs, size=batch, p=kept / kept.sum())):
        oldest = r.written[w] - kept[w]
        k = int(r.rng.integers(oldest, r.written[w]))
        s = max(k - b_in, int(r.ep_start[w, k % r.capacity]), int(oldest))
        slots = np.arange(s, min(s + L, r.written[w])) % r.capacity
        ends = np.flatnonzero(r.last[w, slots])
        n = len(slots) if len(ends) == 0 else int(ends[0]) + 1
        slots = slots[:n]
        x[j, 0, :o], x[j, 0, o:] = r.obs[w, slots[0]], r.prev_act[w, slots[0]]
        x[j, 1 : n + 1, :o], x[j, 1 : n + 1, o:] = r.next_obs[w, slots], r.act[w, slots]
        act[j, :n], rew[j, :n] = r.act[w, slots], r.rew[w, slots]
        term[j, :n], choice[j, :n] = r.term[w, slots], r.choice[w, slots]
        mask[j, k - s : min(n, k - s + t_len)] = 1.0
    return [x, act, rew, term, mask, choice]


def test_the_batch_gather_equals_the_window_by_window_rule_bit_for_bit_across_workers_and_the_ring():
    rng = np.random.default_rng(4)
    r = SequenceReplay(5, 40, 3, 2, 3, burn_in=4, train_len=5, seed=9)
    for step in range(150):  # episodes of random lengths on every worker; the 40-slot ring wraps
        last = rng.random(5) < 0.15
        r.add(
            rng.standard_normal((5, 3)).astype(np.float32),
            rng.standard_normal((5, 2)).astype(np.float32),
            rng.standard_normal((5, 2)).astype(np.float32),
            rng.standard_normal((5, 3)).astype(np.float32),
            rng.standard_normal((5, 3)).astype(np.float32),
            last & (rng.random(5) < 0.5),
            last,
            rng.integers(0, 2, 5),
        )
        if step in (3, 30, 149):  # a young buffer, one part full, one that has wrapped
            ref = SequenceReplay(5, 40, 3, 2, 3, burn_in=4, train_len=5, seed=0)
            ref.load_arrays(r.state_arrays())
            ref.rng.bit_generator.state = r.rng.bit_generator.state
            for _ in range(20):
                b = r.sample(16)
                want = _one_window_at_a_time(ref, 16)
                got = [b.x, b.act, b.rew, b.term, b.mask, b.choice]
                for g, e in zip(got, want, strict=True):
                    assert g.dtype == e.dtype and g.shape == e.shape and np.array_equal(g, e)
            assert r.rng.bit_generator.state == ref.rng.bit_generator.state
