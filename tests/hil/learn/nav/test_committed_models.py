"""The committed policies are what SHA256SUMS says, load in the edge runtime, and match their presets."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from edge.policy.runtime import load_policy
from hil.learn.nav.presets import PRESETS

MODELS = Path(__file__).resolve().parents[4] / "models" / "policy"


def entries() -> list[tuple[str, str]]:
    lines = (MODELS / "SHA256SUMS").read_text().splitlines()
    return [(name, sha) for sha, name in (line.split() for line in lines if line.strip())]


def test_every_policy_file_is_listed_with_its_digest_and_nothing_is_pickled():
    listed = {name for name, _ in entries()}
    on_disk = {p.name for p in MODELS.iterdir() if p.suffix in (".onnx", ".safetensors")}
    assert listed == on_disk and listed
    assert not [p for p in MODELS.iterdir() if p.suffix in (".pt", ".pth", ".pkl", ".zip")]
    for name, sha in entries():
        assert hashlib.sha256((MODELS / name).read_bytes()).hexdigest() == sha, name


def test_each_committed_policy_loads_and_carries_its_presets_scales():
    for name, sha in entries():
        rt = load_policy(MODELS / name, sha)
        preset = PRESETS[rt.spec.info["preset"]]
        assert rt.spec.obs == preset.obs_spec, name
        assert name.startswith(f"{rt.spec.info['algo']}_{preset.name}")
        assert np.all(np.isfinite(rt.step_array(np.full(13, 0.5, np.float32))))


def test_each_policy_file_is_a_few_mb_at_most() -> None:
    # The house rule for committed models; the paper file at LSTM 128 / head (256, 256) is some 2.1 MB.
    sizes = {n: (MODELS / n).stat().st_size for n, _ in entries()}
    assert {n: s for n, s in sizes.items() if s > 3_000_000} == {}
