"""Exploration on the JSBSim lockstep bench: the real core, mission and map against the virtual autopilot.

`fly_lockstep_exploration` flies one vehicle of `hil.lockstep.LockstepWorld` (JSBSim F450, the virtual
autopilot, its MAVLink server and the bench's sensors: GPS, baro, IMU, the downward range and the nine
horizontal rangers as OBSTACLE_DISTANCE) with the edge `Core` driven by `LockstepDaemon` over the same
MAVLink encode/decode as the live daemon. The core holds the daemon's map pipeline
(`edge.mapping.feed.MapFeed`: each OBSTACLE_DISTANCE scan and the newest downward range at the core's
fused pose, the depth frames too) on a `SteppedMap` (the `MapBuilder` the daemon's `MapWorker` thread
runs, called on the sim clock so a run repeats), and flies `ExplorationMission`: it takes off through
the autopilot (GUIDED, arm, take-off), explores, returns over its start and lands. The depth camera is
rendered by `hil.sim.depth.DepthRenderer` at the vehicle's TRUE pose at `depth_rate_hz` and handed to
the feed as the daemon's `MapService` hands it a stream's frame (the map puts it in at the core's
estimated pose). The map's snapshots go to the run's flight log (`/edge/map/octomap`, through the
daemon's `MapService`) and the map file is written at the end (`map.ot`).

Scoring is that of `hil.bench.exploration` (same `_Truth`, the same C(t), leaves, memory, map errors),
with the clock started when the mission enters its `explore` phase (take-off excluded, as the kinematic
loop starts at the flight height); a collision is the bench's own crash (the vehicle's 0.25 m body
touching an obstacle ends the flight).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from edge.core.estimation import GeodeticOrigin, HorizontalFilterParams
from edge.core.missions.exploration import ExplorationMission, exploration_frontiers
from edge.core.pipeline import CoreConfig, TickOutput
from edge.mapping.feed import MapFeed, Snapshotter, SteppedMap
from edge.mapping.occupancy import MapConfig
from edge.mapping.scans import Pose
from edge.service.logsink import RecorderFlightLog
from edge.service.mapservice import MapService
from edge.service.recorder import FlightRecorder
from edge.service.tlog import TlogWriter
from hil.bench.exploration import NS, ExplorationResult, ExplorationSetup, _map_errors, _sample, _Truth
from hil.bench.lockstep_daemon import LockstepDaemon
from hil.bench.lockstep_run import BenchLink, RecordingCore
from hil.lockstep import LockstepWorld
from hil.sim.depth import DepthNoise, DepthRenderer
from hil.sim.modes import Firmware
from hil.sim.vehicle import VehicleConfig

_WALL_FLUSH_S = 3600.0  # the recorder flushes on the sim clock's schedule (as hil.bench.lockstep_run)


@dataclass(frozen=True, slots=True)
class LockstepExplorationSetup:
    """One exploration flight on the bench: the kinematic setup's world, box, mission and map, plus the
    bench's own: sensor profile, tick rate, the sim-time budget after exploring, the flight log."""

    base: ExplorationSetup
    sensor_profile: str = "paper"
    firmware: str = "ardupilot"
    tick_hz: float = 50.0
    land_budget_s: float = 90.0
    """Sim time allowed for take-off, the return and the landing beyond `base.max_s` of exploring."""
    snapshot_period_s: float = 10.0
    record: bool = True
    """Write the flight log (MCAP + tlog) with the map snapshots, and the map file."""


@dataclass(slots=True)
class LockstepExplorationResult:
    """The kinematic loop's figures (`scores`) and what the bench adds: the autopilot's side."""

    scores: ExplorationResult
    explore_start_s: float | None = None  # sim time the mission entered "explore" (C(t)'s zero)
    sim_s: float = 0.0
    wall_s: float = 0.0
    mission_phase: str = ""
    mission_failure: str = ""
    landed: bool = False
    crash: str = ""
    depth_frames: int = 0
    snapshots_logged: int = 0
    feed: dict[str, int] = field(default_factory=dict)
    track: list[tuple[float, float, float, float]] = field(default_factory=list)
    """The true (t, north, east, height) every 0.5 s of sim time."""

    @property
    def ok(self) -> bool:
        return (
            self.landed and not self.crash and not self.mission_failure and self.explore_start_s is not None
        )


def core_config(setup: LockstepExplorationSetup) -> CoreConfig:
    """The core of the bench's scenarios: the world's origin; the velocity noise of the bench autopilot."""
    w = setup.base.world
    return CoreConfig(
        origin=GeodeticOrigin(w.origin_lat_deg, w.origin_lon_deg, w.origin_alt_msl_m),
        ground_alt_msl_m=w.origin_alt_msl_m,
        horizontal=HorizontalFilterParams(vel_sigma_mps=0.2, accel_sigma_mps2=0.5),
    )


def map_feed(setup: LockstepExplorationSetup, map_file: Path | None) -> MapFeed:
    """The daemon's map pipeline on the sim clock (frontiers at the flight height, as the kinematic loop)."""
    b = setup.base
    builder = exploration_frontiers(b.mission, b.camera).builder(
        MapConfig(box=b.box, resolution_m=b.resolution_m, pool_bytes=b.pool_bytes)
    )
    snapshots = Snapshotter(setup.snapshot_period_s)
    runner = SteppedMap(builder, view_period_s=1.0 / b.view_rate_hz, on_publish=snapshots)
    return MapFeed(runner, camera=b.camera, snapshotter=snapshots, map_file=map_file)


def fly_lockstep_exploration(
    setup: LockstepExplorationSetup, out_dir: Path | None, truth: _Truth | None = None
) -> LockstepExplorationResult:
    """Fly one exploration flight on the bench; its files (flight log, tlog, map.ot) go to `out_dir`
    (which must not exist; None: nothing is written)."""
    wall0 = time.perf_counter()
    b = setup.base
    truth = truth or _Truth(b)
    params = replace(b.mission, max_explore_s=b.max_s)
    start = (b.start_ne_m[0], b.start_ne_m[1], 0.0)
    bench = LockstepWorld(
        b.world,
        [
            VehicleConfig(
                sysid=1,
                start_ned_m=start,
                heading_rad=0.0,
                sensor_profile=setup.sensor_profile,
                seed=b.seed,
                firmware=Firmware(setup.firmware),
            )
        ],
    )
    vehicle = bench.vehicle(1)
    log: RecorderFlightLog | None = None
    record = setup.record and out_dir is not None
    if out_dir is not None:
        out_dir.mkdir(parents=True)
    if record and out_dir is not None:
        text = setup_toml(setup)
        (out_dir / "setup.toml").write_text(text, encoding="utf-8")
        recorder = FlightRecorder.open(out_dir / "flight", text, flush_interval_s=_WALL_FLUSH_S)
        tlog = TlogWriter.open(
            out_dir / "flight.tlog",
            wall_clock_ns=lambda: round(bench.t_s * NS),
            flush_interval_s=_WALL_FLUSH_S,
        )
        log = RecorderFlightLog(recorder, tlog)
    feed = map_feed(setup, out_dir / "map.ot" if record and out_dir is not None else None)
    mission = ExplorationMission(params)
    core = RecordingCore(core_config(setup), mission, log, map_feed=feed)
    service = MapService(feed)
    failed: list[str] = []

    def on_tick(out: TickOutput) -> None:
        if out.failed and not failed:
            failed.append(out.failed)

    daemon = LockstepDaemon(bench, 1, core, tick_hz=setup.tick_hz, on_tick=on_tick)
    if log is not None:
        daemon.link = BenchLink(daemon.link, bench, None, log)
    renderer = DepthRenderer(b.world, b.camera, DepthNoise(), b.seed)
    scores = ExplorationResult(strategy=params.strategy, seed=b.seed, pool_bytes=b.pool_bytes)
    result = LockstepExplorationResult(scores)
    depth_ns = round(NS / b.depth_rate_hz)
    next_depth_ns = 0
    next_sample_s = 0.0
    next_flush_s = 1.0
    max_sim_s = b.max_s + setup.land_budget_s
    explored = False
    last_ne = (start[0], start[1])
    next_track_ns = 0
    try:
        while bench.t_s < max_sim_s:
            bench.step()
            t_ns = round(bench.t_s * NS)
            truth_now = vehicle.truth
            here = (truth_now.pos_ned_m[0], truth_now.pos_ned_m[1])
            if result.explore_start_s is not None and not explored:
                scores.path_m += math.dist(here, last_ne)
            last_ne = here
            if t_ns >= next_track_ns:
                next_track_ns += NS // 2
                result.track.append(
                    (
                        round(bench.t_s, 2),
                        round(here[0], 3),
                        round(here[1], 3),
                        round(-truth_now.pos_ned_m[2], 3),
                    )
                )
            if t_ns >= next_depth_ns and not truth_now.on_ground:
                next_depth_ns = t_ns + depth_ns
                pose = Pose(truth_now.pos_ned_m, truth_now.euler_rad)
                feed.on_depth(renderer.render(t_ns, pose))
                result.depth_frames += 1
            daemon.step()
            service.poll(t_ns, log)
            if log is not None and bench.t_s + 1e-9 >= next_flush_s:
                next_flush_s += 1.0
                log.recorder.flush()
                log.tlog.flush()
            if result.explore_start_s is None and mission.phase == "explore":
                result.explore_start_s = bench.t_s
                next_sample_s = bench.t_s
            t0 = result.explore_start_s
            if t0 is not None and not explored:
                if mission.phase == "explore":
                    if bench.t_s + 1e-9 >= next_sample_s:
                        next_sample_s += b.sample_s
                        _sample(scores, feed.runner.builder, truth, round(bench.t_s - t0, 3))
                else:
                    explored = True
                    _end_exploration(result, feed, truth, bench.t_s - t0, mission.end_reason or mission.phase)
            if vehicle.crash is not None:
                break
            if mission.phase == "done" or failed:
                break
            if mission.phase == "landing" and truth_now.on_ground and not vehicle.autopilot.armed:
                break
        if result.explore_start_s is not None and not explored:
            _end_exploration(result, feed, truth, bench.t_s - result.explore_start_s, "time limit of the run")
    finally:
        service.close(log)
        if log is not None:
            log.close()
    truth_end = vehicle.truth
    crash = vehicle.crash
    if crash is not None:
        result.crash = f"{crash.reason} at t={crash.t_s:.2f} s"
        scores.collisions = 1
        scores.collision_points.append(
            (round(crash.t_s, 2), round(crash.pos_ned_m[0], 2), round(crash.pos_ned_m[1], 2))
        )
    result.sim_s = bench.t_s
    result.mission_phase = mission.phase
    result.mission_failure = failed[0] if failed else ""
    result.landed = truth_end.on_ground and not vehicle.autopilot.armed and vehicle.crash is None
    result.snapshots_logged = service.snapshots_logged
    c = feed.counters
    result.feed = {
        "scans": c.scans,
        "batches": c.batches,
        "no_pose": c.no_pose,
        "errors": c.errors,
        "batches_dropped": feed.runner.dropped,
        "depth_frames": c.scan.depth_frames,
        "depth_frames_dropped": c.scan.depth_frames_dropped,
        "rays_invalid": c.scan.rays_invalid,
    }
    scores.counters = c.scan
    final = feed.final_view
    if final is not None:
        scores.map_cpu_s = final.cpu_s
        scores.pool_full = final.stats.pool_full
    result.wall_s = time.perf_counter() - wall0
    return result


def _end_exploration(
    result: LockstepExplorationResult, feed: MapFeed, truth: _Truth, t_s: float, why: str
) -> None:
    s = result.scores
    s.end_s = round(t_s, 3)
    s.end_reason = why
    _sample(s, feed.runner.builder, truth, s.end_s, every_cell=True)
    _map_errors(s, feed.runner.builder, truth)


def setup_toml(setup: LockstepExplorationSetup) -> str:
    """What the flight log's config record holds: the flight's settings (not a replayable run plan)."""
    import tomli_w

    b = setup.base
    p = b.mission
    doc = {
        "schema": "hil.bench.exploration/1",
        "world": b.world.name,
        "box_min_ned_m": list(b.box.min_ned_m),
        "box_max_ned_m": list(b.box.max_ned_m),
        "start_ne_m": list(b.start_ne_m),
        "seed": b.seed,
        "strategy": p.strategy,
        "altitude_m": p.altitude_m,
        "cruise_speed_mps": p.cruise_speed_mps,
        "explore_s": b.max_s,
        "resolution_m": b.resolution_m,
        "pool_bytes": b.pool_bytes,
        "depth_rate_hz": b.depth_rate_hz,
        "depth": {
            "width_px": b.camera.width_px,
            "height_px": b.camera.height_px,
            "hfov_deg": math.degrees(b.camera.hfov_rad),
            "vfov_deg": math.degrees(b.camera.vfov_rad),
            "max_m": b.camera.max_m,
            "stride_px": b.camera.stride_px,
        },
        "sensor_profile": setup.sensor_profile,
        "firmware": setup.firmware,
        "tick_hz": setup.tick_hz,
    }
    return tomli_w.dumps(doc)
