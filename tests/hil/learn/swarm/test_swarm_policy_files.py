"""The multi-agent actor's policy files: the runtime flies each vehicle as the trained torch policy does, and
refuses what the single-vehicle runtime refuses (wrong layout, wrong file, bad weights, bad input)."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.numpy import load as st_load
from safetensors.numpy import save as st_save

from edge.policy.errors import ObservationError, PolicyHashError, PolicyLoadError
from edge.policy.runtime import load_policy
from edge.policy.swarm_runtime import METADATA_KEY, load_swarm_policy
from hil.learn.swarm.env import VecSwarmEnv, obs_dim
from hil.learn.swarm.layered_rsac import Args, MaLayeredRsac
from hil.learn.swarm.presets import SWARM_QUAD

SP2 = SWARM_QUAD.with_agents(2)
COMMITTED = Path("models/policy/layered-rsac_quad.safetensors")
Exported = tuple[MaLayeredRsac, dict[str, str]]


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[MaLayeredRsac, dict[str, str]]:
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("runs")
    m = MaLayeredRsac(
        Args(
            preset="quad",
            n_agents=2,
            num_envs=1,
            hidden=16,
            head=(16,),
            enc_hidden=16,
            enc_width=16,
            root=str(root),
        )
    )
    with torch.no_grad():  # wider weights than the initial ones, so the selector's choice changes
        for net in m.nets.values():
            for p in net.actor.parameters():
                p.mul_(3.0)
    return m, m.export()


def _file(m: MaLayeredRsac, hashes: dict[str, str], suffix: str) -> tuple[Path, str]:
    return m.run.path / f"policy{suffix}", hashes[f"policy{suffix}"]


@pytest.mark.parametrize("suffix", [".safetensors", ".onnx"])
def test_each_vehicle_flies_the_file_as_the_torch_policy_flies_it(
    exported: tuple[MaLayeredRsac, dict[str, str]], suffix: str
) -> None:
    m, hashes = exported
    runtimes = [load_swarm_policy(*_file(m, hashes, suffix), SP2.joint_spec, 10) for _ in range(2)]
    policy = m.core.deterministic()
    policy.reset(2)
    env = VecSwarmEnv(SP2, 1, seed=5)
    obs = env.reset()
    for _ in range(40):
        want = policy.act(obs.reshape(2, -1))
        for i, rt in enumerate(runtimes):
            got = rt.step_array(obs[0, i])
            np.testing.assert_allclose(got, want[i], atol=2e-5)
        res = env.step(want.reshape(1, 2, 2))
        if res.done[0]:
            break
        obs = res.obs
    assert runtimes[0].steps > 5


def test_the_file_carries_the_joint_state_layout_and_n(
    exported: tuple[MaLayeredRsac, dict[str, str]],
) -> None:
    m, hashes = exported
    rt = load_swarm_policy(*_file(m, hashes, ".safetensors"))
    assert rt.spec.n_agents == 2 and rt.spec.joint == SP2.joint_spec
    assert rt.spec.local_dim == 10 and rt.spec.obs_dim == obs_dim(SP2)
    assert rt.spec.encoder == "deepsets" and rt.spec.info["algo"] == "ma-layered-rsac"
    assert rt.spec.target_order == "assigned" == m.sp.target_order  # the order to build its joint state in
    sums = (m.run.path / "policy.sha256").read_text()
    assert hashes["policy.onnx"] in sums and hashes["policy.safetensors"] in sums


@pytest.mark.parametrize("suffix", [".safetensors", ".onnx"])
def test_a_file_for_another_layout_is_refused_naming_the_file_and_the_field(
    exported: tuple[MaLayeredRsac, dict[str, str]], suffix: str
) -> None:
    m, hashes = exported
    path, sha = _file(m, hashes, suffix)
    with pytest.raises(PolicyLoadError, match=rf"{path}.*joint\.k_peers 1 \(trained for N = 2\).* 3"):
        load_swarm_policy(path, sha, SWARM_QUAD.with_agents(4).joint_spec)
    with pytest.raises(PolicyLoadError, match=rf"{path}: local_dim 10, the vehicle's observation has 14"):
        load_swarm_policy(path, sha, SP2.joint_spec, 14)


def test_a_single_vehicle_file_and_a_swarm_file_are_each_refused_by_the_other_runtime(
    exported: tuple[MaLayeredRsac, dict[str, str]],
) -> None:
    m, hashes = exported
    single = hashlib.sha256(COMMITTED.read_bytes()).hexdigest()
    with pytest.raises(PolicyLoadError, match=rf"{COMMITTED}.*no 'swarm_policy' key.*not a swarm policy"):
        load_swarm_policy(COMMITTED, single)
    path, sha = _file(m, hashes, ".safetensors")
    with pytest.raises(PolicyLoadError, match=rf"{path}.*no 'nav_policy' key"):
        load_policy(path, sha)
    path, sha = _file(m, hashes, ".onnx")
    with pytest.raises(PolicyLoadError, match=rf"{path}.*no 'nav_policy' key"):
        load_policy(path, sha)


def test_bad_files_are_refused_at_load(
    exported: tuple[MaLayeredRsac, dict[str, str]], tmp_path: Path
) -> None:
    m, hashes = exported
    path, _ = _file(m, hashes, ".safetensors")
    with pytest.raises(PolicyHashError, match="does not match"):
        load_swarm_policy(path, "0" * 64)
    pickle = tmp_path / "policy.pt"
    pickle.write_bytes(b"x")
    with pytest.raises(PolicyLoadError, match="never a pickle"):
        load_swarm_policy(pickle, hashlib.sha256(b"x").hexdigest())
    data = path.read_bytes()
    n = int.from_bytes(data[:8], "little")
    meta = json.loads(data[8 : 8 + n])["__metadata__"][METADATA_KEY]
    tensors = st_load(data)

    def rewrite(t: dict[str, np.ndarray], text: str = meta) -> tuple[Path, str]:
        blob = st_save(t, metadata={METADATA_KEY: text})
        out = tmp_path / "bad.safetensors"
        out.write_bytes(blob)
        return out, hashlib.sha256(blob).hexdigest()

    less = {k: v for k, v in tensors.items() if k != "selector.enc.rho.1.w"}
    with pytest.raises(PolicyLoadError, match=r"tensors missing \['selector.enc.rho.1.w'\]"):
        load_swarm_policy(*rewrite(less))
    nan = dict(tensors, **{"evade.enc.phi_peer.0.w": np.full_like(tensors["evade.enc.phi_peer.0.w"], np.nan)})
    with pytest.raises(PolicyLoadError, match=r"evade\.enc\.phi_peer\.0\.w holds NaN"):
        load_swarm_policy(*rewrite(nan))
    wrong = json.loads(meta)
    wrong["input_dim"] += 1
    with pytest.raises(PolicyLoadError, match="input_dim"):
        load_swarm_policy(*rewrite(tensors, json.dumps(wrong)))
    wrong = json.loads(meta)
    wrong["joint"].pop("k_peers")
    with pytest.raises(PolicyLoadError, match=r"joint state spec keys missing \['k_peers'\]"):
        load_swarm_policy(*rewrite(tensors, json.dumps(wrong)))
    wrong = json.loads(meta)
    wrong["info"]["target_order"] = "first"
    with pytest.raises(PolicyLoadError, match=r"bad.safetensors: info.target_order 'first'"):
        load_swarm_policy(*rewrite(tensors, json.dumps(wrong)))
    older = json.loads(meta)
    del older["info"]["target_order"]
    assert load_swarm_policy(*rewrite(tensors, json.dumps(older))).spec.target_order == "nearest"


def test_bad_observations_raise_naming_what_and_leave_the_state_alone(
    exported: tuple[MaLayeredRsac, dict[str, str]],
) -> None:
    m, hashes = exported
    rt = load_swarm_policy(*_file(m, hashes, ".safetensors"))
    obs = VecSwarmEnv(SP2, 1, seed=2).reset()[0, 0]
    rt.step_array(obs)
    state, prev = rt.state.copy(), rt.prev_action.copy()
    j = SP2.joint_spec
    bad = obs.copy()
    bad[3] = np.nan
    with pytest.raises(ObservationError, match=r"elements \[3\] are not finite"):
        rt.step_array(bad)
    with pytest.raises(ObservationError, match="k_peers 1"):
        rt.step_array(np.zeros(obs_dim(SWARM_QUAD.with_agents(4)), np.float32))
    half = obs.copy()
    half[10 + 3 * j.step_dim + j.peers_at] = 0.5
    with pytest.raises(ObservationError, match=r"step 3 peer slot 0 mask 0\.5"):
        rt.step_array(half)
    ghost = obs.copy()
    ghost[10 + 3 * j.step_dim + j.peers_at : 10 + 3 * j.step_dim + j.peers_at + 10] = 0.0
    ghost[10 + 3 * j.step_dim + j.peers_at + 2] = 0.3
    with pytest.raises(ObservationError, match="step 3 peer slot 0 is masked but holds values"):
        rt.step_array(ghost)
    with pytest.raises(ObservationError, match=r"joint state of shape \(3, 31\)"):
        rt.step_parts(obs[:10], np.zeros((3, j.step_dim), np.float32))
    assert np.array_equal(rt.state, state) and np.array_equal(rt.prev_action, prev) and rt.steps == 1
    # The same observation given as its two parts is the same step.
    a, b = (load_swarm_policy(*_file(m, hashes, ".safetensors")) for _ in range(2))
    np.testing.assert_array_equal(a.step_array(obs), b.step_parts(obs[:10], obs[10:].reshape(j.history, -1)))


def test_a_vehicle_steps_from_its_rangers_speed_and_joint_state_as_the_env_scales_them(
    exported: Exported,
) -> None:
    m, hashes = exported
    env = VecSwarmEnv(SP2, 1, seed=4)
    obs = env.reset()
    nav, j = env.batch.nav, SP2.joint_spec
    a, b = (load_swarm_policy(*_file(m, hashes, ".safetensors")) for _ in range(2))
    got = a.step_vehicle(nav.seen[1], float(nav.speed[1]), env.batch.joint[0, 1])
    np.testing.assert_allclose(got, b.step_array(obs[0, 1]), atol=1e-6)
    with pytest.raises(ObservationError, match=r"ranges \[2\] are not finite"):
        a.step_vehicle(np.where(np.arange(9) == 2, np.nan, nav.seen[1]), 1.0, env.batch.joint[0, 1])
    with pytest.raises(ObservationError, match=r"ranges of shape \(8,\)"):
        a.step_vehicle(nav.seen[1][:8], 1.0, env.batch.joint[0, 1])
    with pytest.raises(ObservationError, match="SINR history of 3 readings, the file reads 0"):
        a.step_vehicle(nav.seen[1], 1.0, env.batch.joint[0, 1], [0.1, 0.2, 0.3])
    with pytest.raises(ObservationError, match=r"joint state of shape \(4, 41\)"):
        a.step_vehicle(nav.seen[1], 1.0, np.zeros((j.history, 41), np.float32))
    assert a.steps == 1


def test_the_swarm_runtime_imports_without_torch_or_hil() -> None:
    code = (
        "import sys\n"
        "class NoTorch:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] == 'torch': raise ImportError('no torch at the edge')\n"
        "sys.meta_path.insert(0, NoTorch())\n"
        "import edge.policy.swarm_runtime\n"
        "assert 'torch' not in sys.modules and 'hil' not in sys.modules\n"
        "print('ok')"
    )
    cmd = [sys.executable, "-c", code]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 0, out.stderr
