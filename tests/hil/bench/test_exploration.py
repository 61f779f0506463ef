"""Exploration: the depth renderer and truth, and the mission flying the daemon's map pipeline in a room."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from edge.core.missions.base import MODE_GUIDED, NS, MissionView
from edge.core.missions.exploration import ExplorationMission, ExplorationMissionParams, ray_speed_limit
from edge.core.types import AttitudeReading, ObstacleScan
from edge.mapping.builder import MapView
from edge.mapping.frontiers import Frontier
from edge.mapping.occupancy import FREE, OCCUPIED, MapConfig, MapError, MapStats, MissionBox, OccupancyMap
from edge.mapping.scans import DepthCamera, Pose, ScanCounters, depth_batch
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
    assert over_the_shelf.depth_m[12, 16] == 8.0  # the north wall is 12 m away: no return within 8 m
    down = renderer.render(0, Pose((3.0, 3.0, -2.0), (0.0, -math.pi / 2 + 1e-3, 0.0)))  # pitched down
    assert float(np.median(down.depth_m)) == pytest.approx(2.0, abs=0.1)


def test_the_depth_noise_is_seeded() -> None:
    camera = DepthCamera(width_px=16, height_px=12)
    pose = Pose((2.0, 3.0, -2.0), (0.0, 0.0, 0.3))
    a = DepthRenderer(_room(), camera, DepthNoise(), seed=5).render(0, pose).depth_m
    b = DepthRenderer(_room(), camera, DepthNoise(), seed=5).render(0, pose).depth_m
    c = DepthRenderer(_room(), camera, DepthNoise(), seed=6).render(0, pose).depth_m
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_dropped_depth_pixels_never_clear_the_inside_of_a_shelf() -> None:
    # The warehouse's 1.2 m deep shelves seen from 2 m at the flight height by the bench's noisy camera
    # (a fifth of the pixels dropped): a dropped pixel is no data, so nothing behind the shelf's face is
    # cleared. When dropouts were cleared to the 8 m reach, the inside of a shelf came out free and the
    # planner routed the vehicle through a shelf's end (the bench's seed-2 tour hit one at 96 s).
    shelf = Box(5.0, 7.0, 1.2, 6.0, 4.0)  # north 4.4 .. 5.6, east 4 .. 10
    world = World("shelf", 44.7, -93.0, 285.0, Arena(0.0, 14.0, 0.0, 14.0, 6.0), (shelf,))
    camera = DepthCamera(width_px=32, height_px=24, stride_px=1)
    renderer = DepthRenderer(world, camera, DepthNoise(dropout_probability=0.2), seed=7)
    omap = OccupancyMap(MapConfig(box=MissionBox((0.0, 0.0, -6.0), (14.0, 14.0, 0.0)), resolution_m=0.2))
    counters = ScanCounters()
    for k in range(20):  # facing north from 2 m short of the face, sliding east along it
        pose = Pose((2.4, 5.0 + 0.2 * k, -3.0), (0.0, 0.0, 0.05 * (k % 5 - 2)))
        batch = depth_batch(renderer.render(k, pose), camera, pose, counters)
        assert batch is not None
        omap.insert(batch)
    inside = np.array(
        [[n, e, -h] for n in (4.7, 5.0, 5.3) for e in np.arange(4.3, 9.8, 0.4) for h in (2.6, 3.0, 3.4)]
    )
    labels = omap.labels(inside)
    assert not (labels == FREE).any()
    face = np.array([[4.45, e, -3.0] for e in np.arange(5.5, 9.0, 0.5)])
    assert (omap.labels(face) == OCCUPIED).all()  # the face itself is mapped
    assert omap.labels(np.array([[3.4, 7.0, -3.0]])).tolist() == [FREE]  # and the space before it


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


def test_the_flight_brakes_for_a_corner_beside_its_line_not_only_ahead() -> None:
    # The bench's seed-2 tour, 0.3 s before it touched a shelf: heading 0.73 rad, flying at 0.65 rad,
    # the shelf's corner 0.4 m off at +22.5 deg (27 deg off the flight line, outside the 25 deg cone).
    # The cone alone let it fly on at 0.54 m/s; the corner is 0.18 m from the flight line, inside the
    # body's swept half-width, so the flight stops short of it.
    params = ExplorationMissionParams(
        box_min_ne_m=(0.0, 0.0), box_max_ne_m=(40.0, 40.0), stop_distance_m=1.0, brake_gain_per_s=1.0
    )
    angles = tuple(k * math.pi / 8 for k in range(-4, 5))
    ranges = (8.42, 6.28, 5.71, 6.11, 7.77, 0.40, 0.35, 0.39, 0.52)
    t = 96 * NS

    def view(distances: tuple[float | None, ...]) -> MissionView:
        return MissionView(
            t_ns=t,
            connected=True,
            mode=None,
            armed=True,
            landed_state=None,
            pos_ne_m=(34.36, 23.61),
            vel_ne_mps=None,
            height_m=3.0,
            climb_mps=None,
            estimate_healthy=True,
            obstacle_scan=ObstacleScan(t - NS // 10, angles, distances, 20.0),
            attitude=AttitudeReading(t, (0.0, 0.0, 0.73), (0.0, 0.0, 0.0)),
        )

    assert ray_speed_limit(view(ranges), 0.65, params) == 0.0
    narrow = dataclasses.replace(params, brake_half_width_m=0.0)  # the cone alone
    assert ray_speed_limit(view(ranges), 0.65, narrow) == params.cruise_speed_mps
    # a wall 1.2 m to the side of a straight flight (beyond the half-width) does not brake it
    side = tuple(1.2 / math.sin(abs(a)) if abs(a) > 0.5 else 20.0 for a in angles)
    assert ray_speed_limit(view(side), 0.73, params) == params.cruise_speed_mps
    assert ray_speed_limit(view((None,) * 9), 0.73, params) == params.cruise_speed_mps


def test_bad_mission_parameters_are_refused_by_name() -> None:
    with pytest.raises(MapError, match="strategy 'spiral'"):
        ExplorationMissionParams(box_min_ne_m=(0.0, 0.0), box_max_ne_m=(10.0, 10.0), strategy="spiral")
    with pytest.raises(MapError, match="cruise_speed_mps = -1"):
        ExplorationMissionParams(box_min_ne_m=(0.0, 0.0), box_max_ne_m=(10.0, 10.0), cruise_speed_mps=-1)
    with pytest.raises(MapError, match="no room inside its lane margin"):
        ExplorationMissionParams(box_min_ne_m=(0.0, 0.0), box_max_ne_m=(2.0, 10.0))
    box = {"box_min_ne_m": (0.0, 0.0), "box_max_ne_m": (10.0, 10.0)}
    for name, bad in (("turn_s", -1.0), ("face_goal_m", math.nan), ("tour_gain_exponent", -0.5)):
        with pytest.raises(MapError, match=f"{name} = "):
            ExplorationMissionParams(**box, **{name: bad})  # type: ignore[arg-type]
    for floor in (0.0, math.nan, -0.3):  # the slow-down's floor: a positive speed
        with pytest.raises(MapError, match="goal_speed_floor_mps"):
            ExplorationMissionParams(**box, goal_speed_floor_mps=floor)  # type: ignore[arg-type]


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


def _free_room_view(t_ns: int, frontiers: tuple[Frontier, ...]) -> MapView:
    """A 10 x 10 x 6 m box at 0.4 m, all free (the unknown beyond it is what the frontiers face)."""
    labels = np.full((25, 25, 15), FREE, dtype=np.int8)
    return MapView(t_ns, labels, (0.0, 0.0, -6.0), 0.4, frontiers, MapStats(), 0.0)


def _flying(
    pos: tuple[float, float], frontiers: tuple[Frontier, ...], **over: float
) -> tuple[ExplorationMission, Callable[[int, tuple[float, float]], MissionView]]:
    params = ExplorationMissionParams(box_min_ne_m=(0.0, 0.0), box_max_ne_m=(10.0, 10.0), **over)  # type: ignore[arg-type]
    mission = ExplorationMission(params, phase="explore")
    mission._start_ne_m = pos

    def view(t_ns: int, here: tuple[float, float]) -> MissionView:
        return MissionView(
            t_ns=t_ns,
            connected=True,
            mode=MODE_GUIDED,
            armed=True,
            landed_state=2,
            pos_ne_m=here,
            vel_ne_mps=(0.0, 0.0),
            height_m=3.0,
            climb_mps=0.0,
            estimate_healthy=True,
            map_view=_free_room_view(t_ns, frontiers),
        )

    return mission, view


def _frontier(n: float, e: float) -> Frontier:
    return Frontier(cells=50, centroid_ned_m=(n, e, -3.0), viewpoint_ned_m=(n, e, -3.0), gain_cells=500)


def test_a_frontier_goal_at_the_box_edge_is_kept_inside_its_margin() -> None:
    # The walls round a box lie outside its grid, so the planner never blocks them; the brake stops the
    # vehicle 1 m short of a wall, and a goal beside one was never reached (the bench's seed-3 tour
    # hovered 40 s at (9, 0) until the goal timed out).
    mission, view = _flying((5.0, 5.0), (_frontier(5.0, 0.2),), goal_margin_m=1.5)
    mission.step(view(0, (5.0, 5.0)))
    assert mission._goal is not None
    assert mission._goal[1] == pytest.approx(1.5) and mission._goal[0] == pytest.approx(5.0)
    anywhere, view2 = _flying((5.0, 5.0), (_frontier(5.0, 0.2),))  # the default: no margin
    anywhere.step(view2(0, (5.0, 5.0)))
    assert anywhere._goal is not None and anywhere._goal[1] == pytest.approx(0.2)


def test_a_goal_the_vehicle_makes_no_progress_to_is_dropped_and_progress_keeps_it() -> None:
    mission, view = _flying((2.0, 2.0), (_frontier(8.0, 8.0),), stall_s=4.0)
    t = 0
    while t <= 6 * NS and mission.goals_dropped == 0:  # held in place (a brake, a wall beside the goal)
        mission.step(view(t, (2.0, 2.0)))
        t += NS // 20
    assert mission.goals_dropped == 1 and 4 * NS <= t <= 5.5 * NS
    moving, view2 = _flying((2.0, 2.0), (_frontier(8.0, 8.0),), stall_s=4.0)
    for k in range(121):  # 6 s closing on the goal at 1 m/s: never dropped
        here = (2.0 + 0.7 * k / 20, 2.0 + 0.7 * k / 20)
        moving.step(view2(k * NS // 20, here))
    assert moving.goals_dropped == 0 and moving._goal is not None
    off, view3 = _flying((2.0, 2.0), (_frontier(8.0, 8.0),))  # off by default: only the timeout
    for k in range(121):
        off.step(view3(k * NS // 20, (2.0, 2.0)))
    assert off.goals_dropped == 0


def test_a_camera_viewpoint_is_reached_facing_its_yaw_or_after_the_turn_time() -> None:
    faced = dataclasses.replace(_frontier(8.0, 5.0), yaw_rad=math.pi / 2)

    def at(view: Callable[[int, tuple[float, float]], MissionView], t: int, yaw: float) -> MissionView:
        v = view(t, (7.6, 5.0))
        return dataclasses.replace(v, attitude=AttitudeReading(t, (0.0, 0.0, yaw), (0.0, 0.0, 0.0)))

    mission, view = _flying((5.0, 5.0), (faced,), camera_viewpoints=True, turn_s=3.0)
    mission.step(view(0, (5.0, 5.0)))
    assert mission._goal == (8.0, 5.0) and mission._goal_yaw == pytest.approx(math.pi / 2)
    out = mission.step(at(view, NS, 0.0))  # arrived, facing north: stopped, turning east
    assert mission.goals_reached == 0 and out.setpoint is not None
    assert out.setpoint.yaw_rad == pytest.approx(math.pi / 2)
    mission.step(at(view, 2 * NS, math.pi / 2 - 0.1))  # within the tolerance: reached
    assert mission.goals_reached == 1
    stuck, view2 = _flying((5.0, 5.0), (faced,), camera_viewpoints=True, turn_s=3.0)
    stuck.step(view2(0, (5.0, 5.0)))
    for k in range(1, 6):  # the yaw never comes round: reached after turn_s all the same
        stuck.step(at(view2, k * NS, 0.0))
    assert stuck.goals_reached == 1
    plain, view3 = _flying((5.0, 5.0), (faced,))  # the default ignores the yaw
    plain.step(view3(0, (5.0, 5.0)))
    plain.step(at(view3, NS, 0.0))
    assert plain._goal_yaw is None and plain.goals_reached == 1
