"""The policy runtime loads only what the config named, refuses bad files clearly, and carries its state."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from edge.policy.errors import ObservationError, PolicyLoadError
from edge.policy.runtime import PolicySpec, file_sha256, load_policy
from tests.edge.policy.policy_files import SPEC, write

LAYERED = PolicySpec("layered", 16, (16,), SPEC, {"algo": "test"})


@pytest.fixture
def policy(tmp_path: Path) -> tuple[Path, str]:
    path = tmp_path / "p.safetensors"
    from tests.edge.policy.policy_files import weights

    return path, write(path, LAYERED, weights(LAYERED))


def test_a_good_file_loads_and_steps_from_a_zero_state(policy: tuple[Path, str]):
    rt = load_policy(*policy)
    assert rt.spec.kind == "layered" and rt.spec.obs == SPEC
    assert not rt.state.any() and not rt.prev_action.any()
    a = rt.step_array(np.full(13, 0.5, np.float32))
    assert a.shape == (2,) and np.all(np.abs(a) <= 1.0)
    assert rt.state.any() and np.array_equal(rt.prev_action, a)
    assert rt.last_choice in (0, 1)


def test_state_carries_across_ticks_and_reset_starts_over(policy: tuple[Path, str]):
    rt = load_policy(*policy)
    o = np.full(13, 0.3, np.float32)
    first = [rt.step_array(o).copy() for _ in range(3)]
    assert not np.allclose(first[0], first[2])  # same input, different history
    rt.reset()
    again = [rt.step_array(o).copy() for _ in range(3)]
    assert np.array_equal(np.array(first), np.array(again))


def test_a_missing_file_is_a_clear_load_error(tmp_path: Path):
    with pytest.raises(PolicyLoadError, match="no such file"):
        load_policy(tmp_path / "absent.onnx", "0" * 64)


def test_a_file_that_is_not_the_configured_one_is_refused(policy: tuple[Path, str]):
    path, _ = policy
    with pytest.raises(PolicyLoadError, match=f"does not match the configured {'f' * 64}"):
        load_policy(path, "f" * 64)
    with pytest.raises(PolicyLoadError, match="not 64 hex digits"):
        load_policy(path, "abc")


def test_a_pickle_is_never_loaded(tmp_path: Path):
    path = tmp_path / "policy.pt"
    path.write_bytes(b"\x80\x04K\x01.")
    with pytest.raises(PolicyLoadError, match="never a pickle"):
        load_policy(path, file_sha256(path.read_bytes()))


@pytest.mark.parametrize("suffix", [".safetensors", ".onnx"])
def test_a_corrupt_file_is_a_clear_load_error(tmp_path: Path, policy: tuple[Path, str], suffix: str):
    good = policy[0].read_bytes()
    for name, data in (
        ("truncated", good[: len(good) // 2]),
        ("garbage", b"\x00garbage" * 10),
        ("empty", b""),
    ):
        path = tmp_path / f"{name}{suffix}"
        path.write_bytes(data)
        with pytest.raises(PolicyLoadError, match=str(path)):
            load_policy(path, file_sha256(data))


def test_a_tensor_of_the_wrong_shape_is_refused(tmp_path: Path):
    from tests.edge.policy.policy_files import weights

    t = weights(LAYERED)
    t["evade.w_ih"] = np.zeros((64, 14), np.float32)
    path = tmp_path / "p.safetensors"
    with pytest.raises(PolicyLoadError, match=r"evade.w_ih has shape \(64, 14\), expected \(64, 15\)"):
        load_policy(path, write(path, LAYERED, t))
    del t["evade.w_ih"]
    with pytest.raises(PolicyLoadError, match=r"missing \['evade.w_ih'\]"):
        load_policy(path, write(path, LAYERED, t))


def test_a_policy_for_another_input_size_is_refused(tmp_path: Path):
    from tests.edge.policy.policy_files import weights

    meta = json.loads(LAYERED.to_json())
    meta["input_dim"] = 17
    path = tmp_path / "p.safetensors"
    with pytest.raises(PolicyLoadError, match="input_dim 17: this runtime feeds 15"):
        load_policy(path, write(path, LAYERED, weights(LAYERED), meta=json.dumps(meta)))
    with pytest.raises(PolicyLoadError, match="not JSON"):
        load_policy(path, write(path, LAYERED, weights(LAYERED), meta="{nope"))


def test_non_finite_weights_are_refused_at_load(tmp_path: Path):
    from tests.edge.policy.policy_files import weights

    t = weights(LAYERED)
    t["selector.out.b"][0] = math.nan
    path = tmp_path / "p.safetensors"
    with pytest.raises(PolicyLoadError, match="NaN or infinite"):
        load_policy(path, write(path, LAYERED, t))


def test_a_wrong_shaped_onnx_model_is_refused(tmp_path: Path):
    from hil.learn.nav.export import onnx_model
    from tests.edge.policy.policy_files import weights

    model = onnx_model(LAYERED, weights(LAYERED))
    model.graph.input[0].type.tensor_type.shape.dim[1].dim_value = 14
    path = tmp_path / "p.onnx"
    path.write_bytes(model.SerializeToString())
    with pytest.raises(PolicyLoadError, match=str(path)):
        load_policy(path, file_sha256(path.read_bytes()))


def test_nan_inf_and_misshaped_observations_raise_and_leave_the_state_alone(policy: tuple[Path, str]):
    rt = load_policy(*policy)
    rt.step_array(np.full(13, 0.5, np.float32))
    state, prev = rt.state.copy(), rt.prev_action.copy()
    for bad, msg in (
        (np.full(13, math.nan, np.float32), "not finite"),
        (np.full(13, math.inf, np.float32), "not finite"),
        (np.zeros(12, np.float32), "shape"),
    ):
        with pytest.raises(ObservationError, match=msg):
            rt.step_array(bad)
        assert np.array_equal(rt.state, state) and np.array_equal(rt.prev_action, prev)


def test_onnx_and_safetensors_files_of_one_policy_agree(tmp_path: Path):
    from hil.learn.nav.export import write_onnx, write_safetensors
    from tests.edge.policy.policy_files import weights

    t = weights(LAYERED, seed=3, scale=0.5)
    a = load_policy(tmp_path / "p.onnx", write_onnx(tmp_path / "p.onnx", LAYERED, t))
    b = load_policy(tmp_path / "p.safetensors", write_safetensors(tmp_path / "p.safetensors", LAYERED, t))
    rng = np.random.default_rng(0)
    for _ in range(30):
        o = rng.uniform(-1, 1, 13).astype(np.float32)
        assert a.step_array(o) == pytest.approx(b.step_array(o), abs=1e-5)
        assert a.last_choice == b.last_choice


def test_the_runtime_imports_without_torch():
    code = (
        "import sys\n"
        "class NoTorch:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] == 'torch': raise ImportError('no torch at the edge')\n"
        "sys.meta_path.insert(0, NoTorch())\n"
        "import edge.policy.runtime, edge.policy.navigation_mission, edge.policy.observation\n"
        "assert 'torch' not in sys.modules and 'hil' not in sys.modules\n"
        "print('ok')"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.returncode == 0, out.stderr
