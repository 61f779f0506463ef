"""The tuned planner as the daemon flies it: the same actions as the planner the trainer tunes and
evaluates, bad observations refused, a planner file tuned for another preset refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from edge.policy.errors import ObservationError, PolicyLoadError
from edge.policy.field_planner import load_field_planner, read_field_params
from edge.policy.runtime import load_policy
from hil.learn.nav.planner import FieldPolicy, load_field_params
from hil.learn.nav.presets import preset

ROOT = Path(__file__).resolve().parents[3]
PLANNER = ROOT / "models" / "policy" / "planner_quad.json"
POLICY = ROOT / "models" / "policy" / "layered-rsac_quad.onnx"
POLICY_SHA = "710fe74f948141a05c0a0e65a17dcb4f02253e26d8dc507db3fd07d6970e6fa4"


def test_it_acts_as_the_tuned_planner_of_the_trainer() -> None:
    spec = load_policy(POLICY, POLICY_SHA).spec.obs
    p = preset("quad")
    assert spec == p.obs_spec
    daemon = load_field_planner(PLANNER, spec, "quad")
    trainer = FieldPolicy(p.obs_spec, load_field_params(PLANNER, "quad"))
    rng = np.random.default_rng(3)
    obs = rng.uniform(0.0, 1.0, size=(64, 13)).astype(np.float32)
    obs[:, 10:12] = rng.uniform(-1.0, 1.0, size=(64, 2))
    want = trainer.act(obs)
    got = np.stack([daemon.step_array(o) for o in obs])
    np.testing.assert_array_equal(got, want)
    assert daemon.steps == 64


@pytest.mark.parametrize(
    ("obs", "message"),
    [
        (np.zeros(12, dtype=np.float32), r"shape \(12,\), expected \(13,\)"),
        (np.array([np.nan] + [0.5] * 12, dtype=np.float32), r"elements \[0\] are not finite"),
    ],
)
def test_a_bad_observation_is_refused(obs: np.ndarray, message: str) -> None:
    planner = load_field_planner(PLANNER, preset("quad").obs_spec)
    with pytest.raises(ObservationError, match=message):
        planner.step_array(obs)


def test_a_planner_for_another_preset_or_no_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(PolicyLoadError, match=r"preset: tuned for 'quad', not 'paper'"):
        read_field_params(PLANNER, "paper")
    with pytest.raises(PolicyLoadError, match="no such file"):
        read_field_params(tmp_path / "none.json")
    assert read_field_params(PLANNER)[1] == "quad"
