"""Scenario files (`hil/scenarios/*.toml`): one of the paper's experiments or a fault, parsed and validated.

A scenario says what world and sensors to fly in, how many runs from which random starts, which position
sources to compare, what the core's parameters are, which faults to inject, what each run must show and
which aggregate thresholds decide the verdict. Every key is listed in `SCENARIO_KEYS` and the dataclasses
below; an unknown key, a value of the wrong type or a missing world file raises `ScenarioError` naming the
file and the key path, with "did you mean ...?" for a misspelt name. All problems are reported at once.
It is read through edge.service.validation, the daemon config's validator (the same type and value
rules for the core's dataclasses, the same messages).
"""

from __future__ import annotations

import hashlib
import importlib.resources
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Final

from edge.core.estimation import AltitudeFilterParams, HorizontalFilterParams
from edge.core.estimation.peers import PeerTrackerParams
from edge.core.mission import FixedPointLandingParams
from edge.core.safety import SafetyParams
from edge.perception.detector import read_verified
from edge.perception.types import ModelFileError
from edge.policy.errors import PolicyHashError, PolicyLoadError
from edge.policy.navigation_mission import NavigationMissionParams
from edge.service.config import FIELD_RULES
from edge.service.validation import (
    Rule,
    Validator,
    between,
    did_you_mean,
    field_default,
    non_negative,
    positive,
)
from hil.bench.ranging import UwbSpec, parse_uwb
from hil.bench.vision import VisionSpec
from hil.errors import ConfigError, WorldError
from hil.sim.sensors import SENSOR_PROFILES
from hil.sim.world import World, builtin_world, builtin_world_names, load_world

KINDS: Final = ("landing", "localization", "fault", "navigation", "swarm")
VARIANTS: Final = ("fused", "raw", "vision")
MODES: Final = ("lockstep", "process")
HEADINGS: Final = ("map", "goal")
LAYOUTS: Final = ("line", "circle", "grid", "explicit")
TARGETS: Final = ("mission", "start", "through_centre", "explicit")
MAX_VEHICLES: Final = 16
FIRMWARES: Final = ("ardupilot", "px4")
# NavigationMissionParams fields each run's map sets; a navigation scenario's [mission] may not.
_PER_MAP: Final = ("goal_n_m", "goal_e_m", "initial_heading_rad")


class ScenarioError(ConfigError):
    """A scenario file is wrong; the message has one line per problem, each naming the file and key."""


# ----------------------------------------------------------------------------- the scenario
@dataclass(frozen=True, slots=True)
class StartSpec:
    """Where each run's vehicle starts: uniform in [n_m] x [e_m], on the ground, resampled while closer
    than `min_target_distance_m` to the mission target or within `obstacle_clearance_m` of an obstacle."""

    n_m: tuple[float, float] = (0.0, 16.0)
    e_m: tuple[float, float] = (0.0, 16.0)
    min_target_distance_m: float = 0.0
    obstacle_clearance_m: float = 3.0


@dataclass(frozen=True, slots=True)
class FaultSpec:
    """One injected fault: what, when (a truth-based trigger plus a delay) and for how long.

    Triggers are evaluated on the simulator's truth, so they fire at the same point of the flight in
    lockstep and in process mode: "airborne" (1 m up), "moving" (airborne and faster than 0.5 m/s
    horizontally), "at_target" (within 0.3 m of the target at the climb height), "descending" (after
    "at_target", sinking faster than 0.2 m/s), "time" (at `after_s` of sim time).
    """

    kind: str
    trigger: str = "at_target"
    after_s: float = 0.0
    duration_s: float = 0.0  # 0: until the end of the run (edge_kill has no duration)
    probability: float = 0.0  # packet_loss, sonar_dropouts
    latency_s: float = 0.0  # latency (each way)
    offset_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # gps_glitch
    value_m: float = 0.0  # sonar_stuck
    vehicle: int = 1  # the sysid of the vehicle it happens to (its truth triggers it)


@dataclass(frozen=True, slots=True)
class ExpectSpec:
    """One check every run of the scenario must pass (`hil.bench.checks.CHECKS` names them)."""

    check: str
    params: tuple[tuple[str, float | str], ...]  # (name, value) pairs: immutable, as the run plan is
    why: str = ""
    firmware: str = ""  # "": on every personality; "ardupilot" or "px4": only when the run flies that one

    @property
    def params_dict(self) -> dict[str, float | str]:
        return dict(self.params)


@dataclass(frozen=True, slots=True)
class ThresholdSpec:
    """An aggregate metric (a dotted path into metrics.json) that must be <= max and/or >= min."""

    metric: str
    max: float | None = None
    min: float | None = None
    why: str = ""


@dataclass(frozen=True, slots=True)
class CoreOverrides:
    """The core's parameters for this scenario: the edge defaults with the file's overrides applied."""

    link_timeout_s: float = 3.0
    altitude: AltitudeFilterParams = field(default_factory=AltitudeFilterParams)
    horizontal: HorizontalFilterParams = field(default_factory=HorizontalFilterParams)
    safety: SafetyParams = field(default_factory=SafetyParams)
    peers: PeerTrackerParams = field(default_factory=PeerTrackerParams)  # a run of several vehicles


@dataclass(frozen=True, slots=True)
class VehiclesSpec:
    """How many vehicles each run flies, where they start and where their missions go ([vehicles]).

    The layout is centred on the run's start point, drawn from [start] as a single vehicle's is (every
    vehicle keeps the [start] clearances): "line" along east, `spacing_m` apart; "circle" of `radius_m`
    (0: the radius that puts neighbours `spacing_m` apart), vehicle 1 due north, then clockwise; "grid"
    of ceil(sqrt(count)) columns, `spacing_m` apart; "explicit": the absolute `starts_ne_m`, no draw.
    Targets: "mission" (the [mission] target shifted by the vehicle's place in the layout), "start"
    (hover and land where it took off; `target_at_start = true` says the same), "through_centre" (its start
    mirrored through the layout's centre: the vehicles swap places), "explicit" (`targets_ne_m`).
    Sysids are 1..count, vehicle i's folder `uav<i>`. Starts closer than `min_start_separation_m` are
    refused; `separation_m` is the distance below which a pair counts as a conflict in the metrics.
    Lockstep gives each vehicle's companion its own clock: an offset drawn in [0, clock_offset_max_s]
    and a drift in +-clock_drift_max_ppm (per run and vehicle, from the run's seed); its core, flight log
    and peer link run on it, so the peer link's clock estimate is exercised (process mode: the machine's
    own clock for every daemon).
    """

    count: int = 1
    layout: str = "line"
    spacing_m: float = 3.0
    radius_m: float = 0.0
    starts_ne_m: tuple[tuple[float, float], ...] = ()
    targets: str = "mission"
    targets_ne_m: tuple[tuple[float, float], ...] = ()
    min_start_separation_m: float = 1.0
    separation_m: float = 2.0
    clock_offset_max_s: float = 0.0
    clock_drift_max_ppm: float = 0.0

    def offsets_ne_m(self) -> tuple[tuple[float, float], ...]:
        """Each vehicle's start relative to the layout centre (explicit: the absolute starts)."""
        n = self.count
        if self.layout == "explicit":
            return self.starts_ne_m
        if n == 1:
            return ((0.0, 0.0),)
        if self.layout == "line":
            return tuple((0.0, (i - (n - 1) / 2) * self.spacing_m) for i in range(n))
        if self.layout == "circle":
            r = self.circle_radius_m
            return tuple(
                (r * math.cos(2 * math.pi * i / n), r * math.sin(2 * math.pi * i / n)) for i in range(n)
            )
        cols = math.ceil(math.sqrt(n))
        rows = math.ceil(n / cols)
        return tuple(
            ((i // cols - (rows - 1) / 2) * self.spacing_m, (i % cols - (cols - 1) / 2) * self.spacing_m)
            for i in range(n)
        )

    @property
    def circle_radius_m(self) -> float:
        if self.radius_m > 0 or self.count < 2:
            return self.radius_m
        return self.spacing_m / (2 * math.sin(math.pi / self.count))


@dataclass(frozen=True, slots=True)
class PeerPartition:
    """The listed vehicles (sysids) hear none of the others, nor they them, from start_s for duration_s."""

    start_s: float
    duration_s: float
    vehicles: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class PeerLinkSpec:
    """The peer link between the vehicles' cores ([peers]): each vehicle broadcasts its own state at
    `rate_hz`; in lockstep the link's twin (`edge.swarm.lockstep`) delays each message by `latency_s` plus
    up to `jitter_s`, loses it with `loss_probability` (per receiver) and applies the partitions; in
    process mode the daemons talk over zenoh on loopback and only `rate_hz` applies."""

    rate_hz: float = 10.0
    latency_s: float = 0.005
    jitter_s: float = 0.0
    loss_probability: float = 0.0
    partitions: tuple[PeerPartition, ...] = ()


@dataclass(frozen=True, slots=True)
class NavigationSpec:
    """Kind "navigation": which maps the runs fly and with which mission (`hil.bench.navigation`).

    Run i (0-based) flies map `first_map_seed + i` of `preset` (hil.learn.nav.maps; 1e9 + i are the
    held-out evaluation maps). `mission` is the scenario's [mission] table as NavigationMissionParams,
    its goal and initial heading filled in per run from the map; its policy file was loaded and checked
    against its sha256 and the preset's observation scales when the scenario was read.
    """

    mission: NavigationMissionParams
    preset: str = "quad"
    first_map_seed: int = 1_000_000_000
    obstacle_height_m: float = 10.0
    heading: str = "map"
    """"map": start from the map's initial heading, like the kinematic episode; "goal": face the goal."""


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    kind: str
    path: Path
    text: str
    world_ref: str
    world: World
    description: str = ""
    sensor_profile: str = "paper"
    firmware: str = "ardupilot"
    runs: int = 1
    seed: int = 0
    variants: tuple[str, ...] = ("fused",)
    max_sim_s: float = 150.0
    tick_hz: float = 50.0
    speedup: float = 1.0
    record_every_s: float = 0.1
    sample_every_s: float = 1.0
    target_at_start: bool = False
    start: StartSpec = field(default_factory=StartSpec)
    mission: FixedPointLandingParams = field(default_factory=FixedPointLandingParams)
    core: CoreOverrides = field(default_factory=CoreOverrides)
    faults: tuple[FaultSpec, ...] = ()
    expect: tuple[ExpectSpec, ...] = ()
    thresholds: tuple[ThresholdSpec, ...] = ()
    navigation: NavigationSpec | None = None
    vision: VisionSpec | None = None
    vehicles: VehiclesSpec = field(default_factory=VehiclesSpec)
    peers: PeerLinkSpec = field(default_factory=PeerLinkSpec)
    uwb: UwbSpec | None = None  # UWB ranging between the vehicles (hil.bench.ranging)

    @property
    def climb_alt_m(self) -> float:
        """The height the mission flies at (fault triggers, start clearances)."""
        return self.navigation.mission.altitude_m if self.navigation else self.mission.climb_alt_m

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    def with_runs(self, runs: int | None, seed: int | None) -> Scenario:
        """The same scenario with --runs / --seed from the command line."""
        if runs is not None and runs < 1:
            raise ScenarioError(f"--runs {runs}: must be at least 1")
        return replace(
            self, runs=self.runs if runs is None else runs, seed=self.seed if seed is None else seed
        )

    def with_firmware(self, firmware: str | None) -> Scenario:
        """The same scenario flown on another personality (--firmware)."""
        if firmware is None:
            return self
        if firmware not in FIRMWARES:
            raise ScenarioError(
                f"--firmware {firmware!r}: unknown firmware{did_you_mean(firmware, FIRMWARES)}; "
                "known: ardupilot, px4"
            )
        return replace(self, firmware=firmware)


# Every top-level key of a scenario file and what it holds (the README lists these).
SCENARIO_KEYS: Final[Mapping[str, str]] = {
    "name": "string; defaults to the file's stem",
    "description": "string: what the scenario shows and what must happen",
    "kind": "landing | localization | fault | navigation",
    "world": "built-in world name, or a world .toml path relative to the scenario file (navigation: the "
    "site, its origin and wind; the obstacles are each run's map)",
    "sensor_profile": "ideal | paper",
    "firmware": "ardupilot | px4: the virtual autopilot's personality (hil bench run --firmware overrides)",
    "runs": "integer >= 1 (--runs overrides)",
    "seed": "integer (--seed overrides); run i's seed is SeedSequence([seed, i])",
    "variants": "array of fused | raw | vision: each run is flown once per variant with the same seed "
    "(vision: fused with precision landing on the pad a downward camera sees; needs [vision])",
    "max_sim_s": "sim seconds after which a run that has not ended is stopped",
    "tick_hz": "core tick rate",
    "speedup": "process mode: sim time per wall time of the virtual autopilot",
    "record_every_s": "truth and estimate samples in the run trace",
    "sample_every_s": "localization: estimate-minus-truth samples during the hover",
    "target_at_start": "true: the mission's target is the run's start point (hover where it took off)",
    "start": "table: StartSpec (not for navigation: each map has its start)",
    "mission": "table: FixedPointLandingParams overrides; navigation: NavigationMissionParams (policy_path "
    "relative to the scenario file, policy_sha256, altitude_m, ...; not the goal or heading)",
    "navigation": "table (kind navigation): preset, first_map_seed, obstacle_height_m, heading",
    "vision": "table: VisionSpec (model_path relative to the scenario file, model_sha256, rate_hz, "
    "latency_s, hfov_deg, width_px, height_px, conf_threshold, iou_threshold; mount = down | peer_ring: "
    "peer_ring, for a swarm, four level cameras whose uav detections feed the peer tracks in every variant)",
    "core": "table: link_timeout_s, [core.altitude], [core.horizontal], [core.safety] (the separation "
    "filter's min_separation_m, separation_*), [core.peers] (the peer tracker) overrides",
    "faults": "array of tables: FaultSpec",
    "expect": "array of tables: check = NAME, its parameters, why, and firmware = ardupilot | px4 for a "
    "check of one personality only (a mode is named as ArduPilot names it; a PX4 run checks its own name)",
    "thresholds": "array of tables: metric, max and/or min, why",
    "vehicles": f"integer 1..{MAX_VEHICLES}, or table: VehiclesSpec (count, layout = line | circle | grid | "
    "explicit, spacing_m, radius_m, starts_ne_m, targets = mission | start | through_centre | explicit, "
    "targets_ne_m, min_start_separation_m, separation_m)",
    "peers": "table: PeerLinkSpec (rate_hz, latency_s, jitter_s, loss_probability, [[peers.partitions]] "
    "start_s, duration_s, vehicles): the peer link between the vehicles' cores",
    "uwb": "table: UWB two-way ranging between the vehicles (hil.sim.uwb.UwbParams: slot_s, latency_s, "
    "sigma_m, bias_sigma_m, nlos_min_m, nlos_max_m, dropout_probability, max_range_m, resolution_m; "
    "compare_trackers): each core fed its ranges (lockstep; hil.bench.ranging)",
}


# ----------------------------------------------------------------------------- reading
# A core parameter's own validator (its __post_init__) raises one of these; named at its table.
_PARAM_ERRORS: Final = (ValueError, ConfigError)


def _low_high(v: tuple[float, float]) -> str | None:
    return None if v[0] <= v[1] else "[low, high] with low <= high"


def _at_least_one(v: int) -> str | None:
    return None if v >= 1 else "at least 1"


def _at_most(limit: float, unit: str) -> Rule:
    """>= 0 and <= limit ("at most 1000 ppm (a crystal is within 100)")."""

    def check(v: float) -> str | None:
        return non_negative(v) or (None if v <= limit else f"at most {limit:g} {unit}")

    return check


_START_RULES: Final[Mapping[str, Rule]] = {
    "n_m": _low_high,
    "e_m": _low_high,
    "min_target_distance_m": non_negative,
    "obstacle_clearance_m": non_negative,
}
_VEHICLES_RULES: Final[Mapping[str, Rule]] = {
    "spacing_m": positive,
    "radius_m": non_negative,
    "min_start_separation_m": positive,
    "separation_m": positive,
    "clock_offset_max_s": _at_most(86400, "s (a day)"),
    "clock_drift_max_ppm": _at_most(1000, "ppm (a crystal is within 100)"),
}
_PEERS_RULES: Final[Mapping[str, Rule]] = {
    "rate_hz": positive,
    "latency_s": non_negative,
    "jitter_s": non_negative,
    "loss_probability": between(0.0, 1.0),
}
_FAULT_RULES: Final[Mapping[str, Rule]] = {
    "after_s": non_negative,
    "duration_s": non_negative,
    "probability": between(0.0, 1.0),
    "latency_s": non_negative,
    "value_m": non_negative,
}
_NAVIGATION_RULES: Final[Mapping[str, Rule]] = {
    "first_map_seed": lambda v: None if 0 <= v < 2**62 else "an integer in [0, 2**62)",
    "obstacle_height_m": positive,
}
_TIMING_KEYS: Final = ("max_sim_s", "tick_hz", "speedup", "record_every_s", "sample_every_s")
_FAULT_KEYS: Final = tuple(f.name for f in fields(FaultSpec))


def parse_scenario(data: Mapping[str, Any], path: Path, text: str) -> Scenario:
    """Validate a parsed scenario document; every problem raises one ScenarioError listing them all.

    The core's dataclasses ([mission], [core.*]) are checked by the daemon config's rules
    (edge.service.config.FIELD_RULES), so a value the daemon would refuse is refused here too.
    """
    r = Validator(path, rules=FIELD_RULES)
    r.check_keys(data, SCENARIO_KEYS, "")
    name = r.get(data, "name", str, default=path.stem)
    description = r.get(data, "description", str, default="")
    kind = r.one_of(data, "kind", KINDS, "kind")
    world_ref = r.get(data, "world", str, default="arena")
    world = _world(r, path, world_ref)
    profile = r.one_of(data, "sensor_profile", sorted(SENSOR_PROFILES), "sensor profile", default="paper")
    firmware = r.one_of(data, "firmware", FIRMWARES, "firmware", default="ardupilot")
    runs = r.get(data, "runs", int, default=1, rule=_at_least_one)
    seed = r.get(data, "seed", int, default=0)
    target_at_start = r.get(data, "target_at_start", bool, default=False)
    variants = _variants(r, data)
    timing = {
        key: r.get(data, key, float, "", field_default(Scenario, key), positive) for key in _TIMING_KEYS
    }
    start = r.overrides(StartSpec, r.table(data, "start"), "start", rules=_START_RULES)
    navigation: NavigationSpec | None = None
    if kind == "navigation":
        mission = FixedPointLandingParams()
        navigation = _navigation(r, data, world, variants)
    else:
        mission = r.overrides(
            FixedPointLandingParams, r.table(data, "mission"), "mission", errors=_PARAM_ERRORS
        )
        if "navigation" in data:
            r.error("navigation", f"only a navigation scenario has a [navigation] table (kind is {kind!r})")
    vision = _vision(r, path, data, kind, variants)
    core = _core(r, r.table(data, "core") or {})
    vehicles = _vehicles(r, data, kind)
    peers = _peers(r, r.table(data, "peers") or {}, vehicles.count)
    uwb = parse_uwb(r, r.table(data, "uwb"))
    if uwb is not None and vehicles.count < 2:
        r.error("uwb", f"ranging needs 2 or more vehicles, the scenario flies {vehicles.count}")
    if vision is not None and vision.peer_cameras:
        if vehicles.count < 2:
            r.error(
                "vision.mount", f"peer cameras need 2 or more vehicles, the scenario flies {vehicles.count}"
            )
        if "vision" in variants:
            r.error("vision.mount", "the 'vision' variant lands with the downward camera: mount = 'down'")
    faults = tuple(_fault(r, f"faults[{i}]", t) for i, t in enumerate(r.tables(data, "faults")))
    for i, f in enumerate(faults):
        if not 1 <= f.vehicle <= vehicles.count:
            r.error(
                f"faults[{i}].vehicle",
                f"no vehicle {f.vehicle}: the scenario flies sysids 1..{vehicles.count}",
            )
    expect = tuple(_expect(r, f"expect[{i}]", t) for i, t in enumerate(r.tables(data, "expect")))
    thresholds = tuple(
        _threshold(r, f"thresholds[{i}]", t) for i, t in enumerate(r.tables(data, "thresholds"))
    )
    if r.errors or world is None:
        raise ScenarioError("\n".join(r.errors))
    return Scenario(
        name=name,
        kind=kind,
        path=path,
        text=text,
        world_ref=world_ref,
        world=world,
        description=description,
        sensor_profile=profile,
        firmware=firmware,
        runs=runs,
        seed=seed,
        variants=variants,
        target_at_start=target_at_start,
        start=start,
        mission=mission,
        core=core,
        faults=faults,
        expect=expect,
        thresholds=thresholds,
        navigation=navigation,
        vision=vision,
        vehicles=vehicles,
        peers=peers,
        uwb=uwb,
        **timing,
    )


def _variants(r: Validator, data: Mapping[str, Any]) -> tuple[str, ...]:
    """`variants = ["fused", "raw"]`: a non-empty array of VARIANTS, each named when it is not one."""
    variants = r.get(data, "variants", tuple[str, ...], default=("fused",))
    if variants is None:
        return ("fused",)
    if not variants:
        r.error("variants", f"expected a non-empty array of {' / '.join(VARIANTS)}, got []")
    for i, v in enumerate(variants):
        if v not in VARIANTS:
            r.error(
                f"variants[{i}]",
                f"unknown variant {v!r}{did_you_mean(v, VARIANTS)}; known: {', '.join(VARIANTS)}",
            )
    return tuple(variants) or ("fused",)


def _beside(scenario_path: Path, ref: str) -> Path:
    """A file the scenario names: an absolute path as it is, a relative one from the scenario's folder."""
    p = Path(ref)
    return p if p.is_absolute() else (scenario_path.parent / p).resolve()


def _vision(
    r: Validator, path: Path, data: Mapping[str, Any], kind: str | None, variants: tuple[str, ...]
) -> VisionSpec | None:
    """The [vision] table, its model file checked against its sha256; required by the vision variant."""
    if "vision" not in data:
        if "vision" in variants:
            r.error("vision", "the 'vision' variant needs a [vision] table (model_path, model_sha256)")
        return None
    if kind == "navigation":
        r.error("vision", "a navigation scenario has no [vision] table (the vision variant lands on a pad)")
        return None
    spec: VisionSpec = r.overrides(VisionSpec, r.table(data, "vision"), "vision", errors=_PARAM_ERRORS)
    if not spec.model_path:
        r.error("vision.model_path", "missing: the ONNX detector, relative to the scenario file")
        return None
    model = _beside(path, spec.model_path)
    try:
        read_verified(model, spec.model_sha256)
    except ModelFileError as exc:
        r.error("vision.model_sha256" if model.is_file() else "vision.model_path", str(exc))
        return None
    return replace(spec, model_path=str(model))


def _navigation(
    r: Validator, data: Mapping[str, Any], world: World | None, variants: tuple[str, ...]
) -> NavigationSpec | None:
    """The [navigation] and [mission] tables of a navigation scenario, and its policy file, checked."""
    from hil.learn.nav.presets import PRESETS

    for key, why in (
        ("start", "each run starts where its map says"),
        ("target_at_start", "each run's goal is its map's"),
    ):
        if key in data:
            r.error(key, f"not used by a navigation scenario: {why}")
    if len(variants) != 1:
        r.error("variants", f"a navigation scenario flies one variant, got {list(variants)}")
    if world is not None and (world.obstacles or world.targets):
        r.error(
            "world",
            f"a navigation scenario's world is the site (origin, wind) and each run's map brings the "
            f"obstacles; {world.name!r} has {len(world.obstacles)} obstacles and {len(world.targets)} "
            "targets of its own (use 'empty' or a world file without obstacles)",
        )
    t = r.table(data, "navigation") or {}
    r.check_keys(t, [f.name for f in fields(NavigationSpec) if f.name != "mission"], "navigation")
    d = NavigationSpec
    preset = r.one_of(t, "preset", PRESETS, "preset", "navigation", field_default(d, "preset"))
    heading = r.one_of(t, "heading", HEADINGS, "heading", "navigation", field_default(d, "heading"))
    numbers = r.fill(d, t, "navigation", skip=("mission", "preset", "heading"), rules=_NAVIGATION_RULES)
    mission = _navigation_mission(r, r.table(data, "mission") or {})
    if mission is None or preset is None or heading is None or numbers is None:
        return None
    _check_policy(r, mission, PRESETS[preset])
    return NavigationSpec(mission, preset=preset, heading=heading, **numbers)


def _navigation_mission(r: Validator, t: Mapping[str, Any]) -> NavigationMissionParams | None:
    """NavigationMissionParams from [mission] (policy_path relative to the scenario), the goal and heading
    left to each run's map."""
    for key in t:
        if key in _PER_MAP:
            r.error(f"mission.{key}", "set by each run's map in a navigation scenario")
    names = [f.name for f in fields(NavigationMissionParams) if f.name not in _PER_MAP]
    r.check_keys({k: v for k, v in t.items() if k not in _PER_MAP}, names, "mission")
    values = r.fill(NavigationMissionParams, t, "mission", skip=_PER_MAP)
    if values is None:
        return None
    params: NavigationMissionParams | None = r.construct(
        NavigationMissionParams, {"goal_n_m": 0.0, "goal_e_m": 0.0, **values}, "mission"
    )
    return params


def _check_policy(r: Validator, mission: NavigationMissionParams, preset: Any) -> None:
    """The policy file loads, hashes to policy_sha256, and was trained at the preset's scales."""
    from edge.policy.runtime import load_policy

    try:
        runtime = load_policy(mission.policy_path, mission.policy_sha256)
    except PolicyHashError as exc:
        r.error("mission.policy_sha256", str(exc))
        return
    except PolicyLoadError as exc:
        r.error("mission.policy_path", str(exc))
        return
    if runtime.spec.obs != preset.obs_spec:
        r.error(
            "mission.policy_path",
            f"{mission.policy_path} was trained with {runtime.spec.obs.to_dict()}, but preset "
            f"{preset.name!r} flies {preset.obs_spec.to_dict()}: the kinematic comparison would not hold",
        )


def _world(r: Validator, path: Path, ref: str | None) -> World | None:
    if ref is None:
        return None
    try:
        if ref.endswith(".toml") or "/" in ref:
            world_path = Path(ref) if Path(ref).is_absolute() else path.parent / ref
            if not world_path.is_file():
                r.error("world", f"world file {str(world_path)!r} does not exist")
                return None
            return load_world(world_path)
        if ref not in builtin_world_names():
            r.error(
                "world",
                f"no built-in world {ref!r}{did_you_mean(ref, builtin_world_names())}; "
                f"built-in: {', '.join(builtin_world_names())}; or give a .toml path",
            )
            return None
        return builtin_world(ref)
    except WorldError as exc:
        for problem in str(exc).splitlines():  # every problem of the world file, a line each
            r.error("world", problem)
        return None


def _vehicles(r: Validator, data: Mapping[str, Any], kind: str | None) -> VehiclesSpec:
    """[vehicles] (or `vehicles = N`): the count, the start layout and the targets, checked."""
    d = VehiclesSpec()
    raw = data.get("vehicles", {})
    if isinstance(raw, int) and not isinstance(raw, bool):
        raw, where_count = {"count": raw}, "vehicles"
    elif isinstance(raw, dict):
        where_count = "vehicles.count"
    else:
        r.error("vehicles", f"expected an integer 1..{MAX_VEHICLES} or a [vehicles] table, got {raw!r}")
        return d
    t: Mapping[str, Any] = raw
    r.check_keys(t, [f.name for f in fields(VehiclesSpec)], "vehicles")
    count = t.get("count", 1)
    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= MAX_VEHICLES:
        r.error(where_count, f"expected an integer 1..{MAX_VEHICLES} (one sysid each), got {count!r}")
        return d
    layout = r.one_of(t, "layout", LAYOUTS, "layout", "vehicles", d.layout)
    targets = r.one_of(t, "targets", TARGETS, "targets", "vehicles", d.targets)
    if layout is None or targets is None:
        return d
    values = r.fill(VehiclesSpec, t, "vehicles", skip=("count", "layout", "targets"), rules=_VEHICLES_RULES)
    if values is None:
        return d
    starts, goals = values.get("starts_ne_m", ()), values.get("targets_ne_m", ())
    for key, given, needed in (
        ("starts_ne_m", starts, layout == "explicit"),
        ("targets_ne_m", goals, targets == "explicit"),
    ):
        what = "layout" if key == "starts_ne_m" else "targets"
        if needed and len(given) != count:
            r.error(
                f"vehicles.{key}",
                f"{what} = 'explicit' needs {count} [north_m, east_m] pairs, got {len(given)}",
            )
            return d
        if given and not needed:
            r.error(f"vehicles.{key}", f"only used with {what} = 'explicit'")
    if layout == "explicit" and "start" in data:
        r.error("start", "not used with vehicles.layout = 'explicit': the starts are given")
    if data.get("target_at_start") is True and targets not in ("mission", "start"):
        r.error("vehicles.targets", f"{targets!r} contradicts target_at_start = true")
    if data.get("target_at_start") is True:
        targets = "start"
    if count > 1 and kind == "navigation":
        r.error(where_count, "a navigation scenario flies one vehicle (its map has one start)")
    spec = VehiclesSpec(count=count, layout=layout, targets=targets, **values)
    _check_starts(r, spec)
    return spec


def _check_starts(r: Validator, spec: VehiclesSpec) -> None:
    """Refuse a layout whose starts come closer than min_start_separation_m, naming what sets them."""
    offsets = spec.offsets_ne_m()
    key = {"explicit": "starts_ne_m", "circle": "radius_m" if spec.radius_m > 0 else "spacing_m"}.get(
        spec.layout, "spacing_m"
    )
    for i in range(len(offsets)):
        for j in range(i + 1, len(offsets)):
            gap = math.dist(offsets[i], offsets[j])
            if gap < spec.min_start_separation_m:
                r.error(
                    f"vehicles.{key}",
                    f"vehicles {i + 1} and {j + 1} would start {gap:.2f} m apart, closer than "
                    f"vehicles.min_start_separation_m {spec.min_start_separation_m:g} m",
                )
                return


def _peers(r: Validator, t: Mapping[str, Any], count: int) -> PeerLinkSpec:
    r.check_keys(t, [f.name for f in fields(PeerLinkSpec)], "peers")
    values = r.fill(PeerLinkSpec, t, "peers", skip=("partitions",), rules=_PEERS_RULES)
    parts = []
    for i, p in enumerate(r.tables(t, "partitions", "peers")):
        where = f"peers.partitions[{i}]"
        r.check_keys(p, [f.name for f in fields(PeerPartition)], where)
        start = r.get(p, "start_s", float, where, rule=non_negative)
        duration = r.get(p, "duration_s", float, where, rule=positive)
        who = p.get("vehicles", [])
        if (
            not isinstance(who, list)
            or not who
            or any(isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= count for v in who)
        ):
            r.error(f"{where}.vehicles", f"expected a non-empty array of sysids 1..{count}, got {who!r}")
            continue
        if start is not None and duration is not None:
            parts.append(PeerPartition(start, duration, tuple(who)))
    return PeerLinkSpec(**(values or {}), partitions=tuple(parts))


def _core(r: Validator, t: Mapping[str, Any]) -> CoreOverrides:
    r.check_keys(t, [f.name for f in fields(CoreOverrides)], "core")
    timeout = r.get(
        t, "link_timeout_s", float, "core", field_default(CoreOverrides, "link_timeout_s"), positive
    )
    parts = {
        name: r.overrides(cls, r.table(t, name, "core"), f"core.{name}", errors=_PARAM_ERRORS)
        for name, cls in (
            ("altitude", AltitudeFilterParams),
            ("horizontal", HorizontalFilterParams),
            ("safety", SafetyParams),
            ("peers", PeerTrackerParams),
        )
    }
    return CoreOverrides(
        link_timeout_s=CoreOverrides().link_timeout_s if timeout is None else timeout, **parts
    )


def _fault(r: Validator, where: str, t: Mapping[str, Any]) -> FaultSpec:
    # Imported here: faults.py imports this module for FaultSpec.
    from hil.bench.faults import FAULT_KINDS, TRIGGERS

    r.check_keys(t, _FAULT_KEYS, where)
    kind = r.one_of(t, "kind", FAULT_KINDS, "fault", where) or ""
    trigger = r.one_of(t, "trigger", TRIGGERS, "trigger", where, field_default(FaultSpec, "trigger"))
    values = r.fill(FaultSpec, t, where, skip=("kind", "trigger"), rules=_FAULT_RULES)
    if trigger is None or values is None:
        return FaultSpec(kind=kind)
    spec = FaultSpec(kind=kind, trigger=trigger, **values)
    if kind in FAULT_KINDS:
        for problem in FAULT_KINDS[kind].validate(spec):
            r.error(where, problem)
    return spec


def _expect(r: Validator, where: str, t: Mapping[str, Any]) -> ExpectSpec:
    from hil.bench.checks import CHECKS

    name = r.one_of(t, "check", CHECKS, "check", where)
    if name is None:
        return ExpectSpec("", ())
    why = r.get(t, "why", str, where, "")
    firmware = r.get(t, "firmware", str, where, "")
    if firmware:
        firmware = r.one_of(t, "firmware", FIRMWARES, "firmware", where)
    spec = CHECKS[name].params
    r.check_keys(t, ["check", "why", "firmware", *spec], where)
    params: dict[str, float | str] = {}
    for key, default in spec.items():
        value = r.get(t, key, type(default), where, default)
        params[key] = default if value is None else value
    return ExpectSpec(name, tuple(params.items()), why or "", firmware or "")


def _threshold(r: Validator, where: str, t: Mapping[str, Any]) -> ThresholdSpec:
    spec: ThresholdSpec | None = r.section(ThresholdSpec, t, where)
    if "max" not in t and "min" not in t:
        r.error(where, "needs max, min or both")
    return spec or ThresholdSpec("")


# ----------------------------------------------------------------------------- files
def builtin_scenario_names() -> list[str]:
    folder = importlib.resources.files("hil.scenarios")
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def scenario_path(ref: str) -> Path:
    """A scenario named on the command line: a .toml path, or the name of a shipped scenario."""
    if ref.endswith(".toml") or "/" in ref:
        return Path(ref)
    names = builtin_scenario_names()
    if ref not in names:
        raise ScenarioError(
            f"no scenario {ref!r}{did_you_mean(ref, names)}; known: {', '.join(names)} (or give a .toml path)"
        )
    return Path(str(importlib.resources.files("hil.scenarios").joinpath(f"{ref}.toml")))


def load_scenario(ref: str | Path) -> Scenario:
    """Read and validate a scenario by name or path; ScenarioError names the file and every bad key."""
    path = scenario_path(str(ref))
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read scenario file: {exc.strerror}") from None
    try:
        text = raw.decode("utf-8")
        data = tomllib.loads(text)
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: not UTF-8 text: {exc.reason} at byte {exc.start}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    return parse_scenario(data, path, text)
