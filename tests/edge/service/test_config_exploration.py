"""The daemon's config names the exploration mission: with [swarm] it splits the frontiers with the
roster's peers (`[mission] split_frontiers`, on by default), alone it takes them all; it needs [mapping];
every bad key is named; the daemon built from such a config flies it on its map, whose frontiers are
placed as the benches place them (`exploration_frontiers`: the flight band, and with camera_viewpoints the
depth camera's viewpoints, with a yaw)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from edge.core.missions.exploration import ExplorationMission
from edge.core.types import AttitudeReading
from edge.mapping.builder import FrontierSettings, MapView
from edge.mapping.feed import MapFeed
from edge.mapping.scans import Pose
from edge.mapping.sharing import FrontierSplit
from edge.service.config import ConfigError, parse_config
from tests.edge.mapping.test_depth_sharing import depth_frame
from tests.edge.service.configs import LINK_ORIGIN, LOG, MINIMAL

MISSION = """
[mission]
kind = "exploration"
box_min_ne_m = [-10.0, -10.0]
box_max_ne_m = [10.0, 10.0]
altitude_m = 2.0
"""
MAPPING = """
[mapping]
box_min_ned_m = [-10.0, -10.0, -4.0]
box_max_ned_m = [10.0, 10.0, 0.0]
"""
SWARM = """
[swarm]
vehicle_id = 2
roster = [{id = 1, endpoint = "tcp/127.0.0.1:7447"}, 2, 3]
key_file = "swarm.key"
"""


def text(tmp_path: Path, mission: str = MISSION, *, swarm: bool = True, mapping: str = MAPPING) -> str:
    (tmp_path / "swarm.key").write_text("00" * 31 + "01\n")
    return LINK_ORIGIN + mission + LOG + mapping + (SWARM if swarm else "")


def build(tmp_path: Path, config: str) -> ExplorationMission:
    mission = parse_config(config, tmp_path / "edge.toml", check_files=False).build_mission()
    assert isinstance(mission, ExplorationMission)
    return mission


def test_with_a_swarm_the_exploration_mission_splits_the_frontiers(tmp_path: Path) -> None:
    mission = build(tmp_path, text(tmp_path))
    split = mission.frontier_share
    assert isinstance(split, FrontierSplit)
    assert split.own_id == 2 and split.stale_after_s == 5.0 and mission.params.altitude_m == 2.0
    stale = MISSION + "split_stale_after_s = 2.5\n"
    split = build(tmp_path, text(tmp_path, stale)).frontier_share
    assert isinstance(split, FrontierSplit) and split.stale_after_s == 2.5


def test_alone_or_switched_off_it_takes_every_frontier(tmp_path: Path) -> None:
    assert build(tmp_path, text(tmp_path, swarm=False)).frontier_share is None
    off = MISSION + "split_frontiers = false\n"
    assert build(tmp_path, text(tmp_path, off)).frontier_share is None


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ("split_frontiers = 1", r"mission\.split_frontiers: expected a boolean"),
        ("split_stale_after_s = 0.0", r"mission\.split_stale_after_s: expected a positive number"),
        ("split_stale_after_s = -1.0", r"mission\.split_stale_after_s: expected a positive number"),
        ("split_stale_after_s = nan", r"mission\.split_stale_after_s: expected a finite number"),
        ("split_frontier = true", r"mission\.split_frontier: unknown key.*did you mean 'split_frontiers'"),
    ],
)
def test_a_bad_split_key_is_named(tmp_path: Path, extra: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_config(text(tmp_path, MISSION + extra + "\n"), tmp_path / "edge.toml", check_files=False)


def test_the_exploration_mission_needs_a_mapping_section(tmp_path: Path) -> None:
    for mapping in ("", MAPPING + "enabled = false\n"):
        with pytest.raises(
            ConfigError, match=re.escape("mission.kind: 'exploration' needs an enabled [mapping]")
        ):
            parse_config(text(tmp_path, mapping=mapping), tmp_path / "edge.toml", check_files=False)


def test_the_daemon_built_from_it_flies_the_split_on_its_map(tmp_path: Path) -> None:
    from edge.core.pipeline import Core
    from edge.service.daemon import EdgeDaemon

    d = EdgeDaemon(parse_config(text(tmp_path), tmp_path / "edge.toml"))
    try:
        assert isinstance(d.core, Core) and isinstance(d.core.mission, ExplorationMission)
        split = d.core.mission.frontier_share
        assert isinstance(split, FrontierSplit) and split.own_id == 2
        assert d.core.config.peer_ids == (1, 3) and d.core.map_feed is not None
    finally:
        assert d.map is not None
        d.map.close(None)


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        (
            "box_max_ne_m = [10.0, 10.0]",
            "box_max_ne_m = [12.0, 10.0]",
            r"mission\.box_max_ne_m\[0\]: the mission box.s N extent \[-10\.0, 12\.0\] is outside",
        ),
        (
            "box_min_ne_m = [-10.0, -10.0]",
            "box_min_ne_m = [-10.0, -11.0]",
            r"mission\.box_min_ne_m\[1\]: the mission box's E extent",
        ),
        (
            "altitude_m = 2.0",
            "altitude_m = 4.5",
            r"mission\.altitude_m: 4\.5 m is outside the \[mapping\] box",
        ),
    ],
)
def test_a_mission_box_or_height_off_the_map_is_named(
    tmp_path: Path, old: str, new: str, message: str
) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_config(text(tmp_path, MISSION.replace(old, new)), tmp_path / "edge.toml", check_files=False)


@pytest.mark.parametrize(
    ("safety", "message"),
    [
        (
            "fence_n_max_m = 5.0",
            r"mission\.box_min_ne_m: the mission box .* is not inside the \[safety\] fence",
        ),
        (
            "fence_max_height_m = 2.0",
            r"mission\.altitude_m: 2\.0 is not below safety\.fence_max_height_m 2\.0",
        ),
    ],
)
def test_a_mission_outside_the_fence_is_named(tmp_path: Path, safety: str, message: str) -> None:
    config = text(tmp_path) + f"\n[safety]\n{safety}\n"
    with pytest.raises(ConfigError, match=message):
        parse_config(config, tmp_path / "edge.toml", check_files=False)


DEPTH = """
[mapping.depth]
width_px = 32
height_px = 24
max_m = 6.0
"""
VIEWPOINTS = MISSION + "camera_viewpoints = true\n"


def _fly_frames(feed: MapFeed) -> MapView:
    """Depth frames of a wall 4 m north and the ground, from 2 m up turning on the spot; the last view."""
    camera = feed.camera
    assert camera is not None
    for k in range(6):
        t_ns = k * 200_000_000
        pose = Pose((-1.0, 0.0, -2.0), (0.0, 0.0, 0.3 * k - 0.8))
        feed.on_depth(depth_frame(t_ns, pose, camera))
        feed.step(t_ns, pose.pos_ned_m, AttitudeReading(t_ns, pose.euler_rad, (0.0, 0.0, 0.0)))
    view = feed.close()
    assert view is not None and feed.runner.error is None and feed.counters.batches == 6
    return view


def test_camera_viewpoints_give_the_daemon_s_frontiers_a_yaw_at_the_mission_s_height(tmp_path: Path) -> None:
    from edge.core.pipeline import Core
    from edge.service.daemon import EdgeDaemon

    config = parse_config(text(tmp_path, VIEWPOINTS, mapping=MAPPING + DEPTH), tmp_path / "edge.toml")
    assert config.mapping is not None and config.mapping.depth is not None
    camera = config.mapping.depth.camera()
    assert config.map_frontiers() == FrontierSettings((-2.0, -2.0), camera)
    d = EdgeDaemon(config)
    assert isinstance(d.core, Core) and d.map is not None and d.core.map_feed is d.map.feed
    feed = d.map.feed
    assert feed.runner.builder.frontier_settings == FrontierSettings((-2.0, -2.0), camera)
    view = _fly_frames(feed)
    d.map.close(None)
    assert view.frontiers and all(f.viewpoint_ned_m[2] == -2.0 for f in view.frontiers)
    assert all(f.yaw_rad is not None for f in view.frontiers if f.gain_cells > 0)
    assert sum(f.yaw_rad is not None for f in view.frontiers) >= 2

    # the same flight without camera_viewpoints: the band still, no yaw
    plain = parse_config(text(tmp_path, mapping=MAPPING + DEPTH), tmp_path / "edge.toml")
    assert plain.map_frontiers() == FrontierSettings((-2.0, -2.0), None)
    view = _fly_frames(plain.start_map_feed(threaded=True))
    assert view.frontiers and all(f.yaw_rad is None and f.viewpoint_ned_m[2] == -2.0 for f in view.frontiers)


@pytest.mark.parametrize(
    ("mission", "mapping", "message"),
    [
        (VIEWPOINTS, MAPPING, r"mission\.camera_viewpoints: true needs a \[mapping\.depth\] camera"),
        (
            MISSION + "camera_viewpoints = 1\n",
            MAPPING + DEPTH,
            r"mission\.camera_viewpoints: expected a boolean",
        ),
    ],
)
def test_a_bad_camera_viewpoints_is_named(tmp_path: Path, mission: str, mapping: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_config(text(tmp_path, mission, mapping=mapping), tmp_path / "edge.toml", check_files=False)


def test_a_config_without_mapping_starts_no_map_and_places_no_frontiers(tmp_path: Path) -> None:
    config = parse_config(MINIMAL, tmp_path / "edge.toml", check_files=False)
    assert config.map_frontiers() is None
    with pytest.raises(ConfigError, match=r"^mapping: no enabled \[mapping\] section"):
        config.start_map_feed()
