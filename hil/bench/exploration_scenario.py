"""The exploration scenarios of `hil bench run` (`hil/scenarios/exploration/*.toml`): files, runs, verdict.

    hil bench run exploration [--runs N] [--seed S] [--only N[,M...]] [--out DIR]

An exploration scenario flies the exploration mission on the JSBSim lockstep bench
(`hil.bench.exploration_lockstep`) once per seed and strategy, every strategy on the same seeds (the
same world, start, sensors' seeds and depth camera noise), and scores each flight against the world's
truth (`hil.bench.exploration`). It has its own schema (below), read with the daemon config's validator:
an unknown key, a value of the wrong type or out of range, a missing world, a box with no free space at
the start, or a pool too small for the box is an error naming the file and the key (exit 2). It is not a
`RunPlan` scenario: lockstep only, one process, no `rerun` from run.toml.

    name = "exploration"
    kind = "exploration"
    world = "warehouse"                  # built-in name or a .toml path (relative to this file)
    sensor_profile = "paper"
    seeds = [1, 2, 3]                    # one run per seed; --runs N / --seed S: seeds S .. S+N-1
    strategies = ["tour", "nearest", "lawnmower"]
    explore_s = 300.0                    # the exploration's time limit (the mission then returns, lands)
    aim_s = 150.0                        # completion_at_aim: C at this time (the paper's 85 % at 150 s)
    start_ne_m = [2.0, 2.0]
    box_min_ned_m = [0.0, 0.0, -6.0]     # optional: the mission box (default the arena to its ceiling)
    box_max_ned_m = [40.0, 40.0, 0.0]
    [mission]                            # ExplorationMissionParams (altitude_m, cruise_speed_mps, ...)
    [mission.plan]                       # PlanParams (clearance_m, unknown_near_occupied_m, ...)
    [map]                                # resolution_m, pool_mb, view_period_s, snapshot_period_s
    [depth]                              # the depth camera: width_px, height_px, hfov_deg, vfov_deg,
                                         # max_m, stride_px, rate_hz
    [[thresholds]]                       # metric (a dotted path into metrics.json), min and/or max, why

Outputs under `--out`: one folder a flight (`<seed>-<strategy>/`: the flight log with the map's
snapshots on `/edge/map/octomap`, the tlog, `map.ot`, `setup.toml`), metrics.json, report.md and the
figures: completion over time (the paper's Fig. 3(a)), free and occupied leaves over time (Fig. 3(b))
and memory against the pool.
"""

from __future__ import annotations

import itertools
import json
import math
import statistics
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Final

import numpy as np

from edge.core.missions.exploration import STRATEGIES, ExplorationMissionParams
from edge.mapping.config import MIB
from edge.mapping.diffs import REFRESH_BYTES_PER_S, refresh_runs
from edge.mapping.occupancy import MapConfig, MapError, MissionBox
from edge.mapping.planner import PlanParams
from edge.mapping.scans import DepthCamera
from edge.service.validation import Validator, between, positive
from hil.bench.exploration import ExplorationResult, ExplorationSetup, _Truth
from hil.bench.exploration_lockstep import (
    LockstepExplorationResult,
    LockstepExplorationSetup,
    fly_lockstep_exploration,
)
from hil.bench.exploration_swarm_lockstep import LockstepSwarmResult, LockstepSwarmSetup, fly_lockstep_swarm
from hil.bench.fanout import check_fan_out, fan_out_in_order
from hil.bench.scenario import ScenarioError, _world
from hil.bench.shipped import ScenarioFiles
from hil.sim.depth import explorable, true_occupancy
from hil.sim.sensors import SENSOR_PROFILES
from hil.sim.world import World

KIND: Final = "exploration"
LEVELS: Final = (0.85, 0.90, 0.95)
TOP_KEYS: Final = (
    "name",
    "kind",
    "description",
    "world",
    "sensor_profile",
    "seeds",
    "strategies",
    "explore_s",
    "aim_s",
    "start_ne_m",
    "box_min_ned_m",
    "box_max_ned_m",
    "land_budget_s",
    "mission",
    "map",
    "depth",
    "swarm",
    "thresholds",
)
_MISSION_SKIP: Final = ("box_min_ne_m", "box_max_ne_m", "strategy", "max_explore_s", "plan")


@dataclass(frozen=True, slots=True)
class MapSpec:
    resolution_m: float = 0.2
    pool_mb: float = 32.0
    view_period_s: float = 1.0
    snapshot_period_s: float = 10.0


@dataclass(frozen=True, slots=True)
class DepthSpec:
    width_px: int = 64
    height_px: int = 48
    hfov_deg: float = 87.0
    vfov_deg: float = 58.0
    max_m: float = 8.0
    stride_px: int = 2
    rate_hz: float = 5.0

    def camera(self) -> DepthCamera:
        return DepthCamera(
            width_px=self.width_px,
            height_px=self.height_px,
            hfov_rad=math.radians(self.hfov_deg),
            vfov_rad=math.radians(self.vfov_deg),
            max_m=self.max_m,
            stride_px=self.stride_px,
        )


@dataclass(frozen=True, slots=True)
class SwarmSpec:
    """`[swarm]`: N vehicles flying the tour together (each seed), beside the single flights."""

    starts_ne_m: tuple[tuple[float, float], ...]
    diff_period_s: float = 1.0
    state_rate_hz: float = 10.0
    latency_s: float = 0.005
    loss_probability: float = 0.0
    min_separation_m: float = 2.0
    refresh_bytes_per_s: float = REFRESH_BYTES_PER_S
    """Each vehicle's map refresh budget on the wire (`edge.mapping.diffs`; 0: none)."""


@dataclass(frozen=True, slots=True)
class Threshold:
    metric: str
    max: float | None = None
    min: float | None = None
    why: str = ""


_RULES: Final = {
    "map": {
        "resolution_m": between(0.05, 2.0),
        "pool_mb": positive,
        "view_period_s": between(0.05, 60.0),
        "snapshot_period_s": between(0.5, 3600.0),
    },
    "swarm": {
        "diff_period_s": between(0.05, 60.0),
        "state_rate_hz": between(0.5, 50.0),
        "latency_s": between(0.0, 5.0),
        "loss_probability": between(0.0, 0.9),
        "min_separation_m": between(0.5, 20.0),
        "refresh_bytes_per_s": between(0.0, 1_000_000.0),
    },
    "depth": {
        "width_px": between(1, 1024),
        "height_px": between(1, 1024),
        "hfov_deg": between(1.0, 179.0),
        "vfov_deg": between(1.0, 179.0),
        "max_m": between(0.1, 100.0),
        "stride_px": between(1, 64),
        "rate_hz": between(0.1, 50.0),
    },
}


@dataclass(frozen=True, slots=True)
class ExplorationScenario:
    name: str
    path: Path
    description: str
    world: World
    sensor_profile: str
    seeds: tuple[int, ...]
    strategies: tuple[str, ...]
    explore_s: float
    aim_s: float
    start_ne_m: tuple[float, float]
    box: MissionBox
    land_budget_s: float
    mission: ExplorationMissionParams
    map: MapSpec
    depth: DepthSpec
    thresholds: tuple[Threshold, ...]
    swarm: SwarmSpec | None = None

    def with_runs(self, runs: int | None, seed: int | None) -> ExplorationScenario:
        """`--runs N` / `--seed S`: seeds S .. S+N-1 (S: the first seed; N: as many as the file has)."""
        if runs is None and seed is None:
            return self
        if runs is not None and runs < 1:
            raise ScenarioError(f"--runs {runs}: expected at least 1")
        n = runs if runs is not None else len(self.seeds)
        first = seed if seed is not None else self.seeds[0]
        if seed is None and n <= len(self.seeds):
            return replace(self, seeds=self.seeds[:n])
        return replace(self, seeds=tuple(range(first, first + n)))

    def swarm_setup(self, seed: int) -> LockstepSwarmSetup:
        sw = self.swarm
        if sw is None:
            raise ValueError("the scenario has no [swarm]")
        single = replace(self.setup("tour", seed), record=False)
        return LockstepSwarmSetup(
            single,
            sw.starts_ne_m,
            diff_period_s=sw.diff_period_s,
            state_rate_hz=sw.state_rate_hz,
            latency_s=sw.latency_s,
            loss_probability=sw.loss_probability,
            min_separation_m=sw.min_separation_m,
            refresh_bytes_per_s=sw.refresh_bytes_per_s,
        )

    def setup(self, strategy: str, seed: int) -> LockstepExplorationSetup:
        base = ExplorationSetup(
            world=self.world,
            box=self.box,
            start_ne_m=self.start_ne_m,
            mission=replace(self.mission, strategy=strategy),
            resolution_m=self.map.resolution_m,
            pool_bytes=int(self.map.pool_mb * MIB),
            camera=self.depth.camera(),
            depth_rate_hz=self.depth.rate_hz,
            view_rate_hz=1.0 / self.map.view_period_s,
            max_s=self.explore_s,
            seed=seed,
        )
        return LockstepExplorationSetup(
            base,
            sensor_profile=self.sensor_profile,
            land_budget_s=self.land_budget_s,
            snapshot_period_s=self.map.snapshot_period_s,
        )


# ----------------------------------------------------------------------------- files
FILES = ScenarioFiles("exploration", KIND)
exploration_scenario_names = FILES.names
exploration_scenario_path = FILES.path


def load_exploration_scenario(ref: str | Path) -> ExplorationScenario:
    return parse_exploration_scenario(*FILES.read(ref))


def parse_exploration_scenario(data: Mapping[str, Any], path: Path) -> ExplorationScenario:
    """Validate an exploration scenario; every problem at once in one ScenarioError."""
    r = Validator(path)
    r.check_keys(data, TOP_KEYS, "")
    name = r.get(data, "name", str, default=path.stem)
    kind = r.get(data, "kind", str)
    if kind is not None and kind != KIND:
        r.error("kind", f"expected {KIND!r}, got {kind!r}")
    description = r.get(data, "description", str, default="")
    world = _world(r, path, r.get(data, "world", str, default="warehouse"))
    profile = r.one_of(data, "sensor_profile", sorted(SENSOR_PROFILES), "sensor profile", default="paper")
    seeds = r.get(data, "seeds", tuple[int, ...], default=(1,))
    if seeds is not None and (not seeds or len(set(seeds)) != len(seeds)):
        r.error("seeds", f"expected one or more distinct seeds, got {list(seeds)}")
    strategies = r.get(data, "strategies", tuple[str, ...], default=STRATEGIES)
    for s in strategies or ():
        if s not in STRATEGIES:
            r.error("strategies", f"unknown strategy {s!r}; known: {', '.join(STRATEGIES)}")
    if strategies is not None and len(set(strategies)) != len(strategies):
        r.error("strategies", f"a strategy twice: {list(strategies)}")
    explore_s = r.get(data, "explore_s", float, default=150.0, rule=between(1.0, 3600.0))
    aim_s = r.get(data, "aim_s", float, default=150.0, rule=between(1.0, 3600.0))
    land_budget_s = r.get(data, "land_budget_s", float, default=90.0, rule=between(10.0, 3600.0))
    start = r.get(data, "start_ne_m", tuple[float, float], default=(2.0, 2.0))
    map_spec = r.overrides(MapSpec, r.table(data, "map"), "map", rules=_RULES["map"])
    depth = r.overrides(DepthSpec, r.table(data, "depth"), "depth", rules=_RULES["depth"])
    box = _box(r, data, world)
    mission = _mission(r, data, box)
    swarm = r.section(SwarmSpec, r.table(data, "swarm"), "swarm", rules=_RULES["swarm"])
    if swarm is not None:
        _check_starts(r, swarm, start)
        try:
            refresh_runs(swarm.refresh_bytes_per_s, swarm.diff_period_s)
        except MapError as exc:
            r.error("swarm.refresh_bytes_per_s", str(exc).removeprefix("refresh_bytes_per_s = "))
    thresholds = tuple(
        _threshold(r, f"thresholds[{i}]", t) for i, t in enumerate(r.tables(data, "thresholds"))
    )
    if not thresholds:
        r.error(
            "thresholds", "an exploration scenario needs at least one [[thresholds]] (else it cannot fail)"
        )
    if not r.errors and world is not None and box is not None and mission is not None and start is not None:
        _check_box(r, world, box, start, mission.altitude_m, map_spec)
    if r.errors or world is None or box is None or mission is None:
        raise ScenarioError("\n".join(r.errors))
    return ExplorationScenario(
        name=name,
        path=path,
        description=description,
        world=world,
        sensor_profile=profile,
        seeds=tuple(seeds),
        strategies=tuple(strategies),
        explore_s=explore_s,
        aim_s=aim_s,
        start_ne_m=(start[0], start[1]),
        box=box,
        land_budget_s=land_budget_s,
        mission=mission,
        map=map_spec,
        depth=depth,
        thresholds=thresholds,
        swarm=swarm,
    )


def _check_starts(r: Validator, swarm: SwarmSpec, start: tuple[float, float] | None) -> None:
    starts = swarm.starts_ne_m
    if len(starts) < 2:
        r.error("swarm.starts_ne_m", f"{len(starts)} starts: a swarm needs 2 or more")
        return
    if start is not None and tuple(starts[0]) != tuple(start):
        r.error("swarm.starts_ne_m", f"the first start {starts[0]} must be start_ne_m {tuple(start)}")
    for i, j in itertools.combinations(range(len(starts)), 2):
        if math.dist(starts[i], starts[j]) < swarm.min_separation_m:
            r.error(
                f"swarm.starts_ne_m[{j}]",
                f"{starts[j]} is {math.dist(starts[i], starts[j]):.2f} m from start {i} {starts[i]}, "
                f"closer than min_separation_m {swarm.min_separation_m}",
            )


def _box(r: Validator, data: Mapping[str, Any], world: World | None) -> MissionBox | None:
    lo = r.get(data, "box_min_ned_m", tuple[float, float, float], default=None)
    hi = r.get(data, "box_max_ned_m", tuple[float, float, float], default=None)
    if (lo is None) != (hi is None):
        r.error("box_min_ned_m" if lo is None else "box_max_ned_m", "give both box corners or neither")
        return None
    if lo is None or hi is None:
        if world is None:
            return None
        a = world.arena
        return MissionBox((a.n_min_m, a.e_min_m, -a.ceiling_m), (a.n_max_m, a.e_max_m, 0.0))
    for i in range(3):
        if not hi[i] > lo[i]:
            r.error(f"box_max_ned_m[{i}]", f"{hi[i]} must be more than box_min_ned_m[{i}] ({lo[i]})")
            return None
    return MissionBox(lo, hi)


def _mission(
    r: Validator, data: Mapping[str, Any], box: MissionBox | None
) -> ExplorationMissionParams | None:
    table = r.table(data, "mission") or {}
    known = [f for f in ExplorationMissionParams.__dataclass_fields__ if f not in _MISSION_SKIP]
    r.check_keys(table, [*known, "plan"], "mission")
    values = r.fill(ExplorationMissionParams, table, "mission", skip=_MISSION_SKIP)
    plan = r.section(
        PlanParams, r.table(table, "plan", "mission"), "mission.plan", errors=(MapError, ValueError)
    )
    if values is None or box is None:
        return None
    if plan is not None:
        values["plan"] = plan
    values["box_min_ne_m"] = (box.min_ned_m[0], box.min_ned_m[1])
    values["box_max_ne_m"] = (box.max_ned_m[0], box.max_ned_m[1])
    built = r.construct(ExplorationMissionParams, values, "mission", errors=(MapError, ValueError))
    return built if isinstance(built, ExplorationMissionParams) else None


def _check_box(
    r: Validator, world: World, box: MissionBox, start: tuple[float, float], altitude_m: float, m: MapSpec
) -> None:
    """The pool must hold the box, the start at the flight height must be free and reach free space."""
    try:
        MapConfig(box=box, resolution_m=m.resolution_m, pool_bytes=int(m.pool_mb * MIB))
    except MapError as exc:
        r.error("map.pool_mb", str(exc))
        return
    lo, hi = np.asarray(box.min_ned_m), np.asarray(box.max_ned_m)
    here = np.array([start[0], start[1], -altitude_m])
    if np.any(here < lo) or np.any(here >= hi):
        r.error(
            "start_ne_m",
            f"the start {start} at {altitude_m} m is outside the box {box.min_ned_m}..{box.max_ned_m}",
        )
        return
    occ = true_occupancy(world, box, m.resolution_m)
    idx = tuple(int(i) for i in np.floor((here - lo) / m.resolution_m))
    if occ[idx]:
        r.error("start_ne_m", f"the start {start} at {altitude_m} m is inside an obstacle")
        return
    reach = explorable(occ, (idx[0], idx[1], idx[2]))
    area_m2 = float(np.sum(reach[:, :, idx[2]] & ~occ[:, :, idx[2]])) * m.resolution_m**2
    if area_m2 < 4.0:
        r.error(
            "box_min_ned_m",
            f"{area_m2:.2f} m^2 of free space reachable from the start at {altitude_m} m inside the box "
            "(less than 2 x 2 m): no free space to explore",
        )


def _threshold(r: Validator, where: str, t: Mapping[str, Any]) -> Threshold:
    spec = r.section(Threshold, t, where)
    if "max" not in t and "min" not in t:
        r.error(where, "needs max, min or both")
    return spec if isinstance(spec, Threshold) else Threshold("")


# ----------------------------------------------------------------------------- running
@dataclass(slots=True)
class ExplorationOutcome:
    out_dir: Path
    metrics: dict[str, Any]

    @property
    def passed(self) -> bool:
        return bool(self.metrics["verdict"] == "pass")


@dataclass(frozen=True, slots=True)
class _Flight:
    """One flight of `run_exploration_scenario`, as a worker flies it (`hil.bench.fanout`): a strategy's
    (files into `folder`), or the swarm's when `strategy` is None. The truth it is scored on is the
    world's (the same for every seed): each flight computes it from the scenario (half a second), as
    pickling it for a worker would be some 34 MB for the warehouse; its C(t) sample of cells is drawn
    with `truth_seed`, the first flown seed's, for every flight as before."""

    scenario: ExplorationScenario
    seed: int
    strategy: str | None
    folder: Path
    truth_seed: int


def _fly(f: _Flight) -> LockstepExplorationResult | LockstepSwarmResult | str:
    """The flight's result, or why it could not be flown (counted and named; the others fly on)."""
    what = f.strategy or "swarm"
    try:
        truth = _Truth(f.scenario.setup(f.scenario.strategies[0], f.truth_seed).base)
        if f.strategy is None:
            return fly_lockstep_swarm(f.scenario.swarm_setup(f.seed), truth)
        return fly_lockstep_exploration(f.scenario.setup(f.strategy, f.seed), f.folder, truth)
    except Exception as exc:  # a run that cannot be flown is counted and named, the rest fly
        return f"seed {f.seed} {what}: {type(exc).__name__}: {exc}"


def run_exploration_scenario(
    scenario: ExplorationScenario,
    out_dir: Path,
    *,
    only: Sequence[int] | None = None,
    command: str = "",
    on_result: Callable[[str], None] | None = None,
    workers: int = 1,
    ray_address: str | None = None,
) -> ExplorationOutcome:
    """Fly every (seed, strategy), score them, write metrics.json, report.md and the figures. The flights
    fan out to `workers` local processes or a Ray cluster (`hil.bench.fanout`, the same results: each
    flight takes its randomness from its seed); `on_result` sees each as it lands, the metrics list them
    in the file's seed and strategy order."""
    check_fan_out(workers, ray_address)
    if out_dir.exists():
        raise ScenarioError(f"--out {out_dir}: exists; give a new directory")
    seeds = scenario.seeds
    if only:
        bad = [i for i in only if not 1 <= i <= len(seeds)]
        if bad:
            raise ScenarioError(f"--only {bad}: the scenario has runs 1..{len(seeds)}")
        seeds = tuple(seeds[i - 1] for i in only)
    out_dir.mkdir(parents=True)
    flights = [
        _Flight(scenario, seed, strategy, out_dir / f"{seed:03d}-{strategy or 'swarm'}", seeds[0])
        for seed in seeds
        for strategy in (*scenario.strategies, *((None,) if scenario.swarm is not None else ()))
    ]

    def landed(i: int, res: LockstepExplorationResult | LockstepSwarmResult | str) -> None:
        if on_result is not None:
            on_result(res if isinstance(res, str) else _line(flights[i].seed, flights[i].strategy, res))

    flown = fan_out_in_order(_fly, flights, workers=workers, ray_address=ray_address, on_result=landed)
    results: dict[str, list[LockstepExplorationResult]] = {s: [] for s in scenario.strategies}
    swarms: list[LockstepSwarmResult] = []
    errors: list[str] = []
    for f, res in zip(flights, flown, strict=True):
        if isinstance(res, str):
            errors.append(res)
        elif isinstance(res, LockstepSwarmResult):
            swarms.append(res)
        elif f.strategy is not None:
            results[f.strategy].append(res)
    metrics = exploration_bench_metrics(scenario, results, errors, command, swarms)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    (out_dir / "report.md").write_text(report(scenario, metrics) + "\n", encoding="utf-8")
    plot(results, out_dir, scenario.map.pool_mb * MIB, swarms)
    return ExplorationOutcome(out_dir, metrics)


def _line(seed: int, strategy: str | None, r: LockstepExplorationResult | LockstepSwarmResult) -> str:
    if isinstance(r, LockstepSwarmResult):
        t85 = r.time_to(0.85)
        return (
            f"seed {seed} swarm of {r.vehicles}: C {r.completion[-1] if r.completion else 0:.3f} "
            f"at {r.end_s:.0f} s, t85 {'-' if t85 is None else f'{t85:.0f} s'}, "
            f"{'ok' if r.ok else 'NOT ok'}, closest {r.min_separation_m:.2f} m, "
            f"{r.wall_s:.0f} s wall"
        )
    s = r.scores
    t85 = s.time_to(0.85)
    return (
        f"seed {seed} {strategy}: C {s.completion[-1] if s.completion else 0:.3f} at {s.end_s:.0f} s, "
        f"t85 {'-' if t85 is None else f'{t85:.0f} s'}, {'ok' if r.ok else 'NOT ok'} "
        f"({r.crash or r.mission_failure or r.mission_phase}), {r.wall_s:.0f} s wall"
    )


def completion_at(s: ExplorationResult, t_s: float) -> float:
    """C at `t_s`: the last sample at or before it (the end's when the exploration ended sooner)."""
    return _at(s.t_s, s.completion, t_s)


def _row(r: LockstepExplorationResult, aim_s: float) -> dict[str, Any]:
    s = r.scores
    row = {k: v for k, v in asdict(s).items() if k != "counters"}
    row["counters"] = asdict(s.counters)
    row["time_to"] = {f"{lvl:.2f}": s.time_to(lvl) for lvl in LEVELS}
    row["completion_at_end"] = s.completion[-1] if s.completion else 0.0
    row["completion_at_aim"] = completion_at(s, aim_s)
    row["map_cpu_fraction"] = s.map_cpu_s / max(r.sim_s, 1e-9)
    row["memory_max_bytes"] = max(s.memory_bytes, default=0)
    row["bench"] = {
        "ok": r.ok,
        "explore_start_s": r.explore_start_s,
        "sim_s": r.sim_s,
        "wall_s": r.wall_s,
        "mission_phase": r.mission_phase,
        "mission_failure": r.mission_failure,
        "landed": r.landed,
        "crash": r.crash,
        "depth_frames_rendered": r.depth_frames,
        "snapshots_logged": r.snapshots_logged,
        "feed": r.feed,
    }
    return row


def _mean(xs: Sequence[float | None]) -> float | None:
    vals = [x for x in xs if x is not None]
    return statistics.fmean(vals) if vals and len(vals) == len(xs) else None


def _max(xs: Sequence[float | None]) -> float | None:
    return None if not xs or any(x is None for x in xs) else max(x for x in xs if x is not None)


def exploration_bench_metrics(
    scenario: ExplorationScenario,
    results: Mapping[str, Sequence[LockstepExplorationResult]],
    errors: Sequence[str],
    command: str,
    swarms: Sequence[LockstepSwarmResult] = (),
) -> dict[str, Any]:
    out: dict[str, Any] = {
        "scenario": scenario.name,
        "kind": KIND,
        "command": command,
        "world": scenario.world.name,
        "explore_s": scenario.explore_s,
        "aim_s": scenario.aim_s,
        "seeds": list(scenario.seeds),
        "definition": (
            "C(t) = |known AND explorable| / |explorable| at the map resolution; explorable = free cells "
            "6-connected to the start (at the flight height) inside the mission box, plus the occupied "
            "cells next to them; t from the mission's entry into its explore phase"
        ),
        "strategies": {s: [_row(r, scenario.aim_s) for r in runs] for s, runs in results.items()},
        "summary": {},
        "paired": {},
        "errors": list(errors),
    }
    total = sum(len(v) for v in results.values()) + len(swarms) + len(errors)
    ok = sum(r.ok for v in results.values() for r in v) + sum(s.ok for s in swarms)
    out["runs"] = {"total": total, "ok": ok, "failed": total - ok - len(errors), "errors": len(errors)}
    for s, runs in results.items():
        sc = [r.scores for r in runs]
        out["summary"][s] = {
            "runs": len(runs),
            "ok": sum(r.ok for r in runs),
            "completion_at_end_mean": _mean([x.completion[-1] if x.completion else 0.0 for x in sc]),
            "completion_at_end_min": min(
                (x.completion[-1] if x.completion else 0.0 for x in sc), default=None
            ),
            "completion_at_aim_mean": _mean([completion_at(x, scenario.aim_s) for x in sc]),
            "completion_at_aim_min": min((completion_at(x, scenario.aim_s) for x in sc), default=None),
            **{f"t{round(100 * lvl)}_s": [x.time_to(lvl) for x in sc] for lvl in LEVELS},
            "t85_mean_s": _mean([x.time_to(0.85) for x in sc]),
            "t85_max_s": _max([x.time_to(0.85) for x in sc]),
            "collisions": sum(x.collisions for x in sc),
            "free_but_occupied_max": max((x.free_but_occupied for x in sc), default=None),
            "occupied_but_free_max": max((x.occupied_but_free for x in sc), default=None),
            "memory_max_bytes": max((max(x.memory_bytes, default=0) for x in sc), default=0),
            "pool_bytes": int(scenario.map.pool_mb * MIB),
            "pool_full_runs": sum(x.pool_full for x in sc),
            "map_cpu_fraction_max": max(
                (x.map_cpu_s / max(r.sim_s, 1e-9) for x, r in zip(sc, runs, strict=True)), default=None
            ),
        }
    if "tour" in results:
        tours = {r.scores.seed: r.scores for r in results["tour"]}
        for other, runs in results.items():
            if other == "tour":
                continue
            ratios: list[float | None] = []
            for r in runs:
                a = tours.get(r.scores.seed)
                ta = a.time_to(0.85) if a is not None else None
                tb = r.scores.time_to(0.85)
                ratios.append(None if ta is None or tb is None else ta / tb)
            out["paired"][f"tour_over_{other}_t85"] = ratios
            out["paired"][f"tour_over_{other}_t85_max"] = _max(ratios)
    if scenario.swarm is not None:
        out["swarm"] = _swarm_metrics(scenario, swarms, results.get("tour", ()))
    out["thresholds"] = [_judge(t, out) for t in scenario.thresholds]
    passed = all(t["passed"] for t in out["thresholds"]) and not errors
    out["verdict"] = "pass" if passed else "fail"
    return out


def _swarm_metrics(
    scenario: ExplorationScenario,
    swarms: Sequence[LockstepSwarmResult],
    singles: Sequence[LockstepExplorationResult],
) -> dict[str, Any]:
    """The swarm's flights and their times to 85 % over one vehicle's tour on the same seed."""
    one = {r.scores.seed: r.scores.time_to(0.85) for r in singles}
    rows: list[dict[str, Any]] = []
    ratios: list[float | None] = []
    for sw in swarms:
        t85 = sw.time_to(0.85)
        single = one.get(sw.seed)
        ratio = None if t85 is None or single is None else t85 / single
        ratios.append(ratio)
        end = max(sw.end_s, 1e-9)
        rows.append(
            {
                "seed": sw.seed,
                "vehicles": sw.vehicles,
                "ok": sw.ok,
                "t_s": sw.t_s,
                "completion": sw.completion,
                "completion_at_end": sw.completion[-1] if sw.completion else 0.0,
                "completion_at_aim": _at(sw.t_s, sw.completion, scenario.aim_s),
                "time_to": {f"{lvl:.2f}": sw.time_to(lvl) for lvl in LEVELS},
                "over_single_t85": ratio,
                "end_s": sw.end_s,
                "sim_s": sw.sim_s,
                "wall_s": sw.wall_s,
                "min_separation_m": sw.min_separation_m,
                "near_misses": sw.near_misses,
                "collisions": sw.collisions,
                "diff_bytes_per_s": [v.diff_bytes / end for v in sw.per_vehicle],
                "per_vehicle": [asdict(v) for v in sw.per_vehicle],
            }
        )
    return {
        "vehicles": len(scenario.swarm.starts_ne_m) if scenario.swarm is not None else 0,
        "runs": rows,
        "t85_s": [r["time_to"]["0.85"] for r in rows],
        "over_single_t85": ratios,
        "over_single_t85_max": _max(ratios),
        "completion_at_aim_min": min((r["completion_at_aim"] for r in rows), default=None),
        "collisions": sum(r["collisions"] for r in rows),
        "near_misses": sum(r["near_misses"] for r in rows),
        "min_separation_m": min((r["min_separation_m"] for r in rows), default=None),
        "diff_bytes_per_s_max": max((max(r["diff_bytes_per_s"]) for r in rows), default=None),
        "ok": sum(r["ok"] for r in rows),
    }


def _at(ts: Sequence[float], cs: Sequence[float], t_s: float) -> float:
    c = 0.0
    for t, v in zip(ts, cs, strict=True):
        if t > t_s + 1e-6:
            break
        c = v
    return c


def lookup(metrics: Mapping[str, Any], dotted: str) -> Any:
    node: Any = metrics
    for part in dotted.split("."):
        if isinstance(node, Mapping) and part in node:
            node = node[part]
        else:
            raise KeyError(dotted)
    return node


def _judge(t: Threshold, metrics: Mapping[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"metric": t.metric, "max": t.max, "min": t.min, "why": t.why, "note": ""}
    try:
        value = lookup(metrics, t.metric)
    except KeyError:
        row.update(value=None, passed=False, note="no such metric")
        return row
    if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
        row.update(value=value, passed=False, note="not reached" if value is None else "not a number")
        return row
    passed = (t.max is None or value <= t.max) and (t.min is None or value >= t.min)
    row.update(value=value, passed=passed)
    return row


def _fmt(v: object, spec: str = ".1f") -> str:
    return "-" if v is None else format(v, spec)


def report(scenario: ExplorationScenario, m: Mapping[str, Any]) -> str:
    lines = [
        f"# {scenario.name}: {m['verdict'].upper()} ({m['runs']['ok']}/{m['runs']['total']} flights ok)",
        "",
        f"`{m['command']}`" if m["command"] else "",
        "",
        f"World {scenario.world.name}, exploring {scenario.explore_s:g} s at "
        f"{scenario.mission.altitude_m:g} m and {scenario.mission.cruise_speed_mps:g} m/s, seeds "
        f"{', '.join(map(str, m['seeds']))}. JSBSim lockstep bench: the edge core with its map pipeline and "
        "the exploration mission against the virtual autopilot (take-off, exploration, return, landing); "
        "rangers and downward range from the bench's sensors, the depth camera rendered at the true pose.",
        "",
        m["definition"] + ".",
        "",
        f"| strategy | seed | C at {scenario.aim_s:g} s | C at end | t 85 % (s) | t 90 % | t 95 % | "
        "path (m) | crash | end | landed | "
        "free-but-occupied | occupied-but-free | map CPU | memory max (MB) / pool | wall (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for strategy, rows in m["strategies"].items():
        for r in rows:
            t = r["time_to"]
            bench = r["bench"]
            lines.append(
                f"| {strategy} | {r['seed']} | {r['completion_at_aim']:.3f} | "
                f"{r['completion_at_end']:.3f} | {_fmt(t['0.85'])} | "
                f"{_fmt(t['0.90'])} | {_fmt(t['0.95'])} | {r['path_m']:.0f} | {bench['crash'] or '-'} | "
                f"{r['end_reason']} | {bench['landed']} | {100 * r['free_but_occupied']:.2f} % | "
                f"{100 * r['occupied_but_free']:.2f} % | {100 * r['map_cpu_fraction']:.1f} % | "
                f"{r['memory_max_bytes'] / 1e6:.1f} / {r['pool_bytes'] / 1e6:.0f} | {bench['wall_s']:.0f} |"
            )
    lines.append("")
    for key, value in m["paired"].items():
        if isinstance(value, list):
            lines.append(f"- {key} (same seeds): " + ", ".join(_fmt(x, ".2f") for x in value))
    sw = m.get("swarm")
    if sw is not None:
        lines += [
            "",
            f"## {sw['vehicles']} vehicles (tour; map diffs and states on the lockstep peer link; "
            "separation on)",
            "",
            "| seed | C at aim | C at end | t 85 % (s) | over one vehicle | closest (m) | near misses | "
            "crashes | diff B/s a vehicle | ok |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in sw["runs"]:
            lines.append(
                f"| {r['seed']} | {r['completion_at_aim']:.3f} | {r['completion_at_end']:.3f} | "
                f"{_fmt(r['time_to']['0.85'])} | {_fmt(r['over_single_t85'], '.2f')} | "
                f"{r['min_separation_m']:.2f} | {r['near_misses']} | {r['collisions']} | "
                f"{', '.join(f'{b:.0f}' for b in r['diff_bytes_per_s'])} | {r['ok']} |"
            )
    lines.append("")
    lines.append("## Thresholds")
    lines.append("")
    for t in m["thresholds"]:
        limit = " ".join(
            x
            for x in (
                f"<= {t['max']}" if t["max"] is not None else "",
                f">= {t['min']}" if t["min"] is not None else "",
            )
            if x
        )
        mark = "ok" if t["passed"] else "FAIL"
        value = _fmt(t["value"], ".3f") if isinstance(t["value"], int | float) else str(t["value"])
        lines.append(f"- {mark} `{t['metric']}` = {value} ({limit}) {t['note']} {t['why']}".rstrip())
    for e in m["errors"]:
        lines.append(f"- error: {e}")
    return "\n".join(lines)


def plot(
    results: Mapping[str, Sequence[LockstepExplorationResult]],
    out: Path,
    pool_bytes: float,
    swarms: Sequence[LockstepSwarmResult] = (),
) -> None:
    """completion.png (Fig. 3(a)), leaves.png (Fig. 3(b)) and memory.png, from the same flights."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"tour": "C0", "nearest": "C1", "lawnmower": "C2"}
    fig, ax = plt.subplots(figsize=(6, 4))
    for strategy, runs in results.items():
        for k, r in enumerate(runs):
            s = r.scores
            ax.plot(
                s.t_s,
                [100 * c for c in s.completion],
                color=colours.get(strategy, "C3"),
                label=strategy if k == 0 else None,
            )
    for k, sw in enumerate(swarms):
        ax.plot(
            sw.t_s,
            [100 * c for c in sw.completion],
            color="C4",
            label=f"{sw.vehicles} vehicles (tour)" if k == 0 else None,
        )
    ax.axhline(85, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("time since take-off to the exploration height (s)")
    ax.set_ylabel("exploration completion (%)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "completion.png", dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    for strategy, runs in results.items():
        if not runs:
            continue
        s = runs[0].scores
        c = colours.get(strategy, "C3")
        ax.plot(s.t_s, s.free_leaves, color=c, label=f"{strategy} free")
        ax.plot(s.t_s, s.occupied_leaves, color=c, ls="--", label=f"{strategy} occupied")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("octree leaves (first seed)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "leaves.png", dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    for strategy, runs in results.items():
        for k, r in enumerate(runs):
            s = r.scores
            ax.plot(
                s.t_s,
                [100 * b / pool_bytes for b in s.memory_bytes],
                color=colours.get(strategy, "C3"),
                label=strategy if k == 0 else None,
            )
    ax.axhline(100, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("memory pool utilisation (%)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "memory.png", dpi=120)
    plt.close(fig)
