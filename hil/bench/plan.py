"""The run plan: one bench run resolved once into immutable data, and its TOML form (`run.toml`).

`hil.bench.runconfig.plan_runs` resolves scenario + seed + run index into a `RunPlan`: the world, every
vehicle (name, sysid, seeds, sensor profile, start, ports, camera, its core's config and mission), the
faults, the checks and the peer link. The lockstep driver, the process driver and the replay consume the
plan; nothing after the resolution reads the scenario file again.

`plan_toml(plan)` is the run's `run.toml`; `plan_toml(plan, vehicle)` is the config message of that
vehicle's flight log (the same plan, naming whose log it is). `parse_plan` reads either back to an equal
plan, so a run can be flown again from its `run.toml` alone (`hil bench rerun`). `parse_run_config` gives
replay one vehicle's core and mission, from a plan or from a single-vehicle run config of the older schema
`hil.bench.run/1` (the committed fixtures in `logs/` carry that one).

The TOML is written by tomli-w (floats as their shortest round-tripping text, so the plan read back is
equal bit for bit) and read by tomllib into the dataclasses through the shared validator
(`edge.service.validation`): every problem at once, each at its key path; an unknown key is refused.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any, Final

import tomli_w

from edge.core.estimation import AltitudeFilterParams, GeodeticOrigin, HorizontalFilterParams
from edge.core.estimation.common import EstimationError
from edge.core.mission import FixedPointLanding, FixedPointLandingParams
from edge.core.pipeline import CoreConfig
from edge.core.safety import SafetyParams
from edge.policy.navigation_mission import NavigationMission, NavigationMissionParams
from edge.service.validation import Validator, init_fields, join, toml_type
from hil.bench.ranging import UwbPlan
from hil.bench.scenario import ExpectSpec, FaultSpec, NavigationSpec, PeerPartition, ScenarioError
from hil.bench.vision import VisionSpec
from hil.errors import ConfigError, WorldError
from hil.paths import portable, resolved
from hil.sim.world import Cylinder, World, parse_world

PLAN_SCHEMA: Final = "hil.bench.plan/1"
RUN_CONFIG_SCHEMA: Final = "hil.bench.run/1"  # the single-vehicle run config before plans (fixtures)
#: PX4's port layout: sysid 11's API port would be the GCS port (14540 + 10 = 14550).
PROCESS_MAX_VEHICLES: Final = 10

MissionParams = FixedPointLandingParams | NavigationMissionParams


class PlanError(ScenarioError):
    """A run plan (run.toml, a flight log's config) cannot be read; names the source and the table."""


# ----------------------------------------------------------------------------- the plan
@dataclass(frozen=True, slots=True)
class VehiclePorts:
    """Process mode: one vehicle's ports, `hil autopilot --count N`'s layout shifted by the run's offset."""

    vehicle_api: int  # the vehicle's bound API port (14580 + k)
    edge: int  # where its edge daemon listens (udpin, 14540 + k)
    gcs_bind: int  # 18570 + k
    gcs_remote: int  # 14550, shared by every vehicle (nothing listens on the bench)
    relay: int  # the link-fault relay between them (14560 + k)
    camera: int  # the vision variant's MJPEG stream (TCP, 18600 + k)
    peer: int  # where its daemon's peer link listens (zenoh over TCP, 18630 + k)


def vehicle_ports(offset: int, sysid: int) -> VehiclePorts:
    k = sysid - 1
    return VehiclePorts(
        vehicle_api=14580 + offset + k,
        edge=14540 + offset + k,
        gcs_bind=18570 + offset + k,
        gcs_remote=14550 + offset,
        relay=14560 + offset + k,
        camera=18600 + offset + k,
        peer=18630 + offset + k,
    )


@dataclass(frozen=True, slots=True)
class VehiclePlan:
    """One vehicle of a run: its autopilot (sysid, seeds, sensors, start, ports) and its core."""

    name: str  # "uav<sysid>": its folder in a run of several vehicles, its name in the camera scene
    sysid: int
    seed: int  # the virtual vehicle's seed (it mixes in the sysid: every vehicle draws its own noise)
    link_seed: int  # the link-fault shaper's
    sensor_profile: str
    start_ned_m: tuple[float, float, float]
    heading_rad: float
    target_ne_m: tuple[float, float]
    ports: VehiclePorts
    core: CoreConfig
    mission: MissionParams
    camera: VisionSpec | None = None  # the vision variant's downward camera and detector
    # Lockstep: its companion's clock, local = offset + sim time x (1 + drift); its core runs on it.
    clock_offset_ns: int = 0
    clock_drift_ppm: float = 0.0

    def build_mission(self) -> FixedPointLanding | NavigationMission:
        """The mission object this vehicle's core flies (a navigation mission loads and checks its policy)."""
        if isinstance(self.mission, NavigationMissionParams):
            return NavigationMission(self.mission)
        return FixedPointLanding(self.mission)


@dataclass(frozen=True, slots=True)
class PeerLinkPlan:
    """The lockstep twin of the peer link for this run: per-message latency and loss, partitions, seed."""

    rate_hz: float
    latency_s: float
    jitter_s: float
    loss_probability: float
    partitions: tuple[PeerPartition, ...]
    seed: int


@dataclass(frozen=True, slots=True)
class RunPlan:
    """Everything one run flies, resolved once (picklable: it crosses process and Ray boundaries)."""

    scenario: str
    kind: str
    scenario_file: str
    scenario_sha256: str
    scenario_seed: int
    index: int  # 0-based; run ids and --only are 1-based
    variant: str
    seed: int
    mode: str
    world_ref: str
    tick_hz: float
    max_sim_s: float
    record_every_s: float
    sample_every_s: float
    speedup: float
    climb_alt_m: float
    separation_m: float
    world: World
    vehicles: tuple[VehiclePlan, ...]
    peers: PeerLinkPlan
    firmware: str = "ardupilot"  # the virtual autopilots' personality (hil.sim.modes.Firmware)
    faults: tuple[FaultSpec, ...] = ()
    expect: tuple[ExpectSpec, ...] = ()
    navigation: NavigationSpec | None = None
    map_seed: int | None = None  # navigation: the map this run flies (hil.learn.nav.maps)
    port_offset: int = 0
    uwb: UwbPlan | None = None  # UWB ranging between the vehicles (hil.bench.ranging; lockstep)
    out_dir: str = ""  # where this run's files go (not part of run.toml: it says what, not where)

    def __post_init__(self) -> None:
        if not self.vehicles:
            raise PlanError(f"run {self.run_id}: a run plan needs at least one vehicle")
        for what in ("sysid", "name"):
            seen = [getattr(v, what) for v in self.vehicles]
            if len(set(seen)) != len(seen):
                raise PlanError(f"run {self.run_id}: vehicles: two vehicles with one {what} ({seen})")

    @property
    def run_id(self) -> str:
        return f"{self.index + 1:03d}-{self.variant}"

    @property
    def start_ned_m(self) -> tuple[float, float, float]:
        """Vehicle 1's start (the single-vehicle metrics and report speak of it)."""
        return self.vehicles[0].start_ned_m

    @property
    def target_ne_m(self) -> tuple[float, float]:
        return self.vehicles[0].target_ne_m

    def vehicle(self, name: str) -> VehiclePlan:
        for v in self.vehicles:
            if v.name == name:
                return v
        raise PlanError(f"run {self.run_id}: no vehicle {name!r} (has {[v.name for v in self.vehicles]})")

    def faults_of(self, sysid: int) -> tuple[FaultSpec, ...]:
        return tuple(f for f in self.faults if f.vehicle == sysid)

    def vehicle_dir(self, vehicle: VehiclePlan) -> Path:
        """A vehicle's folder: the run's own for a single vehicle (as before plans), else `uav<i>/`."""
        run_dir = Path(self.out_dir)
        return run_dir if len(self.vehicles) == 1 else run_dir / vehicle.name


def rerun_command(plan: RunPlan) -> str:
    return (
        f"hil bench run {portable(plan.scenario_file)} --seed {plan.scenario_seed} --only {plan.index + 1} "
        f"--mode {plan.mode}"
    )


# ----------------------------------------------------------------------------- dataclasses <-> tables
def encode(value: Any) -> Any:
    """A dataclass (recursively) as TOML-ready tables; None fields are left out, tuples become arrays."""
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if is_dataclass(value) and not isinstance(value, type):
        out = {}
        for f in fields(value):
            if f.init:
                v = encode(getattr(value, f.name))
                if v is not None:
                    out[f.name] = v
        return out
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, tuple | list):
        return [encode(x) for x in value]
    if isinstance(value, Mapping):
        return {str(k): encode(v) for k, v in value.items()}
    raise TypeError(f"no TOML form for {value!r} ({type(value).__name__})")


_CONSTRUCTOR_ERRORS: Final = (TypeError, ValueError, ConfigError, EstimationError)
"""What a plan's dataclasses raise for a value they refuse: reported at the table's key path."""


def _validator(source: str) -> Validator:
    """The shared reader (edge.service.validation) for a plan: every problem at once, each at its key
    path; paths are absolute already (`resolved`) or relative to the working directory."""
    return Validator(source, base_dir=Path(), nested_errors=_CONSTRUCTOR_ERRORS)


def _raise_if_bad(v: Validator) -> None:
    if v.errors:
        raise PlanError("\n".join(v.errors))


# ----------------------------------------------------------------------------- parts with forms of their own
def world_table(world: World) -> dict[str, Any]:
    """A world as its world file says it (`hil.sim.world.parse_world` reads it back)."""
    return {
        "name": world.name,
        "origin_lat_deg": world.origin_lat_deg,
        "origin_lon_deg": world.origin_lon_deg,
        "origin_alt_msl_m": world.origin_alt_msl_m,
        "arena": encode(world.arena),
        "wind": encode(world.wind),
        "obstacles": [
            {"type": "cylinder" if isinstance(o, Cylinder) else "box", **encode(o)} for o in world.obstacles
        ],
        "targets": [encode(t) for t in world.targets],
    }


def mission_table(mission: MissionParams) -> dict[str, Any]:
    """A mission as a config [mission] table: its kind and its parameters (None values left out)."""
    kind = "navigation" if isinstance(mission, NavigationMissionParams) else "fixed_point_landing"
    out: dict[str, Any] = {"kind": kind, **encode(mission)}
    return out


_MISSION_KINDS: Final[dict[str, type[MissionParams]]] = {
    "fixed_point_landing": FixedPointLandingParams,
    "navigation": NavigationMissionParams,
}


def _read_mission(v: Validator, data: Any, where: str) -> MissionParams | None:
    if not isinstance(data, dict):
        v.error(where, f"expected a table of the mission (with its kind), got {toml_type(data)} {data!r}")
        return None
    m = dict(data)
    kind = v.one_of(m, "kind", _MISSION_KINDS, "mission kind", where)
    m.pop("kind", None)
    if kind is None:
        return None
    mission: MissionParams | None = v.section(_MISSION_KINDS[kind], m, where, errors=_CONSTRUCTOR_ERRORS)
    return mission


def _expect_table(e: ExpectSpec) -> dict[str, Any]:
    return {"check": e.check, "why": e.why, "params": dict(e.params)}


def _read_expect(v: Validator, data: Any, where: str) -> ExpectSpec | None:
    if not isinstance(data, dict):
        v.error(where, f"expected a table of check, why, params; got {toml_type(data)} {data!r}")
        return None
    v.check_keys(data, ("check", "why", "params"), where)
    check = v.get(data, "check", str, where, "")
    why = v.get(data, "why", str, where, "")
    params = data.get("params", {})
    if not isinstance(params, dict) or any(
        isinstance(x, bool) or not isinstance(x, int | float | str) for x in params.values()
    ):
        v.error(join(where, "params"), f"expected a table of numbers and strings, got {params!r}")
        return None
    if check is None or why is None:
        return None
    pairs = tuple((k, float(x) if isinstance(x, int) else x) for k, x in params.items())
    return ExpectSpec(check, pairs, why)


def _vehicle_table(v: VehiclePlan) -> dict[str, Any]:
    out: dict[str, Any] = encode(v)
    out["mission"] = mission_table(v.mission)
    return out


def _read_vehicle(v: Validator, data: Any, where: str) -> VehiclePlan | None:
    if not isinstance(data, dict):
        v.error(where, f"expected a table of a vehicle, got {toml_type(data)} {data!r}")
        return None
    rest = dict(data)
    mission = _read_mission(v, rest.pop("mission", None), join(where, "mission"))
    v.check_keys(rest, init_fields(VehiclePlan), where)
    values = v.fill(VehiclePlan, rest, where, skip=("mission",))
    if values is None or mission is None:
        return None
    vehicle: VehiclePlan | None = v.construct(
        VehiclePlan, {**values, "mission": mission}, where, _CONSTRUCTOR_ERRORS
    )
    return vehicle


_TABLES: Final = ("world", "vehicles", "peers", "uwb", "faults", "expect", "navigation")
_PARTS: Final = (*_TABLES, "out_dir")


def plan_document(plan: RunPlan, vehicle: str | None = None) -> dict[str, Any]:
    run: dict[str, Any] = {"schema": PLAN_SCHEMA}
    for f in fields(plan):
        if f.name not in _PARTS and (value := getattr(plan, f.name)) is not None:
            run[f.name] = value
    run["run_id"] = plan.run_id
    run["rerun"] = rerun_command(plan)
    if vehicle is not None:
        run["vehicle"] = plan.vehicle(vehicle).name
    doc: dict[str, Any] = {
        "run": run,
        "world": world_table(plan.world),
        "peers": encode(plan.peers),
        "vehicles": [_vehicle_table(v) for v in plan.vehicles],
    }
    if plan.faults:
        doc["faults"] = [encode(f) for f in plan.faults]
    if plan.expect:
        doc["expect"] = [_expect_table(e) for e in plan.expect]
    if plan.navigation is not None:
        doc["navigation"] = encode(plan.navigation)
    if plan.uwb is not None:
        doc["uwb"] = encode(plan.uwb)
    # The record names no checkout: paths inside the repository are written relative to it.
    result: dict[str, Any] = portable(doc)
    return result


def plan_toml(plan: RunPlan, vehicle: str | None = None) -> str:
    """The plan as TOML: run.toml, or (naming a vehicle) the config message of that vehicle's flight log."""
    return tomli_w.dumps(plan_document(plan, vehicle))


def is_plan(doc: Mapping[str, Any]) -> bool:
    run = doc.get("run")
    return isinstance(run, dict) and run.get("schema") == PLAN_SCHEMA


def _loads(text: str, source: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PlanError(f"{source}: not valid TOML: {exc}") from None


def parse_plan(text: str, source: str, out_dir: str = "") -> tuple[RunPlan, str | None]:
    """The plan a run.toml (or a flight log's config) holds, and the vehicle it names (or None)."""
    doc = _loads(text, source)
    if not is_plan(doc):
        raise PlanError(f"{source}: not a {PLAN_SCHEMA} run plan (no [run] schema)")
    return plan_from_document(doc, source, out_dir)


def plan_from_document(doc: Mapping[str, Any], source: str, out_dir: str = "") -> tuple[RunPlan, str | None]:
    """The plan of a parsed run.toml; every problem of the document is reported at once, each at its key
    path (a newer or older bench's keys are unknown here)."""
    doc = resolved(doc)  # repository-relative paths (as plan_document writes them) made absolute
    v = _validator(source)
    v.check_keys(doc, ("run", *_TABLES), "", what="table (a newer or older bench?)")
    run = dict(v.table(doc, "run") or {})
    for key in ("schema", "run_id", "rerun"):
        run.pop(key, None)
    vehicle = v.get(run, "vehicle", str, "run", None)
    run.pop("vehicle", None)
    v.check_keys(run, [n for n in init_fields(RunPlan) if n not in _PARTS], "run")
    run_values = v.fill(RunPlan, run, "run", skip=_PARTS)
    world: World | None = None
    if not isinstance(world_data := doc.get("world"), dict):
        v.error("world", f"expected a table [world], got {toml_type(world_data)} {world_data!r}")
    else:
        try:
            world = parse_world(world_data, f"{source} [world]", str(world_data.get("name", "world")))
        except WorldError as exc:
            v.errors.append(str(exc))
    vehicles_data = doc.get("vehicles")
    if not isinstance(vehicles_data, list) or not vehicles_data:
        v.error("vehicles", f"expected an array of tables ([[vehicles]]), got {vehicles_data!r}")
        vehicles_data = []
    vehicles = [_read_vehicle(v, x, f"vehicles[{i}]") for i, x in enumerate(vehicles_data)]
    peers = v.convert(doc.get("peers"), PeerLinkPlan, "peers")
    faults = [v.convert(f, FaultSpec, f"faults[{i}]") for i, f in enumerate(v.tables(doc, "faults"))]
    expect = [_read_expect(v, e, f"expect[{i}]") for i, e in enumerate(v.tables(doc, "expect"))]
    navigation = v.convert(doc["navigation"], NavigationSpec, "navigation") if "navigation" in doc else None
    uwb = v.convert(doc["uwb"], UwbPlan, "uwb") if "uwb" in doc else None
    _raise_if_bad(v)
    assert run_values is not None and world is not None
    try:
        plan = RunPlan(
            **run_values,
            world=world,
            vehicles=tuple(x for x in vehicles if x is not None),
            peers=peers,
            faults=tuple(faults),
            expect=tuple(x for x in expect if x is not None),
            navigation=navigation,
            uwb=uwb,
            out_dir=out_dir,
        )
    except _CONSTRUCTOR_ERRORS as exc:
        raise PlanError(f"{source}: run: {exc}") from None
    if vehicle is not None:
        plan.vehicle(vehicle)
    return plan, vehicle


# ----------------------------------------------------------------------------- replay's view
@dataclass(frozen=True, slots=True)
class RunConfig:
    """One vehicle's core as a bench run flew it: run facts (`bench`), core config and mission."""

    bench: Mapping[str, Any]
    core: CoreConfig
    mission: MissionParams

    def build_mission(self) -> FixedPointLanding | NavigationMission:
        """The mission object the run flew (a navigation run loads and checks its policy file)."""
        if isinstance(self.mission, NavigationMissionParams):
            return NavigationMission(self.mission)
        return FixedPointLanding(self.mission)


def parse_run_config(text: str, source: str) -> RunConfig:
    """The core config and mission of one vehicle of a bench run: from a run plan (the vehicle it names,
    or its only one) or from a `hil.bench.run/1` run config."""
    doc = _loads(text, source)
    if is_plan(doc):
        plan, name = plan_from_document(doc, source)
        if name is None and len(plan.vehicles) > 1:
            raise PlanError(
                f"{source}: a plan of {len(plan.vehicles)} vehicles names none: replay one vehicle's "
                "flight log (its config names the vehicle)"
            )
        v = plan.vehicle(name) if name is not None else plan.vehicles[0]
        bench = {
            **plan_document(plan)["run"],
            "vehicle": v.name,
            "sysid": v.sysid,
            "companion_sysid": v.sysid,
            "start_ned_m": list(v.start_ned_m),
            "target_ne_m": list(v.target_ne_m),
        }
        return RunConfig(bench, v.core, v.mission)
    return _parse_run_config_v1(doc, source)


def _parse_run_config_v1(doc: dict[str, Any], source: str) -> RunConfig:
    bench = doc.get("bench")
    if not isinstance(bench, dict) or bench.get("schema") != RUN_CONFIG_SCHEMA:
        raise PlanError(
            f"{source}: neither a {PLAN_SCHEMA} run plan nor a {RUN_CONFIG_SCHEMA} run config (no schema)"
        )
    v = _validator(source)
    core = v.table(doc, "core") or {}
    names = ("origin_lat_deg", "origin_lon_deg", "origin_alt_msl_m", "ground_alt_msl_m")
    v.check_keys(
        core, (*names, "position_source", "link_timeout_s", "altitude", "horizontal", "safety"), "core"
    )
    origin = [v.get(core, k, float, "core") for k in names]
    position_source = v.get(core, "position_source", str, "core")
    link_timeout_s = v.get(core, "link_timeout_s", float, "core")
    altitude = v.convert(core.get("altitude"), AltitudeFilterParams, "core.altitude")
    horizontal = v.convert(core.get("horizontal"), HorizontalFilterParams, "core.horizontal")
    safety = v.convert(core.get("safety"), SafetyParams, "core.safety")
    mission = _read_mission(v, doc.get("mission"), "mission")
    _raise_if_bad(v)
    assert mission is not None
    try:
        cfg = CoreConfig(
            origin=GeodeticOrigin(*origin[:3]),
            ground_alt_msl_m=origin[3],
            position_source=position_source,
            link_timeout_s=link_timeout_s,
            altitude=altitude,
            horizontal=horizontal,
            safety=safety,
        )
    except _CONSTRUCTOR_ERRORS as exc:
        raise PlanError(f"{source}: core: {exc}") from None
    return RunConfig(bench, cfg, mission)
