"""Peer encodings: DeepSets is invariant to slot order and reads any N with one set of weights."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from edge.policy.joint_state import PEER_DIM, TARGET_DIM
from hil.errors import ConfigError
from hil.learn.swarm.encoder import DeepSetsEncoder, SwarmObsLayout, make_encoder
from hil.learn.swarm.env import VecSwarmEnv
from hil.learn.swarm.presets import SWARM_QUAD


def _obs(n: int) -> torch.Tensor:
    env = VecSwarmEnv(SWARM_QUAD.with_agents(n), 2, seed=0)
    env.reset()
    for _ in range(5):
        r = env.step(np.tile([0.2, 1.0], (2, n, 1)))
    return torch.as_tensor(r.obs)


def _permute_slots(obs: torch.Tensor, layout: SwarmObsLayout, peer_perm: list[int], tgt_perm: list[int]):
    s = layout.spec
    out = obs.clone()
    joint = out[..., layout.local_dim :].reshape(*obs.shape[:-1], s.history, s.step_dim)
    peers = joint[..., s.peers_at : s.targets_at].reshape(*obs.shape[:-1], s.history, s.k_peers, PEER_DIM)
    targets = joint[..., s.targets_at :].reshape(*obs.shape[:-1], s.history, s.k_targets, TARGET_DIM)
    joint[..., s.peers_at : s.targets_at] = peers[..., peer_perm, :].reshape(*obs.shape[:-1], s.history, -1)
    joint[..., s.targets_at :] = targets[..., tgt_perm, :].reshape(*obs.shape[:-1], s.history, -1)
    out[..., layout.local_dim :] = joint.reshape(*obs.shape[:-1], -1)
    return out


def test_deepsets_ignores_slot_order_the_flat_layout_does_not() -> None:
    torch.manual_seed(0)
    obs = _obs(4)
    layout = SwarmObsLayout.of(SWARM_QUAD)
    shuffled = _permute_slots(obs, layout, [2, 0, 1], [3, 1, 0, 2])
    assert not torch.equal(obs, shuffled)
    ds, flat = make_encoder("deepsets", SWARM_QUAD, 32, 32), make_encoder("flat", SWARM_QUAD, 32, 32)
    with torch.no_grad():
        assert torch.allclose(ds(obs), ds(shuffled), atol=1e-5)
        assert not torch.allclose(flat(obs), flat(shuffled), atol=1e-3)


def test_one_deepsets_encoder_reads_any_number_of_uavs() -> None:
    torch.manual_seed(0)
    enc = make_encoder("deepsets", SWARM_QUAD, 32, 32)
    assert isinstance(enc, DeepSetsEncoder)
    outs = {}
    for n in (2, 4, 8):
        layout = SwarmObsLayout.of(SWARM_QUAD.with_agents(n))
        with torch.no_grad():
            outs[n] = enc.with_layout(layout)(_obs(n))
        assert outs[n].shape == (2, n, 32) and torch.isfinite(outs[n]).all()
    flat = make_encoder("flat", SWARM_QUAD, 32, 32)
    with pytest.raises(ValueError, match="this layout has"):
        flat(_obs(8))
    with pytest.raises(ConfigError, match="unknown encoder"):
        make_encoder("attention", SWARM_QUAD, 32, 32)
