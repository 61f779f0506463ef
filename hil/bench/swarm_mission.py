"""The swarm target mission on the JSBSim lockstep bench: N vehicles search a field, find its targets with
their forward cameras and the committed detector, share and allocate them over the peer link, service
them and land; scored against the truth, with the baselines flown on the same seeds.

A scenario (`hil/scenarios/missions/*.toml`, kind "swarm_mission") names a world whose `[[targets]]`
(the detector's `target` class: on the ground, on posts, walking) and obstacles it flies among, the
number of vehicles N (they start in a line south of the search area), the search area and the mission's
numbers, the peer link's, the variants and the faults. Each run flies every variant on the same seed
(the same wind, sensor noise and vehicle seeds):

    auction  the daemon's own: `SwarmTargets` with `SwarmAssigner` (each core's target map fused from its
             own and its peers' geolocated detections, the consensus auction), its targets and claims
             encoded and signed on the peer link's lockstep twin (`edge.swarm.lockstep`, the real codec,
             seeded loss) as the daemon sends them on zenoh
    greedy   `LocalGreedyAssigner`: each vehicle to the nearest target it has seen itself, no sharing
    oracle   perfect knowledge, centralised: the Hungarian (`edge.core.allocation.oracle.hungarian`) on
             the true targets' positions and the vehicles' true positions, costs as flight times along
             paths around the obstacles that reach the flight height (`PathPlanner`), solved at the start
             and again after each service

Every vehicle is the bench's JSBSim F450 with the virtual autopilot, its own edge core (`Core` through
`LockstepDaemon`, 50 Hz), its state broadcast to its peers at `[peers] rate_hz` (the peer tracker and the
safety layer's separation filter on in every variant), and its forward camera (`FORWARD_MOUNT`, 45
degrees down, 90 degrees across 320 x 240 px, 10 Hz) rendered at its true pose and run through the
committed detector (`hil.bench.vision.LockstepVision`). The mission sees the detections as the daemon's
perception hands them over, geolocates them and searches its strip of the area.

Per run and variant (metrics.json `runs[]`): `completion_s` (sim seconds from the start until every
target has been serviced once; None when not all were), `end_s` (every live vehicle landed), `distance_m`
(the true horizontal path of all vehicles), `serviced` (distinct true targets), `duplicates` (services of
a target already serviced), `false_services` (a service with no true target within 2.5 m),
`allocation_changes`, `min_separation_m` (3-D, truth, every physics step) and `conflicts` (pairs inside
`separation_m`), `collisions` (vehicles that crashed: ground or obstacle), `landed`, `oracle_cost_s` (the
Hungarian's total on the true start-to-target flight times: the score of one static assignment).
`summary` has the means by variant and the aims: the auction's completion within 10 % of the oracle's,
at least 20 % shorter than the greedy's (each on the per-seed ratios of the seeds both completed: their
mean, its seeded 95 % paired-bootstrap interval `ci95`, and met only when the bound on the failing side
clears the aim on at least MIN_PAIRED_SEEDS seeds), no duplicate service, no separation violation (and
with a decoy, none serviced; with a partition, the claims agreeing again after every heal).

Faults (`[[faults]]`): `edge_kill` kills vehicle `vehicle`'s daemon `after_s` after it was first given a
target (its setpoints and broadcasts stop; the autopilot's GUID_TIMEOUT and FS_GCS failsafe land it);
the others' auctions must give its target to someone else (`reallocation_s`: from the kill to the first
assignment of that target's true position to another vehicle). `[peers] loss_probability` loses each
peer message per receiver. `decoy` (`DecoyFault`): vehicle `vehicle`'s detector reports a target at
`pos_ne_m` (its centre `height_m` above the ground) on the first `frames` frames from `start_s` in which
one there would be seen. The boxes are injected, not rendered (nothing is drawn there: the committed
detector is not known to mistake anything on the bench for a target on a few frames, and such a thing
could not be put on a chosen number of frames): each is the box a target of the world's size there would
have, added to the rendered frame's detections and geolocated by the same `observe`. It must stand in the
search area, clear of the obstacles and 5 m or more from every real target (where it walks too), so a
service of it is told from theirs. Reported (`decoys[]`): its `frames`, `services` (aim none; a service
there is a false service too), who was `assigned` it when, `allocatable_max` (daemons allocating it at
once) and `dead_after_s` (from its last frame until no daemon in play allocates it: None, still at the
end); `decoy_services` sums them. `partition` (`PartitionFault`): from `start_s` for `duration_s` only
the vehicles of one of `groups` hear each other (the link twin's `Partition`; vehicles in no group form one
more). Every 50 ms the auction variant's claims are compared over the vehicles in play (`claims_agree`:
every daemon's vehicle-to-target claims the same, no two holding one target id or tracks of one true
target); reported (`partitions[]`): `diverged_s` (time they disagreed during the partition), `reconsistent_s`
(from the heal until they first agree again; None: never; the row's `reconsistent_s` is the worst) and
`inconsistent_after_s` (time they disagreed after that, new targets' epochs included), beside the
duplicate services; the target maps are compared at the same samples (`map_targets`: the true targets
each daemon's map holds, a confirmed track, serviced or not, within SERVICE_MATCH_M of one):
`maps_reconsistent_s` (from the heal until every map holds the same ones; None: never; the row's is the
worst) and `maps_differ_at_heal` (those some held and not all at the heal). What the daemons' map
resyncs sent (`SwarmAssigner.resync`, edge.core.missions.swarm_assigner) is each vehicle's `resync`
(resyncs, messages, observations and their CDR `bytes`, 30 + 56 an observation), `refresh` the same
for its low-rate refreshes (`SwarmAssigner.refresh`). Bad faults are
refused at load naming the key: a vehicle outside the fleet, groups overlapping, empty, naming unknown
vehicles or holding the whole fleet, a duration not above 0, a decoy outside the area, inside an
obstacle or near a target.

Run it with `python -m hil.bench.swarm_mission` (`--help`) or `hil bench run <scenario>`; `--workers N`
flies the runs in N local processes and `--ray HOST:PORT` on a Ray cluster (`hil.bench.fanout`), with
the same rows: every run takes its randomness from its seed.
"""

from __future__ import annotations

import hashlib
import json
import math
import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Final

import numpy as np

from edge.core.allocation.cost import CostModel, CostParams
from edge.core.allocation.oracle import UNASSIGNED, hungarian
from edge.core.allocation.paths import BoxObstacle, CylinderObstacle, ObstacleShape, PathPlanner
from edge.core.estimation import GeodeticOrigin, HorizontalFilterParams
from edge.core.estimation.geolocation import GroundFix
from edge.core.missions.local_targets import LocalGreedyAssigner
from edge.core.missions.search import NE, SearchPatternError
from edge.core.missions.swarm_assigner import SwarmAssigner
from edge.core.missions.swarm_targets import Assignment, SwarmTargets, SwarmTargetsParams, TargetAssigner
from edge.core.pipeline import Core, CoreConfig, TickOutput
from edge.core.types import Detection, VisionFrame
from edge.perception.geometry import observe
from edge.service.validation import Validator, between, open_interval
from edge.swarm.kinds import STATE
from edge.swarm.link import core_input, outgoing
from edge.swarm.lockstep import LockstepBus, LockstepLinkParams, LockstepPeerLink, Partition
from edge.swarm.messages import own_state
from hil.bench.fanout import fan_out_in_order
from hil.bench.lockstep_daemon import LockstepDaemon
from hil.bench.metrics import paired_difference
from hil.bench.scenario import ScenarioError, _world
from hil.bench.shipped import ScenarioFiles, check_variants, variant_scenario_main
from hil.bench.swarm import SeparationMonitor, swarm_safety
from hil.bench.vision import FORWARD_MOUNT, LockstepVision, VisionSpec, target_camera_spec
from hil.lockstep import LockstepWorld
from hil.sim.sensors import SENSOR_PROFILES
from hil.sim.vehicle import VehicleConfig
from hil.sim.world import Box, Cylinder, World

NS: Final = 1_000_000_000
KIND: Final = "swarm_mission"
VARIANTS: Final = ("auction", "greedy", "oracle")
FAULT_KINDS: Final = ("edge_kill", "decoy", "partition")
#: The detector's box for a decoy is put on a frame only where a 1 m target would be found: within this
#: of the camera (the geolocation's view_range_m; the detector finds a 1 m target out to 14 m).
DECOY_RANGE_M: Final = 12.0
DECOY_CONFIDENCE: Final = 0.6
#: Completion aims (auction against the oracle and greedy) are judged on the paired seeds' 95 % bootstrap
#: bound, and not at all on fewer seeds than this (a bound on two or three seeds is no bound).
MIN_PAIRED_SEEDS: Final = 5
#: Claims are compared across the daemons this often (sim seconds) for a partition's re-agreement.
CLAIMS_SAMPLE_S: Final = 0.05
MAX_VEHICLES: Final = 16
#: A service counts as one of a true target's when the target was within this of the serviced point.
SERVICE_MATCH_M: Final = 2.5
REPO: Final = Path(__file__).resolve().parents[2]
MODEL_PATH: Final = REPO / "models" / "detector" / "yolov5n_bench.onnx"
MODEL_SHA256: Final = "d165dfa041f7438d4ba431b0adb91eb8a5b171c505ca097efa018bcec10a6074"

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
    "area",
    "mission",
    "peers",
    "camera",
    "faults",
)


@dataclass(frozen=True, slots=True)
class VehiclesSpec:
    count: int = 3
    """N: 2..16 (the scenario's parameter: 3, 5, 8; `--count` overrides it)."""
    start_n_m: float = -4.0
    """The start line's north coordinate; the vehicles stand `spacing_m` apart along it."""
    centre_e_m: float = 20.0
    spacing_m: float = 4.0
    separation_m: float = 2.0
    """The separation filter's minimum and the metrics' conflict distance (3-D, metres)."""


@dataclass(frozen=True, slots=True)
class AreaSpec:
    n_min_m: float = 0.0
    n_max_m: float = 40.0
    e_min_m: float = 0.0
    e_max_m: float = 40.0


@dataclass(frozen=True, slots=True)
class MissionSpec:
    search_height_m: float = 6.0
    cruise_speed_mps: float = 2.0
    lane_spacing_m: float = 10.0
    service_radius_m: float = 1.0
    service_s: float = 3.0
    max_mission_s: float = 400.0
    target_height_m: float | None = None
    """The targets' height (their centres above the ground) where the daemon is told it: the detections'
    rays are cut with that plane. None (the default): not told, the daemon triangulates each target's."""
    max_target_height_m: float = 4.0
    """The top of the height band along each ray when target_height_m is not given."""


@dataclass(frozen=True, slots=True)
class PeersSpec:
    rate_hz: float = 10.0
    latency_s: float = 0.005
    jitter_s: float = 0.0
    loss_probability: float = 0.0


@dataclass(frozen=True, slots=True)
class CameraSpec:
    rate_hz: float = 5.0
    """Frames a second of sim time, each rendered and run through the detector (its CPU is most of a
    run's: 5 Hz is 0.4 m of track a frame at 2 m/s)."""
    latency_s: float = 0.05


@dataclass(frozen=True, slots=True)
class FaultSpec:
    """`edge_kill`: vehicle's daemon killed after_s after its first assignment."""

    kind: str
    vehicle: int
    """The sysid (1..N) whose daemon is killed."""
    after_s: float
    """After the vehicle was first given a target (sim seconds)."""

    @property
    def vehicles(self) -> tuple[int, ...]:
        return (self.vehicle,)

    def describe(self) -> str:
        return f"{self.kind} vehicle {self.vehicle} +{self.after_s:g} s"


@dataclass(frozen=True, slots=True)
class DecoyFault:
    """`decoy`: vehicle's detector takes a patch of ground at pos_ne_m for a target on `frames` frames.

    Injected, not rendered: on the first `frames` frames captured at or after start_s in which a target at
    the decoy's place would be found (in front of the camera, its box whole in the image, within
    DECOY_RANGE_M), the frame gets one more `target` detection, the box a target of the world's size there
    would have (confidence DECOY_CONFIDENCE), geolocated by the same `observe` as the detector's own."""

    kind: str
    vehicle: int
    pos_ne_m: tuple[float, float]
    height_m: float = 0.5
    """The decoy's centre above the ground (a 1 m ball on the ground: 0.5)."""
    start_s: float = 0.0
    """Sim seconds from the run's start."""
    frames: int = 4

    @property
    def vehicles(self) -> tuple[int, ...]:
        return (self.vehicle,)

    def describe(self) -> str:
        n, e = self.pos_ne_m
        return (
            f"decoy at ({n:g}, {e:g}) on {self.frames} frames of vehicle {self.vehicle} "
            f"from {self.start_s:g} s"
        )


@dataclass(frozen=True, slots=True)
class PartitionFault:
    """`partition`: from start_s for duration_s only vehicles of one group hear each other on the peer link
    (`edge.swarm.lockstep.Partition`; vehicles in no group form one more group)."""

    kind: str
    groups: tuple[tuple[int, ...], ...]
    start_s: float
    """Sim seconds from the run's start."""
    duration_s: float = 10.0

    @property
    def vehicles(self) -> tuple[int, ...]:
        return tuple(v for g in self.groups for v in g)

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def partition(self) -> Partition:
        return Partition(self.start_s, self.end_s, tuple(frozenset(g) for g in self.groups))

    def describe(self) -> str:
        groups = " | ".join(",".join(str(v) for v in g) for g in self.groups)
        return f"partition {groups} from {self.start_s:g} s for {self.duration_s:g} s"


Fault = FaultSpec | DecoyFault | PartitionFault


@dataclass(frozen=True, slots=True)
class SwarmMissionScenario:
    name: str
    path: Path
    description: str
    world: World
    sensor_profile: str
    runs: int
    seed: int
    variants: tuple[str, ...]
    max_sim_s: float
    vehicles: VehiclesSpec
    area: AreaSpec
    mission: MissionSpec
    peers: PeersSpec
    camera: CameraSpec = field(default_factory=CameraSpec)
    faults: tuple[Fault, ...] = ()

    @property
    def targets(self) -> tuple[int, ...]:
        """The indices in the world's targets of those the mission services (kind `target`)."""
        return tuple(i for i, t in enumerate(self.world.targets) if t.kind == "target")

    def starts_ne_m(self) -> list[NE]:
        v = self.vehicles
        return [(v.start_n_m, v.centre_e_m + (i - (v.count - 1) / 2) * v.spacing_m) for i in range(v.count)]

    def with_options(
        self,
        *,
        count: int | None = None,
        runs: int | None = None,
        seed: int | None = None,
        variants: Sequence[str] | None = None,
        loss: float | None = None,
    ) -> SwarmMissionScenario:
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
        if loss is not None:
            if not 0 <= loss < 1:
                r.error("--loss", f"expected a probability in [0, 1), got {loss}")
            out = replace(out, peers=replace(out.peers, loss_probability=loss))
        if not r.errors:
            _check_layout(r, out)
            for i, f in enumerate(out.faults):
                _check_fault_vehicles(r, f, out.vehicles.count, f"faults[{i}]", " (--count)")
        if r.errors:
            raise ScenarioError("\n".join(r.errors))
        return out


# ----------------------------------------------------------------------------- loading
FILES = ScenarioFiles("missions", KIND)
swarm_mission_scenario_names = FILES.names
swarm_mission_scenario_path = FILES.path


def load_swarm_mission_scenario(ref: str | Path) -> SwarmMissionScenario:
    return parse_swarm_mission_scenario(*FILES.read(ref))


def _check_count(r: Validator, count: int, where: str) -> None:
    if count < 2:
        r.error(where, f"{count}: a swarm mission needs at least 2 vehicles (one flies the single mission)")
    elif count > MAX_VEHICLES:
        r.error(where, f"{count}: at most {MAX_VEHICLES} vehicles")


def _check_layout(r: Validator, sc: SwarmMissionScenario) -> None:
    """The starts inside the arena and clear of the obstacles, the area inside the arena."""
    w, a = sc.world, sc.area
    for i, (n, e) in enumerate(sc.starts_ne_m()):
        if not w.inside_arena((n, e, -1.0)):
            r.error("vehicles", f"vehicle {i + 1}'s start ({n:g}, {e:g}) is outside world {w.name!r}'s arena")
        elif w.contact((n, e, -0.3), 1.0) is not None:
            r.error("vehicles", f"vehicle {i + 1}'s start ({n:g}, {e:g}) is within 1 m of an obstacle")
    for n, e in ((a.n_min_m, a.e_min_m), (a.n_max_m, a.e_max_m)):
        if not w.inside_arena((n, e, -1.0)):
            r.error("area", f"corner ({n:g}, {e:g}) is outside world {w.name!r}'s arena")


FAULT_KEYS: Final = {
    "edge_kill": ("kind", "vehicle", "after_s"),
    "decoy": ("kind", "vehicle", "pos_ne_m", "height_m", "start_s", "frames"),
    "partition": ("kind", "groups", "start_s", "duration_s"),
}


def _fault(r: Validator, t: Mapping[str, Any], where: str) -> Fault | None:
    """One [[faults]] table by its kind (its own keys); None when anything in it was bad (reported)."""
    kind = r.one_of(t, "kind", FAULT_KINDS, "fault kind", where)
    if kind is None:
        return None
    r.check_keys(t, FAULT_KEYS[kind], where)
    if kind == "edge_kill":
        fv = r.get(t, "vehicle", int, where, default=1)
        fa = r.get(t, "after_s", float, where, default=1.0, rule=between(0.0, 3600.0))
        return FaultSpec(kind, fv, fa) if fv is not None and fa is not None else None
    if kind == "decoy":
        fv = r.get(t, "vehicle", int, where, default=1)
        start = r.get(t, "start_s", float, where, default=0.0, rule=between(0.0, 3600.0))
        pos = r.get(t, "pos_ne_m", tuple[float, float], where)
        height = r.get(t, "height_m", float, where, default=0.5, rule=open_interval(0.0, 100.0))
        frames = r.get(t, "frames", int, where, default=4, rule=between(1, 100))
        if None in (fv, pos, height, frames, start):
            return None
        return DecoyFault(kind, fv, pos, height, start, frames)
    groups = r.get(t, "groups", tuple[tuple[int, ...], ...], where)
    start = r.get(t, "start_s", float, where, rule=between(0.0, 3600.0))
    duration = r.get(t, "duration_s", float, where, default=10.0)
    if duration is not None and not 0 < duration <= 3600:
        r.error(f"{where}.duration_s", f"{duration:g}: expected a duration in (0, 3600] s")
        duration = None
    if groups is not None:
        seen: set[int] = set()
        for k, g in enumerate(groups):
            if not g:
                r.error(f"{where}.groups[{k}]", "an empty group: name one or more vehicles")
            twice = sorted(seen & set(g)) + sorted({v for v in g if g.count(v) > 1} - seen)
            if twice:
                r.error(
                    f"{where}.groups[{k}]", f"vehicles {twice} are in another group (or twice in this one)"
                )
            seen |= set(g)
        if not groups:
            r.error(f"{where}.groups", "expected one or more groups of vehicles, e.g. [[1], [2, 3]]")
    if groups is None or duration is None or start is None or not groups or not all(groups):
        return None
    return PartitionFault(kind, groups, start, duration)


def _check_fault_vehicles(r: Validator, f: Fault, count: int, where: str, why: str = "") -> None:
    """Every vehicle a fault names is in the fleet; a partition cuts the fleet in two or more."""
    key = "groups" if isinstance(f, PartitionFault) else "vehicle"
    for v in f.vehicles:
        if not 1 <= v <= count:
            r.error(f"{where}.{key}", f"{v}: the scenario flies vehicles 1..{count}{why}")
    if isinstance(f, PartitionFault) and len(f.groups) == 1 and set(f.groups[0]) >= set(range(1, count + 1)):
        r.error(f"{where}.groups", f"one group of every vehicle 1..{count}: the partition cuts nothing")


def _check_decoy(r: Validator, f: DecoyFault, world: World, area: AreaSpec, where: str) -> None:
    """A decoy inside the search area, clear of the obstacles, and far enough from every real target (where
    it walks too) that a service of it is told from one of theirs."""
    n, e = f.pos_ne_m
    if not (area.n_min_m <= n <= area.n_max_m and area.e_min_m <= e <= area.e_max_m):
        r.error(
            f"{where}.pos_ne_m",
            f"({n:g}, {e:g}) is outside the search area (n {area.n_min_m:g}..{area.n_max_m:g}, "
            f"e {area.e_min_m:g}..{area.e_max_m:g})",
        )
        return
    sizes = [t.size_m for t in world.targets if t.kind == "target"]
    hit = world.contact((n, e, -f.height_m), (max(sizes) if sizes else 1.0) / 2)
    if hit is not None:
        r.error(f"{where}.pos_ne_m", f"({n:g}, {e:g}) is inside obstacles[{world.obstacles.index(hit)}]")
    for t in world.targets:
        if t.kind != "target":
            continue
        for _, point in t.footprint_samples():
            if math.dist((n, e), point[:2]) < 2 * SERVICE_MATCH_M:
                r.error(
                    f"{where}.pos_ne_m",
                    f"({n:g}, {e:g}) is within {2 * SERVICE_MATCH_M:g} m of target {t.name!r}: a service of "
                    "the decoy would not be told from one of the target",
                )
                break


def parse_swarm_mission_scenario(data: Mapping[str, Any], path: Path) -> SwarmMissionScenario:
    """Validate a swarm mission scenario; every problem at once in one ScenarioError naming its key."""
    r = Validator(path)
    r.check_keys(data, TOP_KEYS, "")
    name = r.get(data, "name", str, default=path.stem)
    kind = r.get(data, "kind", str)
    if kind is not None and kind != KIND:
        r.error("kind", f"expected {KIND!r}, got {kind!r}")
    description = r.get(data, "description", str, default="")
    world = _world(r, path, r.get(data, "world", str, default="mission_field"))
    profile = r.one_of(data, "sensor_profile", sorted(SENSOR_PROFILES), "sensor profile", default="paper")
    runs = r.get(data, "runs", int, default=20, rule=between(1, 10_000))
    seed = r.get(data, "seed", int, default=1)
    variants = r.get(data, "variants", tuple[str, ...], default=VARIANTS)
    if variants is not None:
        check_variants(r, variants, VARIANTS, "variants")
    max_sim_s = r.get(data, "max_sim_s", float, default=600.0, rule=between(10.0, 7200.0))
    vehicles = r.overrides(VehiclesSpec, r.table(data, "vehicles"), "vehicles")
    if vehicles is not None:
        _check_count(r, vehicles.count, "vehicles.count")
        if not (vehicles.spacing_m > vehicles.separation_m > 0):
            r.error("vehicles.spacing_m", f"{vehicles.spacing_m}: expected more than separation_m > 0")
    area = r.overrides(AreaSpec, r.table(data, "area"), "area")
    mission = r.overrides(MissionSpec, r.table(data, "mission"), "mission")
    peers = r.overrides(PeersSpec, r.table(data, "peers"), "peers")
    if peers is not None:
        if not 0 < peers.rate_hz <= 50:
            r.error("peers.rate_hz", f"{peers.rate_hz}: expected 0 < rate <= 50")
        if not 0 <= peers.loss_probability < 1:
            r.error("peers.loss_probability", f"{peers.loss_probability}: expected a probability in [0, 1)")
        if not (peers.latency_s >= 0 and peers.jitter_s >= 0):
            r.error("peers.latency_s", "latency_s and jitter_s: expected numbers >= 0")
    camera = r.overrides(CameraSpec, r.table(data, "camera"), "camera")
    if camera is not None:
        if not 0 < camera.rate_hz <= 30:
            r.error("camera.rate_hz", f"{camera.rate_hz}: expected 0 < rate <= 30")
        if not 0 <= camera.latency_s < 1:
            r.error("camera.latency_s", f"{camera.latency_s}: expected 0 <= latency < 1 s")
    faults = [f for i, t in enumerate(r.tables(data, "faults")) if (f := _fault(r, t, f"faults[{i}]"))]
    for i, f in enumerate(faults):
        if vehicles is not None:
            _check_fault_vehicles(r, f, vehicles.count, f"faults[{i}]")
        if isinstance(f, DecoyFault) and world is not None and area is not None:
            _check_decoy(r, f, world, area, f"faults[{i}]")
    if world is not None and not any(t.kind == "target" for t in world.targets):
        r.error(
            "world",
            f"world {world.name!r} declares no [[targets]] of kind 'target' (M = 0): nothing to service",
        )
    if area is not None and mission is not None:
        try:
            SwarmTargetsParams(
                area.n_min_m,
                area.n_max_m,
                area.e_min_m,
                area.e_max_m,
                search_height_m=mission.search_height_m,
                cruise_speed_mps=mission.cruise_speed_mps,
                lane_spacing_m=mission.lane_spacing_m,
                service_radius_m=mission.service_radius_m,
                service_s=mission.service_s,
                max_mission_s=mission.max_mission_s,
                target_height_m=mission.target_height_m,
                max_target_height_m=mission.max_target_height_m,
            )
        except SearchPatternError as exc:
            field_name = str(exc).split(":", 1)[0]
            section = "area" if field_name.startswith("area_") else "mission"
            key = field_name.removeprefix("area_") if section == "area" else field_name
            r.error(f"{section}.{key}", str(exc).split(":", 1)[-1].strip())
    if (
        r.errors
        or world is None
        or vehicles is None
        or area is None
        or mission is None
        or peers is None
        or camera is None
    ):
        raise ScenarioError("\n".join(r.errors))
    sc = SwarmMissionScenario(
        name=name,
        path=path,
        description=description,
        world=world,
        sensor_profile=profile,
        runs=runs,
        seed=seed,
        variants=tuple(variants),
        max_sim_s=max_sim_s,
        vehicles=vehicles,
        area=area,
        mission=mission,
        peers=peers,
        camera=camera,
        faults=tuple(faults),
    )
    _check_layout(r, sc)
    if r.errors:
        raise ScenarioError("\n".join(r.errors))
    return sc


# ----------------------------------------------------------------------------- the flight
def planner_obstacles(world: World) -> list[ObstacleShape]:
    """The world's obstacles as the allocation's path planner takes them."""
    out: list[ObstacleShape] = []
    for o in world.obstacles:
        if isinstance(o, Cylinder):
            out.append(CylinderObstacle(o.center_n_m, o.center_e_m, o.radius_m, o.height_m))
        elif isinstance(o, Box):
            out.append(BoxObstacle(o.center_n_m, o.center_e_m, o.size_n_m, o.size_e_m, o.height_m, o.yaw_rad))
    return out


def cost_model(sc: SwarmMissionScenario, **kw: float) -> CostModel:
    planner = PathPlanner(planner_obstacles(sc.world), altitude_m=sc.mission.search_height_m)
    return CostModel(planner, CostParams(cruise_speed_mps=sc.mission.cruise_speed_mps, **kw))


class OracleAssigner:
    """Perfect knowledge, centralised: the Hungarian on the true targets and the vehicles' true positions,
    solved when every vehicle has asked once and again after each service. `handle(i)`: vehicle i's."""

    def __init__(self, sc: SwarmMissionScenario, bench: LockstepWorld) -> None:
        self.sc = sc
        self.bench = bench
        self.costs = cost_model(sc, switching_cost_s=0.0, crowd_cost_s=0.0)
        self.ids = sc.targets
        self.asked: set[int] = set()
        self.done: set[int] = set()
        self.plan: dict[int, int] = {}
        self.stale = True
        self.solves = 0

    def handle(self, i: int) -> TargetAssigner:
        return _OracleHandle(self, i)

    def _truth_ne(self, i: int) -> NE:
        p = self.bench.vehicle(i + 1).truth.pos_ned_m
        return (p[0], p[1])

    def assignment(self, i: int, t_ns: int) -> Assignment | None:
        self.asked.add(i)
        world = self.sc.world.at(t_ns / NS)
        if self.stale and len(self.asked) == self.sc.vehicles.count:
            left = [j for j in self.ids if j not in self.done]
            vids = list(range(self.sc.vehicles.count))
            self.plan = {}
            if left:
                c = self.costs.matrix(
                    [self._truth_ne(k) for k in vids], [world.targets[j].pos_ned_m[:2] for j in left]
                )
                a = hungarian(c)
                self.plan = {vids[r]: left[col] for r, col in enumerate(a.target_of) if col != UNASSIGNED}
            self.stale = False
            self.solves += 1
        j = self.plan.get(i)
        if j is None:
            return None
        tgt = self.sc.world.targets[j]
        vel = tgt.velocity_at(t_ns / NS)
        pos = world.targets[j].pos_ned_m
        return Assignment(j, (pos[0], pos[1]), (vel[0], vel[1]))

    def serviced(self, target_id: int) -> None:
        self.done.add(target_id)
        self.stale = True


@dataclass
class _OracleHandle:
    oracle: OracleAssigner
    index: int

    def note_frame(
        self, t_ns: int, own_ne_m: NE, fixes: Sequence[GroundFix], sees: Callable[[NE], bool]
    ) -> None:
        return  # it knows already

    def assignment(self, t_ns: int, own_ne_m: NE) -> Assignment | None:
        return self.oracle.assignment(self.index, t_ns)

    def serviced(self, t_ns: int, target_id: int) -> None:
        self.oracle.serviced(target_id)


def oracle_cost_s(sc: SwarmMissionScenario) -> float:
    """The Hungarian's total over the true start-to-target flight times (seconds): one static assignment."""
    c = cost_model(sc, switching_cost_s=0.0, crowd_cost_s=0.0).matrix(
        sc.starts_ne_m(), [sc.world.targets[j].pos_ned_m[:2] for j in sc.targets]
    )
    return hungarian(c).total_cost


@dataclass(slots=True)
class VehicleResult:
    sysid: int
    phase: str = ""
    failure: str = ""
    killed_at_s: float | None = None
    landed: bool = False
    home_m: float | None = None
    crash: str = ""
    distance_m: float = 0.0
    services: list[dict[str, Any]] = field(default_factory=list)
    allocation_changes: int = 0
    refused_assignments: int = 0
    assigned: list[tuple[float, int, NE]] = field(default_factory=list)
    """(t_s, target id, where) of each new assignment, for the re-allocation time."""
    lost_changes: list[tuple[float, tuple[int, ...]]] = field(default_factory=list)
    """(t_s, the peers its auction counts lost) at each change of that set, for when the survivors
    re-allocated without a killed vehicle (and whether it ever came back)."""
    epochs: int = 0
    """Auction epochs this vehicle's daemon started (each a re-allocation)."""
    frames: int = 0
    detections: int = 0
    peer_link: dict[str, Any] = field(default_factory=dict)
    assigner_drops: dict[str, int] = field(default_factory=dict)
    resync: dict[str, int] = field(default_factory=dict)
    """The daemon's map resyncs (`SwarmAssigner.resync`: resyncs, messages, observations) and their bytes
    in CDR (30 + 56 an observation, each message)."""
    refresh: dict[str, int] = field(default_factory=dict)
    """The daemon's low-rate map refreshes (`SwarmAssigner.refresh`, the same counts) and their bytes."""
    summary: str = ""


class DecoyVision(LockstepVision):
    """The target camera of a vehicle whose detector is fooled by decoys (`DecoyFault`): each captured frame
    is the rendered one through the committed detector, plus one injected `target` box per decoy due on
    it (see DecoyFault), geolocated by the same `observe`. `injected`: (capture s, decoy index) of each."""

    def __init__(
        self,
        bench: LockstepWorld,
        sysid: int,
        spec: VisionSpec,
        decoys: Sequence[DecoyFault],
        size_m: float,
        known_size_m: Mapping[str, float] | None = None,
    ) -> None:
        super().__init__(bench, sysid, spec, FORWARD_MOUNT, known_size_m=known_size_m)
        self.decoys = tuple(decoys)
        self.size_m = size_m
        self.left = [d.frames for d in self.decoys]
        self.injected: list[tuple[float, int]] = []

    def step(self, t_ns: int) -> list[VisionFrame]:
        captures = t_ns >= self._next_ns
        out = super().step(t_ns)
        if not (captures and any(self.left)):
            return out
        extra = self._boxes(t_ns)
        if not extra:
            return out
        obs = tuple(observe(d, self.geometry, self.ranges) for d in extra)
        for frames in (self._pending, out):  # the frame captured now: still pending, or out at latency 0
            if frames and frames[-1].frame_t_ns == t_ns:
                f = frames[-1]
                frames[-1] = replace(f, detections=f.detections + extra, observations=f.observations + obs)
                break
        return out

    def _boxes(self, t_ns: int) -> tuple[Detection, ...]:
        truth = self.bench.vehicle(self.sysid).truth
        cam = self.camera
        pose = cam.pose(truth.pos_ned_m, truth.euler_rad)
        k = cam.intrinsics
        out: list[Detection] = []
        for i, d in enumerate(self.decoys):
            if not self.left[i] or t_ns < round(d.start_s * NS):
                continue
            point = np.array([[d.pos_ne_m[0], d.pos_ne_m[1], -d.height_m]])
            uv, depth = cam.project(pose, point)
            z = float(depth[0])
            if z <= 0 or float(np.linalg.norm(point[0] - pose.pos_ned_m)) > DECOY_RANGE_M:
                continue
            half = k.fx_px * self.size_m / z / 2
            u, v = float(uv[0, 0]), float(uv[0, 1])
            if not (half < u < k.width_px - half and half < v < k.height_px - half):
                continue
            out.append(Detection(t_ns, "target", DECOY_CONFIDENCE, (u - half, v - half, u + half, v + half)))
            self.left[i] -= 1
            self.injected.append((t_ns / NS, i))
        return tuple(out)


def mission_params(sc: SwarmMissionScenario, index: int, variant: str) -> SwarmTargetsParams:
    """The daemon's mission of vehicle `index` (0-based) of the scenario, for a variant."""
    a, m = sc.area, sc.mission
    return SwarmTargetsParams(
        a.n_min_m,
        a.n_max_m,
        a.e_min_m,
        a.e_max_m,
        vehicle_index=index,
        vehicle_count=sc.vehicles.count,
        lane_spacing_m=m.lane_spacing_m,
        search_height_m=m.search_height_m,
        cruise_speed_mps=m.cruise_speed_mps,
        service_radius_m=m.service_radius_m,
        service_s=m.service_s,
        max_mission_s=m.max_mission_s,
        target_height_m=m.target_height_m,
        max_target_height_m=m.max_target_height_m,
        camera_offset_body_m=FORWARD_MOUNT.offset_body_m,
        camera_pitch_rad=FORWARD_MOUNT.euler_rad[1],
        assigner="greedy" if variant == "greedy" else "auction",
    )


class _Vehicle:
    def __init__(
        self,
        sc: SwarmMissionScenario,
        variant: str,
        sysid: int,
        bench: LockstepWorld,
        bus: LockstepBus,
        key: bytes,
        oracle: OracleAssigner | None,
    ) -> None:
        n = sc.vehicles.count
        roster = list(range(1, n + 1))
        w = sc.world
        self.sysid = sysid
        self.sc = sc
        self.vehicle = bench.vehicle(sysid)
        self.start = sc.starts_ne_m()[sysid - 1]
        self.result = VehicleResult(sysid)
        params = mission_params(sc, sysid - 1, variant)
        assigner: TargetAssigner
        if variant == "auction":
            assigner = SwarmAssigner(sysid, roster, cost_model(sc))
        elif variant == "greedy":
            assigner = LocalGreedyAssigner()
        else:
            assert oracle is not None
            assigner = oracle.handle(sysid - 1)
        self.mission = SwarmTargets(params, assigner, name=f"swarm_targets-{sysid}")
        config = CoreConfig(
            origin=GeodeticOrigin(w.origin_lat_deg, w.origin_lon_deg, w.origin_alt_msl_m),
            ground_alt_msl_m=w.origin_alt_msl_m,
            horizontal=HorizontalFilterParams(vel_sigma_mps=0.2, accel_sigma_mps2=2.0),
            safety=swarm_safety(w.arena, sc.vehicles.separation_m),
            vehicle_id=sysid,
            peer_ids=tuple(i for i in roster if i != sysid),
        )
        self.core = Core(config, self.mission)
        self.link: LockstepPeerLink = bus.attach(sysid, roster, key, swarm_name="mission")
        # The oracle knows where the targets are: its vehicles fly without the camera (the same flight).
        spec = replace(
            target_camera_spec(str(MODEL_PATH), MODEL_SHA256),
            rate_hz=sc.camera.rate_hz,
            latency_s=sc.camera.latency_s,
        )
        # The detector's range from box size assumes the world's target size, as the daemon's
        # [perception] known_size_m says it (bench_targets.toml: 1 m; the library default is 0.5 m).
        sizes = {t.size_m for t in w.targets if t.kind == "target"}
        known = {"target": sizes.pop()} if len(sizes) == 1 else None
        self.vision: LockstepVision | None = None
        decoys = [f for f in sc.faults if isinstance(f, DecoyFault) and f.vehicle == sysid]
        if variant != "oracle" and decoys:
            size = max(t.size_m for t in w.targets if t.kind == "target")
            self.vision = DecoyVision(bench, sysid, spec, decoys, size, known_size_m=known)
        elif variant != "oracle":
            self.vision = LockstepVision(bench, sysid, spec, FORWARD_MOUNT, known_size_m=known)
        self.daemon = LockstepDaemon(
            bench, sysid, self.core, tick_hz=50.0, before_tick=self.before_tick, on_tick=self.on_tick
        )
        self._state_ns = round(NS / sc.peers.rate_hz)
        self._next_state_ns = 0
        self._last_ne: NE = self.start
        self._current: int | None = None
        self.finished = False
        self.dead = False

    def before_tick(self, t_ns: int) -> None:
        for msg in self.link.poll(t_ns):
            x = core_input(msg)
            if x is not None:
                self.core.handle(x)

    def on_tick(self, out: TickOutput) -> None:
        r, now = self.result, out.t_ns
        if out.failed and not r.failure:
            r.failure = out.failed
        att = self.core.attitude
        if att is not None and now >= self._next_state_ns:
            self._next_state_ns = now + self._state_ns
            self.link.send(
                STATE, own_state(out.altitude, out.horizontal, att.euler_rad[2], out.phase, 0.0), now
            )
        for x in out.peer_sends:
            kind, payload = outgoing(x)
            self.link.send(kind, payload, now)
        self.link.take_sent()
        a = self.mission.assigner
        if isinstance(a, SwarmAssigner):
            lost = tuple(sorted(a.auction.lost))
            if lost != (r.lost_changes[-1][1] if r.lost_changes else ()):
                r.lost_changes.append((now / NS, lost))
            r.epochs = a.auction.stats.epochs_started
        cur = self.mission.current
        cid = cur.target_id if cur is not None else None
        if cid is not None and cid != self._current:
            assert cur is not None
            r.assigned.append((now / NS, cid, cur.pos_ne_m))
        self._current = cid

    def step(self, t_ns: int) -> None:
        truth = self.vehicle.truth
        here = (truth.pos_ned_m[0], truth.pos_ned_m[1])
        if not truth.on_ground:
            self.result.distance_m += math.dist(here, self._last_ne)
        self._last_ne = here
        if self.dead:
            return
        if self.finished:
            self.daemon.step()  # it still tells its peers where it stands
            return
        # Not on the ground (the mission looks only in the air); the first frames after the takeoff catch up
        # the camera's schedule (a few renders).
        for frame in self.vision.step(t_ns) if self.vision is not None and not truth.on_ground else ():
            self.result.frames += 1
            self.result.detections += sum(d.class_name == "target" for d in frame.detections)
            self.core.handle(frame)
        self.daemon.step()
        v = self.vehicle
        landed = self.mission.phase in ("landing", "done") and truth.on_ground and not v.autopilot.armed
        self.finished = v.crash is not None or bool(self.result.failure) or landed

    def allocatable_ne(self) -> list[NE]:
        """Where the targets are that this daemon would allocate now (the auction's, or the greedy map's
        confirmed ones it has not serviced); none for the oracle."""
        a = self.mission.assigner
        if isinstance(a, SwarmAssigner):
            tracks = [a.map.track(t) for t in a.auction.targets]
            return [(tr.pos_ned_m[0], tr.pos_ned_m[1]) for tr in tracks if tr is not None]
        if isinstance(a, LocalGreedyAssigner):
            return [tr.pos_ne_m for tr in a.map.confirmed() if tr.target_id not in a.done]
        return []

    @property
    def in_play(self) -> bool:
        """Alive and still allocating (not landing, landed or failed)."""
        return not self.dead and self.mission.phase not in ("landing", "done", "failed")

    def kill(self, t_s: float) -> None:
        self.dead = True
        self.result.killed_at_s = t_s
        self.daemon.kill()
        self.link.close()

    def finish(self) -> VehicleResult:
        r, v, m = self.result, self.vehicle, self.mission
        r.phase = m.phase
        if v.crash is not None:
            r.crash = f"{v.crash.reason} at t={v.crash.t_s:.2f} s"
        t = v.truth
        r.landed = t.on_ground and not v.autopilot.armed and v.crash is None
        r.home_m = math.dist((t.pos_ned_m[0], t.pos_ned_m[1]), self.start) if r.landed else None
        r.allocation_changes = m.allocation_changes
        r.refused_assignments = m.refused_assignments
        r.summary = m.summary()
        for t_ns, tid, ne in m.services:
            name, miss = true_target(self.sc, t_ns, ne)
            r.services.append(
                {
                    "t_s": round(t_ns / NS, 3),
                    "target_id": tid,
                    "ne_m": [round(ne[0], 2), round(ne[1], 2)],
                    "true_target": name,
                    "miss_m": round(miss, 3),
                }
            )
        s = self.link.stats
        r.peer_link = {
            "messages_sent": s.messages_sent,
            "messages_received": s.messages_received,
            "drops": {k: n for k, n in s.drops.items() if n},
        }
        if isinstance(m.assigner, SwarmAssigner):
            r.assigner_drops = {k: n for k, n in m.assigner.all_drops().items() if n}
            r.resync, r.refresh = _with_bytes(m.assigner.resync), _with_bytes(m.assigner.refresh)
        if not self.dead:
            self.link.close()
        return r


def _with_bytes(counts: Mapping[str, int]) -> dict[str, int]:
    """Counts of re-sent target observations (`SwarmAssigner.resync` / `refresh`) with their CDR bytes:
    30 a message and 56 an observation (edge.swarm.messages)."""
    return {**counts, "bytes": 30 * counts["messages"] + 56 * counts["observations"]}


def claims_agree(sc: SwarmMissionScenario, t_s: float, vehicles: Sequence[_Vehicle]) -> tuple[bool, str]:
    """Whether the auction's allocations are consistent now over the vehicles in play: every daemon's claims
    (vehicle -> target, its `AuctionVehicle.assignment()` over the vehicles in play) the same, no two
    vehicles holding one target id, and no two holding tracks of one true target (within SERVICE_MATCH_M
    of it); and why not."""
    live = [v for v in vehicles if v.in_play and isinstance(v.mission.assigner, SwarmAssigner)]
    ids = {v.sysid for v in live}
    assigners = [v.mission.assigner for v in live]
    views = [
        {w: t for w, t in a.auction.assignment().items() if w in ids}
        for a in assigners
        if isinstance(a, SwarmAssigner)
    ]
    if any(view != views[0] for view in views):
        return False, "views differ"
    held: dict[int, int] = {}
    truth: dict[str, int] = {}
    for v, a in zip(live, assigners, strict=True):
        assert isinstance(a, SwarmAssigner)
        tid = a.auction.assigned_target()
        if tid is None:
            continue
        if tid in held:
            return False, f"vehicles {held[tid]} and {v.sysid} hold target {tid}"
        held[tid] = v.sysid
        tr = a.map.track(tid)
        if tr is None:
            continue
        name, miss = true_target(sc, round(t_s * NS), (tr.pos_ned_m[0], tr.pos_ned_m[1]))
        if name is not None and miss <= SERVICE_MATCH_M:
            if name in truth:
                return False, f"vehicles {truth[name]} and {v.sysid} hold tracks of target {name!r}"
            truth[name] = v.sysid
    return True, ""


def map_targets(sc: SwarmMissionScenario, t_s: float, vehicles: Sequence[_Vehicle]) -> list[frozenset[str]]:
    """Per auction vehicle in play, the true targets its daemon's target map holds: those with a confirmed
    track (serviced ones included) within SERVICE_MATCH_M of them now."""
    out = []
    t_ns = round(t_s * NS)
    for v in vehicles:
        a = v.mission.assigner
        if not (v.in_play and isinstance(a, SwarmAssigner)):
            continue
        names = set()
        for tr in a.map.tracks():
            if tr.confirmed:
                name, miss = true_target(sc, t_ns, (tr.pos_ned_m[0], tr.pos_ned_m[1]))
                if name is not None and miss <= SERVICE_MATCH_M:
                    names.add(name)
        out.append(frozenset(names))
    return out


def partition_report(
    f: PartitionFault,
    samples: Sequence[tuple[float, bool]],
    end_s: float,
    maps: Sequence[tuple[float, Sequence[frozenset[str]]]] = (),
) -> dict[str, Any]:
    """From the consistency samples (t_s, agree): how long the claims disagreed during the partition,
    the time from the heal until they agreed again (None: never), and how long they disagreed after that;
    from the map samples (t_s, the true targets each daemon's map holds): the time from the heal until
    every map holds the same ones (None: never), and which some held but not all at the heal."""
    dt = CLAIMS_SAMPLE_S
    during = sum(dt for t, ok in samples if f.start_s <= t < f.end_s and not ok)
    after = [(t, ok) for t, ok in samples if t >= f.end_s]
    first = next((t for t, ok in after if ok), None)
    later = sum(dt for t, ok in after if first is not None and t > first and not ok)
    maps_after = [(t, sets) for t, sets in maps if t >= f.end_s]
    maps_first = next((t for t, sets in maps_after if len(set(sets)) <= 1), None)
    at_heal = maps_after[0][1] if maps_after else ()
    return {
        "start_s": f.start_s,
        "end_s": f.end_s,
        "groups": [list(g) for g in f.groups],
        "diverged_s": round(during, 3),
        "reconsistent_s": None if first is None else round(first - f.end_s, 3),
        "inconsistent_after_s": round(later, 3),
        "maps_reconsistent_s": None if maps_first is None else round(maps_first - f.end_s, 3),
        "maps_differ_at_heal": sorted(frozenset().union(*at_heal) - frozenset.intersection(*at_heal))
        if at_heal
        else [],
        "healed_before_end": f.end_s <= end_s,
    }


def decoy_report(
    f: DecoyFault,
    index: int,
    vehicles: Sequence[_Vehicle],
    results: Sequence[VehicleResult],
    samples: Sequence[tuple[float, int]],
) -> dict[str, Any]:
    """A decoy's frames, services and assignments, and when no daemon would allocate it any more."""
    injected = [
        t
        for v in vehicles
        if isinstance(v.vision, DecoyVision)
        for t, i in v.vision.injected
        if v.vision.decoys[i] is f
    ]
    near = SERVICE_MATCH_M
    services = [s for r in results for s in r.services if math.dist(s["ne_m"], f.pos_ne_m) <= near]
    assigned = [(r.sysid, t) for r in results for t, _, ne in r.assigned if math.dist(ne, f.pos_ne_m) <= near]
    last = max(injected) if injected else None
    alive = [t for t, k in samples if k > 0]
    dead_s = None
    if last is not None:
        tail = [t for t, k in samples if t >= last]
        still = [t for t, k in samples if t >= last and k > 0]
        dead_s = 0.0 if not still else round(max(still) + CLAIMS_SAMPLE_S - last, 3)
        if still and tail and max(still) == max(tail):
            dead_s = None  # still allocatable at the end
    return {
        "index": index,
        "pos_ne_m": list(f.pos_ne_m),
        "vehicle": f.vehicle,
        "frames": len(injected),
        "frame_times_s": [round(t, 3) for t in injected],
        "services": len(services),
        "assigned": [[v, round(t, 3)] for v, t in assigned],
        "allocatable_max": max((k for _, k in samples), default=0),
        "allocatable_s": round(len(alive) * CLAIMS_SAMPLE_S, 3),
        "dead_after_s": dead_s,
    }


def true_target(sc: SwarmMissionScenario, t_ns: int, ne: NE) -> tuple[str | None, float]:
    """The world's target nearest a serviced point at the service time, and how far it was."""
    targets = sc.world.at(t_ns / NS).targets
    best = min((targets[j] for j in sc.targets), key=lambda t: math.dist(ne, t.pos_ned_m[:2]), default=None)
    if best is None:
        return None, math.inf
    return best.name, math.dist(ne, best.pos_ned_m[:2])


def swarm_key(seed: int) -> bytes:
    return hashlib.sha256(f"hil-bench-swarm-mission-{seed}".encode()).digest()


def fly_swarm_mission(sc: SwarmMissionScenario, variant: str, seed: int) -> dict[str, Any]:
    """One run of one variant: fly until every live vehicle has landed (or crashed), or max_sim_s."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; known: {', '.join(VARIANTS)}")
    wall0 = time.perf_counter()
    n = sc.vehicles.count
    starts = sc.starts_ne_m()
    bench = LockstepWorld(
        sc.world,
        [
            VehicleConfig(
                sysid=i + 1,
                start_ned_m=(s[0], s[1], 0.0),
                heading_rad=0.0,
                sensor_profile=sc.sensor_profile,
                seed=seed * 1000 + i,
            )
            for i, s in enumerate(starts)
        ],
    )
    p = sc.peers
    partitions = [f for f in sc.faults if isinstance(f, PartitionFault)]
    decoys = [f for f in sc.faults if isinstance(f, DecoyFault)]
    link = LockstepLinkParams(
        p.latency_s, p.jitter_s, p.loss_probability, tuple(f.partition() for f in partitions)
    )
    bus = LockstepBus(link, seed ^ 0x5EED)
    oracle = OracleAssigner(sc, bench) if variant == "oracle" else None
    vehicles = [_Vehicle(sc, variant, i + 1, bench, bus, swarm_key(seed), oracle) for i in range(n)]
    monitor = SeparationMonitor([f"uav{i + 1}" for i in range(n)], sc.vehicles.separation_m)
    kills = {f.vehicle: f for f in sc.faults if isinstance(f, FaultSpec) and f.kind == "edge_kill"}
    agree: list[tuple[float, bool]] = []
    map_sets: list[tuple[float, list[frozenset[str]]]] = []
    decoy_live: list[list[tuple[float, int]]] = [[] for _ in decoys]
    next_sample_s = 0.0
    while bench.t_s < sc.max_sim_s:
        bench.step()
        t_ns = round(bench.t_s * NS)
        for v in vehicles:
            v.step(t_ns)
            f = kills.get(v.sysid)
            if (
                f is not None
                and not v.dead
                and v.result.assigned
                and bench.t_s >= v.result.assigned[0][0] + f.after_s
            ):
                v.kill(bench.t_s)
        monitor.step(bench.t_s, [v.vehicle.truth.pos_ned_m for v in vehicles])
        if (partitions or decoys) and bench.t_s >= next_sample_s:
            next_sample_s += CLAIMS_SAMPLE_S
            if partitions and variant == "auction":
                agree.append((bench.t_s, claims_agree(sc, bench.t_s, vehicles)[0]))
                map_sets.append((bench.t_s, map_targets(sc, bench.t_s, vehicles)))
            for k, dec in enumerate(decoys):
                n_live = sum(
                    any(math.dist(ne, dec.pos_ne_m) <= SERVICE_MATCH_M for ne in v.allocatable_ne())
                    for v in vehicles
                    if v.in_play
                )
                decoy_live[k].append((bench.t_s, n_live))
        if all(v.finished or (v.dead and v.vehicle.truth.on_ground) for v in vehicles):
            break
    results = [v.finish() for v in vehicles]
    row = score_run(sc, variant, seed, bench.t_s, time.perf_counter() - wall0, results, monitor, oracle)
    if decoys:
        reports = [decoy_report(f, k, vehicles, results, decoy_live[k]) for k, f in enumerate(decoys)]
        row["decoys"] = reports
        row["decoy_services"] = sum(d["services"] for d in reports)
    if partitions:
        row["partitions"] = (
            [partition_report(f, agree, bench.t_s, map_sets) for f in partitions]
            if variant == "auction"
            else []
        )
        for key in ("reconsistent_s", "maps_reconsistent_s"):
            rs = [q[key] for q in row["partitions"]]
            row[key] = (None if None in rs else max(rs)) if rs else None
    return row


def score_run(
    sc: SwarmMissionScenario,
    variant: str,
    seed: int,
    sim_s: float,
    wall_s: float,
    vehicles: Sequence[VehicleResult],
    monitor: SeparationMonitor,
    oracle: OracleAssigner | None,
) -> dict[str, Any]:
    """A run's row of metrics.json from its vehicles' results and the truth."""
    first: dict[str, float] = {}
    duplicates = false_services = 0
    services = sorted((s["t_s"], s["true_target"], s["miss_m"]) for v in vehicles for s in v.services)
    for t_s, name, miss in services:
        if name is None or miss > SERVICE_MATCH_M:
            false_services += 1
        elif name in first:
            duplicates += 1
        else:
            first[name] = t_s
    m = len(sc.targets)
    complete = len(first) == m
    live = [v for v in vehicles if v.killed_at_s is None]
    ends = [v for v in live if v.landed]
    sep = monitor.summary
    row: dict[str, Any] = {
        "variant": variant,
        "seed": seed,
        "vehicles": len(vehicles),
        "targets": m,
        "completion_s": round(max(first.values()), 3) if complete else None,
        "end_s": round(sim_s, 3) if len(ends) == len(live) else None,
        "distance_m": round(sum(v.distance_m for v in vehicles), 2),
        "serviced": len(first),
        "duplicates": duplicates,
        "false_services": false_services,
        "allocation_changes": sum(v.allocation_changes for v in vehicles),
        "min_separation_m": round(sep.min_distance_m, 3),
        "closest_pair": list(sep.min_pair),
        "conflicts": len(sep.conflict_pairs),
        "collisions": sum(bool(v.crash) for v in vehicles),
        "landed": sum(v.landed for v in vehicles),
        "landed_home": sum(v.landed and (v.home_m or 0.0) <= 1.0 for v in live),
        "oracle_cost_s": round(oracle_cost_s(sc), 3),
        "sim_s": round(sim_s, 3),
        "wall_s": round(wall_s, 1),
        "per_vehicle": [_vehicle_json(v) for v in vehicles],
    }
    if oracle is not None:
        row["oracle_solves"] = oracle.solves
    killed = [v for v in vehicles if v.killed_at_s is not None]
    if killed:
        row["reallocation_s"] = reallocation_s(killed[0], vehicles, sc.mission.service_radius_m + 2.0)
        row["loss_detected_s"], row["lost_rejoins"] = loss_detected_s(killed[0], live)
    return row


def loss_detected_s(killed: VehicleResult, survivors: Sequence[VehicleResult]) -> tuple[float | None, int]:
    """From the kill until every survivor's auction counts the killed vehicle lost (and allocates without
    it: its claims void, a new epoch where it held one), None if one never did; and how often after the
    kill a survivor counted it alive again (0: it stayed lost)."""
    assert killed.killed_at_s is not None
    k, t0 = killed.sysid, killed.killed_at_s
    firsts: list[float] = []
    rejoins = 0
    for v in survivors:
        after = [(t, k in lost) for t, lost in v.lost_changes if t >= t0]
        first = next((t for t, is_lost in after if is_lost), None)
        if first is None:
            return None, rejoins
        firsts.append(first)
        was_lost = True
        for t, is_lost in after:
            if t > first:
                rejoins += was_lost and not is_lost
                was_lost = is_lost
    return (round(max(firsts) - t0, 3) if firsts else None), rejoins


def reallocation_s(killed: VehicleResult, vehicles: Sequence[VehicleResult], within_m: float) -> float | None:
    """From the kill to the first assignment, to another vehicle, of a target where the killed vehicle's
    last one was (within `within_m`); None: never (or the killed vehicle had none)."""
    assert killed.killed_at_s is not None
    before = [a for a in killed.assigned if a[0] <= killed.killed_at_s]
    if not before:
        return None
    _, lost_id, lost = before[-1]
    if any(math.dist(s["ne_m"], lost) <= within_m for s in killed.services):
        return None  # it had serviced that one: nothing to re-allocate
    # The same target: its swarm-wide track id, or (renamed in a merge) where it was.
    times = [
        t - killed.killed_at_s
        for v in vehicles
        if v is not killed
        for t, tid, ne in v.assigned
        if t >= killed.killed_at_s and (tid == lost_id or math.dist(ne, lost) <= within_m)
    ]
    return round(min(times), 3) if times else None


def _vehicle_json(v: VehicleResult) -> dict[str, Any]:
    return {
        "sysid": v.sysid,
        "phase": v.phase,
        "failure": v.failure,
        "killed_at_s": v.killed_at_s,
        "landed": v.landed,
        "home_m": None if v.home_m is None else round(v.home_m, 3),
        "crash": v.crash,
        "distance_m": round(v.distance_m, 2),
        "services": v.services,
        "allocation_changes": v.allocation_changes,
        "refused_assignments": v.refused_assignments,
        "assignments": [[round(t, 3), tid, [round(ne[0], 2), round(ne[1], 2)]] for t, tid, ne in v.assigned],
        "frames": v.frames,
        "target_detections": v.detections,
        "peer_link": v.peer_link,
        "assigner_drops": v.assigner_drops,
        "resync": v.resync,
        "refresh": v.refresh,
        "lost_changes": [[round(t, 3), list(lost)] for t, lost in v.lost_changes],
        "epochs_started": v.epochs,
        "summary": v.summary,
    }


# ----------------------------------------------------------------------------- the scenario's runs
def _mean(xs: Sequence[float | None]) -> float | None:
    vals = [x for x in xs if x is not None]
    return round(statistics.fmean(vals), 3) if vals else None


def summarize(sc: SwarmMissionScenario, rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Means by variant, and the aims on the seeds every compared variant completed."""
    by: dict[str, list[Mapping[str, Any]]] = {}
    for row in rows:
        by.setdefault(row["variant"], []).append(row)
    out: dict[str, Any] = {}
    for variant, rs in by.items():
        seps = [r["min_separation_m"] for r in rs]
        out[variant] = {
            "runs": len(rs),
            "complete": sum(r["completion_s"] is not None for r in rs),
            "completion_s_mean": _mean([r["completion_s"] for r in rs]),
            "end_s_mean": _mean([r["end_s"] for r in rs]),
            "distance_m_mean": _mean([r["distance_m"] for r in rs]),
            "serviced": sum(r["serviced"] for r in rs),
            "targets": sum(r["targets"] for r in rs),
            "duplicates": sum(r["duplicates"] for r in rs),
            "false_services": sum(r["false_services"] for r in rs),
            "allocation_changes_mean": _mean([r["allocation_changes"] for r in rs]),
            "min_separation_m": min(seps) if seps else None,
            "conflicts": sum(r["conflicts"] for r in rs),
            "collisions": sum(r["collisions"] for r in rs),
            "reallocation_s": [r.get("reallocation_s") for r in rs if "reallocation_s" in r],
            "loss_detected_s": [r.get("loss_detected_s") for r in rs if "loss_detected_s" in r],
            "lost_rejoins": sum(r.get("lost_rejoins", 0) for r in rs),
        }
        if any("decoy_services" in r for r in rs):
            out[variant]["decoy_services"] = sum(r.get("decoy_services", 0) for r in rs)
        if any(r.get("partitions") for r in rs):
            out[variant]["reconsistent_s"] = [r.get("reconsistent_s") for r in rs if r.get("partitions")]
            out[variant]["maps_reconsistent_s"] = [
                r.get("maps_reconsistent_s") for r in rs if r.get("partitions")
            ]
    aims: dict[str, Any] = {}

    def paired(a: str, b: str) -> list[tuple[float, float]]:
        ra = {r["seed"]: r["completion_s"] for r in by.get(a, [])}
        rb = {r["seed"]: r["completion_s"] for r in by.get(b, [])}
        return [(ra[s], rb[s]) for s in sorted(ra) if s in rb and ra[s] is not None and rb[s] is not None]

    if "auction" in by:
        for other, key, limit in (("oracle", "over_oracle", 0.10), ("greedy", "under_greedy", 0.20)):
            pairs = paired("auction", other)
            if pairs:
                # per seed: how much longer than the oracle (or shorter than greedy) the auction took
                sign = 1.0 if other == "oracle" else -1.0
                d = paired_difference([sign * (a / b - 1.0) for a, b in pairs], sc.seed)
                # the verdict rests on the 95 % bound on the side that could fail, never on one mean
                bound = d["ci95_high"] if other == "oracle" else d["ci95_low"]
                enough = len(pairs) >= MIN_PAIRED_SEEDS
                aims[key] = {
                    "seeds": len(pairs),
                    "value": round(float(d["mean"]), 4),
                    "ci95": [round(float(d["ci95_low"]), 4), round(float(d["ci95_high"]), 4)],
                    "aim": f"95 % bound {'<=' if other == 'oracle' else '>='} {limit}",
                    "met": enough and (bound <= limit if other == "oracle" else bound >= limit),
                    **({} if enough else {"note": f"{len(pairs)} paired seeds: at least {MIN_PAIRED_SEEDS}"}),
                }
        a = out["auction"]
        aims["no_duplicates"] = {"value": a["duplicates"], "met": a["duplicates"] == 0}
        aims["no_separation_violation"] = {"value": a["conflicts"], "met": a["conflicts"] == 0}
        if "decoy_services" in a:
            aims["decoy_never_serviced"] = {"value": a["decoy_services"], "met": a["decoy_services"] == 0}
        if "reconsistent_s" in a:
            rs = a["reconsistent_s"]
            aims["consistent_after_heal"] = {"value": rs, "met": bool(rs) and None not in rs}
            ms = a["maps_reconsistent_s"]
            aims["maps_consistent_after_heal"] = {"value": ms, "met": bool(ms) and None not in ms}
    return {"by_variant": out, "aims": aims}


def _fly_run(job: tuple[SwarmMissionScenario, str, int, int]) -> dict[str, Any]:
    """One (scenario, variant, seed, run number) of `run_scenario`, as a worker flies it."""
    sc, variant, seed, run = job
    row = fly_swarm_mission(sc, variant, seed)
    row["run"] = run
    return row


def run_scenario(
    sc: SwarmMissionScenario,
    out_dir: Path | None,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    command: str = "",
    *,
    workers: int = 1,
    ray_address: str | None = None,
) -> dict[str, Any]:
    """Every run of every variant, same seeds side by side; metrics.json (and report.md) in out_dir.
    The runs fan out (`hil.bench.fanout`) to `workers` local processes or a Ray cluster; `on_row` sees
    each as it finishes, the metrics list them in run and variant order whatever the fan-out."""
    jobs = [(sc, variant, sc.seed + k, k + 1) for k in range(sc.runs) for variant in sc.variants]
    rows = fan_out_in_order(
        _fly_run,
        jobs,
        workers=workers,
        ray_address=ray_address,
        on_result=None if on_row is None else lambda _, row: on_row(row),
    )
    metrics = {
        "scenario": sc.name,
        "kind": KIND,
        "command": command,
        "world": sc.world.name,
        "vehicles": sc.vehicles.count,
        "targets": len(sc.targets),
        "seed": sc.seed,
        "runs_per_variant": sc.runs,
        "peers": {"loss_probability": sc.peers.loss_probability, "rate_hz": sc.peers.rate_hz},
        "faults": [f.describe() for f in sc.faults],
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
        f"run {row['run']} seed {row['seed']} {row['variant']:7s}: completion {_f(row['completion_s'])} s, "
        f"serviced {row['serviced']}/{row['targets']}, dup {row['duplicates']}, "
        f"false {row['false_services']}, "
        f"changes {row['allocation_changes']}, {row['distance_m']:.0f} m, "
        f"closest {row['min_separation_m']:.2f} m, "
        f"crashes {row['collisions']}, landed {row['landed']}/{row['vehicles']}, end {_f(row['end_s'])} s "
        f"({row['wall_s']:.0f} s wall)"
        + (f", re-allocated in {_f(row['reallocation_s'], '.2f')} s" if "reallocation_s" in row else "")
        + (
            f", loss counted by all in {_f(row['loss_detected_s'], '.2f')} s ({row['lost_rejoins']} rejoins)"
            if "loss_detected_s" in row
            else ""
        )
        + "".join(
            f", decoy {d['frames']} frames, serviced {d['services']}, assigned {len(d['assigned'])}, "
            f"dead {_f(d['dead_after_s'], '.2f')} s after its last frame"
            for d in row.get("decoys", ())
        )
        + "".join(
            f", partition {q['start_s']:g}-{q['end_s']:g} s: claims disagreed {q['diverged_s']:.2f} s in it, "
            f"agreed {_f(q['reconsistent_s'], '.2f')} s after the heal "
            f"({q['inconsistent_after_s']:.2f} s apart later), maps the same "
            f"{_f(q['maps_reconsistent_s'], '.2f')} s after it"
            for q in row.get("partitions", ())
        )
    )


def report(m: Mapping[str, Any]) -> str:
    lines = [
        f"# {m['scenario']}: {m['vehicles']} vehicles, {m['targets']} targets, world {m['world']}",
        "",
        f"`{m['command']}`" if m["command"] else "",
        "",
        "| variant | runs | complete | completion (s) | end (s) | distance (m) | serviced | duplicates | "
        "false | changes | closest (m) | conflicts | collisions |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for variant, s in m["summary"]["by_variant"].items():
        lines.append(
            f"| {variant} | {s['runs']} | {s['complete']} | {_f(s['completion_s_mean'])} | "
            f"{_f(s['end_s_mean'])} | {_f(s['distance_m_mean'], '.0f')} | {s['serviced']}/{s['targets']} | "
            f"{s['duplicates']} | {s['false_services']} | {_f(s['allocation_changes_mean'])} | "
            f"{_f(s['min_separation_m'], '.2f')} | {s['conflicts']} | {s['collisions']} |"
        )
    lines += ["", "Aims: " + json.dumps(m["summary"]["aims"]), "", "## Runs", ""]
    lines += [f"- {line(r)}" for r in m["runs"]]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    return variant_scenario_main(
        argv,
        prog="python -m hil.bench.swarm_mission",
        description="The swarm target mission on the JSBSim lockstep bench (auction, greedy, oracle).",
        default="swarm_mission",
        load=load_swarm_mission_scenario,
        run=run_scenario,
        line=line,
        help={
            "count": "N vehicles (the scenario's: 3; 5 and 8 too)",
            "runs": "runs per variant (seeds seed..seed+runs-1)",
            "variants": "comma-separated: auction,greedy,oracle",
        },
        options={"loss": (float, "peer message loss probability")},
    )


if __name__ == "__main__":
    raise SystemExit(main())
