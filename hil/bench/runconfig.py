"""Resolving a scenario into its runs: scenario + seed + run index -> one immutable `RunPlan` each.

`plan_runs` is the one place a scenario is turned into what runs fly (`hil.bench.plan` holds the plan and
its TOML form). Run i's seed is SeedSequence([scenario seed, i]); its starts are drawn from that seed (the
layout of `[vehicles]` centred on a point drawn from `[start]`, every vehicle keeping the clearances), and
each variant is flown with the same seed and starts. A navigation run's start, goal and world are its
map's (`hil.bench.navigation`). Vehicle 1 of a run flies on the run's seed itself, so a single-vehicle
run is what it was before plans; the others mix their sysid into it.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Final

import numpy as np

from edge.core.estimation import GeodeticOrigin
from edge.core.mission import FixedPointLandingParams
from edge.core.pipeline import CoreConfig
from edge.policy.navigation_mission import NavigationMissionParams
from hil.bench.plan import (
    PROCESS_MAX_VEHICLES,
    MissionParams,
    PeerLinkPlan,
    RunPlan,
    VehiclePlan,
    vehicle_ports,
)
from hil.bench.ranging import UwbPlan
from hil.bench.scenario import ExpectSpec, Scenario, ScenarioError
from hil.sim.modes import Firmware, mode_name_on
from hil.sim.world import World

_MAX_DRAWS: Final = 10_000
Point = tuple[float, float]


def run_seed(scenario_seed: int, index: int) -> int:
    return int(np.random.SeedSequence([scenario_seed, index]).generate_state(1)[0])


def _derived_seed(seed: int, *keys: int) -> int:
    return int(np.random.SeedSequence([seed, *keys]).generate_state(1)[0])


def draw_start(scenario: Scenario, seed: int) -> tuple[tuple[float, float, float], tuple[float, float]]:
    """A start point for this seed (and the target it implies) that keeps the scenario's clearances."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x57A7]))
    s = scenario.start
    mission_target = (scenario.mission.target_n_m, scenario.mission.target_e_m)
    for _ in range(_MAX_DRAWS):
        n = float(rng.uniform(*s.n_m))
        e = float(rng.uniform(*s.e_m))
        target = (n, e) if scenario.target_at_start else mission_target
        if (
            not scenario.target_at_start
            and math.hypot(n - target[0], e - target[1]) < s.min_target_distance_m
        ):
            continue
        if not _clear(scenario, (n, e)):
            continue
        return (n, e, 0.0), target
    raise ScenarioError(
        f"{scenario.path}: start: no start point in n_m {s.n_m} x e_m {s.e_m} keeps "
        f"min_target_distance_m {s.min_target_distance_m} and obstacle_clearance_m {s.obstacle_clearance_m}"
    )


def _clear(scenario: Scenario, ne: Point) -> bool:
    """Clear of every obstacle on the ground and at the climb height, where the vehicle hovers."""
    clear = scenario.start.obstacle_clearance_m
    return clear <= 0 or all(
        scenario.world.contact((ne[0], ne[1], z), clear) is None for z in (0.0, -scenario.climb_alt_m)
    )


def draw_layout(scenario: Scenario, seed: int) -> tuple[tuple[Point, ...], tuple[Point, ...]]:
    """Every vehicle's start and target for this seed: `[vehicles]`'s layout about a drawn centre."""
    v = scenario.vehicles
    if v.count == 1 and v.layout != "explicit" and v.targets in ("mission", "start"):
        start, target = draw_start(scenario, seed)  # one vehicle: exactly the draw before layouts
        return ((start[0], start[1]),), (target,)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x57A7]))
    s = scenario.start
    offsets = v.offsets_ne_m()
    explicit = v.layout == "explicit"
    mission_target = (scenario.mission.target_n_m, scenario.mission.target_e_m)
    for _ in range(1 if explicit else _MAX_DRAWS):
        if explicit:
            starts = offsets
            centre = (float(np.mean([p[0] for p in starts])), float(np.mean([p[1] for p in starts])))
        else:
            centre = (float(rng.uniform(*s.n_m)), float(rng.uniform(*s.e_m)))
            starts = tuple((centre[0] + o[0], centre[1] + o[1]) for o in offsets)
        targets = _targets(scenario, starts, centre, mission_target)
        far = v.targets == "start" or all(
            math.dist(a, b) >= s.min_target_distance_m for a, b in zip(starts, targets, strict=True)
        )
        if far and all(_clear(scenario, p) for p in starts):
            return starts, targets
    where = "vehicles.starts_ne_m" if explicit else "start"
    raise ScenarioError(
        f"{scenario.path}: {where}: no {v.layout} layout of {v.count} vehicles"
        + ("" if explicit else f" centred in n_m {s.n_m} x e_m {s.e_m}")
        + f" keeps min_target_distance_m {s.min_target_distance_m} and obstacle_clearance_m "
        f"{s.obstacle_clearance_m} for every vehicle"
    )


def _targets(
    scenario: Scenario, starts: tuple[Point, ...], centre: Point, mission_target: Point
) -> tuple[Point, ...]:
    rule = scenario.vehicles.targets
    if rule == "start":
        return starts
    if rule == "through_centre":
        return tuple((2 * centre[0] - p[0], 2 * centre[1] - p[1]) for p in starts)
    if rule == "explicit":
        return scenario.vehicles.targets_ne_m
    return tuple((mission_target[0] + p[0] - centre[0], mission_target[1] + p[1] - centre[1]) for p in starts)


def plan_runs(
    scenario: Scenario, mode: str, out_dir: Path, only: tuple[int, ...] | None = None
) -> list[RunPlan]:
    """The runs of a scenario in order (run 1 fused, run 1 raw, run 2 fused, ...); `only`: 1-based."""
    if only:
        bad = [i for i in only if not 1 <= i <= scenario.runs]
        if bad:
            raise ScenarioError(f"--only {bad}: the scenario has runs 1..{scenario.runs}")
    if mode == "process" and scenario.vehicles.count > PROCESS_MAX_VEHICLES:
        raise ScenarioError(
            f"{scenario.path}: vehicles.count {scenario.vehicles.count}: process mode serves at most "
            f"{PROCESS_MAX_VEHICLES} vehicles (PX4's port layout: sysid 11's API port is the GCS port 14550)"
        )
    lockstep_faults = sorted({f.kind for f in scenario.faults} & {"peer_link_loss", "uwb_nlos_burst"})
    if mode == "process" and lockstep_faults:
        raise ScenarioError(
            f"{scenario.path}: faults: {', '.join(lockstep_faults)} is flown in lockstep only "
            "(run it with --mode lockstep)"
        )
    if mode == "process" and scenario.vision is not None and scenario.vision.peer_cameras:
        raise ScenarioError(
            f"{scenario.path}: vision.mount: the peer cameras are flown in lockstep only "
            "(run it with --mode lockstep)"
        )
    if mode == "process" and scenario.uwb is not None:
        raise ScenarioError(
            f"{scenario.path}: uwb: UWB ranging is flown in lockstep only (run it with --mode lockstep)"
        )
    plans = []
    for index in range(scenario.runs):
        if only and index + 1 not in only:
            continue
        seed = run_seed(scenario.seed, index)
        map_seed: int | None = None
        starts: tuple[Point, ...]
        targets: tuple[Point, ...]
        if scenario.navigation is not None:
            from hil.bench.navigation import map_start_goal

            map_seed = scenario.navigation.first_map_seed + index
            start, target = map_start_goal(scenario.navigation, map_seed)
            starts, targets = ((start[0], start[1]),), (target,)
        else:
            starts, targets = draw_layout(scenario, seed)
        world = run_world(scenario, map_seed)
        for variant in scenario.variants:
            plans.append(
                resolve_run(
                    scenario,
                    index=index,
                    variant=variant,
                    seed=seed,
                    mode=mode,
                    out_dir=out_dir / "runs" / f"{index + 1:03d}-{variant}",
                    world=world,
                    starts=starts,
                    targets=targets,
                    map_seed=map_seed,
                )
            )
    return plans


def resolve_run(
    scenario: Scenario,
    *,
    index: int,
    variant: str,
    seed: int,
    mode: str,
    out_dir: Path,
    world: World,
    starts: tuple[Point, ...],
    targets: tuple[Point, ...],
    map_seed: int | None,
) -> RunPlan:
    """One run's plan: every vehicle's autopilot and core, the faults, checks and peer link."""
    core = core_config(scenario, variant, world)
    # The landing camera flies in the vision variant; a swarm's peer cameras in every variant.
    vision = scenario.vision
    camera = vision if variant == "vision" or (vision is not None and vision.peer_cameras) else None
    vehicles = []
    sysids = tuple(range(1, len(starts) + 1))
    for sysid, start, target in zip(sysids, starts, targets, strict=True):
        offset_ns, drift_ppm = _clock(scenario, seed, sysid)
        # Several vehicles: each core knows who it is and who its peers are (alone: the defaults).
        own = (
            core
            if len(sysids) == 1
            else replace(core, vehicle_id=sysid, peer_ids=sysids[: sysid - 1] + sysids[sysid:])
        )
        vehicles.append(
            VehiclePlan(
                name=f"uav{sysid}",
                sysid=sysid,
                seed=seed,
                link_seed=seed if sysid == 1 else _derived_seed(seed, sysid, 0x11AC),
                sensor_profile=scenario.sensor_profile,
                start_ned_m=(start[0], start[1], 0.0),
                heading_rad=0.0,
                target_ne_m=target,
                ports=vehicle_ports(0, sysid),
                core=own,
                mission=mission_params(scenario, variant, target, map_seed),
                camera=camera,
                clock_offset_ns=offset_ns,
                clock_drift_ppm=drift_ppm,
            )
        )
    p = scenario.peers
    return RunPlan(
        scenario=scenario.name,
        kind=scenario.kind,
        scenario_file=str(scenario.path),
        scenario_sha256=scenario.sha256,
        scenario_seed=scenario.seed,
        index=index,
        variant=variant,
        seed=seed,
        mode=mode,
        world_ref=scenario.world_ref,
        tick_hz=scenario.tick_hz,
        max_sim_s=scenario.max_sim_s,
        record_every_s=scenario.record_every_s,
        sample_every_s=scenario.sample_every_s,
        speedup=scenario.speedup,
        climb_alt_m=scenario.climb_alt_m,
        separation_m=scenario.vehicles.separation_m,
        world=world,
        vehicles=tuple(vehicles),
        peers=PeerLinkPlan(
            p.rate_hz, p.latency_s, p.jitter_s, p.loss_probability, p.partitions, _derived_seed(seed, 0x9EE2)
        ),
        firmware=scenario.firmware,
        faults=scenario.faults,
        uwb=(
            UwbPlan(scenario.uwb.params, _derived_seed(seed, 0x0B5B), scenario.uwb.compare_trackers)
            if scenario.uwb is not None
            else None
        ),
        expect=expect_for(scenario),
        navigation=scenario.navigation,
        map_seed=map_seed,
        out_dir=str(out_dir),
    )


def expect_for(scenario: Scenario) -> tuple[ExpectSpec, ...]:
    """The checks of the scenario's personality: its own and the shared ones, modes in its own names."""
    firmware = Firmware(scenario.firmware)
    out = []
    for e in scenario.expect:
        if e.firmware and e.firmware != firmware.value:
            continue
        params = tuple(
            (k, mode_name_on(firmware, v) if k == "mode" and isinstance(v, str) else v) for k, v in e.params
        )
        out.append(replace(e, params=params, firmware=""))
    return tuple(out)


def _clock(scenario: Scenario, seed: int, sysid: int) -> tuple[int, float]:
    """A vehicle's companion clock: an offset in [0, max] (in the tlog's 4 us steps) and a drift in +-max."""
    v = scenario.vehicles
    if v.clock_offset_max_s == 0 and v.clock_drift_max_ppm == 0:
        return 0, 0.0
    rng = np.random.default_rng(np.random.SeedSequence([seed, sysid, 0xC10C]))
    offset_ns = round(float(rng.uniform(0.0, v.clock_offset_max_s)) * 250_000) * 4000  # 4 us steps
    drift = float(rng.uniform(-v.clock_drift_max_ppm, v.clock_drift_max_ppm))
    return offset_ns, drift


def with_port_offset(plan: RunPlan, offset: int) -> RunPlan:
    """The same plan on another port block (process mode: each run gets a free one)."""
    vehicles = tuple(replace(v, ports=vehicle_ports(offset, v.sysid)) for v in plan.vehicles)
    return replace(plan, port_offset=offset, vehicles=vehicles)


def run_world(scenario: Scenario, map_seed: int | None) -> World:
    """The world a run flies in: the scenario's, or (navigation) its map's at the scenario's site."""
    if scenario.navigation is None:
        return scenario.world
    if map_seed is None:
        raise ScenarioError(f"{scenario.path}: a navigation run needs its map seed")
    from hil.bench.navigation import map_world

    return map_world(scenario, map_seed)


def mission_params(scenario: Scenario, variant: str, target: Point, map_seed: int | None) -> MissionParams:
    """The mission a vehicle flies: the scenario's, aimed at its target (navigation: its map's goal)."""
    nav = scenario.navigation
    if nav is not None:
        if map_seed is None:
            raise ScenarioError(f"{scenario.path}: a navigation run needs its map seed")
        from hil.bench.navigation import map_heading

        params: NavigationMissionParams = replace(
            nav.mission,
            goal_n_m=target[0],
            goal_e_m=target[1],
            initial_heading_rad=map_heading(nav, map_seed),
        )
        return params
    landing: FixedPointLandingParams = replace(scenario.mission, target_n_m=target[0], target_e_m=target[1])
    if variant == "vision" and scenario.vision is not None and not scenario.vision.peer_cameras:
        landing = replace(
            landing, precision_landing=True, camera_offset_body_m=scenario.vision.camera_offset_body_m
        )
    return landing


def core_config(scenario: Scenario, variant: str, world: World) -> CoreConfig:
    """Every vehicle's core shares the world's origin: one local NED frame for the whole swarm."""
    return CoreConfig(
        origin=GeodeticOrigin(world.origin_lat_deg, world.origin_lon_deg, world.origin_alt_msl_m),
        ground_alt_msl_m=world.origin_alt_msl_m,
        position_source="raw" if variant == "raw" else "fused",
        link_timeout_s=scenario.core.link_timeout_s,
        altitude=scenario.core.altitude,
        horizontal=scenario.core.horizontal,
        safety=scenario.core.safety,
        peers=scenario.core.peers,
    )
