"""The daemon's config names the swarm navigation mission: one with a [swarm] roster builds it for its
vehicle, and every bad [mission] value or file is named by its key, as `edge check-config` reports it."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from edge.cli import EXIT_OK, EXIT_USAGE, main
from edge.core.missions.swarm_navigation import SwarmNavigation
from edge.policy.field_planner import FieldPlannerRuntime
from edge.service.config import ConfigError, parse_config

ROOT = Path(__file__).resolve().parents[3]
BASE = ROOT / "firmware_configs" / "edge" / "bench_navigation.toml"
POLICY = ROOT / "models" / "policy" / "layered-rsac_quad.onnx"
POLICY_SHA = "710fe74f948141a05c0a0e65a17dcb4f02253e26d8dc507db3fd07d6970e6fa4"
PLANNER = ROOT / "models" / "policy" / "planner_quad.json"

SWARM = """
[swarm]
vehicle_id = 2
roster = [{id = 1, endpoint = "tcp/127.0.0.1:7447"}, 2, 3]
key_file = "swarm.key"
"""


def mission(**extra: str) -> str:
    keys = {
        "kind": '"swarm_navigation"',
        "goals_ne_m": "[[10.0, 0.0], [0.0, 10.0], [-10.0, 0.0]]",
        "policy_path": f'"{POLICY}"',
        "policy_sha256": f'"{POLICY_SHA}"',
        "planner_path": f'"{PLANNER}"',
        "altitude_m": "3.0",
        **extra,
    }
    return "[mission]\n" + "".join(f"{k} = {v}\n" for k, v in keys.items() if v)


def config_text(tmp_path: Path, mission_text: str, swarm: str = SWARM) -> str:
    (tmp_path / "swarm.key").write_text("00" * 31 + "01\n")
    text = BASE.read_text()
    start = text.index("\n[mission]\n") + 1
    end = text.index("\n[safety]\n") + 1
    return text[:start] + mission_text + "\n" + text[end:] + swarm


def parse(tmp_path: Path, mission_text: str, swarm: str = SWARM) -> SwarmNavigation:
    c = parse_config(config_text(tmp_path, mission_text, swarm), tmp_path / "edge.toml")
    m = c.build_mission()
    assert isinstance(m, SwarmNavigation)
    return m


def refused(tmp_path: Path, mission_text: str, swarm: str = SWARM) -> str:
    with pytest.raises(ConfigError) as exc:
        parse_config(config_text(tmp_path, mission_text, swarm), tmp_path / "edge.toml")
    return str(exc.value)


def test_a_swarm_navigation_config_builds_the_mission_for_its_vehicle(tmp_path: Path) -> None:
    m = parse(tmp_path, mission())
    assert m.vehicle_id == 2 and m.roster == (1, 2, 3) and m.params.controller == "policy"
    assert m.params.goals_ne_m == ((10.0, 0.0), (0.0, 10.0), (-10.0, 0.0))
    planner = parse(tmp_path, mission(controller='"planner"'))
    assert isinstance(planner.controller, FieldPlannerRuntime)


def test_check_config_accepts_it_and_names_a_bad_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "edge.toml"
    path.write_text(config_text(tmp_path, mission()))
    assert main(["check-config", str(path)]) == EXIT_OK
    path.write_text(config_text(tmp_path, mission(goals_ne_m="[[10.0, 0.0], [0.0, 10.0]]")))
    assert main(["check-config", str(path)]) == EXIT_USAGE
    assert "mission.goals_ne_m: 2 goals, but the roster has 3 vehicles" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"goals_ne_m": "[[10.0, 0.0], [0.0, 10.0]]"}, r"mission.goals_ne_m: 2 goals, but the roster has 3"),
        (
            {"goals_ne_m": "[[10.0, 0.0], [0.0, 10.0], [nan, 0.0]]"},
            r"mission.goals_ne_m[2][0]: expected a finite number",
        ),
        (
            {"goals_ne_m": "[[10.0, 0.0], [0.0, 10.0], [10.5, 0.0]]"},
            r"mission.goals_ne_m[2]: 0.50 m from goals_ne_m[0]",
        ),
        (
            {"goals_ne_m": "[[10.0, 0.0], [0.0, 10.0], [-40.0, 0.0]]"},
            r"mission.goals_ne_m[2]: the goal (-40.0, 0.0) is outside the [safety] fence",
        ),
        ({"policy_path": '"/nonexistent/policy.onnx"'}, "mission.policy_path: "),
        ({"policy_sha256": '"' + "0" * 64 + '"'}, "mission.policy_sha256: "),
        ({"controller": '"planner"', "planner_path": ""}, "mission.planner_path: controller 'planner' needs"),
        ({"controller": '"mpc"'}, "mission.controller: expected 'policy' or 'planner', got 'mpc'"),
        ({"allocate_settle_s": "-1.0"}, "mission.allocate_settle_s: expected"),
        ({"land_within_m": "-0.1"}, "mission.land_within_m: expected"),
        ({"centre_speed_mps": "0.0"}, "mission.centre_speed_mps: expected"),
        ({"swarm_policy_path": f'"{POLICY}"'}, "mission.swarm_policy_sha256: swarm_policy_path needs"),
    ],
)
def test_a_bad_mission_value_names_its_key(tmp_path: Path, extra: dict[str, str], message: str) -> None:
    err = refused(tmp_path, mission(**extra))
    assert message in err, err


def test_without_a_swarm_section_it_is_refused(tmp_path: Path) -> None:
    err = refused(tmp_path, mission(), swarm="")
    assert "mission.kind: 'swarm_navigation' needs a [swarm] section" in err, err


def test_a_single_vehicle_file_as_the_swarm_file_is_refused(tmp_path: Path) -> None:
    sha = hashlib.sha256(POLICY.read_bytes()).hexdigest()
    err = refused(tmp_path, mission(swarm_policy_path=f'"{POLICY}"', swarm_policy_sha256=f'"{sha}"'))
    assert "mission.swarm_policy_path: " in err, err
