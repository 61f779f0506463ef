"""One bench run, fully pinned: its seed, start, target and the core's config, and the files that hold them.

`plan_runs` turns a scenario into `RunSpec`s (run i's seed is SeedSequence([scenario seed, i]), its start
drawn from that seed, each variant flown with the same seed; a navigation run's start, goal and world
are its map's, `hil.bench.navigation`). `run_world` and `build_mission` give a run's world and mission.
`run_config_text` is the TOML written as `run.toml` and as the flight log's config message: it holds
everything needed to rebuild the same core (`parse_run_config`, used by replay) and the command that
re-runs this run alone.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, Final

import numpy as np

from edge.core.estimation import AltitudeFilterParams, GeodeticOrigin, HorizontalFilterParams
from edge.core.mission import FixedPointLanding, FixedPointLandingParams
from edge.core.pipeline import CoreConfig
from edge.core.safety import SafetyParams
from edge.policy.navigation_mission import NavigationMission, NavigationMissionParams
from hil.bench.scenario import Scenario, ScenarioError
from hil.bench.vision import VisionSpec
from hil.sim.world import World

RUN_CONFIG_SCHEMA: Final = "hil.bench.run/1"
_MAX_DRAWS: Final = 10_000


@dataclass(frozen=True, slots=True)
class RunSpec:
    """Everything a worker needs to fly one run (picklable: it crosses process and Ray boundaries)."""

    scenario_path: str
    scenario_text: str
    index: int  # 0-based; run ids and --only are 1-based
    variant: str
    seed: int
    start_ned_m: tuple[float, float, float]
    target_ne_m: tuple[float, float]
    mode: str
    out_dir: str
    scenario_seed: int
    port_offset: int = 0
    map_seed: int | None = None  # navigation: the map this run flies (hil.learn.nav.maps)

    @property
    def run_id(self) -> str:
        return f"{self.index + 1:03d}-{self.variant}"


def run_seed(scenario_seed: int, index: int) -> int:
    return int(np.random.SeedSequence([scenario_seed, index]).generate_state(1)[0])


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
        clear = s.obstacle_clearance_m
        # Clear both on the ground and at the climb height, where the vehicle hovers.
        if clear > 0 and any(
            scenario.world.contact((n, e, z), clear) is not None for z in (0.0, -scenario.climb_alt_m)
        ):
            continue
        return (n, e, 0.0), target
    raise ScenarioError(
        f"{scenario.path}: start: no start point in n_m {s.n_m} x e_m {s.e_m} keeps "
        f"min_target_distance_m {s.min_target_distance_m} and obstacle_clearance_m {s.obstacle_clearance_m}"
    )


def plan_runs(
    scenario: Scenario, mode: str, out_dir: Path, only: tuple[int, ...] | None = None
) -> list[RunSpec]:
    """The runs of a scenario in order (run 1 fused, run 1 raw, run 2 fused, ...); `only`: 1-based."""
    if only:
        bad = [i for i in only if not 1 <= i <= scenario.runs]
        if bad:
            raise ScenarioError(f"--only {bad}: the scenario has runs 1..{scenario.runs}")
    specs = []
    for index in range(scenario.runs):
        if only and index + 1 not in only:
            continue
        seed = run_seed(scenario.seed, index)
        map_seed: int | None = None
        if scenario.navigation is not None:
            from hil.bench.navigation import map_start_goal

            map_seed = scenario.navigation.first_map_seed + index
            start, target = map_start_goal(scenario.navigation, map_seed)
        else:
            start, target = draw_start(scenario, seed)
        for variant in scenario.variants:
            specs.append(
                RunSpec(
                    scenario_path=str(scenario.path),
                    scenario_text=scenario.text,
                    index=index,
                    variant=variant,
                    seed=seed,
                    start_ned_m=start,
                    target_ne_m=target,
                    mode=mode,
                    out_dir=str(out_dir / "runs" / f"{index + 1:03d}-{variant}"),
                    scenario_seed=scenario.seed,
                    map_seed=map_seed,
                )
            )
    return specs


def run_world(scenario: Scenario, spec: RunSpec) -> World:
    """The world this run flies in: the scenario's, or (navigation) its map's at the scenario's site."""
    if scenario.navigation is None:
        return scenario.world
    from hil.bench.navigation import map_world

    return map_world(scenario, _map_seed(spec))


def _map_seed(spec: RunSpec) -> int:
    if spec.map_seed is None:
        raise ScenarioError(f"{spec.scenario_path}: run {spec.run_id} of a navigation scenario has no map")
    return spec.map_seed


def navigation_params(scenario: Scenario, spec: RunSpec) -> NavigationMissionParams:
    """The navigation mission of this run: the scenario's, aimed at its map's goal from its heading."""
    nav = scenario.navigation
    if nav is None:
        raise ScenarioError(f"{scenario.path}: kind {scenario.kind!r} has no navigation mission")
    from hil.bench.navigation import map_heading

    return replace(
        nav.mission,
        goal_n_m=spec.target_ne_m[0],
        goal_e_m=spec.target_ne_m[1],
        initial_heading_rad=map_heading(nav, _map_seed(spec)),
    )


def build_mission(scenario: Scenario, spec: RunSpec) -> FixedPointLanding | NavigationMission:
    """The mission the core flies in this run."""
    if scenario.navigation is not None:
        return NavigationMission(navigation_params(scenario, spec))
    return FixedPointLanding(mission_params(scenario, spec))


def mission_table(scenario: Scenario, spec: RunSpec) -> dict[str, Any]:
    """The run's mission as a config [mission] table (kind + parameters; None values left out)."""
    if scenario.navigation is not None:
        values = asdict(navigation_params(scenario, spec))
        values["policy_path"] = str(values["policy_path"])
        return {"kind": "navigation", **{k: v for k, v in values.items() if v is not None}}
    return {"kind": "fixed_point_landing", **asdict(mission_params(scenario, spec))}


def run_vision(scenario: Scenario, spec: RunSpec) -> VisionSpec | None:
    """The downward camera and detector this run flies with: the vision variant's, else None."""
    return scenario.vision if spec.variant == "vision" else None


def mission_params(scenario: Scenario, spec: RunSpec) -> FixedPointLandingParams:
    params = replace(scenario.mission, target_n_m=spec.target_ne_m[0], target_e_m=spec.target_ne_m[1])
    vision = run_vision(scenario, spec)
    if vision is not None:
        params = replace(params, precision_landing=True, camera_offset_body_m=vision.camera_offset_body_m)
    return params


def core_config(scenario: Scenario, spec: RunSpec) -> CoreConfig:
    w = run_world(scenario, spec)
    return CoreConfig(
        origin=GeodeticOrigin(w.origin_lat_deg, w.origin_lon_deg, w.origin_alt_msl_m),
        ground_alt_msl_m=w.origin_alt_msl_m,
        position_source="raw" if spec.variant == "raw" else "fused",
        link_timeout_s=scenario.core.link_timeout_s,
        altitude=scenario.core.altitude,
        horizontal=scenario.core.horizontal,
        safety=scenario.core.safety,
    )


def rerun_command(spec: RunSpec) -> str:
    return (
        f"hil bench run {spec.scenario_path} --seed {spec.scenario_seed} --only {spec.index + 1} "
        f"--mode {spec.mode}"
    )


# ----------------------------------------------------------------------------- TOML
def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)  # shortest text that reads back to the same double
    if isinstance(v, str):
        escaped = v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
        return f'"{escaped}"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {v!r}")


def dump_toml(doc: Mapping[str, Mapping[str, Any]]) -> str:
    """Tables of scalars and arrays (dotted table names allowed) as TOML text."""
    lines: list[str] = []
    for table, values in doc.items():
        lines.append(f"[{table}]")
        lines.extend(f"{k} = {_value(v)}" for k, v in values.items())
        lines.append("")
    return "\n".join(lines)


def run_config_text(scenario: Scenario, spec: RunSpec) -> str:
    cfg = core_config(scenario, spec)
    bench = {
        "schema": RUN_CONFIG_SCHEMA,
        "scenario": scenario.name,
        "scenario_file": spec.scenario_path,
        "scenario_sha256": scenario.sha256,
        "scenario_seed": spec.scenario_seed,
        "run_id": spec.run_id,
        "run_index": spec.index + 1,
        "variant": spec.variant,
        "seed": spec.seed,
        "mode": spec.mode,
        "world": scenario.world_ref,
        "sensor_profile": scenario.sensor_profile,
        "start_ned_m": list(spec.start_ned_m),
        "target_ne_m": list(spec.target_ne_m),
        **({"map_seed": spec.map_seed} if spec.map_seed is not None else {}),
        "tick_hz": scenario.tick_hz,
        "rerun": rerun_command(spec),
    }
    core = {
        "origin_lat_deg": cfg.origin.lat_deg,
        "origin_lon_deg": cfg.origin.lon_deg,
        "origin_alt_msl_m": cfg.origin.alt_msl_m,
        "ground_alt_msl_m": cfg.ground_alt_msl_m,
        "position_source": cfg.position_source,
        "link_timeout_s": cfg.link_timeout_s,
    }
    mission = mission_table(scenario, spec)
    return dump_toml(
        {
            "bench": bench,
            "core": core,
            "core.altitude": asdict(cfg.altitude),
            "core.horizontal": asdict(cfg.horizontal),
            "core.safety": asdict(cfg.safety),
            "mission": mission,
        }
    )


@dataclass(frozen=True, slots=True)
class RunConfig:
    bench: Mapping[str, Any]
    core: CoreConfig
    mission: FixedPointLandingParams | NavigationMissionParams

    def build_mission(self) -> FixedPointLanding | NavigationMission:
        """The mission object the run flew (a navigation run loads and checks its policy file)."""
        if isinstance(self.mission, NavigationMissionParams):
            return NavigationMission(self.mission)
        return FixedPointLanding(self.mission)


def _build(cls: type[Any], data: Mapping[str, Any], where: str, source: str) -> Any:
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ScenarioError(f"{source}: [{where}]: unknown keys {unknown} (a newer or older bench?)")
    try:
        return cls(**data)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{source}: [{where}]: {exc}") from None


def parse_run_config(text: str, source: str) -> RunConfig:
    """The core config and mission a bench run flew with, from its run.toml / flight-log config text."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: run config is not valid TOML: {exc}") from None
    bench = doc.get("bench")
    if not isinstance(bench, dict) or bench.get("schema") != RUN_CONFIG_SCHEMA:
        raise ScenarioError(f"{source}: not a {RUN_CONFIG_SCHEMA} run config (no [bench] schema)")
    try:
        c = doc["core"]
        sub = {k: c.pop(k) for k in ("altitude", "horizontal", "safety")}
        cfg = CoreConfig(
            origin=GeodeticOrigin(c["origin_lat_deg"], c["origin_lon_deg"], c["origin_alt_msl_m"]),
            ground_alt_msl_m=c["ground_alt_msl_m"],
            position_source=c["position_source"],
            link_timeout_s=c["link_timeout_s"],
            altitude=_build(AltitudeFilterParams, sub["altitude"], "core.altitude", source),
            horizontal=_build(HorizontalFilterParams, sub["horizontal"], "core.horizontal", source),
            safety=_build(SafetyParams, sub["safety"], "core.safety", source),
        )
        m = dict(doc["mission"])
        kind = m.pop("kind")
    except KeyError as exc:
        raise ScenarioError(f"{source}: run config lacks {exc}") from None
    if kind == "navigation":
        if "policy_path" in m:
            m["policy_path"] = Path(m["policy_path"])
        return RunConfig(bench, cfg, _build(NavigationMissionParams, m, "mission", source))
    if kind != "fixed_point_landing":
        raise ScenarioError(
            f"{source}: [mission] kind {kind!r}: expected 'fixed_point_landing' or 'navigation'"
        )
    return RunConfig(bench, cfg, _build(FixedPointLandingParams, m, "mission", source))
