"""Trained torch policies export to ONNX and safetensors files that the edge runtime steps identically."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from edge.policy.runtime import load_policy
from hil.learn.nav.env import VecNavEnv
from hil.learn.nav.export import export_policy, layered_tensors, single_tensors
from hil.learn.nav.maps import eval_seeds
from hil.learn.nav.networks import Actor, Selector
from hil.learn.nav.presets import QUAD
from hil.learn.nav.rsac import LayeredPolicy, SinglePolicy
from hil.learn.nav.runtime_policy import RuntimeBatchPolicy


def nets(seed: int) -> tuple[Actor, Actor, Selector]:
    torch.manual_seed(seed)
    return Actor(15, 2, 32, [32]), Actor(15, 2, 32, [32]), Selector(15, 32, [32])


@pytest.mark.parametrize("kind", ["layered", "single"])
def test_onnx_and_safetensors_match_torch_over_an_episode(tmp_path: Path, kind: str):
    e, a, s = nets(1)
    if kind == "layered":
        tensors, ref = layered_tensors(e, a, s), LayeredPolicy(e, a, s)
    else:
        tensors, ref = single_tensors(e), SinglePolicy(e)
    hashes = export_policy(tmp_path, "p", kind, tensors, 32, (32,), QUAD.obs_spec, {"algo": "test"})
    runtimes = [RuntimeBatchPolicy.load(tmp_path / name, sha) for name, sha in hashes.items()]
    env = VecNavEnv(QUAD, 0, episode_seeds=eval_seeds(3))
    obs = env.reset()
    ref.reset(3)
    for r in runtimes:
        r.reset(3)
    worst = 0.0
    for _ in range(60):
        want = ref.act(obs)
        for r in runtimes:
            worst = max(worst, float(np.abs(r.act(obs) - want).max()))
        obs = env.step(want).obs
    assert worst < 1e-5


def test_the_files_carry_the_preset_scales_and_their_digests(tmp_path: Path):
    e, a, s = nets(2)
    hashes = export_policy(
        tmp_path, "p", "layered", layered_tensors(e, a, s), 32, (32,), QUAD.obs_spec, {"seed": 2}
    )
    for name, sha in hashes.items():
        rt = load_policy(tmp_path / name, sha)
        assert rt.spec.obs == QUAD.obs_spec and rt.spec.info == {"seed": 2} and rt.sha256 == sha
