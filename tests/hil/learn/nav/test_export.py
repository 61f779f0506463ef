"""Trained torch policies export to ONNX and safetensors files that the edge runtime steps identically."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch

from edge.policy.runtime import load_policy
from hil.cli import main
from hil.errors import ConfigError
from hil.learn.nav.env import VecNavEnv
from hil.learn.nav.evaluate import evaluate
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


@pytest.mark.parametrize("selector", ["approach", "evade", "rule:0.25"])
def test_a_layered_file_flies_with_its_selector_overridden_as_torch_does(tmp_path: Path, selector: str):
    e, a, s = nets(3)
    hashes = export_policy(tmp_path, "p", "layered", layered_tensors(e, a, s), 32, (32,), QUAD.obs_spec, {})
    ref = {
        "approach": SinglePolicy(a),  # a_{t-1} is the flown action either way
        "evade": SinglePolicy(e),
        "rule:0.25": LayeredPolicy(e, a, None, 0.25),  # the rule-selector ablation of training
    }[selector]
    pol = RuntimeBatchPolicy.load(tmp_path / "p.safetensors", hashes["p.safetensors"], selector)
    env = VecNavEnv(QUAD, 0, episode_seeds=eval_seeds(3))
    obs = env.reset()
    ref.reset(3)
    pol.reset(3)
    for _ in range(40):
        want = ref.act(obs)
        np.testing.assert_allclose(pol.act(obs), want, atol=1e-5)
        obs = env.step(want).obs
    shares = pol.choice_summary([40, 40, 40])
    if selector == "approach":
        assert shares["evade_share"] == 0.0
    elif selector == "evade":
        assert shares["evade_share"] == 1.0
    else:  # the rule never picks Evade in open air (Evade only under 0.25 of reach, open air is 0.3 or more)
        assert shares["evade_share_open_air"] == 0.0


def test_the_evade_share_counts_only_the_steps_each_episode_flew(tmp_path: Path):
    e, a, s = nets(4)
    hashes = export_policy(tmp_path, "p", "layered", layered_tensors(e, a, s), 32, (32,), QUAD.obs_spec, {})
    pol = RuntimeBatchPolicy.load(tmp_path / "p.safetensors", hashes["p.safetensors"])
    res = evaluate(pol, QUAD, eval_seeds(4))
    picked = [pol.evade[i][:k] for i, k in enumerate(res.steps)]
    assert pol.choice_summary(res.steps)["evade_share"] == pytest.approx(
        sum(map(sum, picked)) / sum(res.steps)
    )
    assert all(len(pol.evade[i]) >= k for i, k in enumerate(res.steps))


def test_a_selector_override_is_refused_where_there_is_no_selector_to_override(tmp_path: Path):
    e, a, s = nets(5)
    layered = export_policy(tmp_path, "l", "layered", layered_tensors(e, a, s), 32, (32,), QUAD.obs_spec, {})
    single = export_policy(tmp_path, "s", "single", single_tensors(e), 32, (32,), QUAD.obs_spec, {})
    with pytest.raises(ConfigError, match=re.escape("needs a layered .safetensors file (this is a 'single'")):
        RuntimeBatchPolicy.load(tmp_path / "s.safetensors", single["s.safetensors"], "approach")
    onnx_refused = re.escape("needs a layered .safetensors file (this is a 'layered' .onnx")
    with pytest.raises(ConfigError, match=onnx_refused):
        RuntimeBatchPolicy.load(tmp_path / "l.onnx", layered["l.onnx"], "approach")
    for bad in ("rule:2", "rule:x", "rule:0", "sideways"):
        with pytest.raises(ConfigError, match=f"selector '{bad}': expected one of"):
            RuntimeBatchPolicy.load(tmp_path / "l.safetensors", layered["l.safetensors"], bad)
    assert main(["nav-eval", "--algo", "planner", "--selector", "approach", "--maps", "2"]) == 2
