"""Swarm exploration scored against the truth: N vehicles, their map diffs on the peer link, the split.

`fly_swarm` flies N `ExplorationMission`s in one world on the same kinematic vehicle model, sensors and
map pipeline as `hil.bench.exploration` (each vehicle its own `MapBuilder`, depth renderer and seeds).
What the swarm adds:

- Map diffs (`edge.mapping.diffs`): every `diff_period_s` each vehicle takes the cells its own scans
  changed, splits them into peer-link messages and encodes them with the wire codec
  (`edge.swarm.messages`, kind `mapdiff`, the bytes counted: the bytes/s reported); every peer decodes
  them and fuses them into its own map (`apply_diff`), so each vehicle plans on what all have seen. The
  link here is lossless and instant (the lockstep and zenoh benches carry loss and delay).
- The frontier split (`edge.mapping.sharing.FrontierSplit`): the Voronoi split of the vehicles' positions,
  built by `edge.core.missions.exploration.exploration_mission` as the daemon's is, and fed as the core
  feeds it (`ExplorationMission.peer_tracks`) with the peers' tracks (exact here, at the control rate).
- Separation: every velocity setpoint goes through the core's CBF filter (`edge.core.separation`) with
  the peers as tracks; near misses (a pair closer than `near_miss_m`, counted once a pass) and the closest
  distance are reported.

Completion C(t) is the swarm's: a cell is known when any vehicle's map knows it (with the diffs, each
vehicle's own map is nearly that union; each one's is reported at the end). It is counted incrementally:
a cell, once known, stays known (pruning and the pool's compression keep labels), and the union learns a
cell only where some vehicle's own scans landed (a diff brings what its sender already knows), so each
sample asks each vehicle's map only for the explorable cells still unknown inside the box its own scans
touched since the last sample (a whole-box query a vehicle a sample was 80 % of the loop's time).
The explorable set is that of the first vehicle's start (`hil.bench.exploration._Truth`), the same for
N = 1 and N = 3, so times compare.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace

import numpy as np

from edge.core.estimation.peers import PeerTrack
from edge.core.missions.base import MODE_GUIDED, MissionView
from edge.core.missions.exploration import exploration_frontiers, exploration_mission
from edge.core.safety import scan_obstacles
from edge.core.separation import SeparationParams, filter_velocity
from edge.core.types import ObstacleScan, RangeReading
from edge.mapping.builder import MapView
from edge.mapping.diffs import DiffCounters, DiffExchange, MapDiff, batch_box, refresh_runs
from edge.mapping.occupancy import UNKNOWN, MapConfig, MapError, ScanBatch
from edge.mapping.scans import Pose, ScanCounters, depth_batch, ray_batch
from edge.mapping.sharing import FrontierSplit
from edge.swarm.kinds import MAPDIFF
from edge.swarm.messages import decode, encode
from hil.bench.exploration import NS, RAY_ANGLES_RAD, ExplorationSetup, _Truth
from hil.sim.depth import DepthNoise, DepthRenderer

_ZERO_COV = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


@dataclass(frozen=True, slots=True)
class SwarmSetup:
    """N vehicles in one exploration setup: `starts_ne_m[i]` is vehicle i's (the first: the truth's)."""

    base: ExplorationSetup
    starts_ne_m: tuple[tuple[float, float], ...]
    diff_period_s: float = 1.0
    share_frontiers: bool = True
    separation: SeparationParams = field(
        default_factory=lambda: SeparationParams(
            min_separation_m=2.5,
            sigma_k=0.0,
            gamma_per_s=1.0,
            stale_after_s=1e9,
            stale_margin_m=0.0,
            max_keepout_m=5.0,
            consider_within_m=8.0,
            keep_right=0.0,  # the nudge sideways can push a vehicle into a pillar: the CBF knows no map
            conflict_horizon_s=3.0,
            max_speed_mps=2.5,
            max_climb_mps=1.0,
            max_descent_mps=1.0,
        )
    )
    near_miss_m: float = 2.0
    refresh_bytes_per_s: float = 0.0
    """The map refresh's budget a vehicle (`edge.mapping.diffs`, "Lost diffs"): this loop's link loses
    nothing, so none by default (the lockstep bench's link has the seeded loss it repairs)."""
    stop_at_completion: float | None = None
    """End the flight at the first sample whose completion reaches this (a measurement of times to a
    level needs no more); None: fly until every vehicle hands over to LAND or the time limit."""

    def __post_init__(self) -> None:
        if not self.starts_ne_m:
            raise ValueError("swarm: starts_ne_m is empty; give one start a vehicle")
        if not (math.isfinite(self.diff_period_s) and self.diff_period_s > 0):
            raise ValueError(f"swarm: diff_period_s = {self.diff_period_s}: must be positive")
        try:
            refresh_runs(self.refresh_bytes_per_s, self.diff_period_s)
        except MapError as exc:
            raise ValueError(f"swarm: {exc}") from None


@dataclass(slots=True)
class SwarmResult:
    vehicles: int
    seed: int
    t_s: list[float] = field(default_factory=list)
    completion: list[float] = field(default_factory=list)
    """The union's (known by any vehicle)."""
    own_completion: list[float] = field(default_factory=list)
    """Each vehicle's own map's, at the end."""
    end_s: float = 0.0
    end_reasons: list[str] = field(default_factory=list)
    path_m: list[float] = field(default_factory=list)
    collisions: int = 0
    near_misses: int = 0
    min_separation_m: float = math.inf
    separation_changed: int = 0
    diff_bytes: list[int] = field(default_factory=list)
    diff_messages: list[int] = field(default_factory=list)
    diff_cells: list[int] = field(default_factory=list)
    diff_counters: list[DiffCounters] = field(default_factory=list)
    agreement: float = 1.0
    """Of the cells two vehicles both know, the fraction they label alike (worst pair, at the end)."""
    shared_out: list[int] = field(default_factory=list)

    def time_to(self, fraction: float) -> float | None:
        for t, c in zip(self.t_s, self.completion, strict=True):
            if c >= fraction:
                return t
        return None

    def bytes_per_s(self) -> list[float]:
        """Each vehicle's diff bytes sent a second (the wire bytes of its messages, once per message)."""
        return [b / max(self.end_s, 1e-9) for b in self.diff_bytes]


class _Vehicle:
    """One vehicle of the loop: its map, mission, sensors and kinematic state."""

    def __init__(self, vid: int, setup: SwarmSetup, start: tuple[float, float]) -> None:
        b = setup.base
        p = b.mission
        self.id = vid
        self.builder = exploration_frontiers(p, b.camera).builder(
            MapConfig(box=b.box, resolution_m=b.resolution_m, pool_bytes=b.pool_bytes)
        )
        # the loop schedules the diffs itself (every `diff_period_s` of its steps): `take`, never `due`
        self.exchange = DiffExchange(
            b.box, b.resolution_m, setup.diff_period_s, refresh_bytes_per_s=setup.refresh_bytes_per_s
        )
        roster = range(1, len(setup.starts_ne_m) + 1)
        split = replace(p, split_frontiers=setup.share_frontiers)
        self.mission = exploration_mission(split, vid, roster, name=f"exploration-{vid}")
        # vehicle 1 draws exactly as the single loop does (so N = 1 is that flight); others, their own streams
        seed = b.seed + 1000 * (vid - 1)
        self.renderer = DepthRenderer(b.world, b.camera, DepthNoise(), seed)
        self.rng = np.random.default_rng(seed + 7)
        self.pos = np.array([start[0], start[1], -p.altitude_m])
        self.vel = np.zeros(3)
        self.yaw = 0.0
        self.cmd_vel = np.zeros(3)
        self.cmd_yaw: float | None = None
        self.view: MapView | None = None
        self.scan: ObstacleScan | None = None
        self.counters = ScanCounters()
        self.done = False
        self.path_m = 0.0
        self.in_contact = False
        self.bytes_sent = self.messages_sent = 0
        self.scored_lo: np.ndarray | None = None  # the box its own scans touched since the last sample
        self.scored_hi: np.ndarray | None = None

    def insert(self, batch: ScanBatch | None) -> None:
        if batch is not None and self.builder.insert(batch) and batch.size:
            self.exchange.on_insert(batch)
            lo, hi = batch_box(batch)
            self.scored_lo = lo if self.scored_lo is None else np.minimum(self.scored_lo, lo)
            self.scored_hi = hi if self.scored_hi is None else np.maximum(self.scored_hi, hi)

    def sense(self, setup: ExplorationSetup, k: int, t_ns: int, every: dict[str, int]) -> None:
        pose = Pose((float(self.pos[0]), float(self.pos[1]), float(self.pos[2])), (0.0, 0.0, self.yaw))
        self.scan = None
        if k % every["ray"] == 0:
            bearings = [self.yaw + a for a in RAY_ANGLES_RAD]
            x, y, z = (float(v) for v in self.pos)
            dists = setup.world.ray_distances(x, y, z, bearings, setup.ray_max_m)
            noisy = tuple(
                setup.ray_max_m if d >= setup.ray_max_m else max(0.0, d + float(self.rng.normal(0.0, 0.02)))
                for d in dists
            )
            self.scan = ObstacleScan(t_ns, RAY_ANGLES_RAD, noisy, setup.ray_max_m)
            down = RangeReading(t_ns, -z + float(self.rng.normal(0.0, 0.01)), 0.2, 4.0, "mavlink")
            self.insert(ray_batch(self.scan, down, pose, self.counters))
        if k % every["depth"] == 0:
            self.insert(depth_batch(self.renderer.render(t_ns, pose), setup.camera, pose, self.counters))

    def plan(self, t_ns: int) -> None:
        """The mission's step: the velocity and yaw it asks for (`done` once it hands over to LAND)."""
        mv = MissionView(
            t_ns=t_ns,
            connected=True,
            mode=MODE_GUIDED,
            armed=True,
            landed_state=2,
            pos_ne_m=(float(self.pos[0]), float(self.pos[1])),
            vel_ne_mps=(float(self.vel[0]), float(self.vel[1])),
            height_m=-float(self.pos[2]),
            climb_mps=-float(self.vel[2]),
            estimate_healthy=True,
            obstacle_scan=self.scan,
            map_view=self.view,
        )
        out = self.mission.step(mv)
        if out.failed or self.mission.phase in ("landing", "done"):
            self.done = True
            self.cmd_vel = np.zeros(3)
            return
        if out.setpoint is not None and out.setpoint.vel_ned_mps is not None:
            self.cmd_vel = np.asarray(out.setpoint.vel_ned_mps, dtype=np.float64)
            self.cmd_yaw = out.setpoint.yaw_rad

    def move(self, setup: ExplorationSetup, dt: float, vel_cmd: np.ndarray) -> None:
        """The first-order lagged, acceleration-limited velocity and rate-limited yaw of the single loop."""
        accel = (vel_cmd - self.vel) / setup.velocity_lag_s
        norm = float(np.linalg.norm(accel))
        if norm > setup.max_accel_mps2:
            accel *= setup.max_accel_mps2 / norm
        self.vel = self.vel + accel * dt
        step = self.vel * dt
        self.pos = self.pos + step
        self.path_m += float(math.hypot(step[0], step[1]))
        if self.cmd_yaw is not None:
            err = (self.cmd_yaw - self.yaw + math.pi) % (2 * math.pi) - math.pi
            self.yaw += max(-setup.yaw_rate_rps * dt, min(setup.yaw_rate_rps * dt, err))

    def track(self, t_ns: int) -> PeerTrack:
        """This vehicle as its peers' trackers would hold it (exact: the loop's link is perfect)."""
        pos = (float(self.pos[0]), float(self.pos[1]), float(self.pos[2]))
        vel = (float(self.vel[0]), float(self.vel[1]), float(self.vel[2]))
        return PeerTrack(self.id, t_ns, pos, vel, _ZERO_COV, _ZERO_COV, t_ns, t_ns, None, None, 0.0)


def fly_swarm(setup: SwarmSetup, truth: _Truth | None = None) -> SwarmResult:
    """Fly the swarm until every vehicle hands over to LAND or `base.max_s`; see the module docstring."""
    b = setup.base
    truth = truth or _Truth(b)
    vehicles = [_Vehicle(i + 1, setup, s) for i, s in enumerate(setup.starts_ne_m)]
    result = SwarmResult(vehicles=len(vehicles), seed=b.seed)
    dt = 1.0 / b.control_rate_hz
    every = {
        "ray": max(1, round(b.control_rate_hz / b.ray_rate_hz)),
        "depth": max(1, round(b.control_rate_hz / b.depth_rate_hz)),
        "view": max(1, round(b.control_rate_hz / b.view_rate_hz)),
        "diff": max(1, round(setup.diff_period_s * b.control_rate_hz)),
        "sample": max(1, round(b.sample_s * b.control_rate_hz)),
    }
    close: set[tuple[int, int]] = set()
    known = np.zeros(truth.centres.shape[0], dtype=bool)
    k = 0
    for k in range(round(b.max_s * b.control_rate_hz) + 1):
        t_ns = round(k * dt * NS)
        for v in vehicles:
            v.sense(b, k, t_ns, every)
        if k % every["diff"] == 0 and len(vehicles) > 1:
            _exchange_diffs(vehicles, t_ns)
        if k % every["view"] == 0:
            for v in vehicles:
                v.view = v.builder.view(t_ns)
        if k % every["sample"] == 0:
            _sample(result, vehicles, truth, known, k * dt)
            if setup.stop_at_completion is not None and result.completion[-1] >= setup.stop_at_completion:
                break
        tracks = [v.track(t_ns) for v in vehicles]
        for v in vehicles:
            v.mission.peer_tracks(t_ns, [tr for tr in tracks if tr.peer_id != v.id])
            if not v.done:
                v.plan(t_ns)
        if all(v.done for v in vehicles):
            break
        for v in vehicles:
            cmd = v.cmd_vel
            others = [tr for tr in tracks if tr.peer_id != v.id]
            if others and not v.done:
                pos = (float(v.pos[0]), float(v.pos[1]), float(v.pos[2]))
                want = (float(cmd[0]), float(cmd[1]), float(cmd[2]))
                walls = scan_obstacles(v.scan, v.yaw, t_ns)  # as the core's safety layer hands them over
                rep = filter_velocity(
                    t_ns, want, pos, 0.0, others, setup.separation, own_height_m=-pos[2], obstacles=walls
                )
                result.separation_changed += int(rep.changed)
                cmd = np.asarray(rep.filtered_ned_mps)
            v.move(b, dt, cmd)
            contact = b.world.contact((float(v.pos[0]), float(v.pos[1]), float(v.pos[2])), 0.25) is not None
            result.collisions += int(contact and not v.in_contact)
            v.in_contact = contact
        for a, c in itertools.combinations(vehicles, 2):
            d = float(np.linalg.norm(a.pos - c.pos))
            result.min_separation_m = min(result.min_separation_m, d)
            pair = (a.id, c.id)
            if d < setup.near_miss_m and pair not in close:
                result.near_misses += 1
                close.add(pair)
            elif d >= setup.near_miss_m + 0.5:
                close.discard(pair)
    result.end_s = k * dt
    _sample(result, vehicles, truth, known, result.end_s)
    result.end_reasons = [v.mission.end_reason or v.mission.phase for v in vehicles]
    result.path_m = [v.path_m for v in vehicles]
    result.diff_bytes = [v.bytes_sent for v in vehicles]
    result.diff_messages = [v.messages_sent for v in vehicles]
    result.diff_cells = [v.exchange.stats().cells_sent for v in vehicles]
    result.diff_counters = [v.exchange.counters for v in vehicles]
    result.shared_out = [
        v.mission.frontier_share.shared_out if isinstance(v.mission.frontier_share, FrontierSplit) else 0
        for v in vehicles
    ]
    _agreement(result, vehicles, truth)
    return result


def _exchange_diffs(vehicles: list[_Vehicle], t_ns: int) -> None:
    """Each vehicle's diff, as the wire's bytes, to every other vehicle (decoded and fused there)."""
    for v in vehicles:
        for part in v.exchange.take(v.builder.map):
            v.messages_sent += 1
            data = bytes(encode(MAPDIFF, v.messages_sent, t_ns, v.id, part))
            v.bytes_sent += len(data)
            for peer in vehicles:
                if peer is not v:
                    received = decode(MAPDIFF, data)
                    if isinstance(received, MapDiff):
                        peer.exchange.fuse(received, peer.builder)


def _sample(
    result: SwarmResult, vehicles: list[_Vehicle], truth: _Truth, known: np.ndarray, t_s: float
) -> None:
    """The union's completion now (`known` updated in place; see the module docstring)."""
    if result.t_s and result.t_s[-1] == round(t_s, 3):
        return
    for v in vehicles:
        if v.scored_lo is None or v.scored_hi is None:
            continue
        pad = v.exchange.differ.grid.resolution_m  # a voxel the box cuts holds a centre just outside it
        lo, hi = v.scored_lo - pad, v.scored_hi + pad
        inside = np.all((truth.centres >= lo) & (truth.centres <= hi), axis=1)
        ask = np.flatnonzero(inside & ~known)
        v.scored_lo = v.scored_hi = None
        if ask.size:
            known[ask] = v.builder.map.labels(truth.centres[ask]) != UNKNOWN
    result.t_s.append(round(t_s, 3))
    result.completion.append(float(np.mean(known)))


def _agreement(result: SwarmResult, vehicles: list[_Vehicle], truth: _Truth) -> None:
    """Each vehicle's own completion, and the worst pair's label agreement on the cells both know."""
    labels = [v.builder.map.labels(truth.centres) for v in vehicles]
    result.own_completion = [float(np.mean(x != UNKNOWN)) for x in labels]
    for a, c in itertools.combinations(labels, 2):
        both = (a != UNKNOWN) & (c != UNKNOWN)
        if both.any():
            result.agreement = min(result.agreement, float(np.mean(a[both] == c[both])))
