"""Exploration: the depth renderer and truth, and the mission flying the daemon's map pipeline in a room."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from edge.core.missions.exploration import ExplorationMissionParams
from edge.mapping.occupancy import MapError, MissionBox
from edge.mapping.scans import DepthCamera, Pose
from hil.bench.exploration import ExplorationSetup, compare_strategies, fly_exploration
from hil.cli import main
from hil.sim.depth import DepthNoise, DepthRenderer, explorable, true_occupancy
from hil.sim.world import Arena, Box, Cylinder, World


def _room() -> World:
    """A 14 x 14 m room, 4 m walls, a pillar and a low shelf."""
    walls = (
        Box(-0.15, 7.0, 0.3, 14.6, 4.0),
        Box(14.15, 7.0, 0.3, 14.6, 4.0),
        Box(7.0, -0.15, 14.0, 0.3, 4.0),
        Box(7.0, 14.15, 14.0, 0.3, 4.0),
    )
    return World(
        name="room",
        origin_lat_deg=44.7,
        origin_lon_deg=-93.0,
        origin_alt_msl_m=285.0,
        arena=Arena(0.0, 14.0, 0.0, 14.0, 4.0),
        obstacles=(*walls, Cylinder(7.0, 7.0, 0.4, 4.0), Box(10.0, 4.0, 1.0, 5.0, 1.5)),
    )


BOX = MissionBox((0.0, 0.0, -4.0), (14.0, 14.0, 0.0))


def test_the_depth_camera_sees_walls_and_ground_at_their_distances() -> None:
    camera = DepthCamera(width_px=32, height_px=24, max_m=8.0)
    renderer = DepthRenderer(_room(), camera, None, seed=0)
    frame = renderer.render(0, Pose((2.0, 7.0, -2.0), (0.0, 0.0, 0.0)))  # facing north, the pillar ahead
    assert frame.depth_m.shape == (24, 32)
    assert frame.depth_m[12, 16] == pytest.approx(7.0 - 0.4 - 2.0, abs=0.05)
    over_the_shelf = renderer.render(0, Pose((2.0, 3.0, -2.0), (0.0, 0.0, 0.0)))  # the shelf is 1.5 m tall
    assert over_the_shelf.depth_m[12, 16] == 0.0  # the north wall is 12 m away: beyond the 8 m reach
    down = renderer.render(0, Pose((3.0, 3.0, -2.0), (0.0, -math.pi / 2 + 1e-3, 0.0)))  # pitched down
    assert float(np.median(down.depth_m)) == pytest.approx(2.0, abs=0.1)


def test_the_depth_noise_is_seeded() -> None:
    camera = DepthCamera(width_px=16, height_px=12)
    pose = Pose((2.0, 3.0, -2.0), (0.0, 0.0, 0.3))
    a = DepthRenderer(_room(), camera, DepthNoise(), seed=5).render(0, pose).depth_m
    b = DepthRenderer(_room(), camera, DepthNoise(), seed=5).render(0, pose).depth_m
    c = DepthRenderer(_room(), camera, DepthNoise(), seed=6).render(0, pose).depth_m
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_the_explorable_set_is_what_the_start_reaches() -> None:
    occupied = true_occupancy(_room(), BOX, 0.5)
    assert occupied[14, 14, 4] and not occupied[4, 4, 4]  # the pillar at (7, 7); the open floor above ground
    reach = explorable(occupied, (4, 4, 4))
    assert reach[4, 4, 4] and reach[14, 14, 4]  # the pillar's cells touch free space: explorable
    with pytest.raises(ValueError, match="occupied"):
        explorable(occupied, (14, 14, 4))


def _setup(strategy: str, seconds: float) -> ExplorationSetup:
    return ExplorationSetup(
        world=_room(),
        box=BOX,
        start_ne_m=(2.0, 2.0),
        mission=ExplorationMissionParams(
            box_min_ne_m=(0.0, 0.0), box_max_ne_m=(14.0, 14.0), altitude_m=2.0, strategy=strategy
        ),
        resolution_m=0.25,
        pool_bytes=8 * 1024 * 1024,
        camera=DepthCamera(width_px=32, height_px=24),
        sample_s=5.0,
        max_s=seconds,
        seed=3,
    )


def test_frontier_exploration_maps_the_room_without_touching_it() -> None:
    result = fly_exploration(_setup("tour", 45.0))
    assert result.collisions == 0
    assert result.completion[0] < 0.5 < result.completion[-1]
    assert all(b >= a - 1e-9 for a, b in zip(result.completion, result.completion[1:], strict=False))
    assert result.free_but_occupied <= 0.005
    assert result.memory_bytes[-1] <= result.pool_bytes and not result.pool_full
    assert result.path_m > 5.0


def test_the_strategies_fly_the_same_world_and_seed_side_by_side() -> None:
    results = compare_strategies(_setup("tour", 12.0), ("nearest", "lawnmower"), seeds=(3,))
    assert set(results) == {"nearest", "lawnmower"}
    for runs in results.values():
        assert len(runs) == 1 and runs[0].collisions == 0 and runs[0].completion[-1] > runs[0].completion[0]


def test_bad_mission_parameters_are_refused_by_name() -> None:
    with pytest.raises(MapError, match="strategy 'spiral'"):
        ExplorationMissionParams(box_min_ne_m=(0.0, 0.0), box_max_ne_m=(10.0, 10.0), strategy="spiral")
    with pytest.raises(MapError, match="cruise_speed_mps = -1"):
        ExplorationMissionParams(box_min_ne_m=(0.0, 0.0), box_max_ne_m=(10.0, 10.0), cruise_speed_mps=-1)
    with pytest.raises(MapError, match="no room inside its lane margin"):
        ExplorationMissionParams(box_min_ne_m=(0.0, 0.0), box_max_ne_m=(2.0, 10.0))


ROOM_TOML = """
name = "room"
origin_lat_deg = 44.7
origin_lon_deg = -93.0
origin_alt_msl_m = 285.0

[arena]
n_min_m = 0.0
n_max_m = 12.0
e_min_m = 0.0
e_max_m = 12.0
ceiling_m = 3.0

[[obstacles]]
type = "cylinder"
center_n_m = 6.0
center_e_m = 6.0
radius_m = 0.4
height_m = 3.0
"""


def test_hil_explore_writes_the_report_and_refuses_bad_arguments(tmp_path: Path) -> None:
    world = tmp_path / "room.toml"
    world.write_text(ROOM_TOML)
    out = tmp_path / "out"
    args = ["explore", "--world", str(world), "--seconds", "10", "--seeds", "1", "--strategies", "tour"]
    assert main([*args, "--altitude", "1.5", "--resolution", "0.3", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    run = metrics["strategies"]["tour"][0]
    assert run["seed"] == 1 and run["completion"][-1] > run["completion"][0]
    assert (out / "completion.png").is_file() and (out / "leaves.png").is_file()
    assert "Completion C(t)" in (out / "report.md").read_text()
    assert main([*args, "--out", str(out)]) == 2  # exists
    assert (
        main(["explore", "--world", str(world), "--strategies", "spiral", "--out", str(tmp_path / "x")]) == 2
    )
    assert main(["explore", "--world", str(world), "--box", "0,0,1", "--out", str(tmp_path / "y")]) == 2
