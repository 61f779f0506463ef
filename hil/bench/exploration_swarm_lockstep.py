"""Swarm exploration on the JSBSim lockstep bench: N vehicles, their cores and maps, diffs on the peer link.

`fly_lockstep_swarm` flies N vehicles of one `LockstepWorld` (each JSBSim F450 with the virtual autopilot
and the bench's sensors), each with its own edge core, map pipeline and `ExplorationMission` as in
`hil.bench.exploration_lockstep` (one vehicle), and connects their cores with the peer link's lockstep
twin (`edge.swarm.lockstep`: latency, seeded loss, the real signed codec) as the daemon connects them
with zenoh:

- before each tick a vehicle polls its link: its peers' states go to the core (`core_input`, as the
  daemon hands them over), so its peer tracker tracks them and its safety layer's separation filter
  (`edge.core.separation`, on) filters every setpoint against them; the core hands its tracks to the
  mission's frontier split (`edge.mapping.sharing.FrontierSplit`, the Voronoi split, built by
  `edge.core.missions.exploration.exploration_mission` as the daemon's config builds it); their map
  diffs (kind `mapdiff`, `edge.mapping.diffs`) go to its stepped map's `submit_diff` (its `DiffExchange`
  fuses them), as the daemon hands them to its map thread;
- after each tick it broadcasts its state at `state_rate_hz` and, every `diff_period_s`, the cells its own
  scans changed since the last diff (the stepped map's `take_diffs`: `MapDiffer`, split into messages of
  the codec's size), signed and encoded by the link, and the refresh's next slice of its announced labels
  within `refresh_bytes_per_s` (`edge.mapping.diffs`, "Lost diffs"; 0: none). The bytes are counted from
  the link's own sent messages (the refresh's apart too).

What reached the peers: at the end, of the cells each vehicle announced itself (`MapDiffer.
announced_cells`), the fraction every other vehicle's map knows (`held`) and holds with the same label
(`held_same`), by peer: with loss on the link and no refresh a lost diff's cells stay unknown there unless
that peer scanned them itself.

Completion C(t) is the union's (a cell is known when any vehicle's map knows it, on the seeded sample of
`hil.bench.exploration._Truth`, every cell at the end), from the first vehicle's entry into its explore
phase; the explorable set is that of the first start, so the times compare with one vehicle's. The
closest true distance between any two vehicles is taken after every physics step.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from edge.core.missions.exploration import ExplorationMission, exploration_mission
from edge.core.pipeline import Core, TickOutput
from edge.core.safety import SafetyParams
from edge.mapping.diffs import REFRESH_BYTES_PER_S, REFRESH_SEQ, DiffExchange, MapDiff, refresh_runs
from edge.mapping.feed import MapFeed, SteppedMap
from edge.mapping.occupancy import UNKNOWN, MapError
from edge.mapping.scans import Pose
from edge.mapping.sharing import FrontierSplit
from edge.swarm.kinds import MAPDIFF, STATE
from edge.swarm.link import core_input
from edge.swarm.lockstep import LockstepBus, LockstepLinkParams, LockstepPeerLink
from edge.swarm.messages import own_state
from hil.bench.exploration import NS, _Truth
from hil.bench.exploration_lockstep import LockstepExplorationSetup, core_config, map_feed
from hil.bench.lockstep_daemon import LockstepDaemon
from hil.lockstep import LockstepWorld
from hil.sim.depth import DepthNoise, DepthRenderer
from hil.sim.modes import Firmware
from hil.sim.vehicle import VehicleConfig

SWARM: str = "explore"


@dataclass(frozen=True, slots=True)
class LockstepSwarmSetup:
    """N vehicles in one bench exploration setup; `starts_ne_m[0]` is the truth's start."""

    single: LockstepExplorationSetup
    starts_ne_m: tuple[tuple[float, float], ...]
    diff_period_s: float = 1.0
    state_rate_hz: float = 10.0
    latency_s: float = 0.005
    loss_probability: float = 0.0
    min_separation_m: float = 2.0
    near_miss_m: float = 2.0
    refresh_bytes_per_s: float = REFRESH_BYTES_PER_S
    """The map refresh's budget a vehicle (`DiffExchange`; 0: none)."""

    def __post_init__(self) -> None:
        if len(self.starts_ne_m) < 2:
            raise ValueError(f"swarm: {len(self.starts_ne_m)} starts; a swarm needs 2 or more")
        for a, b in itertools.combinations(self.starts_ne_m, 2):
            if math.dist(a, b) < self.min_separation_m:
                raise ValueError(f"swarm: starts {a} and {b} closer than {self.min_separation_m} m")
        if not (math.isfinite(self.diff_period_s) and self.diff_period_s > 0):
            raise ValueError(f"swarm: diff_period_s = {self.diff_period_s}: must be positive")
        try:
            refresh_runs(self.refresh_bytes_per_s, self.diff_period_s)
        except MapError as exc:
            raise ValueError(f"swarm: {exc}") from None


@dataclass(slots=True)
class SwarmVehicleResult:
    sysid: int
    start_ne_m: tuple[float, float]
    mission_phase: str = ""
    end_reason: str = ""
    mission_failure: str = ""
    landed: bool = False
    crash: str = ""
    path_m: float = 0.0
    own_completion: float = 0.0
    diff_messages: int = 0
    diff_bytes: int = 0
    diff_cells: int = 0
    state_messages: int = 0
    bytes_sent: int = 0
    diffs_received: int = 0
    diffs_applied: int = 0
    cells_applied: int = 0
    diffs_dropped: dict[str, int] = field(default_factory=dict)
    refresh_messages: int = 0
    refresh_bytes: int = 0
    refresh_cells: int = 0
    """Cells its refreshes carried (not in `diff_cells`)."""
    refresh_cells_new: int = 0
    """Cells of its peers' refreshes it had not heard of (fused)."""
    refresh_cells_known: int = 0
    """Cells of its peers' refreshes it knew already (ignored)."""
    announced_cells: int = 0
    """Cells it announced itself, at the end."""
    held: dict[int, float] = field(default_factory=dict)
    """Peer id -> the fraction of its announced cells that peer's map knows at the end."""
    held_same: dict[int, float] = field(default_factory=dict)
    """Peer id -> the fraction that peer's map holds with the label it announced."""
    link_drops: dict[str, int] = field(default_factory=dict)
    separation_limited_ticks: int = 0
    shared_out: int = 0
    map_cpu_s: float = 0.0
    memory_max_bytes: int = 0
    pool_full: bool = False


@dataclass(slots=True)
class LockstepSwarmResult:
    vehicles: int
    seed: int
    t_s: list[float] = field(default_factory=list)
    completion: list[float] = field(default_factory=list)
    explore_start_s: float | None = None
    end_s: float = 0.0
    sim_s: float = 0.0
    wall_s: float = 0.0
    per_vehicle: list[SwarmVehicleResult] = field(default_factory=list)
    min_separation_m: float = math.inf
    near_misses: int = 0

    def time_to(self, fraction: float) -> float | None:
        for t, c in zip(self.t_s, self.completion, strict=True):
            if c >= fraction:
                return t
        return None

    @property
    def ok(self) -> bool:
        return all(v.landed and not v.crash and not v.mission_failure for v in self.per_vehicle)

    @property
    def collisions(self) -> int:
        return sum(bool(v.crash) for v in self.per_vehicle)


class _Vehicle:
    def __init__(
        self, setup: LockstepSwarmSetup, sysid: int, bench: LockstepWorld, bus: LockstepBus, key: bytes
    ) -> None:
        single = setup.single
        b = single.base
        roster = list(range(1, len(setup.starts_ne_m) + 1))
        self.sysid = sysid
        self.setup = setup
        self.result = SwarmVehicleResult(sysid, setup.starts_ne_m[sysid - 1])
        self.vehicle = bench.vehicle(sysid)
        diff_ns = round(setup.diff_period_s * NS)
        self.exchange = DiffExchange(
            b.box,
            b.resolution_m,
            setup.diff_period_s,
            first_due_ns=diff_ns,
            refresh_bytes_per_s=setup.refresh_bytes_per_s,
        )
        runner = map_feed(single, None).runner
        assert isinstance(runner, SteppedMap)
        runner.exchange = self.exchange
        self.feed = MapFeed(runner, camera=b.camera, snapshotter=None)
        self.mission: ExplorationMission = exploration_mission(
            replace(b.mission, max_explore_s=b.max_s), sysid, roster, name=f"exploration-{sysid}"
        )
        config = replace(
            core_config(single),
            vehicle_id=sysid,
            peer_ids=tuple(i for i in roster if i != sysid),
            safety=SafetyParams(
                separation_enabled=True, min_separation_m=setup.min_separation_m, separation_keep_right=0.0
            ),
        )
        self.core = Core(config, self.mission, self.feed)
        self.link: LockstepPeerLink = bus.attach(sysid, roster, key, swarm_name=SWARM)
        self.renderer = DepthRenderer(b.world, b.camera, DepthNoise(), b.seed + 1000 * (sysid - 1))
        self.daemon = LockstepDaemon(
            bench,
            sysid,
            self.core,
            tick_hz=single.tick_hz,
            before_tick=self.before_tick,
            on_tick=self.on_tick,
        )
        self._state_ns = round(NS / setup.state_rate_hz)
        self._next_state_ns = 0
        self._next_depth_ns = 0
        self._depth_ns = round(NS / b.depth_rate_hz)
        self._last_ne = setup.starts_ne_m[sysid - 1]
        self.finished = False

    def before_tick(self, t_ns: int) -> None:
        for m in self.link.poll(t_ns):
            if m.kind == MAPDIFF and isinstance(m.payload, MapDiff):
                self.feed.runner.submit_diff(t_ns, m.payload)
                continue
            x = core_input(m)
            if x is not None:
                self.core.handle(x)

    def on_tick(self, out: TickOutput) -> None:
        r, now = self.result, out.t_ns
        if out.failed and not r.mission_failure:
            r.mission_failure = out.failed
        if out.separation is not None and out.separation.changed:
            r.separation_limited_ticks += 1
        att = self.core.attitude
        if att is not None and now >= self._next_state_ns:
            self._next_state_ns = now + self._state_ns
            state = own_state(out.altitude, out.horizontal, att.euler_rad[2], out.phase, 0.0)
            self.link.send(STATE, state, now)
        for part in self.feed.runner.take_diffs(now):
            wire = self.link.send(MAPDIFF, part, now)
            if wire is not None and part.diff_seq == REFRESH_SEQ:
                r.refresh_messages += 1
                r.refresh_bytes += len(wire)
        for sent in self.link.take_sent():
            r.bytes_sent += len(sent.wire)
            if sent.kind == MAPDIFF:
                r.diff_messages += 1
                r.diff_bytes += len(sent.wire)
            elif sent.kind == STATE:
                r.state_messages += 1

    def step(self, t_ns: int, t_s: float, exploring: bool) -> None:
        truth = self.vehicle.truth
        here = (truth.pos_ned_m[0], truth.pos_ned_m[1])
        if exploring and self.mission.phase == "explore":
            self.result.path_m += math.dist(here, self._last_ne)
        self._last_ne = here
        if self.finished:
            self.daemon.step()  # it still tells its peers where it stands
            return
        if t_ns >= self._next_depth_ns and not truth.on_ground:
            self._next_depth_ns = t_ns + self._depth_ns
            self.feed.on_depth(self.renderer.render(t_ns, Pose(truth.pos_ned_m, truth.euler_rad)))
        self.daemon.step()
        v = self.vehicle
        landed = self.mission.phase in ("landing", "done") and truth.on_ground and not v.autopilot.armed
        self.finished = v.crash is not None or bool(self.result.mission_failure) or landed

    def finish(self, truth: _Truth) -> None:
        r, v, m = self.result, self.vehicle, self.mission
        view = self.feed.close()
        builder = self.feed.runner.builder
        r.mission_phase = m.phase
        r.end_reason = m.end_reason
        if v.crash is not None:
            r.crash = f"{v.crash.reason} at t={v.crash.t_s:.2f} s"
        t = v.truth
        r.landed = t.on_ground and not v.autopilot.armed and v.crash is None
        r.own_completion = float(np.mean(builder.map.labels(truth.centres) != UNKNOWN))
        c = self.exchange.stats()
        r.diff_cells = c.cells_sent
        r.diffs_received, r.diffs_applied, r.cells_applied = c.received, c.applied, c.cells_applied
        r.diffs_dropped = dict(c.dropped)
        r.refresh_cells = c.refresh_cells_sent
        r.refresh_cells_new, r.refresh_cells_known = c.refresh_cells_new, c.refresh_cells_known
        r.link_drops = {k: n for k, n in self.link.stats.drops.items() if n}
        split = m.frontier_share
        r.shared_out = split.shared_out if isinstance(split, FrontierSplit) else 0
        if view is not None:
            r.map_cpu_s = view.cpu_s
            r.pool_full = view.stats.pool_full
        self.link.close()


def swarm_key(seed: int) -> bytes:
    return hashlib.sha256(f"hil-bench-explore-{seed}".encode()).digest()


def fly_lockstep_swarm(setup: LockstepSwarmSetup, truth: _Truth | None = None) -> LockstepSwarmResult:
    """Fly the swarm until every vehicle has landed (or crashed, or its mission failed), or the budget."""
    wall0 = time.perf_counter()
    single = setup.single
    b = single.base
    truth = truth or _Truth(b)
    n = len(setup.starts_ne_m)
    bench = LockstepWorld(
        b.world,
        [
            VehicleConfig(
                sysid=i + 1,
                start_ned_m=(s[0], s[1], 0.0),
                heading_rad=0.0,
                sensor_profile=single.sensor_profile,
                seed=b.seed + 1000 * i,
                firmware=Firmware(single.firmware),
            )
            for i, s in enumerate(setup.starts_ne_m)
        ],
    )
    bus = LockstepBus(LockstepLinkParams(setup.latency_s, 0.0, setup.loss_probability, ()), b.seed ^ 0x5EED)
    key = swarm_key(b.seed)
    vehicles = [_Vehicle(setup, i + 1, bench, bus, key) for i in range(n)]
    result = LockstepSwarmResult(vehicles=n, seed=b.seed)
    known = np.zeros(truth.sample.shape[0], dtype=bool)
    close: set[tuple[int, int]] = set()
    next_sample_s = 0.0
    max_sim_s = b.max_s + single.land_budget_s
    exploring = False
    explored = False
    while bench.t_s < max_sim_s:
        bench.step()
        t_ns = round(bench.t_s * NS)
        for v in vehicles:
            v.step(t_ns, bench.t_s, exploring)
        positions = [np.asarray(v.vehicle.truth.pos_ned_m) for v in vehicles]
        for (i, a), (j, c) in itertools.combinations(enumerate(positions), 2):
            if vehicles[i].vehicle.truth.on_ground or vehicles[j].vehicle.truth.on_ground:
                continue
            d = float(np.linalg.norm(a - c))
            result.min_separation_m = min(result.min_separation_m, d)
            if d < setup.near_miss_m and (i, j) not in close:
                result.near_misses += 1
                close.add((i, j))
            elif d >= setup.near_miss_m + 0.5:
                close.discard((i, j))
        if result.explore_start_s is None and any(v.mission.phase == "explore" for v in vehicles):
            result.explore_start_s = bench.t_s
            next_sample_s = bench.t_s
            exploring = True
        t0 = result.explore_start_s
        if t0 is not None and not explored:
            if bench.t_s + 1e-9 >= next_sample_s:
                next_sample_s += b.sample_s
                _union(result, vehicles, truth, known, round(bench.t_s - t0, 3))
            if all(v.mission.phase in ("return", "landing", "done") or v.finished for v in vehicles):
                explored = True
                result.end_s = round(bench.t_s - t0, 3)
                _union(result, vehicles, truth, known, result.end_s, every_cell=True)
        if all(v.finished for v in vehicles):
            break
    if result.explore_start_s is not None and not explored:
        result.end_s = round(bench.t_s - result.explore_start_s, 3)
        _union(result, vehicles, truth, known, result.end_s, every_cell=True)
    _held(vehicles)
    for v in vehicles:
        v.finish(truth)
        result.per_vehicle.append(v.result)
    result.sim_s = bench.t_s
    result.wall_s = time.perf_counter() - wall0
    return result


def _held(vehicles: list[_Vehicle]) -> None:
    """Of each vehicle's own announced cells, the fraction each peer's map knows, and with its label."""
    for v in vehicles:
        linear, labels = v.exchange.differ.announced_cells()
        v.result.announced_cells = int(linear.size)
        if not linear.size:
            continue
        centres = v.exchange.differ.grid.centres_of(linear)
        for peer in vehicles:
            if peer is not v:
                got = peer.feed.runner.builder.map.labels(centres)
                v.result.held[peer.sysid] = float(np.mean(got != UNKNOWN))
                v.result.held_same[peer.sysid] = float(np.mean(got == labels))


def _union(
    result: LockstepSwarmResult,
    vehicles: list[_Vehicle],
    truth: _Truth,
    known: np.ndarray,
    t_s: float,
    *,
    every_cell: bool = False,
) -> None:
    """The union's completion: on the sample (`known` kept: a known cell stays known), or every cell."""
    if result.t_s and result.t_s[-1] == t_s:
        return
    if every_cell:
        union = np.zeros(truth.centres.shape[0], dtype=bool)
        for v in vehicles:
            union |= v.feed.runner.builder.map.labels(truth.centres) != UNKNOWN
        c = float(np.mean(union))
    else:
        for v in vehicles:
            ask = np.flatnonzero(~known)
            if ask.size:
                known[ask] = v.feed.runner.builder.map.labels(truth.sample[ask]) != UNKNOWN
        c = float(np.mean(known))
    for v in vehicles:
        stats = v.feed.runner.builder.map.stats
        v.result.memory_max_bytes = max(v.result.memory_max_bytes, stats.memory_bytes)
    result.t_s.append(t_s)
    result.completion.append(c)
