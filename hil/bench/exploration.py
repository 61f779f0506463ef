"""Exploration flights scored against the world's truth: completion over time, memory, leaves, map errors.

`fly_exploration` flies `edge.core.missions.ExplorationMission` with the daemon's own map pipeline
(`edge.mapping`: rays, downward range and depth frames into the octree, frontiers, planner) on a
KINEMATIC vehicle: the velocity follows the mission's setpoint through the first-order lag measured on
the bench F450 (0.25 s) with an acceleration limit, the yaw turns at up to 90 deg/s. The sensors are the
bench's: nine horizontal rays over +-60 deg from `World.ray_distances`, a downward range, and a depth
camera rendered by `hil.sim.depth.DepthRenderer` (seeded noise and dropouts). It is the mission and map
measured in the same world and runs for every strategy, not the JSBSim flight: the autopilot's launch
is skipped (the vehicle starts at the flight height) and the run ends when the mission hands over to
LAND over its start.

Completion C(t) = |known AND explorable| / |explorable| at the map's resolution, with explorable the
free cells reachable from the start by a 6-connected flood fill inside the mission box plus the occupied
cells next to them (`hil.sim.depth.explorable`); "known" is the map's label at each cell's centre (over
time on a seeded subset of 100,000 explorable cells, at the end on all of them). Also
sampled: known volume (m^3, the leaves' volume, what FUEL and FALCON plot), memory against the pool,
free and occupied leaves; at the end, map errors against the truth: known cells the map calls free that
are occupied, and the reverse, as fractions of the known cells.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from edge.core.missions.base import MODE_GUIDED, MissionView
from edge.core.missions.exploration import ExplorationMission, ExplorationMissionParams, exploration_frontiers
from edge.core.types import AttitudeReading, ObstacleScan, RangeReading
from edge.mapping.builder import MapBuilder
from edge.mapping.occupancy import FREE, OCCUPIED, UNKNOWN, MapConfig, MissionBox
from edge.mapping.scans import DepthCamera, Pose, ScanCounters, depth_batch, ray_batch
from hil.sim.depth import DepthNoise, DepthRenderer, explorable, true_occupancy
from hil.sim.world import World

NS = 1_000_000_000
RAY_ANGLES_RAD = tuple(math.radians(a) for a in range(-60, 61, 15))
SAMPLE_CELLS = 100_000


@dataclass(frozen=True, slots=True)
class ExplorationSetup:
    world: World
    box: MissionBox
    start_ne_m: tuple[float, float]
    mission: ExplorationMissionParams
    resolution_m: float = 0.2
    pool_bytes: int = 32 * 1024 * 1024
    camera: DepthCamera = field(default_factory=lambda: DepthCamera(stride_px=2))
    depth_rate_hz: float = 5.0
    ray_rate_hz: float = 10.0
    ray_max_m: float = 8.0
    control_rate_hz: float = 20.0
    view_rate_hz: float = 1.0
    velocity_lag_s: float = 0.25
    max_accel_mps2: float = 3.0
    yaw_rate_rps: float = math.radians(90.0)
    sample_s: float = 5.0
    max_s: float = 300.0
    seed: int = 1


@dataclass(slots=True)
class ExplorationResult:
    strategy: str
    seed: int
    t_s: list[float] = field(default_factory=list)
    completion: list[float] = field(default_factory=list)
    known_volume_m3: list[float] = field(default_factory=list)
    memory_bytes: list[int] = field(default_factory=list)
    free_leaves: list[int] = field(default_factory=list)
    occupied_leaves: list[int] = field(default_factory=list)
    path_m: float = 0.0
    end_s: float = 0.0
    end_reason: str = ""
    collisions: int = 0
    collision_points: list[tuple[float, float, float]] = field(default_factory=list)  # (t, n, e)
    free_but_occupied: float = 0.0
    occupied_but_free: float = 0.0
    map_cpu_s: float = 0.0
    pool_bytes: int = 0
    pool_full: bool = False
    counters: ScanCounters = field(default_factory=ScanCounters)

    def time_to(self, fraction: float) -> float | None:
        """The first sample time at which completion reached `fraction` (None: never)."""
        for t, c in zip(self.t_s, self.completion, strict=True):
            if c >= fraction:
                return t
        return None


class _Truth:
    """The explorable cells of the box at the map's resolution, and their centres."""

    def __init__(self, setup: ExplorationSetup) -> None:
        g = setup.resolution_m
        self.occupied = true_occupancy(setup.world, setup.box, g)
        lo = np.asarray(setup.box.min_ned_m)
        start = np.array([setup.start_ne_m[0], setup.start_ne_m[1], -setup.mission.altitude_m])
        idx = tuple(int(i) for i in np.floor((start - lo) / g))
        self.explorable = explorable(self.occupied, (idx[0], idx[1], idx[2]))
        cells = np.argwhere(self.explorable)
        self.centres = lo + (cells + 0.5) * g
        self.truth_occupied = self.occupied[self.explorable]
        # The time series is sampled on a seeded subset (at most SAMPLE_CELLS: the map answers 0.45 us
        # a point, the whole warehouse is 1.2 M cells); the end figures use every cell.
        rng = np.random.default_rng(setup.seed)
        take = min(SAMPLE_CELLS, cells.shape[0])
        self.sample = self.centres[np.sort(rng.choice(cells.shape[0], take, replace=False))]


def fly_exploration(setup: ExplorationSetup, truth: _Truth | None = None) -> ExplorationResult:
    truth = truth or _Truth(setup)
    p = setup.mission
    builder = exploration_frontiers(p, setup.camera).builder(
        MapConfig(box=setup.box, resolution_m=setup.resolution_m, pool_bytes=setup.pool_bytes)
    )
    mission = ExplorationMission(p)
    renderer = DepthRenderer(setup.world, setup.camera, DepthNoise(), setup.seed)
    rng = np.random.default_rng(setup.seed + 7)
    result = ExplorationResult(strategy=p.strategy, seed=setup.seed, pool_bytes=setup.pool_bytes)
    pos = np.array([setup.start_ne_m[0], setup.start_ne_m[1], -p.altitude_m])
    vel = np.zeros(3)
    yaw = 0.0
    dt = 1.0 / setup.control_rate_hz
    steps = round(setup.max_s * setup.control_rate_hz)
    every = {
        "ray": max(1, round(setup.control_rate_hz / setup.ray_rate_hz)),
        "depth": max(1, round(setup.control_rate_hz / setup.depth_rate_hz)),
        "view": max(1, round(setup.control_rate_hz / setup.view_rate_hz)),
        "sample": max(1, round(setup.sample_s * setup.control_rate_hz)),
    }
    view = None
    cmd_vel = np.zeros(3)
    cmd_yaw: float | None = None
    was_in_contact = False
    last_scan: ObstacleScan | None = None
    for k in range(steps + 1):
        t_ns = round(k * dt * NS)
        pose = Pose((float(pos[0]), float(pos[1]), float(pos[2])), (0.0, 0.0, yaw))
        scan: ObstacleScan | None = None
        if k % every["ray"] == 0:
            bearings = [yaw + a for a in RAY_ANGLES_RAD]
            dists = setup.world.ray_distances(pos[0], pos[1], pos[2], bearings, setup.ray_max_m)
            noisy = tuple(
                setup.ray_max_m if d >= setup.ray_max_m else max(0.0, d + float(rng.normal(0.0, 0.02)))
                for d in dists
            )
            scan = ObstacleScan(t_ns, RAY_ANGLES_RAD, noisy, setup.ray_max_m)
            last_scan = scan
            down = RangeReading(t_ns, -float(pos[2]) + float(rng.normal(0.0, 0.01)), 0.2, 4.0, "mavlink")
            builder.insert(ray_batch(scan, down, pose, result.counters))
        if k % every["depth"] == 0:
            batch = depth_batch(renderer.render(t_ns, pose), setup.camera, pose, result.counters)
            if batch is not None:
                builder.insert(batch)
        if k % every["view"] == 0:
            view = builder.view(t_ns)
        if k % every["sample"] == 0:
            _sample(result, builder, truth, k * dt)
        mv = MissionView(
            t_ns=t_ns,
            connected=True,
            mode=MODE_GUIDED,
            armed=True,
            landed_state=2,
            pos_ne_m=(float(pos[0]), float(pos[1])),
            vel_ne_mps=(float(vel[0]), float(vel[1])),
            height_m=-float(pos[2]),
            climb_mps=-float(vel[2]),
            estimate_healthy=True,
            obstacle_scan=last_scan,
            attitude=AttitudeReading(t_ns, (0.0, 0.0, yaw), (0.0, 0.0, 0.0)),
            map_view=view,
        )
        out = mission.step(mv)
        if out.failed or mission.phase in ("landing", "done"):
            result.end_reason = mission.end_reason or out.failed or mission.phase
            result.end_s = k * dt
            break
        if out.setpoint is not None and out.setpoint.vel_ned_mps is not None:
            cmd_vel = np.asarray(out.setpoint.vel_ned_mps, dtype=np.float64)
            cmd_yaw = out.setpoint.yaw_rad
        # the vehicle: first-order velocity lag with an acceleration limit, a rate-limited yaw
        accel = (cmd_vel - vel) / setup.velocity_lag_s
        norm = float(np.linalg.norm(accel))
        if norm > setup.max_accel_mps2:
            accel *= setup.max_accel_mps2 / norm
        vel = vel + accel * dt
        step = vel * dt
        pos = pos + step
        result.path_m += float(math.hypot(step[0], step[1]))
        if cmd_yaw is not None:
            err = (cmd_yaw - yaw + math.pi) % (2 * math.pi) - math.pi
            yaw += max(-setup.yaw_rate_rps * dt, min(setup.yaw_rate_rps * dt, err))
        contact = setup.world.contact((float(pos[0]), float(pos[1]), float(pos[2])), 0.25) is not None
        if contact and not was_in_contact:
            result.collisions += 1
            result.collision_points.append(
                (round(k * dt, 2), round(float(pos[0]), 2), round(float(pos[1]), 2))
            )
        was_in_contact = contact
    else:
        result.end_s = setup.max_s
        result.end_reason = mission.end_reason or "time limit of the flight"
    _sample(result, builder, truth, result.end_s, every_cell=True)
    _map_errors(result, builder, truth)
    final = builder.view(round(result.end_s * NS), full_stats=True)
    result.map_cpu_s = final.cpu_s
    result.pool_full = final.stats.pool_full
    return result


def _sample(
    result: ExplorationResult, builder: MapBuilder, truth: _Truth, t_s: float, *, every_cell: bool = False
) -> None:
    if result.t_s and result.t_s[-1] == t_s:
        return
    labels = builder.map.labels(truth.centres if every_cell else truth.sample)
    stats = builder.map.refresh_stats()
    result.t_s.append(round(t_s, 3))
    result.completion.append(float(np.mean(labels != UNKNOWN)))
    result.known_volume_m3.append(stats.known_volume_m3)
    result.memory_bytes.append(stats.memory_bytes)
    result.free_leaves.append(stats.free_leaves)
    result.occupied_leaves.append(stats.occupied_leaves)


def _map_errors(result: ExplorationResult, builder: MapBuilder, truth: _Truth) -> None:
    labels = builder.map.labels(truth.centres)
    known = labels != UNKNOWN
    n_known = max(1, int(known.sum()))
    result.free_but_occupied = float(np.sum((labels == FREE) & truth.truth_occupied)) / n_known
    result.occupied_but_free = float(np.sum((labels == OCCUPIED) & ~truth.truth_occupied)) / n_known


def compare_strategies(
    setup: ExplorationSetup, strategies: tuple[str, ...], seeds: tuple[int, ...]
) -> dict[str, list[ExplorationResult]]:
    """Every strategy on every seed, same world and truth (computed once)."""
    truth = _Truth(setup)
    out: dict[str, list[ExplorationResult]] = {}
    for strategy in strategies:
        for seed in seeds:
            mission = dataclasses.replace(setup.mission, strategy=strategy)
            run = dataclasses.replace(setup, mission=mission, seed=seed)
            start = time.process_time()
            res = fly_exploration(run, truth)
            res.map_cpu_s = res.map_cpu_s or time.process_time() - start
            out.setdefault(strategy, []).append(res)
    return out
