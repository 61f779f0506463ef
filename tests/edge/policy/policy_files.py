"""Policy files for the runtime tests, written with numpy only: random weights, or a constant action."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
from safetensors.numpy import save

from edge.policy.observation import ObservationSpec
from edge.policy.runtime import METADATA_KEY, PolicySpec

SPEC = ObservationSpec(
    reach_m=8.0,
    max_speed_mps=3.0,
    goal_scale_m=8.0,
    step_s=0.2,
    max_heading_change_rad=0.1 * math.pi,
    max_accel_mps2=2.0,
    success_radius_m=1.0,
)


def weights(spec: PolicySpec, seed: int = 0, scale: float = 0.3) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {k: (scale * rng.standard_normal(s)).astype(np.float32) for k, s in spec.tensor_shapes().items()}


def write(path: Path, spec: PolicySpec, tensors: dict[str, np.ndarray], meta: str | None = None) -> str:
    data = save(tensors, metadata={METADATA_KEY: spec.to_json() if meta is None else meta})
    path.write_bytes(data)
    return hashlib.sha256(data).hexdigest()


def constant_policy(path: Path, action: tuple[float, float], spec: ObservationSpec = SPEC) -> str:
    """A 'single' policy that always outputs `action` (zero weights, output bias atanh(action))."""
    ps = PolicySpec("single", 8, (8,), spec, {"algo": "constant"})
    t = {k: np.zeros(s, np.float32) for k, s in ps.tensor_shapes().items()}
    t["actor.out.b"] = np.arctanh(np.asarray(action, np.float32))
    return write(path, ps, t)
