"""The daemon's config names the swarm target mission: the example config is valid and builds it; every
bad [mission] value is named by its key, as `edge check-config` reports it."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from edge.core.missions.local_targets import LocalGreedyAssigner
from edge.core.missions.swarm_assigner import SwarmAssigner
from edge.core.missions.swarm_targets import SwarmTargets
from edge.service.config import ConfigError, load_config, parse_config

ROOT = Path(__file__).resolve().parents[3]
EXAMPLE = ROOT / "firmware_configs" / "edge" / "bench_targets.toml"


def test_the_example_config_builds_the_mission_with_its_perception() -> None:
    c = load_config(EXAMPLE)
    mission = c.mission.build()
    assert isinstance(mission, SwarmTargets) and isinstance(mission.assigner, LocalGreedyAssigner)
    assert mission.params.search_height_m == 6.0
    # No known target height: every target's is triangulated (the 1 m target's size from [perception]).
    assert mission.params.target_height_m is None is mission.geolocator.params.target_height_m
    assert mission.geolocator.params.max_target_height_m == 4.0
    assert c.perception is not None and c.perception.known_size_m["target"] == 1.0
    assert c.perception is not None
    assert c.perception.mount_euler_rad[1] == pytest.approx(mission.params.camera_pitch_rad)


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        (
            "service_radius_m = 1.0",
            "service_radius_m = 0.0",
            r"mission\.service_radius_m: expected a positive",
        ),
        (
            "vehicle_index = 0",
            "vehicle_index = 3",
            r"mission\.vehicle_index: expected 0\.\.0 \(vehicle_count 1\)",
        ),
        (
            "area_e_max_m = 60.0",
            "area_e_max_m = -5.0",
            r"mission\.area_e_max_m: expected more than area_e_min_m",
        ),
        (
            "service_s = 3.0",
            "service_secs = 3.0",
            r"mission\.service_secs: unknown key.*did you mean 'service_s'",
        ),
        ("service_s = 3.0", 'service_s = "long"', r"mission\.service_s"),
        (
            "service_s = 3.0",
            "service_s = 3.0\ntarget_height_m = nan",
            r"mission\.target_height_m: expected a finite number",
        ),
        (
            "service_s = 3.0",
            "service_s = 3.0\ntarget_height_m = -1.0",
            r"mission\.target_height_m: .* got -1\.0",
        ),
        (
            "service_s = 3.0",
            "service_s = 3.0\ntarget_height_m = 6.5",
            r"mission\.target_height_m: .* got 6\.5",
        ),
        (
            "max_target_height_m = 4.0",
            "max_target_height_m = 0.0",
            r"mission\.max_target_height_m: expected a finite number > 0, got 0\.0",
        ),
    ],
)
def test_a_bad_mission_value_names_its_key(old: str, new: str, message: str) -> None:
    text = EXAMPLE.read_text()
    assert old in text
    with pytest.raises(ConfigError) as exc:
        parse_config(text.replace(old, new), EXAMPLE, check_files=False)
    assert re.search(message, str(exc.value)), str(exc.value)


SWARM = """
[swarm]
vehicle_id = 2
roster = [{id = 1, endpoint = "tcp/127.0.0.1:7447"}, 2, 3]
key_file = "swarm.key"
"""


def with_assigner(text: str, name: str) -> str:
    return text.replace('kind = "swarm_targets"', f'kind = "swarm_targets"\nassigner = "{name}"')


def swarm_text(tmp_path: Path, count: int = 3, index: int = 1) -> str:
    (tmp_path / "swarm.key").write_text("00" * 31 + "01\n")
    text = EXAMPLE.read_text().replace("vehicle_count = 1", f"vehicle_count = {count}")
    return text.replace("vehicle_index = 0", f"vehicle_index = {index}") + SWARM


def test_with_a_swarm_section_the_mission_runs_the_swarms_auction(tmp_path: Path) -> None:
    c = parse_config(swarm_text(tmp_path), tmp_path / "edge.toml", check_files=False)
    mission = c.build_mission()
    assert isinstance(mission, SwarmTargets) and isinstance(mission.assigner, SwarmAssigner)
    assert mission.assigner.vehicle_id == 2 and mission.assigner.roster == {1, 2, 3}
    assert mission.assigner.costs.params.cruise_speed_mps == mission.params.cruise_speed_mps
    greedy = swarm_text(tmp_path).replace(
        'kind = "swarm_targets"', 'kind = "swarm_targets"\nassigner = "greedy"'
    )
    built = parse_config(greedy, tmp_path / "edge.toml", check_files=False).build_mission()
    assert isinstance(built, SwarmTargets) and isinstance(built.assigner, LocalGreedyAssigner)


def test_the_auction_without_a_swarm_section_is_refused_at_load() -> None:
    text = EXAMPLE.read_text().replace(
        'kind = "swarm_targets"', 'kind = "swarm_targets"\nassigner = "auction"'
    )
    with pytest.raises(ConfigError, match=r"mission\.assigner: 'auction' needs a \[swarm\] section"):
        parse_config(text, EXAMPLE, check_files=False)


@pytest.mark.parametrize(
    ("count", "index", "message"),
    [
        (2, 1, r"mission\.vehicle_count: 2, but the \[swarm\] roster has 3 vehicles"),
        (3, 0, r"mission\.vehicle_index: 0, but vehicle 2 is number 1 of the sorted \[swarm\] roster"),
    ],
)
def test_the_search_strips_must_be_the_rosters(tmp_path: Path, count: int, index: int, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_config(swarm_text(tmp_path, count, index), tmp_path / "edge.toml", check_files=False)


def test_an_unknown_assigner_is_named() -> None:
    text = EXAMPLE.read_text().replace(
        'kind = "swarm_targets"', 'kind = "swarm_targets"\nassigner = "hungarian"'
    )
    with pytest.raises(ConfigError, match=r"mission\.assigner: expected one of auto, auction, greedy"):
        parse_config(text, EXAMPLE, check_files=False)
