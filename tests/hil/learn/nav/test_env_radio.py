"""The navigation env with the air-ground link: outage charged, SINR history observed, layouts kept."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from edge.policy.observation import OBS_DIM
from hil.errors import ConfigError
from hil.learn.nav.env import NavEnv, VecNavEnv
from hil.learn.nav.presets import PAPER, QUAD
from hil.sim.radio import RADIO_PAPER, RADIO_QUAD


def _roll(env: VecNavEnv, steps: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(5)
    out = []
    env.reset()
    for _ in range(steps):
        a = rng.uniform(-1, 1, (env.num_envs, 2))
        a[:, 1] = np.abs(a[:, 1])
        r = env.step(a)
        out.append((r.obs, r.reward_total, r.outage))
    return out


def test_radio_without_weight_or_history_changes_nothing() -> None:
    plain = _roll(VecNavEnv(QUAD, 4, seed=2), 60)
    radio = _roll(VecNavEnv(dataclasses.replace(QUAD, radio=RADIO_QUAD), 4, seed=2), 60)
    for (o0, r0, out0), (o1, r1, _) in zip(plain, radio, strict=True):
        assert o1.shape == (4, OBS_DIM)
        assert np.array_equal(o0, o1) and np.array_equal(r0, r1)
        assert not out0.any()
    assert any(o.any() for _, _, o in radio)  # the quad maps have coverage holes


def test_outage_is_charged_and_counted() -> None:
    weight = 0.7
    base = dataclasses.replace(QUAD, radio=RADIO_QUAD)
    charged = dataclasses.replace(base, reward=dataclasses.replace(QUAD.reward, outage_weight=weight))
    free, paid = _roll(VecNavEnv(base, 4, seed=3), 80), _roll(VecNavEnv(charged, 4, seed=3), 80)
    for (_, r0, out), (_, r1, _) in zip(free, paid, strict=True):
        assert np.allclose(r0 - r1, np.where(out, weight, 0.0))
    env = NavEnv(charged)
    env.reset(seed=0, options={"episode_seed": 11})
    run = longest = total = 0
    for _ in range(60):
        _, _, term, trunc, info = env.step(np.array([0.3, 1.0], dtype=np.float32))
        run = run + 1 if info["outage"] else 0
        longest, total = max(longest, run), total + info["outage"]
        assert info["outage_steps"] == total and info["longest_outage_steps"] == longest
        if term or trunc:
            break


def test_history_extends_the_observation_in_bounds() -> None:
    p = dataclasses.replace(PAPER, radio=RADIO_PAPER, radio_history=4)
    env = NavEnv(p)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (OBS_DIM + 4,) and env.observation_space.contains(obs)
    assert np.all(obs[OBS_DIM:] == obs[-1])  # the first reading fills the history
    for _ in range(5):
        obs, *_ = env.step(np.array([0.1, 1.0], dtype=np.float32))
        assert env.observation_space.contains(obs)
    sinr = env.batch.link.sinr_db[0] if env.batch.link is not None else np.nan
    assert obs[-1] == pytest.approx(np.clip((sinr - RADIO_PAPER.outage_sinr_db) / 20.0, -1, 1), abs=1e-6)
    with pytest.raises(ConfigError, match="radio_history"):
        dataclasses.replace(PAPER, radio_history=2)
