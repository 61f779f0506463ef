"""A kinematic swarm flying the swarm target mission (`edge.core.missions.swarm_targets`), for its tests and
for comparing assigners on the same seeds: `python -m tests.edge.core.swarm_mission_sim` prints the table.

Models (seeded):
- vehicles do what they are told at once (GUIDED, arm, take off at 1 m/s, velocity setpoints, yaw at up to
  90 deg/s, LAND at 0.5 m/s); the mission sees their true pose (no estimation error) at 10 Hz;
- the forward target camera (`hil.bench.vision.FORWARD_MOUNT`, `target_camera_spec`): every target in view
  within 14 m is detected, its box centre projected through the bench camera's pinhole and moved by 0.5 px
  of white noise (the committed detector's centre error on rendered frames is 0.3-0.4 px), 10 frames a
  second, no latency, its range from the box's size for a 1 m target (the daemon's known size, as
  bench_targets.toml's [perception] known_size_m); the mission geolocates them itself;
- no obstacles, no peer link, no separation filter: this compares what the assigners decide, not how the
  vehicles fly (the bench's JSBSim scenarios do that).

Assigners compared in the same runs (same targets, starts and camera noise draws per seed):
- greedy: `LocalGreedyAssigner`, each vehicle for itself on its own detections;
- auction: `SwarmAssigner` per vehicle (the shared target map and the consensus auction of
  edge.core.allocation), their messages carried by `LossyBus` (no latency, `loss` per copy);
- link: the same, its messages carried by `LinkBus`: the real peer link's lockstep twin (signed,
  encoded, decoded, 5 ms latency, `loss` per copy) through the drivers' `outgoing` and `core_input`;
- oracle: `OracleAssigner`, perfect knowledge: the true targets from the start (walkers where they are) and
  every vehicle's true position; the Hungarian (scipy's linear_sum_assignment) on straight-line flight
  times, solved again whenever a target is serviced.

Metrics per run: completion time (the first service of the last target, sim seconds; None if some target
was never serviced), targets serviced, duplicate services (a target serviced again), allocation changes,
total distance flown (all vehicles, whole flight).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import linear_sum_assignment

from edge.core.allocation.cost import CostModel, CostParams
from edge.core.allocation.paths import PathPlanner
from edge.core.estimation.geolocation import GroundFix
from edge.core.estimation.peers import PeerTrack, PeerTrackerParams
from edge.core.missions.base import MissionOutput, MissionView
from edge.core.missions.local_targets import LocalGreedyAssigner
from edge.core.missions.swarm_assigner import SwarmAssigner
from edge.core.missions.swarm_targets import Assignment, SwarmTargets, SwarmTargetsParams, TargetAssigner
from edge.core.types import AttitudeReading, CommandKind, Detection, PeerClaims, PeerTargets, VisionFrame
from edge.perception.geometry import CameraGeometry, RangeModel, observe
from edge.swarm.link import core_input, outgoing
from edge.swarm.lockstep import LockstepBus, LockstepLinkParams
from hil.bench.vision import FORWARD_MOUNT, bench_camera, target_camera_spec
from hil.sim.world import Arena, Target, World

NS = 1_000_000_000
DT_S = 0.1
SPEC = target_camera_spec("unused.onnx", "0" * 64)
CAM = bench_camera(SPEC, FORWARD_MOUNT)
GEOM = CameraGeometry.from_hfov(
    SPEC.width_px, SPEC.height_px, math.radians(SPEC.hfov_deg), FORWARD_MOUNT.euler_rad
)
DETECT_RANGE_M = 14.0
#: The detector's range from box size for a target assumes this size (a daemon's perception.known_size_m).
RANGES = RangeModel({"target": 1.0})
NE = tuple[float, float]


@dataclass
class Kinematic:
    """A vehicle that does what it is told at once: GUIDED, arm, take off, velocity setpoints, LAND."""

    pos: list[float]
    yaw: float = 0.0
    height: float = 0.0
    mode: int = 0
    armed: bool = False
    climb_to: float | None = None
    landing: bool = False
    distance_m: float = 0.0

    def view(self, t_s: float, vision: VisionFrame | None) -> MissionView:
        t = round(t_s * NS)
        return MissionView(
            t_ns=t,
            connected=True,
            mode=self.mode,
            armed=self.armed,
            landed_state=2 if self.height > 0.05 else 1,
            pos_ne_m=(self.pos[0], self.pos[1]),
            vel_ne_mps=(0.0, 0.0),
            height_m=self.height,
            climb_mps=0.0,
            estimate_healthy=True,
            vision=vision,
            attitude=AttitudeReading(t, (0.0, 0.0, self.yaw), (0.0, 0.0, 0.0)),
        )

    def apply(self, out: MissionOutput, dt: float) -> None:
        for c in out.commands:
            if c.kind is CommandKind.SET_MODE:
                self.mode = int(c.value)
            elif c.kind is CommandKind.ARM:
                self.armed = True
            elif c.kind is CommandKind.TAKEOFF:
                self.climb_to = c.value
            elif c.kind is CommandKind.LAND:
                self.landing, self.mode = True, 9
        sp = out.setpoint
        if self.landing:
            self.height = max(0.0, self.height - 0.5 * dt)
            self.armed = self.height > 0.0
        elif sp is not None and sp.vel_ned_mps is not None:
            vn, ve, vd = sp.vel_ned_mps
            self.pos[0] += vn * dt
            self.pos[1] += ve * dt
            self.distance_m += math.hypot(vn, ve) * dt
            self.height -= vd * dt
            if sp.yaw_rad is not None:
                err = (sp.yaw_rad - self.yaw + math.pi) % (2 * math.pi) - math.pi
                self.yaw += max(-math.pi / 2 * dt, min(math.pi / 2 * dt, err))  # 90 deg/s
        elif self.climb_to is not None and self.height < self.climb_to:
            self.height = min(self.climb_to, self.height + 1.0 * dt)


def camera_frame(
    t_s: float, v: Kinematic, world: World, rng: np.random.Generator, decoys: tuple[Target, ...] = ()
) -> VisionFrame:
    """What the forward camera's detector reports (see the module docstring), decoys included."""
    t = round(t_s * NS)
    pose = CAM.pose((v.pos[0], v.pos[1], -v.height), (0.0, 0.0, v.yaw))
    targets = (*world.at(t_s).targets, *decoys)
    uvs, depths = CAM.project(pose, np.array([tg.pos_ned_m for tg in targets]))
    noise = rng.normal(0.0, 0.5, (len(targets), 2))
    dets = []
    for tgt, uv, depth, px in zip(targets, uvs, depths, noise, strict=True):
        u, w = uv + px
        if not (depth > 0 and math.dist(pose.pos_ned_m, tgt.pos_ned_m) <= DETECT_RANGE_M):
            continue
        half = GEOM.fx_px * tgt.size_m / float(depth) / 2
        if not (half < u < SPEC.width_px - half and half < w < SPEC.height_px - half):
            continue
        dets.append(Detection(t, "target", 0.9, (u - half, w - half, u + half, w + half)))
    obs = tuple(observe(d, GEOM, RANGES) for d in dets)
    return VisionFrame(t, t, True, "ok", "", tuple(dets), obs)


class OracleAssigner:
    """Perfect knowledge, centralised: the Hungarian on true straight-line flight times, solved again when
    a target is serviced (or a vehicle asks before the first solve). `handle(i)` is vehicle i's assigner."""

    def __init__(self, world: World, count: int, speed_mps: float) -> None:
        self.world = world
        self.count = count
        self.speed_mps = speed_mps
        self.positions: dict[int, NE] = {}
        self.done: set[int] = set()
        self.plan: dict[int, int] = {}
        self._stale = True

    def handle(self, i: int) -> TargetAssigner:
        return _OracleHandle(self, i)

    def assignment(self, i: int, t_ns: int, own_ne_m: NE) -> Assignment | None:
        self.positions[i] = own_ne_m
        targets = self.world.at(t_ns / NS).targets
        if self._stale and len(self.positions) == self.count:
            self._solve(targets)
        j = self.plan.get(i)
        if j is None:
            return None
        tgt = self.world.targets[j]
        vel = tgt.velocity_at(t_ns / NS)
        return Assignment(j, targets[j].pos_ned_m[:2], (vel[0], vel[1]))

    def _solve(self, targets: Sequence[Target]) -> None:
        left = [j for j in range(len(targets)) if j not in self.done]
        vehicles = sorted(self.positions)
        self.plan = {}
        if left:
            cost = np.array(
                [
                    [math.dist(self.positions[i], targets[j].pos_ned_m[:2]) / self.speed_mps for j in left]
                    for i in vehicles
                ]
            )
            rows, cols = linear_sum_assignment(cost)
            self.plan = {vehicles[r]: left[c] for r, c in zip(rows, cols, strict=True)}
        self._stale = False

    def serviced(self, i: int, target_id: int) -> None:
        self.done.add(target_id)
        self._stale = True


@dataclass
class _OracleHandle:
    oracle: OracleAssigner
    index: int

    def note_frame(
        self, t_ns: int, own_ne_m: NE, fixes: Sequence[GroundFix], sees: Callable[[NE], bool]
    ) -> None:
        return  # it knows already

    def assignment(self, t_ns: int, own_ne_m: NE) -> Assignment | None:
        return self.oracle.assignment(self.index, t_ns, own_ne_m)

    def serviced(self, t_ns: int, target_id: int) -> None:
        self.oracle.serviced(self.index, target_id)


@dataclass
class Flight:
    """One run of one assigner: the missions and vehicles as they ended, and the sim time."""

    missions: list[SwarmTargets]
    vehicles: list[Kinematic]
    t_end_s: float
    world: World
    services: list[tuple[float, int, str]] = field(default_factory=list)  # (t_s, vehicle, true target)
    dead: set[int] = field(default_factory=set)  # vehicles whose daemon was killed (not expected home)


def true_target(world: World, t_ns: int, ne: NE) -> tuple[str, float]:
    """The world's target nearest a serviced position at the service time, and how far it was."""
    targets = world.at(t_ns / NS).targets
    best = min(targets, key=lambda t: math.dist(ne, t.pos_ned_m[:2]))
    return best.name, math.dist(ne, best.pos_ned_m[:2])


class LossyBus:
    """The peer link between `SwarmAssigner`s, every tick: each vehicle's outbox to every other vehicle,
    each copy lost with probability `loss` (its own seeded generator), the senders heard and their true
    positions given as their peer tracks (the bench's peer tracks are within centimetres)."""

    def __init__(self, assigners: Sequence[SwarmAssigner], loss: float, seed: int) -> None:
        self.assigners = list(assigners)
        self.loss = loss
        self.rng = np.random.default_rng(seed)
        self.sent = 0
        self.lost = 0

    def step(self, t_s: float, vehicles: Sequence[Kinematic]) -> None:
        t = round(t_s * NS)
        for a, v in zip(self.assigners, vehicles, strict=True):
            items = a.take_outbox()
            for b in self.assigners:
                if b is a:
                    continue
                b.heard(a.vehicle_id, t)
                b.note_peer(a.vehicle_id, (v.pos[0], v.pos[1]))
                for item in items:
                    self.sent += 1
                    if self.rng.random() < self.loss:
                        self.lost += 1
                        continue
                    if isinstance(item, PeerClaims):
                        b.receive_claims(a.vehicle_id, item.claims, t)
                    else:
                        b.receive_observations(a.vehicle_id, item.observations, t)


class LinkBus:
    """The peer link between `SwarmAssigner`s as the daemon and the bench carry it: every tick each
    vehicle's `peer_outbox` goes out through its own `LockstepPeerLink` (signed, CDR-encoded, `outgoing`),
    every link is polled and what it accepted handed back as the core would (`core_input`, then
    `peer_input`); the peer tracks are the other vehicles' true positions with their last broadcast now
    (the bench's tracks are within centimetres); a killed vehicle's track is still handed in, its last
    broadcast the kill's, until the core's peer tracker would drop it (`drop_after_s`), as the core does.
    Loss and latency are the lockstep bus's, seeded."""

    def __init__(self, assigners: Sequence[SwarmAssigner], loss: float, seed: int, key: bytes) -> None:
        self.assigners = list(assigners)
        self.bus = LockstepBus(LockstepLinkParams(latency_s=0.005, loss=loss), seed)
        ids = [a.vehicle_id for a in self.assigners]
        self.links = [self.bus.attach(i, ids, key, swarm_name="sim") for i in ids]
        self.refused = 0
        self.received: dict[tuple[int, str], int] = {}  # (receiver, kind) -> messages accepted
        self.dead: set[int] = set()  # indices of vehicles whose daemon was killed
        self.orphan: int | None = None  # the target the killed vehicle held
        self.killed_t_s: float | None = None
        self.reallocated_after_s: float | None = None
        """From the kill until every survivor has lost the dead vehicle and started a new allocation
        without it (its claims out of every survivor's assignment, epochs past the kill's)."""
        self.orphan_taken_after_s: float | None = None
        """From the kill to the first survivor holding the orphan in its own auction (or knowing it
        serviced): at once where a survivor is free, after a survivor's service where none is."""
        self._kill_epochs: list[tuple[int, int]] = []
        self._dead_tracks: dict[int, tuple[PeerTrack, int]] = {}  # index -> (its last track, dropped at)
        self.drop_after_s = PeerTrackerParams().drop_after_s

    def kill(self, index: int, t_s: float, where: Kinematic | None = None) -> None:
        """Vehicle `index`'s daemon dies: its link closes, nothing more is sent or heard from it; its
        peers' trackers keep its track (at `where` it was) until they drop it."""
        t = round(t_s * NS)
        if where is not None:
            last = _track(self.assigners[index].vehicle_id, t, where)
            self._dead_tracks[index] = (last, t + round(self.drop_after_s * NS))
        self.dead.add(index)
        self.orphan = self.assigners[index].auction.assigned_target()
        self.killed_t_s = t_s
        self._kill_epochs = [a.auction.epoch for a in self.assigners]
        self.links[index].close()

    def step(self, t_s: float, vehicles: Sequence[Kinematic]) -> None:
        t = round(t_s * NS)
        live = [k for k in range(len(self.assigners)) if k not in self.dead]
        for k in live:
            for x in self.assigners[k].peer_outbox():
                kind, payload = outgoing(x)
                self.refused += self.links[k].send(kind, payload, t) is None
        for k in live:
            a, link = self.assigners[k], self.links[k]
            # A dead vehicle's state broadcasts stop: its track is no longer fed.
            tracks = [_track(self.assigners[j].vehicle_id, t, vehicles[j]) for j in live if j != k]
            tracks += [replace(tr, t_ns=t) for tr, until in self._dead_tracks.values() if t < until]
            a.peer_tracks(t, tracks)
            for m in link.poll(t):
                key = (a.vehicle_id, m.kind)
                self.received[key] = self.received.get(key, 0) + 1
                got = core_input(m)
                if isinstance(got, PeerTargets | PeerClaims):
                    a.peer_input(got)
        orphan, since = self.orphan, self.killed_t_s
        if since is None:
            return
        auctions = [(k, self.assigners[k].auction) for k in live]
        dead_ids = {self.assigners[k].vehicle_id for k in self.dead}
        if self.reallocated_after_s is None and all(
            dead_ids <= au.lost and au.epoch > self._kill_epochs[k] and not dead_ids & set(au.assignment())
            for k, au in auctions
        ):
            self.reallocated_after_s = t_s - since
        taken = orphan is not None and self.orphan_taken_after_s is None
        if taken and any(au.assigned_target() == orphan or orphan in au.serviced for _, au in auctions):
            self.orphan_taken_after_s = t_s - since


def _track(peer_id: int, t_ns: int, v: Kinematic) -> PeerTrack:
    z = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    pos = (v.pos[0], v.pos[1], -v.height)
    return PeerTrack(peer_id, t_ns, pos, (0.0, 0.0, 0.0), z, z, t_ns, t_ns, None, None, 0.0)


def swarm_assigners(count: int, speed_mps: float) -> list[SwarmAssigner]:
    """One `SwarmAssigner` per vehicle (ids 1..N), costs as straight lines (no obstacles here)."""
    costs = CostModel(PathPlanner(()), CostParams(cruise_speed_mps=speed_mps))
    roster = range(1, count + 1)
    return [SwarmAssigner(i, roster, costs) for i in roster]


def fly(
    world: World,
    starts: Sequence[NE],
    params: Sequence[SwarmTargetsParams],
    assigners: Sequence[TargetAssigner],
    seed: int,
    max_s: float = 400.0,
    decoy: tuple[float, float, Target] | None = None,
    bus: LossyBus | LinkBus | None = None,
    kill: tuple[int, float] | None = None,
) -> Flight:
    """Every vehicle flies its own mission with its assigner; 10 Hz ticks and frames; the bus (if any)
    carries the assigners' messages after every tick. `kill` = (index, t_s): that vehicle's daemon dies at
    t_s (on a `LinkBus`): its mission stops and the vehicle hovers where it is."""
    rng = np.random.default_rng(seed)
    vehicles = [Kinematic([n, e]) for n, e in starts]
    missions = [SwarmTargets(p, a) for p, a in zip(params, assigners, strict=True)]
    t = 0.0
    dead: set[int] = set()

    def over() -> bool:
        return all(m.phase in ("done", "failed") for k, m in enumerate(missions) if k not in dead)

    while t < max_s and not over():
        if kill is not None and not dead and t >= kill[1]:
            if not isinstance(bus, LinkBus):
                raise ValueError("a daemon is killed on the link's twin (bus=LinkBus)")
            dead.add(kill[0])
            bus.kill(kill[0], t, vehicles[kill[0]])
        for k, (m, v) in enumerate(zip(missions, vehicles, strict=True)):
            if k in dead:
                continue
            fooled = (decoy[2],) if decoy is not None and decoy[0] <= t < decoy[1] else ()
            frame = camera_frame(t, v, world, rng, fooled) if v.height > 1.0 else None
            v.apply(m.step(v.view(t, frame)), DT_S)
        if bus is not None:
            bus.step(t, vehicles)
        t += DT_S
    flight = Flight(missions, vehicles, t, world, dead=dead)
    for i, m in enumerate(missions):
        for t_ns, _, ne in m.services:
            flight.services.append((t_ns / NS, i, true_target(world, t_ns, ne)[0]))
    flight.services.sort()
    return flight


def strip_params(
    area: tuple[float, float, float, float], count: int, **kw: float
) -> list[SwarmTargetsParams]:
    return [SwarmTargetsParams(*area, vehicle_index=i, vehicle_count=count, **kw) for i in range(count)]  # type: ignore[arg-type]


def random_instance(seed: int, count: int, targets: int, size_m: float = 60.0) -> tuple[World, list[NE]]:
    """M targets at least 5 m apart in a size x size field (one walking 10 m out and back at 1.2 m/s),
    N vehicles along its south edge 3 m apart."""
    rng = np.random.default_rng(seed)
    placed: list[NE] = []
    while len(placed) < targets:
        p = (float(rng.uniform(3, size_m - 3)), float(rng.uniform(3, size_m - 3)))
        if all(math.dist(p, q) >= 5.0 for q in placed):
            placed.append(p)
    tg = []
    for k, (n, e) in enumerate(placed):
        if k == 0:
            end = (n, min(size_m - 3, e + 10.0)) if e < size_m / 2 else (n, e - 10.0)
            tg.append(Target(f"t{k}", "target", (n, e, -0.5), 1.0, path_ne_m=(end,), speed_mps=1.2))
        else:
            tg.append(Target(f"t{k}", "target", (n, e, -0.5), 1.0))
    world = World("random", 45.0, 7.0, 100.0, Arena(-10, size_m + 10, -10, size_m + 10, 40), (), tuple(tg))
    return world, [(0.0, 3.0 * i) for i in range(count)]


@dataclass(frozen=True)
class Score:
    completion_s: float | None
    serviced: int
    duplicates: int
    allocation_changes: int
    distance_m: float
    all_home: bool


def score(f: Flight) -> Score:
    names = [name for _, _, name in f.services]
    first: dict[str, float] = {}
    for t_s, _, name in f.services:
        first.setdefault(name, t_s)
    complete = len(first) == len(f.world.targets)
    home = all(
        m.phase == "done" and math.dist(v.pos, m.home_ne_m or v.pos) <= m.params.home_radius_m + 0.05
        for k, (m, v) in enumerate(zip(f.missions, f.vehicles, strict=True))
        if k not in f.dead
    )
    return Score(
        max(first.values()) if complete else None,
        len(first),
        len(names) - len(first),
        sum(m.allocation_changes for m in f.missions),
        sum(v.distance_m for v in f.vehicles),
        home,
    )


ASSIGNERS = ("greedy", "auction", "link", "oracle")


def compare(
    seed: int, count: int, targets: int, loss: float = 0.0, which: Sequence[str] = ASSIGNERS
) -> dict[str, Score]:
    """The assigners named in `which` on one random instance (same targets, starts, camera noise)."""
    world, starts = random_instance(seed, count, targets)
    params = strip_params((0.0, 60.0, 0.0, 60.0), count, service_s=3.0)
    speed = params[0].cruise_speed_mps
    out: dict[str, Score] = {}
    for name in which:
        if name == "greedy":
            f = fly(world, starts, params, [LocalGreedyAssigner() for _ in starts], seed)
        elif name == "auction":
            swarm = swarm_assigners(count, speed)
            f = fly(world, starts, params, swarm, seed, bus=LossyBus(swarm, loss, seed + 1))
        elif name == "link":
            swarm = swarm_assigners(count, speed)
            key = seed.to_bytes(4, "big") * 8
            f = fly(world, starts, params, swarm, seed, bus=LinkBus(swarm, loss, seed + 1, key))
        elif name == "oracle":
            oracle = OracleAssigner(world, count, speed)
            f = fly(world, starts, params, [oracle.handle(i) for i in range(count)], seed)
        else:
            raise ValueError(f"unknown assigner {name!r}: expected one of {', '.join(ASSIGNERS)}")
        out[name] = score(f)
    return out


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=5, help="runs per N (seeds 0..K-1)")
    ap.add_argument("--counts", type=int, nargs="+", default=[3, 5, 8], help="swarm sizes N (M = 2N)")
    ap.add_argument("--assigners", nargs="+", default=list(ASSIGNERS), choices=ASSIGNERS)
    ap.add_argument("--loss", type=float, default=0.0, help="peer message loss of the auction's bus")
    args = ap.parse_args(argv)
    head = (
        "| N | M | assigner | runs complete | completion s | serviced | duplicates | changes | distance m |"
    )
    print(head)
    print("|---|---|---|---|---|---|---|---|---|")
    for count in args.counts:
        m = 2 * count
        rows: dict[str, list[Score]] = {k: [] for k in args.assigners}
        for seed in range(args.seeds):
            for k, sc in compare(seed, count, m, args.loss, args.assigners).items():
                rows[k].append(sc)
        for k, scores in rows.items():
            n = len(scores)
            done = [sc.completion_s for sc in scores if sc.completion_s is not None]
            mean = f"{sum(done) / len(done):.1f}" if done else "-"
            serviced = sum(sc.serviced for sc in scores) / n
            dup = sum(sc.duplicates for sc in scores) / n
            changes = sum(sc.allocation_changes for sc in scores) / n
            dist = sum(sc.distance_m for sc in scores) / n
            print(
                f"| {count} | {m} | {k} | {len(done)}/{n} | {mean} | {serviced:.1f} | {dup:.1f} | "
                f"{changes:.1f} | {dist:.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
