"""The swarm navigation scenario on the JSBSim lockstep bench: N vehicles, N goals, one held-out obstacle
map a run; the learned controller against the classical pipeline on the same maps and seeds.

A scenario (`hil/scenarios/swarm_navigation/*.toml`, kind "swarm_navigation") names the navigation
preset whose maps it flies (`quad`), the first map seed (1e9: `hil.learn.nav.maps`' held-out evaluation
maps, which no training or tuning episode can be), N, the mission's files and the peer link. Run k
(0-based) flies swarm episode `first_map_seed + k` (`hil.learn.swarm.env.generate_swarm_episode` of the
`quad` swarm preset at N: the single-agent map of that seed, N starts and N goals at least 3 m from
each other; the goals shuffled, so which vehicle takes which is the allocation's) with the vehicles'
sensor seeds from `seed + k`, every variant on the same map and seeds:

    policy     the daemon's `SwarmNavigation` with `controller = "policy"`: the swarm policy file on
               each vehicle's joint state where the scenario names one, else the committed single-agent
               quad policy per vehicle (the peers then only through the separation filter: the bench's
               rangers see obstacles, not vehicles)
    classical  the same mission with `controller = "planner"`: the tuned planner
               (models/policy/planner_quad.json), the same Hungarian allocation and separation filter

Every vehicle is the bench's JSBSim F450 with the virtual autopilot and its own edge core (`Core`
through `LockstepDaemon`, 50 Hz) flying `edge.core.missions.swarm_navigation.SwarmNavigation`, its state
broadcast to its peers at `[peers] rate_hz` over the peer link's lockstep twin (`edge.swarm.lockstep`,
the real codec), the peer tracker and the safety layer's separation filter on.

Per run and variant (metrics.json `runs[]`): `team_success` (every vehicle arrived at its own goal
within the kinematic environment's step budget, the goals they took all distinct, and then landed and
disarmed; no crash, no inter-UAV collision), with arrival as the `navigation` scenario judges it: the
mission began its landing within C (1 m) of the goal on its fused position, at most `budget_s` (the
preset's max_steps x step_s: 80 s) after its first policy step (`in_budget`, `navigate_s_max`);
`at_goal` (the vehicles that arrived and landed), `touchdown_within_c` (the vehicles whose true
landing point is within C of the goal: the mission hands over to the autopilot's LAND about C out, so
a vehicle may touch down just outside it) and `team_touchdown_within_c` (team success with every
touchdown within C), `distinct_goals`, `uav_collisions` (pairs whose true centres came within
`collision_m`, 2 x the swarm preset's 0.35 m UAV radius), `obstacle_collisions` (vehicles that touched
an obstacle or wall), `min_separation_m` (3-D, truth, every physics step),
`conflicts` (pairs inside `separation_m`), `path_m` (the sum of the vehicles' true horizontal paths from
their first policy step to the start of their landing), `straight_m` (the sum of |goal - start| - C over
the goals they took) and `extra_ratio`, and per vehicle its goal, phases, path and end. `summary` has by
variant the team success count with its Clopper-Pearson 95 % interval, collisions, the mean total path,
and the aims: team success >= 0.9 and zero collisions of either kind.

Run it with `hil bench run swarm_navigation --runs K --seed S [--workers W]` or `python -m
hil.bench.swarm_navigation`; the runs fan out (`hil.bench.fanout`) with the same rows.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Final

import numpy as np
from scipy.stats import beta

from edge.core.estimation import GeodeticOrigin, HorizontalFilterParams
from edge.core.missions.swarm_navigation import SwarmNavigation, SwarmNavigationParams
from edge.core.pipeline import Core, CoreConfig, TickOutput
from edge.core.safety import SafetyParams
from edge.service.validation import Validator, between
from edge.swarm.kinds import STATE
from edge.swarm.link import core_input
from edge.swarm.lockstep import LockstepBus, LockstepLinkParams, LockstepPeerLink
from edge.swarm.messages import own_state
from hil.bench.fanout import fan_out_in_order
from hil.bench.lockstep_daemon import LockstepDaemon
from hil.bench.scenario import ScenarioError, _world
from hil.bench.shipped import ScenarioFiles, check_variants, variant_scenario_main
from hil.bench.swarm import SeparationMonitor, swarm_safety
from hil.bench.swarm_mission import swarm_key
from hil.errors import ConfigError
from hil.learn.nav.maps import episode_world, generate_episode
from hil.learn.nav.presets import preset
from hil.learn.swarm.env import SwarmEpisode, generate_swarm_episode
from hil.learn.swarm.presets import swarm_preset
from hil.lockstep import LockstepWorld
from hil.sim.sensors import SENSOR_PROFILES
from hil.sim.vehicle import VehicleConfig
from hil.sim.world import World

NS: Final = 1_000_000_000
KIND: Final = "swarm_navigation"
VARIANTS: Final = ("policy", "classical")
CONTROLLER: Final = {"policy": "policy", "classical": "planner"}
MAX_VEHICLES: Final = 8
REPO: Final = Path(__file__).resolve().parents[2]
TEAM_SUCCESS_AIM: Final = 0.9
TOP_KEYS: Final = (
    "name",
    "kind",
    "description",
    "world",
    "sensor_profile",
    "runs",
    "seed",
    "variants",
    "max_sim_s",
    "vehicles",
    "navigation",
    "mission",
    "peers",
    "safety",
)


@dataclass(frozen=True, slots=True)
class VehiclesSpec:
    count: int = 4
    """N: 2..MAX_VEHICLES (`--count` overrides it)."""
    separation_m: float = 2.0
    """The separation filter's minimum and the metrics' conflict distance (3-D, metres)."""
    collision_m: float = 0.7
    """Two vehicles collide when their true centres come this close (2 x the swarm preset's UAV radius)."""


@dataclass(frozen=True, slots=True)
class NavSpec:
    preset: str = "quad"
    first_map_seed: int = 1_000_000_000
    obstacle_height_m: float = 10.0


@dataclass(frozen=True, slots=True)
class MissionSpec:
    policy_path: Path = REPO / "models" / "policy" / "layered-rsac_quad.onnx"
    policy_sha256: str = "710fe74f948141a05c0a0e65a17dcb4f02253e26d8dc507db3fd07d6970e6fa4"
    planner_path: Path = REPO / "models" / "policy" / "planner_quad.json"
    swarm_policy_path: Path | None = None
    swarm_policy_sha256: str = ""
    altitude_m: float = 3.0
    max_loop_recoveries: int = 3
    land_within_m: float = 0.0
    """The mission's land_within_m: > 0 flies the last of the way to the goal before LAND."""


@dataclass(frozen=True, slots=True)
class PeersSpec:
    rate_hz: float = 10.0
    latency_s: float = 0.005
    jitter_s: float = 0.0
    loss_probability: float = 0.0


@dataclass(frozen=True, slots=True)
class SafetySpec:
    """The safety layer's collision prevention on every vehicle (the daemon's `[safety]` keys of the same
    names, edge.core.safety.SafetyParams); the separation filter and the fence are the bench's."""

    collision_prevention_m: float = 0.0
    collision_prevention_gain_per_s: float = 1.0


@dataclass(frozen=True, slots=True)
class SwarmNavScenario:
    name: str
    path: Path
    description: str
    site: World
    sensor_profile: str
    runs: int
    seed: int
    variants: tuple[str, ...]
    max_sim_s: float
    vehicles: VehiclesSpec
    navigation: NavSpec
    mission: MissionSpec
    peers: PeersSpec
    safety: SafetySpec = SafetySpec()

    def map_seed(self, run: int) -> int:
        """The map run `run` (0-based) flies."""
        return self.navigation.first_map_seed + run

    def with_options(
        self,
        *,
        count: int | None = None,
        runs: int | None = None,
        seed: int | None = None,
        variants: Sequence[str] | None = None,
    ) -> SwarmNavScenario:
        """The same scenario with the command line's overrides, checked as the file's values are."""
        r = Validator(self.path)
        out = self
        if count is not None:
            _check_count(r, count, "--count")
            out = replace(out, vehicles=replace(out.vehicles, count=count))
        if runs is not None:
            if runs < 1:
                r.error("--runs", f"expected at least 1, got {runs}")
            out = replace(out, runs=runs)
        if seed is not None:
            out = replace(out, seed=seed)
        if variants is not None:
            check_variants(r, tuple(variants), VARIANTS, "--variants")
            out = replace(out, variants=tuple(variants))
        if r.errors:
            raise ScenarioError("\n".join(r.errors))
        return out


# ----------------------------------------------------------------------------- loading
FILES = ScenarioFiles("swarm_navigation", KIND)
swarm_navigation_scenario_names = FILES.names
swarm_navigation_scenario_path = FILES.path


def load_swarm_navigation_scenario(ref: str | Path) -> SwarmNavScenario:
    return parse_swarm_navigation_scenario(*FILES.read(ref))


def _check_count(r: Validator, count: int, where: str) -> None:
    if not 2 <= count <= MAX_VEHICLES:
        r.error(where, f"{count}: expected 2..{MAX_VEHICLES} vehicles")


def parse_swarm_navigation_scenario(data: Mapping[str, Any], path: Path) -> SwarmNavScenario:
    """Validate a swarm navigation scenario; every problem at once in one ScenarioError naming its key."""
    r = Validator(path)
    r.check_keys(data, TOP_KEYS, "")
    name = r.get(data, "name", str, default=path.stem)
    kind = r.get(data, "kind", str)
    if kind is not None and kind != KIND:
        r.error("kind", f"expected {KIND!r}, got {kind!r}")
    description = r.get(data, "description", str, default="")
    site = _world(r, path, r.get(data, "world", str, default="empty"))
    profile = r.one_of(data, "sensor_profile", sorted(SENSOR_PROFILES), "sensor profile", default="paper")
    runs = r.get(data, "runs", int, default=20, rule=between(1, 10_000))
    seed = r.get(data, "seed", int, default=1)
    variants = r.get(data, "variants", tuple[str, ...], default=VARIANTS)
    if variants is not None:
        check_variants(r, variants, VARIANTS, "variants")
    max_sim_s = r.get(data, "max_sim_s", float, default=150.0, rule=between(10.0, 3600.0))
    vehicles = r.overrides(VehiclesSpec, r.table(data, "vehicles"), "vehicles")
    _check_count(r, vehicles.count, "vehicles.count")
    if not vehicles.separation_m > vehicles.collision_m > 0:
        r.error("vehicles.collision_m", f"{vehicles.collision_m}: expected 0 < collision_m < separation_m")
    nav = r.overrides(NavSpec, r.table(data, "navigation"), "navigation")
    try:
        swarm_preset(nav.preset)
    except ConfigError as exc:
        r.error("navigation.preset", str(exc))
    if nav.obstacle_height_m <= 0:
        r.error("navigation.obstacle_height_m", f"{nav.obstacle_height_m}: expected > 0")
    mission = r.overrides(MissionSpec, r.table(data, "mission"), "mission")
    for key in ("policy_path", "planner_path", "swarm_policy_path"):
        p = getattr(mission, key)
        if p is not None and not Path(p).is_file():
            r.error(f"mission.{key}", f"no such file: {p}")
    if mission.swarm_policy_path is not None and not mission.swarm_policy_sha256:
        r.error("mission.swarm_policy_sha256", "swarm_policy_path needs its sha256")
    if not (math.isfinite(mission.land_within_m) and 0 <= mission.land_within_m < 1.0):
        r.error("mission.land_within_m", f"{mission.land_within_m}: expected 0 <= land_within_m < C (1 m)")
    if not 0 < mission.altitude_m < nav.obstacle_height_m:
        r.error("mission.altitude_m", f"{mission.altitude_m}: expected 0 < altitude < the obstacles' height")
    peers = r.overrides(PeersSpec, r.table(data, "peers"), "peers")
    if not 0 < peers.rate_hz <= 50:
        r.error("peers.rate_hz", f"{peers.rate_hz}: expected 0 < rate <= 50")
    if not 0 <= peers.loss_probability < 1:
        r.error("peers.loss_probability", f"{peers.loss_probability}: expected a probability in [0, 1)")
    if not (peers.latency_s >= 0 and peers.jitter_s >= 0):
        r.error("peers.latency_s", "latency_s and jitter_s: expected numbers >= 0")
    safety = r.overrides(SafetySpec, r.table(data, "safety"), "safety")
    for key in ("collision_prevention_m", "collision_prevention_gain_per_s"):
        try:
            SafetyParams(**{key: getattr(safety, key)})
        except ValueError as exc:
            r.error(f"safety.{key}", str(exc))
    if r.errors or site is None:
        raise ScenarioError("\n".join(r.errors))
    return SwarmNavScenario(
        name=name,
        path=path,
        description=description,
        site=site,
        sensor_profile=profile,
        runs=runs,
        seed=seed,
        variants=tuple(variants),
        max_sim_s=max_sim_s,
        vehicles=vehicles,
        navigation=nav,
        mission=mission,
        peers=peers,
        safety=safety,
    )


# ----------------------------------------------------------------------------- the map
def swarm_episode(sc: SwarmNavScenario, map_seed: int) -> SwarmEpisode:
    """The map, N starts and N goals of `map_seed` (a pure function of preset, N and seed)."""
    sp = swarm_preset(sc.navigation.preset).with_agents(sc.vehicles.count)
    return generate_swarm_episode(sp, map_seed)


def run_world(sc: SwarmNavScenario, map_seed: int) -> World:
    """The run's world: the map's poles and walls (the single-agent episode of the seed: the same map) at
    the scenario's site."""
    p = preset(sc.navigation.preset)
    return episode_world(
        p,
        generate_episode(p, map_seed),
        obstacle_height_m=sc.navigation.obstacle_height_m,
        site=sc.site,
    )


def mission_params(sc: SwarmNavScenario, ep: SwarmEpisode, variant: str) -> SwarmNavigationParams:
    """Every vehicle's mission of a run (the same on each: the goals, the files)."""
    m = sc.mission
    return SwarmNavigationParams(
        goals_ne_m=tuple((float(g[0]), float(g[1])) for g in ep.targets_ne_m),
        policy_path=m.policy_path,
        policy_sha256=m.policy_sha256,
        controller=CONTROLLER[variant],
        planner_path=m.planner_path,
        swarm_policy_path=m.swarm_policy_path if variant == "policy" else None,
        swarm_policy_sha256=m.swarm_policy_sha256 if variant == "policy" else "",
        altitude_m=m.altitude_m,
        max_loop_recoveries=m.max_loop_recoveries,
        land_within_m=m.land_within_m,
    )


# ----------------------------------------------------------------------------- the flight
def core_config(sc: SwarmNavScenario, world: World, sysid: int) -> CoreConfig:
    """Vehicle `sysid`'s edge core: the bench's origin and velocity noise, the separation filter at
    `vehicles.separation_m`, the fence at the arena, the scenario's collision prevention, its roster."""
    return CoreConfig(
        origin=GeodeticOrigin(world.origin_lat_deg, world.origin_lon_deg, world.origin_alt_msl_m),
        ground_alt_msl_m=world.origin_alt_msl_m,
        horizontal=HorizontalFilterParams(vel_sigma_mps=0.2, accel_sigma_mps2=0.5),
        safety=replace(
            swarm_safety(world.arena, sc.vehicles.separation_m),
            collision_prevention_m=sc.safety.collision_prevention_m,
            collision_prevention_gain_per_s=sc.safety.collision_prevention_gain_per_s,
        ),
        vehicle_id=sysid,
        peer_ids=tuple(i for i in range(1, sc.vehicles.count + 1) if i != sysid),
    )


@dataclass
class VehicleResult:
    sysid: int
    start_ne_m: tuple[float, float]
    goal_index: int | None = None
    goal_ne_m: tuple[float, float] | None = None
    phases: list[tuple[float, str]] = field(default_factory=list)
    navigate_t_s: float | None = None
    arrive_t_s: float | None = None
    path_m: float = 0.0
    failure: str = ""
    crash: str = ""
    landed: bool = False
    end_ne_m: tuple[float, float] | None = None
    goal_miss_m: float | None = None
    holds: int = 0
    loop_recoveries: int = 0


class _Vehicle:
    def __init__(
        self,
        sc: SwarmNavScenario,
        sysid: int,
        bench: LockstepWorld,
        world: World,
        bus: LockstepBus,
        key: bytes,
        params: SwarmNavigationParams,
        start: tuple[float, float],
    ) -> None:
        n = sc.vehicles.count
        roster = tuple(range(1, n + 1))
        self.sysid = sysid
        self.vehicle = bench.vehicle(sysid)
        self.result = VehicleResult(sysid, start)
        self.mission = SwarmNavigation(params, sysid, roster, name=f"swarm_navigation-{sysid}")
        self.core = Core(core_config(sc, world, sysid), self.mission)
        self.link: LockstepPeerLink = bus.attach(sysid, roster, key, swarm_name="navigation")
        self.daemon = LockstepDaemon(
            bench, sysid, self.core, tick_hz=50.0, before_tick=self.before_tick, on_tick=self.on_tick
        )
        self._state_ns = round(NS / sc.peers.rate_hz)
        self._next_state_ns = 0
        self._last_ne = start
        self._phase = ""
        self.finished = False

    def before_tick(self, t_ns: int) -> None:
        for msg in self.link.poll(t_ns):
            x = core_input(msg)
            if x is not None:
                self.core.handle(x)

    def on_tick(self, out: TickOutput) -> None:
        r, now = self.result, out.t_ns
        if out.failed and not r.failure:
            r.failure = out.failed
        if out.phase != self._phase:
            self._phase = out.phase
            r.phases.append((round(now / NS, 3), out.phase))
            if "(hold:" in out.phase:
                r.holds += 1
            if "(recover: loop" in out.phase:
                r.loop_recoveries += 1
            if out.phase == "navigate" and r.navigate_t_s is None:
                r.navigate_t_s = now / NS
            if out.phase in ("centre", "landing", "stopping", "done") and r.arrive_t_s is None:
                r.arrive_t_s = now / NS
        att = self.core.attitude
        if att is not None and now >= self._next_state_ns:
            self._next_state_ns = now + self._state_ns
            self.link.send(
                STATE, own_state(out.altitude, out.horizontal, att.euler_rad[2], out.phase, 0.0), now
            )
        self.link.take_sent()

    def step(self) -> None:
        truth = self.vehicle.truth
        here = (truth.pos_ned_m[0], truth.pos_ned_m[1])
        r = self.result
        if r.navigate_t_s is not None and r.arrive_t_s is None:
            r.path_m += math.dist(here, self._last_ne)
        self._last_ne = here
        if self.finished:
            self.daemon.step()  # it still tells its peers where it stands
            return
        self.daemon.step()
        v = self.vehicle
        landed = self.mission.phase in ("landing", "done") and truth.on_ground and not v.autopilot.armed
        self.finished = v.crash is not None or bool(r.failure) or landed

    def finish(self) -> VehicleResult:
        r, v, m = self.result, self.vehicle, self.mission
        r.goal_index, r.goal_ne_m = m.goal_index, m.goal_ne_m
        if v.crash is not None:
            r.crash = f"{v.crash.reason} at t={v.crash.t_s:.2f} s"
        t = v.truth
        r.end_ne_m = (round(t.pos_ned_m[0], 3), round(t.pos_ned_m[1], 3))
        r.landed = (
            t.on_ground and not v.autopilot.armed and v.crash is None and m.phase in ("landing", "done")
        )
        if r.goal_ne_m is not None:
            r.goal_miss_m = round(math.dist(r.end_ne_m, r.goal_ne_m), 3)
        self.link.close()
        return r


def fly_swarm_navigation(sc: SwarmNavScenario, variant: str, run: int) -> dict[str, Any]:
    """One run (0-based) of one variant: fly until every vehicle has landed, crashed or failed, or
    max_sim_s; its row of metrics.json."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; known: {', '.join(VARIANTS)}")
    wall0 = time.perf_counter()
    n = sc.vehicles.count
    map_seed, seed = sc.map_seed(run), sc.seed + run
    ep = swarm_episode(sc, map_seed)
    world = run_world(sc, map_seed)
    starts = [(float(s[0]), float(s[1])) for s in ep.starts_ne_m]
    bench = LockstepWorld(
        world,
        [
            VehicleConfig(
                sysid=i + 1,
                start_ned_m=(s[0], s[1], 0.0),
                heading_rad=float(ep.headings_rad[i]),
                sensor_profile=sc.sensor_profile,
                seed=seed * 1000 + i,
            )
            for i, s in enumerate(starts)
        ],
    )
    p = sc.peers
    bus = LockstepBus(LockstepLinkParams(p.latency_s, p.jitter_s, p.loss_probability, ()), seed ^ 0x5EED)
    params = mission_params(sc, ep, variant)
    key = swarm_key(seed)
    vehicles = [_Vehicle(sc, i + 1, bench, world, bus, key, params, starts[i]) for i in range(n)]
    names = [f"uav{i + 1}" for i in range(n)]
    monitor = SeparationMonitor(names, sc.vehicles.separation_m)
    contact = SeparationMonitor(names, sc.vehicles.collision_m)
    while bench.t_s < sc.max_sim_s:
        bench.step()
        for v in vehicles:
            v.step()
        pos = [v.vehicle.truth.pos_ned_m for v in vehicles]
        monitor.step(bench.t_s, pos)
        contact.step(bench.t_s, pos)
        if all(v.finished for v in vehicles):
            break
    results = [v.finish() for v in vehicles]
    return score_run(
        sc, variant, run, map_seed, seed, bench.t_s, time.perf_counter() - wall0, results, monitor, contact
    )


def score_run(
    sc: SwarmNavScenario,
    variant: str,
    run: int,
    map_seed: int,
    seed: int,
    sim_s: float,
    wall_s: float,
    vehicles: Sequence[VehicleResult],
    monitor: SeparationMonitor,
    contact: SeparationMonitor,
) -> dict[str, Any]:
    """A run's row of metrics.json from its vehicles' results and the truth (module docstring)."""
    c = preset(sc.navigation.preset).success_radius_m
    goals = [v.goal_index for v in vehicles]
    distinct = None not in goals and len(set(goals)) == len(goals)
    # Arrived: the mission began its landing within C of its goal (on its fused position, as the
    # navigation scenario judges it) and the vehicle then landed and disarmed; touchdown: the true
    # landing point within C of the goal as well.
    at_goal = sum(v.landed and v.arrive_t_s is not None for v in vehicles)
    touchdown = sum(v.landed and v.goal_miss_m is not None and v.goal_miss_m <= c for v in vehicles)
    obstacle = sum("obstacle" in v.crash for v in vehicles)
    uav = len(contact.summary.conflict_pairs)
    straight = sum(
        max(math.dist(v.start_ne_m, v.goal_ne_m) - c, 1e-6) for v in vehicles if v.goal_ne_m is not None
    )
    arrived = all(v.arrive_t_s is not None for v in vehicles)
    path = sum(v.path_m for v in vehicles)
    p = preset(sc.navigation.preset)
    budget_s = p.max_steps * p.step_s
    navigate_s = [
        v.arrive_t_s - v.navigate_t_s
        for v in vehicles
        if v.arrive_t_s is not None and v.navigate_t_s is not None
    ]
    in_budget = arrived and all(x <= budget_s + 1e-6 for x in navigate_s)
    success = (
        distinct
        and at_goal == len(vehicles)
        and in_budget
        and uav == 0
        and not any(v.crash for v in vehicles)
    )
    sep = monitor.summary
    return {
        "run": run + 1,
        "variant": variant,
        "map_seed": map_seed,
        "seed": seed,
        "vehicles": len(vehicles),
        "team_success": success,
        "distinct_goals": distinct,
        "at_goal": at_goal,
        "in_budget": in_budget,
        "navigate_s_max": round(max(navigate_s), 3) if navigate_s else None,
        "budget_s": budget_s,
        "touchdown_within_c": touchdown,
        "team_touchdown_within_c": success and touchdown == len(vehicles),
        "uav_collisions": uav,
        "uav_collision_pairs": list(contact.summary.conflict_pairs),
        "obstacle_collisions": obstacle,
        "crashes": sum(bool(v.crash) for v in vehicles),
        "failures": sum(bool(v.failure) for v in vehicles),
        "min_separation_m": round(sep.min_distance_m, 3),
        "closest_pair": list(sep.min_pair),
        "conflicts": len(sep.conflict_pairs),
        "path_m": round(path, 2) if arrived else None,
        "straight_m": round(straight, 2),
        "extra_ratio": round((path - straight) / straight, 4) if arrived and straight > 0 else None,
        "holds": sum(v.holds for v in vehicles),
        "loop_recoveries": sum(v.loop_recoveries for v in vehicles),
        "sim_s": round(sim_s, 3),
        "wall_s": round(wall_s, 1),
        "per_vehicle": [
            {
                "sysid": v.sysid,
                "start_ne_m": [round(v.start_ne_m[0], 3), round(v.start_ne_m[1], 3)],
                "goal_index": v.goal_index,
                "goal_ne_m": list(v.goal_ne_m) if v.goal_ne_m is not None else None,
                "end_ne_m": list(v.end_ne_m) if v.end_ne_m is not None else None,
                "goal_miss_m": v.goal_miss_m,
                "landed": v.landed,
                "crash": v.crash,
                "failure": v.failure,
                "navigate_t_s": v.navigate_t_s,
                "arrive_t_s": v.arrive_t_s,
                "path_m": round(v.path_m, 2),
                "holds": v.holds,
                "loop_recoveries": v.loop_recoveries,
                "phases": [[t, ph] for t, ph in v.phases],
            }
            for v in vehicles
        ],
    }


# ----------------------------------------------------------------------------- summary
def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The exact (Clopper-Pearson) two-sided interval of a binomial proportion k of n."""
    if n <= 0:
        return (0.0, 1.0)
    a = 1.0 - level
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return (lo, hi)


def summarize(sc: SwarmNavScenario, rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    aims: dict[str, Any] = {}
    for variant in sc.variants:
        rs = [r for r in rows if r["variant"] == variant]
        k = sum(bool(r["team_success"]) for r in rs)
        lo, hi = clopper_pearson(k, len(rs))
        paths = [r["path_m"] for r in rs if r["team_success"] and r["path_m"] is not None]
        ratios = [r["extra_ratio"] for r in rs if r["team_success"] and r["extra_ratio"] is not None]
        out[variant] = {
            "runs": len(rs),
            "team_success": k,
            "team_success_rate": k / len(rs) if rs else None,
            "team_success_ci95": [round(lo, 4), round(hi, 4)],
            "uav_collisions": sum(r["uav_collisions"] for r in rs),
            "runs_with_uav_collision": sum(r["uav_collisions"] > 0 for r in rs),
            "obstacle_collisions": sum(r["obstacle_collisions"] for r in rs),
            "runs_with_obstacle_collision": sum(r["obstacle_collisions"] > 0 for r in rs),
            "distinct_goals": sum(bool(r["distinct_goals"]) for r in rs),
            "team_touchdown_within_c": sum(bool(r["team_touchdown_within_c"]) for r in rs),
            "min_separation_m": min((r["min_separation_m"] for r in rs), default=None),
            "conflicts": sum(r["conflicts"] for r in rs),
            "path_m_mean_successful": round(float(np.mean(paths)), 2) if paths else None,
            "extra_ratio_mean_successful": round(float(np.mean(ratios)), 4) if ratios else None,
        }
        rate = k / len(rs) if rs else 0.0
        aims[f"{variant}_team_success"] = {
            "value": rate,
            "aim": f">= {TEAM_SUCCESS_AIM}",
            "met": bool(rs) and rate >= TEAM_SUCCESS_AIM,
            "ci95": [round(lo, 4), round(hi, 4)],
        }
        collisions = out[variant]["uav_collisions"] + out[variant]["obstacle_collisions"]
        aims[f"{variant}_collisions"] = {"value": collisions, "aim": "0", "met": collisions == 0}
    both = [v for v in VARIANTS if v in out]
    if len(both) == 2:
        # Path on the runs both variants flew as a team (the same maps): the learned one's over the
        # classical one's.
        pairs = [
            (a["path_m"], b["path_m"])
            for a in rows
            for b in rows
            if a["variant"] == "policy"
            and b["variant"] == "classical"
            and a["run"] == b["run"]
            and a["team_success"]
            and b["team_success"]
        ]
        out["paired_path"] = {
            "runs": len(pairs),
            "policy_m_mean": round(float(np.mean([p for p, _ in pairs])), 2) if pairs else None,
            "classical_m_mean": round(float(np.mean([q for _, q in pairs])), 2) if pairs else None,
        }
    return {"by_variant": out, "aims": aims}


# ----------------------------------------------------------------------------- the scenario
def _fly_run(job: tuple[SwarmNavScenario, str, int]) -> dict[str, Any]:
    sc, variant, run = job
    return fly_swarm_navigation(sc, variant, run)


def run_scenario(
    sc: SwarmNavScenario,
    out_dir: Path | None,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    command: str = "",
    *,
    workers: int = 1,
    ray_address: str | None = None,
) -> dict[str, Any]:
    """Every run of every variant, same maps and seeds side by side; metrics.json (and report.md) in
    out_dir. The runs fan out to `workers` local processes or a Ray cluster (`hil.bench.fanout`)."""
    jobs = [(sc, variant, k) for k in range(sc.runs) for variant in sc.variants]
    rows = fan_out_in_order(
        _fly_run,
        jobs,
        workers=workers,
        ray_address=ray_address,
        on_result=None if on_row is None else lambda _, row: on_row(row),
    )
    m = sc.mission
    metrics = {
        "scenario": sc.name,
        "kind": KIND,
        "command": command,
        "vehicles": sc.vehicles.count,
        "preset": sc.navigation.preset,
        "first_map_seed": sc.navigation.first_map_seed,
        "seed": sc.seed,
        "runs_per_variant": sc.runs,
        "policy": {
            "file": str(m.swarm_policy_path or m.policy_path),
            "kind": "swarm (joint state)" if m.swarm_policy_path else "single-agent, per vehicle",
        },
        "planner": str(m.planner_path),
        "peers": {"loss_probability": sc.peers.loss_probability, "rate_hz": sc.peers.rate_hz},
        "summary": summarize(sc, rows),
        "runs": rows,
    }
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
        (out_dir / "report.md").write_text(report(metrics), encoding="utf-8")
    return metrics


def _f(v: object, spec: str = ".1f") -> str:
    return "-" if v is None else format(v, spec) if isinstance(v, float) else str(v)


def line(row: Mapping[str, Any]) -> str:
    return (
        f"run {row['run']} map {row['map_seed']} {row['variant']:9s}: "
        f"team {'ok' if row['team_success'] else 'FAIL'}, at goal {row['at_goal']}/{row['vehicles']}, "
        f"distinct {row['distinct_goals']}, uav collisions {row['uav_collisions']}, "
        f"obstacle {row['obstacle_collisions']}, closest {row['min_separation_m']:.2f} m, "
        f"path {_f(row['path_m'])} m (straight {row['straight_m']:.1f}), end {row['sim_s']:.1f} s "
        f"({row['wall_s']:.0f} s wall)"
    )


def report(m: Mapping[str, Any]) -> str:
    lines = [
        f"# {m['scenario']}: {m['vehicles']} vehicles, preset {m['preset']}, maps from {m['first_map_seed']}",
        "",
        f"`{m['command']}`" if m["command"] else "",
        "",
        f"Learned policy: {m['policy']['file']} ({m['policy']['kind']}); classical: {m['planner']}.",
        "",
        "| variant | runs | team success | 95 % CI | UAV collisions | obstacle collisions | closest (m) "
        "| path mean (m, team successes) | extra ratio |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for variant, s in m["summary"]["by_variant"].items():
        if variant == "paired_path":
            continue
        lo, hi = s["team_success_ci95"]
        lines.append(
            f"| {variant} | {s['runs']} | {s['team_success']}/{s['runs']} | {lo:.3f}-{hi:.3f} | "
            f"{s['uav_collisions']} | {s['obstacle_collisions']} | {_f(s['min_separation_m'], '.2f')} | "
            f"{_f(s['path_m_mean_successful'])} | {_f(s['extra_ratio_mean_successful'], '.3f')} |"
        )
    lines += ["", "Aims: " + json.dumps(m["summary"]["aims"]), "", "## Runs", ""]
    lines += [f"- {line(r)}" for r in m["runs"]]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    return variant_scenario_main(
        argv,
        prog="python -m hil.bench.swarm_navigation",
        description="N vehicles to N goals through held-out obstacle maps on the JSBSim lockstep bench.",
        default="swarm_navigation",
        load=load_swarm_navigation_scenario,
        run=run_scenario,
        line=line,
        help={
            "count": "N vehicles (the scenario's: 4)",
            "runs": "runs per variant (maps first..first+runs-1)",
            "variants": "comma-separated: policy,classical",
        },
    )


if __name__ == "__main__":
    raise SystemExit(main())
