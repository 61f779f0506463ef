"""A config can name the navigation mission; its policy file is checked at load, every bad input named."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from edge.core.missions.navigation import NavigationMission, NavigationMissionParams
from edge.policy.runtime import PolicySpec
from edge.service.config import MISSIONS, ConfigError, load_config
from tests.edge.policy.policy_files import SPEC, constant_policy, write
from tests.edge.service.configs import LINK_ORIGIN, LOG

ROOT = Path(__file__).resolve().parents[3]
EXAMPLE = ROOT / "firmware_configs" / "edge" / "bench_navigation.toml"

BASE = (
    LINK_ORIGIN
    + """
[mission]
kind = "navigation"
policy_path = "{policy}"
policy_sha256 = "{sha}"
goal_n_m = 12.0
goal_e_m = 4.0
"""
    + LOG
)


@pytest.fixture
def policy(tmp_path: Path) -> tuple[Path, str]:
    path = tmp_path / "models" / "straight.safetensors"
    path.parent.mkdir()
    return path, constant_policy(path, (0.0, 0.5))


def config(tmp_path: Path, policy_ref: str, sha: str, extra: str = "", **replace: str) -> Path:
    text = BASE.format(policy=policy_ref, sha=sha) + extra
    for old, new in replace.items():
        text = text.replace(old, new)
    p = tmp_path / "edge.toml"
    p.write_text(text)
    return p


def error_of(path: Path) -> str:
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    msg = str(exc.value)
    assert str(path) in msg, "every error names the file"
    return msg


def test_the_example_config_loads_the_committed_quad_policy_and_builds_the_mission() -> None:
    c = load_config(EXAMPLE)
    assert c.mission.kind == "navigation" and MISSIONS["navigation"].params_type is NavigationMissionParams
    p = c.mission.params
    assert isinstance(p, NavigationMissionParams)
    assert p.policy_path == (ROOT / "models" / "policy" / "layered-rsac_quad.onnx").resolve()
    sums = (ROOT / "models" / "policy" / "SHA256SUMS").read_text()
    assert f"{p.policy_sha256}  layered-rsac_quad.onnx" in sums
    assert (p.goal_n_m, p.goal_e_m, p.altitude_m, p.time_scale) == (12.0, 4.0, 3.0, 0.75)
    mission = c.mission.build()
    assert isinstance(mission, NavigationMission) and mission.policy.spec.obs.step_s == pytest.approx(0.2)
    assert mission.step_ns == round(0.2 / 0.75 * 1e9)  # the policy's step over the time scale


def test_the_policy_path_is_relative_to_the_config_and_the_defaults_apply(
    tmp_path: Path, policy: tuple[Path, str]
) -> None:
    c = load_config(config(tmp_path, "models/straight.safetensors", policy[1]))
    p = c.mission.params
    assert p.policy_path == policy[0] and p.initial_heading_rad is None and p.arrive_radius_m is None
    assert p.max_hold_s == NavigationMissionParams(Path(), "", 0.0, 0.0).max_hold_s
    assert isinstance(c.mission.build(), NavigationMission)


def test_the_loop_supervisor_is_set_from_the_mission_section(
    tmp_path: Path, policy: tuple[Path, str]
) -> None:
    keys = (
        "max_loop_recoveries = 0\nloop_turn_rad = 4.5\nloop_progress_m = 1.0\nloop_recover_s = 3.0\n"
        "velocity_lead_gain = 0.5\nloop_approach_m = 0.0\nloop_approach_mps = 0.8\n"
        "loop_approach_clear_m = 0.3\ntime_scale = 0.75\n"
    )
    c = load_config(
        config(
            tmp_path,
            "models/straight.safetensors",
            policy[1],
            **{"goal_e_m = 4.0\n": "goal_e_m = 4.0\n" + keys},
        )
    )
    p = c.mission.params
    assert isinstance(p, NavigationMissionParams)
    assert (p.max_loop_recoveries, p.loop_turn_rad, p.loop_progress_m, p.loop_recover_s) == (0, 4.5, 1.0, 3.0)
    assert (p.velocity_lead_gain, p.loop_approach_m, p.loop_approach_mps, p.loop_approach_clear_m) == (
        0.5,
        0.0,
        0.8,
        0.3,
    )
    assert p.time_scale == 0.75
    mission = c.mission.build()
    assert isinstance(mission, NavigationMission) and mission.loop_recoveries == 0


def test_a_missing_policy_file_names_mission_policy_path(tmp_path: Path, policy: tuple[Path, str]) -> None:
    msg = error_of(config(tmp_path, "models/none.onnx", policy[1]))
    assert "mission.policy_path: policy file" in msg and "none.onnx: no such file" in msg


def test_a_corrupt_policy_file_names_mission_policy_path(tmp_path: Path) -> None:
    bad = tmp_path / "corrupt.safetensors"
    bad.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json at all")
    msg = error_of(config(tmp_path, "corrupt.safetensors", hashlib.sha256(bad.read_bytes()).hexdigest()))
    assert "mission.policy_path:" in msg and "header is not JSON" in msg


def test_a_policy_of_the_wrong_shape_names_mission_policy_path(tmp_path: Path) -> None:
    spec = PolicySpec("single", 8, (8,), SPEC, {})
    tensors = {k: np.zeros(s, np.float32) for k, s in spec.tensor_shapes().items()}
    tensors["actor.w_hh"] = np.zeros((32, 7), np.float32)
    sha = write(tmp_path / "shape.safetensors", spec, tensors)
    msg = error_of(config(tmp_path, "shape.safetensors", sha))
    assert "mission.policy_path:" in msg and "tensor actor.w_hh has shape (32, 7), expected (32, 8)" in msg


def test_a_policy_sha256_that_does_not_match_names_mission_policy_sha256(
    tmp_path: Path, policy: tuple[Path, str]
) -> None:
    msg = error_of(config(tmp_path, "models/straight.safetensors", "ab" * 32))
    assert "mission.policy_sha256: policy file" in msg and f"sha256 {policy[1]} does not match" in msg


def test_a_policy_sha256_that_is_not_a_digest_is_refused_without_reading_the_file(
    tmp_path: Path, policy: tuple[Path, str]
) -> None:
    msg = error_of(config(tmp_path, "models/straight.safetensors", "not-a-digest"))
    assert "mission.policy_sha256: expected 64 hex digits (a sha256), got 'not-a-digest'" in msg


def test_an_unknown_mission_key_gets_a_did_you_mean(tmp_path: Path, policy: tuple[Path, str]) -> None:
    msg = error_of(config(tmp_path, "models/straight.safetensors", policy[1], **{"goal_e_m": "goal_east_m"}))
    assert "mission.goal_east_m: unknown key (did you mean 'goal_e_m' or 'goal_n_m'?)" in msg
    assert "mission.goal_e_m: missing; expected a number" in msg


@pytest.mark.parametrize(
    ("key", "value", "expected"),
    [
        ("altitude_m", "0.0", "mission.altitude_m: expected a value > 0, got 0.0"),
        ("goal_n_m", "nan", "mission.goal_n_m: expected a finite number, got nan"),
        ("max_hold_s", '"long"', "mission.max_hold_s: expected a number, got a string 'long'"),
        ("land_at_goal", "1", "mission.land_at_goal: expected a boolean, got an integer 1"),
        ("scan_max_age_s", "-1.0", "mission.scan_max_age_s: expected a value > 0, got -1.0"),
        ("ranger_bridge_s", "-0.5", "mission.ranger_bridge_s: expected a value >= 0, got -0.5"),
        ("command_attempts", "0", "mission.command_attempts: expected a value in [1, 100], got 0"),
        ("max_loop_recoveries", "-1", "mission.max_loop_recoveries: expected a value in [0, 100], got -1"),
        ("max_loop_recoveries", "1.5", "mission.max_loop_recoveries: expected an integer, got a float 1.5"),
        ("loop_turn_rad", "0.0", "mission.loop_turn_rad: expected a value > 0, got 0.0"),
        ("loop_turn_rad", "inf", "mission.loop_turn_rad: expected a finite number, got inf"),
        ("loop_progress_m", "-0.5", "mission.loop_progress_m: expected a value > 0, got -0.5"),
        ("loop_approach_m", "-1.0", "mission.loop_approach_m: expected a value >= 0, got -1.0"),
        ("loop_approach_mps", "0.0", "mission.loop_approach_mps: expected a value > 0, got 0.0"),
        ("loop_approach_clear_m", "nan", "mission.loop_approach_clear_m: expected a finite number, got nan"),
        ("velocity_lead_gain", "-1.0", "mission.velocity_lead_gain: expected a value >= 0, got -1.0"),
        ("time_scale", "0.0", "mission.time_scale: expected a value in [0.001, 1], got 0.0"),
        ("time_scale", "1.5", "mission.time_scale: expected a value in [0.001, 1], got 1.5"),
        ("time_scale", "nan", "mission.time_scale: expected a finite number, got nan"),
        ("loop_recover_s", '"2 s"', "mission.loop_recover_s: expected a number, got a string '2 s'"),
    ],
)
def test_a_bad_mission_value_is_named(
    tmp_path: Path, policy: tuple[Path, str], key: str, value: str, expected: str
) -> None:
    line = f"{key} = {value}\n"
    text_key = {"goal_n_m": "goal_n_m = 12.0\n"}.get(key, "goal_e_m = 4.0\n")
    replacement = line if key == "goal_n_m" else text_key + line
    msg = error_of(config(tmp_path, "models/straight.safetensors", policy[1], **{text_key: replacement}))
    assert expected in msg


def test_a_goal_outside_the_fence_and_a_height_above_it_are_refused(
    tmp_path: Path, policy: tuple[Path, str]
) -> None:
    extra = "\n[safety]\nfence_n_max_m = 10.0\nfence_max_height_m = 2.5\n"
    msg = error_of(config(tmp_path, "models/straight.safetensors", policy[1], extra))
    assert "mission.goal_n_m: the goal (12.0, 4.0) is outside the [safety] fence n [-50.0, 10.0]" in msg
    assert "mission.altitude_m: 3.0 is not below safety.fence_max_height_m 2.5" in msg


def test_a_policy_file_that_changes_after_the_config_was_read_is_a_config_error_at_build(
    tmp_path: Path, policy: tuple[Path, str]
) -> None:
    c = load_config(config(tmp_path, "models/straight.safetensors", policy[1]))
    constant_policy(policy[0], (0.1, 0.5))
    with pytest.raises(ConfigError, match=r"mission.policy_sha256: .* does not match .* changed after"):
        c.mission.build()


def test_a_recorded_config_reads_back_without_its_policy_file(
    tmp_path: Path, policy: tuple[Path, str]
) -> None:
    from edge.service.config import parse_config

    path = config(tmp_path, "models/straight.safetensors", policy[1])
    policy[0].unlink()
    c = parse_config(path.read_text(), path, check_files=False)
    assert c.mission.kind == "navigation" and c.mission.params.policy_path == policy[0]
    with pytest.raises(ConfigError, match=r"mission.policy_path: policy file .*: no such file"):
        c.mission.build()
