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
equal bit for bit) and read by tomllib; a key the reader does not know is refused, naming the table.
"""

from __future__ import annotations

import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any, Final, Union

import tomli_w

from edge.core.estimation import AltitudeFilterParams, GeodeticOrigin, HorizontalFilterParams
from edge.core.estimation.common import EstimationError
from edge.core.mission import FixedPointLanding, FixedPointLandingParams
from edge.core.pipeline import CoreConfig
from edge.core.safety import SafetyParams
from edge.policy.navigation_mission import NavigationMission, NavigationMissionParams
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


class _Decoder:
    """Tables back to the dataclasses their fields' type hints name; problems raise PlanError."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, message: str) -> PlanError:
        return PlanError(f"{self.source}: [{where}]: {message}")

    def value(self, tp: Any, v: Any, where: str) -> Any:
        origin = typing.get_origin(tp)
        if origin in (Union, types.UnionType):
            options = [a for a in typing.get_args(tp) if a is not type(None)]
            first: PlanError | None = None
            for option in options:
                try:
                    return self.value(option, v, where)
                except PlanError as exc:
                    first = first or exc
            assert first is not None
            raise first
        if tp is Any:
            return v
        if tp is float:
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise self.fail(where, f"expected a number, got {v!r}")
            return float(v)
        if tp in (bool, int, str):
            if not isinstance(v, tp) or (tp is int and isinstance(v, bool)):
                raise self.fail(where, f"expected {tp.__name__}, got {v!r}")
            return v
        if tp is Path:
            if not isinstance(v, str):
                raise self.fail(where, f"expected a path, got {v!r}")
            return Path(v)
        if origin is tuple:
            args = typing.get_args(tp)
            if not isinstance(v, list):
                raise self.fail(where, f"expected an array, got {v!r}")
            if len(args) == 2 and args[1] is Ellipsis:
                return tuple(self.value(args[0], x, f"{where}[{i}]") for i, x in enumerate(v))
            if len(v) != len(args):
                raise self.fail(where, f"expected {len(args)} values, got {v!r}")
            return tuple(
                self.value(a, x, f"{where}[{i}]") for i, (a, x) in enumerate(zip(args, v, strict=True))
            )
        if isinstance(tp, type) and is_dataclass(tp):
            return self.dataclass(tp, v, where)
        raise TypeError(f"{where}: no decoder for {tp!r}")

    def dataclass(self, cls: type[Any], data: Any, where: str) -> Any:
        if not isinstance(data, dict):
            raise self.fail(where, f"expected a table, got {data!r}")
        hints = typing.get_type_hints(cls)
        names = {f.name for f in fields(cls) if f.init}
        unknown = sorted(set(data) - names)
        if unknown:
            raise self.fail(where, f"unknown keys {unknown} (a newer or older bench?)")
        kwargs = {k: self.value(hints[k], v, f"{where}.{k}") for k, v in data.items()}
        try:
            return cls(**kwargs)
        except (TypeError, ValueError, ConfigError, EstimationError) as exc:
            raise self.fail(where, str(exc)) from None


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


def _read_mission(d: _Decoder, data: Any, where: str) -> MissionParams:
    if not isinstance(data, dict):
        raise d.fail(where, f"expected a table, got {data!r}")
    m = dict(data)
    kind = m.pop("kind", None)
    if kind == "navigation":
        params: MissionParams = d.dataclass(NavigationMissionParams, m, where)
        return params
    if kind == "fixed_point_landing":
        landing: FixedPointLandingParams = d.dataclass(FixedPointLandingParams, m, where)
        return landing
    raise d.fail(where, f"kind {kind!r}: expected 'fixed_point_landing' or 'navigation'")


def _expect_table(e: ExpectSpec) -> dict[str, Any]:
    return {"check": e.check, "why": e.why, "params": dict(e.params)}


def _read_expect(d: _Decoder, data: Any, where: str) -> ExpectSpec:
    if not isinstance(data, dict) or set(data) - {"check", "why", "params"}:
        raise d.fail(where, f"expected a table of check, why, params; got {data!r}")
    params = data.get("params", {})
    if not isinstance(params, dict) or any(
        isinstance(v, bool) or not isinstance(v, int | float | str) for v in params.values()
    ):
        raise d.fail(f"{where}.params", f"expected a table of numbers and strings, got {params!r}")
    pairs = tuple((k, float(v) if isinstance(v, int) else v) for k, v in params.items())
    return ExpectSpec(str(data.get("check", "")), pairs, str(data.get("why", "")))


def _vehicle_table(v: VehiclePlan) -> dict[str, Any]:
    out: dict[str, Any] = encode(v)
    out["mission"] = mission_table(v.mission)
    return out


def _read_vehicle(d: _Decoder, data: Any, where: str) -> VehiclePlan:
    if not isinstance(data, dict):
        raise d.fail(where, f"expected a table, got {data!r}")
    rest = dict(data)
    mission = _read_mission(d, rest.pop("mission", None), f"{where}.mission")
    hints = typing.get_type_hints(VehiclePlan)
    names = [f.name for f in fields(VehiclePlan)]
    unknown = sorted(set(rest) - set(names))
    if unknown:
        raise d.fail(where, f"unknown keys {unknown} (a newer or older bench?)")
    optional = ("mission", "camera", "clock_offset_ns", "clock_drift_ppm")
    missing = [n for n in names if n not in rest and n not in optional]
    if missing:
        raise d.fail(where, f"missing {missing}")
    kwargs = {k: d.value(hints[k], v, f"{where}.{k}") for k, v in rest.items()}
    return VehiclePlan(**kwargs, mission=mission)


_PARTS: Final = ("world", "vehicles", "peers", "uwb", "faults", "expect", "navigation", "out_dir")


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
    doc = resolved(doc)  # repository-relative paths (as plan_document writes them) made absolute
    d = _Decoder(source)
    unknown = sorted(set(doc) - {"run", *_PARTS})
    if unknown:
        raise PlanError(f"{source}: unknown tables {unknown} (a newer or older bench?)")
    run = dict(doc["run"])
    run.pop("schema")
    run.pop("run_id", None)
    run.pop("rerun", None)
    vehicle = run.pop("vehicle", None)
    try:
        world_data = doc["world"]
        world = parse_world(world_data, f"{source} [world]", str(world_data.get("name", "world")))
    except KeyError:
        raise PlanError(f"{source}: no [world] table") from None
    except WorldError as exc:
        raise PlanError(str(exc)) from None
    vehicles_data = doc.get("vehicles")
    if not isinstance(vehicles_data, list) or not vehicles_data:
        raise PlanError(f"{source}: no [[vehicles]]")
    vehicles = tuple(_read_vehicle(d, v, f"vehicles[{i}]") for i, v in enumerate(vehicles_data))
    navigation = d.dataclass(NavigationSpec, doc["navigation"], "navigation") if "navigation" in doc else None
    hints = typing.get_type_hints(RunPlan)
    names = {f.name for f in fields(RunPlan)} - set(_PARTS)
    unknown = sorted(set(run) - names)
    if unknown:
        raise d.fail("run", f"unknown keys {unknown} (a newer or older bench?)")
    try:
        kwargs = {k: d.value(hints[k], v, f"run.{k}") for k, v in run.items()}
        plan = RunPlan(
            **kwargs,
            world=world,
            vehicles=vehicles,
            peers=d.dataclass(PeerLinkPlan, doc.get("peers"), "peers"),
            faults=tuple(
                d.dataclass(FaultSpec, f, f"faults[{i}]") for i, f in enumerate(doc.get("faults", []))
            ),
            expect=tuple(_read_expect(d, e, f"expect[{i}]") for i, e in enumerate(doc.get("expect", []))),
            navigation=navigation,
            uwb=d.dataclass(UwbPlan, doc["uwb"], "uwb") if "uwb" in doc else None,
            out_dir=out_dir,
        )
    except TypeError as exc:
        raise d.fail("run", str(exc)) from None
    if vehicle is not None and not isinstance(vehicle, str):
        raise d.fail("run.vehicle", f"expected a vehicle name, got {vehicle!r}")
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
    d = _Decoder(source)
    try:
        c = dict(doc["core"])
        sub = {k: c.pop(k) for k in ("altitude", "horizontal", "safety")}
        cfg = CoreConfig(
            origin=GeodeticOrigin(c["origin_lat_deg"], c["origin_lon_deg"], c["origin_alt_msl_m"]),
            ground_alt_msl_m=c["ground_alt_msl_m"],
            position_source=c["position_source"],
            link_timeout_s=c["link_timeout_s"],
            altitude=d.dataclass(AltitudeFilterParams, sub["altitude"], "core.altitude"),
            horizontal=d.dataclass(HorizontalFilterParams, sub["horizontal"], "core.horizontal"),
            safety=d.dataclass(SafetyParams, sub["safety"], "core.safety"),
        )
        mission = _read_mission(d, doc["mission"], "mission")
    except KeyError as exc:
        raise PlanError(f"{source}: run config lacks {exc}") from None
    except EstimationError as exc:
        raise PlanError(f"{source}: [core]: {exc}") from None
    return RunConfig(bench, cfg, mission)
