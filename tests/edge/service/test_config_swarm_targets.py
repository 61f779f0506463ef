"""The daemon's config names the swarm target mission: the example config is valid and builds it; every
bad [mission] value is named by its key, as `edge check-config` reports it."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from edge.core.missions.local_targets import LocalGreedyAssigner
from edge.core.missions.swarm_targets import SwarmTargets
from edge.service.config import ConfigError, load_config, parse_config

ROOT = Path(__file__).resolve().parents[3]
EXAMPLE = ROOT / "firmware_configs" / "edge" / "bench_targets.toml"


def test_the_example_config_builds_the_mission_with_its_perception() -> None:
    c = load_config(EXAMPLE)
    mission = c.mission.build()
    assert isinstance(mission, SwarmTargets) and isinstance(mission.assigner, LocalGreedyAssigner)
    assert mission.params.search_height_m == 6.0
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
    ],
)
def test_a_bad_mission_value_names_its_key(old: str, new: str, message: str) -> None:
    text = EXAMPLE.read_text()
    assert old in text
    with pytest.raises(ConfigError) as exc:
        parse_config(text.replace(old, new), EXAMPLE, check_files=False)
    assert re.search(message, str(exc.value)), str(exc.value)
