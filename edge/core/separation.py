"""Separation from the other vehicles: a control-barrier-function filter on the velocity setpoint.

For each peer track j (position p_j, velocity v_j, from `edge.core.estimation.peers`) and this vehicle at
p with the commanded velocity u (a single integrator: the autopilot tracks velocity setpoints):

    d = p - p_j        h_j = |d|^2 - r_j^2        h_j_dot = 2 d . (u - v_j)
    r_j = min(min_separation + k sqrt(sigma_j^2 + sigma_own^2) [+ stale_margin], max_keepout)

where sigma_j = sqrt(trace of the track's position covariance) (it grows while the track gets nothing,
and across the line of sight while it gets ranges only, so an unsure peer is kept further off by
itself) and, once the peer has not broadcast for `stale_after_s`, a further `stale_margin_m`: a peer
that is silent may be one whose daemon is gone, which no longer keeps clear of anyone (its radio may go
on ranging, so its track lives on ranges).

The filtered velocity is the one closest to the desired one that keeps every barrier from falling faster
than it allows (Wang, Ames, Egerstedt 2016, "Safety barrier certificates for collisions-free multirobot
systems", each vehicle taking the whole constraint on itself and the peer's velocity as the peer's own;
the keep-out is entered only if the autopilot lags the setpoint, which the k sigma inflation absorbs):

    u* = argmin |u - u_des|^2   s.t.   2 d_j . u >= 2 d_j . v_j - gamma h_j    for every peer j
                                       the speed limits (a regular octagon inscribed in the horizontal
                                       speed circle, and the climb and descent limits)
                                       u_down <= max(u_des_down, gamma (height - floor)+)   (the floor)

so h_j >= 0 (outside the keep-out) is kept once reached, and inside it h_j_dot > 0 drives the vehicle out.
A setpoint that already keeps every barrier is passed unchanged (the octagon is not imposed on it).
Only velocity setpoints are filtered; positions and yaw pass through.

The floor. Nothing above is aware of the ground: a peer above (a ghost coasted up at its climb rate, one
climbing through this vehicle's height) makes "down" the cheapest way out, and the filter flew a vehicle
into the ground at 0.8 m/s under a lost peer (the bench's process-mode edge kill; its skid stayed under the
crash limits). So the filter never adds descent towards the ground: the vehicle at `height` above it may
descend at most at gamma (height - `floor_height_m`) (0 at and below the floor), or as fast as the mission
itself asked (a landing descends through the floor unfiltered). The row is a speed limit, never softened:
boxed in between a peer and the floor, the peer constraint gives. Below the floor nothing makes it climb:
the filter does not push a vehicle up into a peer either. With no height (`own_height_m` None) there is no
floor.

The QP is solved exactly, not by iterative projection: it is the distance from u_des to a polyhedron, a
least-distance program, which Lawson and Hanson (Solving Least Squares Problems, ch. 23) turn into one
non-negative least squares problem (scipy's `nnls`, their own algorithm): with x = u - u_des and the
constraints G x >= h, solve min |E w - f| over w >= 0 with E = [G'; h'] and f = (0, 0, 0, 1); then
r = E w - f and x = -r[0:3] / r[3] (r = 0: no velocity satisfies them all). A handful of constraints
solve in tens of microseconds, the answer is the exact minimiser (iterative projection onto the half-
spaces converges to a point of the polyhedron, not to the nearest one, unless run as Dykstra's algorithm,
and then only in the limit), and the multipliers w say which peer binds. When the peers' constraints
cannot all be met (boxed in, or one already inside the keep-out and another behind), they are softened by
one shared slack of weight `SLACK_WEIGHT`, which meets the speed limits and violates the peer constraints
as little as it can; the report says so.

Lost peers. The tracker drops a track that got nothing for its `drop_after_s` (5 s): the peer's daemon and
radio are both gone, or it flew out of reach. A vehicle whose companion died flies on at its last
velocity setpoint until its autopilot's own timeout (`lost_coast_s`, 3 s: ArduPilot's GUID_TIMEOUT; PX4's
COM_OF_LOSS_T), then its failsafe brakes it, holds it and lands it there. So a track with no input for
longer than `lost_coast_s` is constrained where that puts it: its constant-velocity prediction stopped
at `lost_coast_s` after its last input (`coasted`), velocity 0 (before, the prediction flew a peer that
had stopped on for 2 s more, and a peer that had not yet stopped was not ahead of it: the bench's
swarm_fault_edge_kill came within 0.5 m). And a dropped track is not forgotten at once: for
`lost_hold_s` (30 s) the peer stays a keep-out (a `LostPeers` ghost, a `PeerTrack` with velocity 0) at
that same place (p_lost = p_T - v_T (T - t_last - min(T - t_last, lost_coast_s))), with the covariance the
track had when it was dropped (already grown by the tracker's silent prediction) plus an isotropic
(`lost_growth_mps` (t - T))^2 per axis, so its keep-out only grows (to `max_keepout_m`), and the stale
margin (it broadcasts no more). A ghost is dropped when the peer's track comes back or the hold is over
(0 s: forgotten with its track). Ghosts are constrained like tracks; the report names them
(`SeparationReport.lost_peers`). What neither can know: a peer that died while it accelerated flies on
at the velocity it was commanded, not the one it last broadcast (ranges, which go on without its
companion, are what track it then).

The walls. Nor is the barrier aware of obstacles: a peer on one side makes "away" the cheapest way out
whatever lies on the other, and on the lockstep swarm exploration bench the filter flew a vehicle at
1.7 m/s into the warehouse's outer wall (the mission had asked for 1.4 m/s away from it: the mission's
own ranger brake acts before the filter). So, like the floor, the filter never adds motion towards a
ranger return: for each fresh horizontal return at distance d in the horizontal direction n (`obstacles`,
from the core's last obstacle scan and heading), n . u <= max(n . u_des, gamma (d - `obstacle_stop_m`)+),
a speed limit never softened (boxed in between a peer and a wall, the peer constraint gives; u = 0
always meets it). Returns beyond `obstacle_within_m` are not constrained.

Deadlock. A pure CBF stops two vehicles flying head-on at each other (each asks the other to give way
along the line joining them). Within `conflict_horizon_s` of a peer's keep-out the desired velocity is
turned by adding `keep_right` times its speed to its right of the line to the peer, the rule of the air
(both turn right, so they pass left side to left side); the barrier alone decides what is safe.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import nnls

from edge.core.estimation.peers import PeerTrack
from edge.core.types import Cov3, Vec3

FloatArray = npt.NDArray[np.float64]

#: Weight of the shared slack when the peer constraints cannot all be met (large: violate them least).
SLACK_WEIGHT = 1e4
_OCTAGON_NORMALS = tuple(
    (math.cos(math.pi / 8 + k * math.pi / 4), math.sin(math.pi / 8 + k * math.pi / 4)) for k in range(8)
)
_COS_PI_8 = math.cos(math.pi / 8)


@dataclass(frozen=True, slots=True)
class SeparationParams:
    """What the separation filter needs of the safety parameters."""

    min_separation_m: float
    sigma_k: float
    gamma_per_s: float
    stale_after_s: float
    stale_margin_m: float
    max_keepout_m: float
    consider_within_m: float
    keep_right: float
    conflict_horizon_s: float
    max_speed_mps: float
    max_climb_mps: float
    max_descent_mps: float
    lost_hold_s: float = 30.0
    lost_growth_mps: float = 0.5
    lost_coast_s: float = 3.0
    floor_height_m: float = 1.0
    obstacle_stop_m: float = 1.0
    """The walls (module docstring): no added motion towards a ranger return closer than this."""
    obstacle_within_m: float = 5.0
    """Ranger returns beyond this do not constrain the filter."""


@dataclass(frozen=True, slots=True)
class SeparationReport:
    """What the filter did to one setpoint (for the flight log)."""

    t_ns: int
    desired_ned_mps: Vec3
    filtered_ned_mps: Vec3
    binding_peer: int | None
    """The peer whose constraint holds the answer back most (largest multiplier), None when none binds."""
    closest_peer: int | None
    closest_margin_m: float
    """Distance to the nearest peer less its keep-out radius (negative: inside it); inf with no peer."""
    feasible: bool
    """False when no velocity kept every peer's barrier (the least violating one was taken)."""
    peers: int
    """Peers within `consider_within_m` (constraints built)."""
    lost_peers: tuple[int, ...] = ()
    """Of them, the lost peers kept out around their last position (`LostPeers`), by id."""

    @property
    def changed(self) -> bool:
        return any(
            abs(a - b) > 1e-9 for a, b in zip(self.desired_ned_mps, self.filtered_ned_mps, strict=True)
        )

    def describe(self) -> str:
        """One line for the log."""
        d, f = self.desired_ned_mps, self.filtered_ned_mps
        who = f"peer {self.binding_peer}" if self.binding_peer is not None else "no binding peer"
        infeasible = "" if self.feasible else ", boxed in: least violation"
        if self.lost_peers:
            infeasible += f"; lost peers {', '.join(map(str, self.lost_peers))}"
        return (
            f"separation ({who}{infeasible}): ({d[0]:.2f}, {d[1]:.2f}, {d[2]:.2f}) -> "
            f"({f[0]:.2f}, {f[1]:.2f}, {f[2]:.2f}) m/s, nearest margin {self.closest_margin_m:.2f} m"
        )


def silent_s(track: PeerTrack) -> float:
    """Seconds since the peer's last broadcast (its last input of any kind if it never broadcast)."""
    last = track.last_broadcast_t_ns if track.last_broadcast_t_ns is not None else track.last_update_t_ns
    return (track.t_ns - last) / 1e9


def coasted(track: PeerTrack, coast_s: float) -> PeerTrack:
    """A track with no input for longer than `coast_s`, as flown `coast_s` past its last input and then
    stopped (module docstring, "Lost peers"); any other track as it is."""
    beyond_s = track.age_s - coast_s
    if beyond_s <= 0:
        return track
    pos = _vec(np.array(track.pos_ned_m) - np.array(track.vel_ned_mps) * beyond_s)
    return dataclasses.replace(track, pos_ned_m=pos, vel_ned_mps=(0.0, 0.0, 0.0))


def keepout_radius_m(track: PeerTrack, own_sigma_m: float, p: SeparationParams) -> float:
    """r_j: the minimum separation inflated by both positions' uncertainty, larger for a stale peer."""
    r = p.min_separation_m + p.sigma_k * math.sqrt(track.pos_sigma_m**2 + own_sigma_m**2)
    if silent_s(track) > p.stale_after_s:
        r += p.stale_margin_m
    return min(r, max(p.max_keepout_m, p.min_separation_m))


def filter_velocity(
    t_ns: int,
    desired_ned_mps: Vec3,
    own_pos_ned_m: Vec3,
    own_sigma_m: float,
    peers: Sequence[PeerTrack],
    p: SeparationParams,
    lost: Sequence[PeerTrack] = (),
    *,
    own_height_m: float | None,
    obstacles: Sequence[tuple[float, float, float]] = (),
) -> SeparationReport:
    """The velocity closest to `desired_ned_mps` that keeps the separation barriers, the floor at
    `own_height_m` above the ground (None: unknown, no floor) and the walls (module docstring): `obstacles`
    are ranger returns as (north, east) unit direction and distance; `lost` are the lost peers' ghosts
    (`LostPeers.update`), kept out like tracks."""
    u_des = np.array(desired_ned_mps, dtype=np.float64)
    q = np.array(own_pos_ned_m, dtype=np.float64)
    near = [
        tr
        for tr in (*(coasted(x, p.lost_coast_s) for x in peers), *lost)
        if math.isfinite(dist := math.dist(own_pos_ned_m, tr.pos_ned_m)) and dist <= p.consider_within_m
    ]
    if not near:
        return SeparationReport(t_ns, desired_ned_mps, desired_ned_mps, None, None, math.inf, True, 0)
    lost_near = tuple(sorted({g.peer_id for g in lost} & {tr.peer_id for tr in near})) if lost else ()
    nudge = np.zeros(3)
    ids = [tr.peer_id for tr in near]
    d = q - np.array([tr.pos_ned_m for tr in near])
    v = np.array([tr.vel_ned_mps for tr in near])
    r = np.array([keepout_radius_m(tr, own_sigma_m, p) for tr in near])
    dist = np.linalg.norm(d, axis=1)
    k = int(np.argmin(dist - r))
    closest, closest_margin = ids[k], float(dist[k] - r[k])
    on_top = dist < 1e-6
    d[on_top], dist[on_top] = (1.0, 0.0, 0.0), 1e-6  # on top of each other: any way out
    barrier = dist * dist - r * r
    # 2 d . u >= 2 d . v_j - gamma h, normalised by |2 d|
    A = d / dist[:, None]
    b = np.einsum("ij,ij->i", d, v) / dist - p.gamma_per_s * barrier / (2.0 * dist)
    # Keep right: closing on a keep-out within the horizon, turn the desired velocity right of the line
    # to the peer (NED: right of the horizontal direction (a, b) is (-b, a)).
    closing = -((u_des[None, :] - v) * A).sum(axis=1)
    horizontal = np.hypot(d[:, 0], d[:, 1])
    if p.keep_right > 0:
        speed = math.hypot(u_des[0], u_des[1])
        turn = (closing > 0) & (horizontal > 1e-6) & (dist - r < closing * p.conflict_horizon_s)
        for j in np.flatnonzero(turn).tolist():
            to_peer = -d[j, 0:2] / horizontal[j]
            nudge[0:2] += p.keep_right * speed * np.array([-to_peer[1], to_peer[0]])
    u_want = u_des + nudge
    descent = max_descent_mps(float(u_des[2]), own_height_m, p)
    W, wall = obstacle_rows(u_des, obstacles, p)
    if (
        (A @ u_want >= b - 1e-9).all()
        and _within_limits(u_want, p, descent)
        and (W @ u_want >= wall - 1e-9).all()
    ):
        out = _vec(u_want)
        return SeparationReport(
            t_ns, desired_ned_mps, out, None, closest, closest_margin, True, len(ids), lost_near
        )
    G, g = _limits(p, descent)
    if wall.size:
        G, g = np.vstack([G, W]), np.concatenate([g, wall])
    u, w, feasible = _least_distance(u_want, A, b, G, g)
    binding = ids[int(np.argmax(w))] if w.size and float(np.max(w)) > 0 else None
    return SeparationReport(
        t_ns, desired_ned_mps, _vec(u), binding, closest, closest_margin, feasible, len(ids), lost_near
    )


class LostPeers:
    """The peers whose track the tracker dropped, kept out around their last position for `hold_s`
    (module docstring, "Lost peers"). `update` it at every tick with that tick's tracks."""

    def __init__(self, hold_s: float, growth_mps: float, coast_s: float = 0.0) -> None:
        values = (hold_s, growth_mps, coast_s)
        if not all(math.isfinite(x) and x >= 0 for x in values):
            raise ValueError(f"LostPeers: hold_s, growth_mps and coast_s must be >= 0, got {values!r}")
        self.hold_ns = round(hold_s * 1e9)
        self.growth_mps = growth_mps
        self.coast_s = coast_s
        self._last: dict[int, PeerTrack] = {}
        # peer id -> (its track the last tick it had one, the first tick without it)
        self._lost: dict[int, tuple[PeerTrack, int]] = {}

    def update(self, t_ns: int, tracks: Sequence[PeerTrack]) -> tuple[PeerTrack, ...]:
        """Take this tick's tracks; the ghosts of the peers lost within `hold_s`, at `t_ns`, by id."""
        live = {tr.peer_id: tr for tr in tracks}
        if self.hold_ns > 0:
            for pid, last in self._last.items():
                if pid not in live:
                    self._lost[pid] = (last, t_ns)
        # Dropped when heard again, or held long enough.
        over = [pid for pid, (_, t_lost) in self._lost.items() if pid in live or t_ns - t_lost > self.hold_ns]
        for pid in over:
            del self._lost[pid]
        self._last = live
        return tuple(self._ghost(self._lost[pid][0], t_ns) for pid in sorted(self._lost))

    @property
    def lost_ids(self) -> tuple[int, ...]:
        return tuple(sorted(self._lost))

    def _ghost(self, last: PeerTrack, t_ns: int) -> PeerTrack:
        # Where the track was coast_s after its last input: its constant-velocity prediction since undone.
        since_input_s = max(last.t_ns - last.last_update_t_ns, 0) / 1e9
        beyond_s = since_input_s - min(since_input_s, self.coast_s)
        pos = _vec(np.array(last.pos_ned_m) - np.array(last.vel_ned_mps) * beyond_s)
        # P + (growth (t - T))^2 I: T the time of the last track, t now.
        g = (self.growth_mps * max(t_ns - last.t_ns, 0) / 1e9) ** 2
        c = last.pos_cov_m2
        cov: Cov3 = (
            (c[0][0] + g, c[0][1], c[0][2]),
            (c[1][0], c[1][1] + g, c[1][2]),
            (c[2][0], c[2][1], c[2][2] + g),
        )
        zero = (0.0, 0.0, 0.0)
        return PeerTrack(
            last.peer_id,
            t_ns,
            pos,
            zero,
            cov,
            (zero, zero, zero),
            last.last_update_t_ns,
            last.last_broadcast_t_ns,
            last.last_range_t_ns,
            last.last_vision_t_ns,
            last.range_bias_m,
        )


def _vec(a: FloatArray) -> Vec3:
    return (float(a[0]), float(a[1]), float(a[2]))


def max_descent_mps(desired_down_mps: float, height_m: float | None, p: SeparationParams) -> float:
    """The fastest descent the filter may command (module docstring, "The floor"): the descent limit, less
    near the floor, never less than the mission's own descent; >= 0, so hovering is always allowed."""
    if height_m is None or not math.isfinite(height_m):
        return p.max_descent_mps
    above_floor = p.gamma_per_s * max(height_m - p.floor_height_m, 0.0)
    return min(p.max_descent_mps, max(desired_down_mps, above_floor))


def obstacle_rows(
    desired_ned_mps: FloatArray, obstacles: Sequence[tuple[float, float, float]], p: SeparationParams
) -> tuple[FloatArray, FloatArray]:
    """The walls (module docstring) as W u >= w: -n . u >= -max(n . u_des, gamma (d - stop)+) for each
    return (n_north, n_east, d) within `obstacle_within_m`; non-finite ones are skipped."""
    rows: list[tuple[float, float, float]] = []
    rhs: list[float] = []
    for nn, ne, d in obstacles:
        if not (math.isfinite(nn) and math.isfinite(ne) and math.isfinite(d)) or d > p.obstacle_within_m:
            continue
        norm = math.hypot(nn, ne)
        if norm < 1e-9:
            continue
        n = (nn / norm, ne / norm)
        allowed = p.gamma_per_s * max(d - p.obstacle_stop_m, 0.0)
        toward = n[0] * float(desired_ned_mps[0]) + n[1] * float(desired_ned_mps[1])
        rows.append((-n[0], -n[1], 0.0))
        rhs.append(-max(toward, allowed))
    if not rows:
        return np.zeros((0, 3)), np.zeros(0)
    return np.array(rows), np.array(rhs)


@dataclass(frozen=True, slots=True)
class ObstacleBrake:
    """What `brake_for_obstacles` did to one setpoint: the velocity out and the return that bound it."""

    filtered_ned_mps: Vec3
    binding_m: float | None
    """The distance of the return whose limit holds the answer back most (None: none binds)."""

    @property
    def changed(self) -> bool:
        return self.binding_m is not None


def brake_for_obstacles(
    desired_ned_mps: Vec3,
    obstacles: Sequence[tuple[float, float, float]],
    stop_m: float,
    gain_per_s: float,
) -> ObstacleBrake:
    """Collision prevention on the ranger returns, for any mission (as PX4's CP_DIST): the velocity closest
    to `desired_ned_mps` whose component towards each return (n_north, n_east, d) is at most
    gain (d - stop)+, the barrier of the walls and the floor (module docstring) on the mission's own
    velocity, so the vehicle slows as it nears an obstacle (from stop + speed / gain out) and stops
    `stop_m` short of it, and flies along or away from it freely; 0 always meets it (no return is ever
    pushed towards). The same least-distance solve; non-finite returns are skipped.

    A linear barrier and not PX4's stopping distance (react after a delay, then brake at the acceleration
    limit): the autopilot's velocity lags the setpoint, and on the JSBSim bench the stopping-distance
    rule (3 m/s^2 after 0.4 s, PX4's defaults, stop 0.5 m) bound 0.8 m from the pole of navigation run 53,
    with the vehicle still closing at 1.5 m/s (its setpoint already slower), and it hit the pole; the
    barrier at gain 1 starts braking at 2.5 m from it at 2 m/s and kept all 100 held-out maps clear."""
    rows: list[tuple[float, float, float]] = []
    rhs: list[float] = []
    dists: list[float] = []
    for nn, ne, d in obstacles:
        norm = math.hypot(nn, ne) if math.isfinite(nn) and math.isfinite(ne) else 0.0
        if norm < 1e-9 or not math.isfinite(d):
            continue
        rows.append((-nn / norm, -ne / norm, 0.0))
        rhs.append(-gain_per_s * max(d - stop_m, 0.0))
        dists.append(float(d))
    if not rows:
        return ObstacleBrake(desired_ned_mps, None)
    u = np.array(desired_ned_mps, dtype=np.float64)
    G, h = np.array(rows), np.array(rhs)
    if (G @ u >= h - 1e-9).all():
        return ObstacleBrake(desired_ned_mps, None)
    x, w = _ldp(G, h - G @ u)
    if x is None:  # unreachable: u = (0, 0, u_down) meets every row
        return ObstacleBrake((0.0, 0.0, float(u[2])), dists[0])
    return ObstacleBrake(_vec(u + x), dists[int(np.argmax(w))])


_LIMIT_ROWS = np.array([(-nx, -ny, 0.0) for nx, ny in _OCTAGON_NORMALS] + [(0.0, 0.0, -1.0), (0.0, 0.0, 1.0)])
_LIMIT_ROWS.flags.writeable = False


def _limits(p: SeparationParams, descent_mps: float) -> tuple[FloatArray, FloatArray]:
    """Speed limits as G u >= h: octagon -n_k . u_h >= -vmax cos(pi/8); -vd >= -descent; vd >= -climb.
    G is the same every call (read-only); h is built from the same numbers as ever."""
    rhs = [-p.max_speed_mps * _COS_PI_8] * 8 + [-descent_mps, -p.max_climb_mps]
    return _LIMIT_ROWS, np.array(rhs)


def _within_limits(u: FloatArray, p: SeparationParams, descent_mps: float) -> bool:
    return bool(math.hypot(u[0], u[1]) <= p.max_speed_mps + 1e-9 and -p.max_climb_mps <= u[2] <= descent_mps)


def _least_distance(
    u_want: FloatArray, A: FloatArray, b: FloatArray, G: FloatArray, h: FloatArray
) -> tuple[FloatArray, FloatArray, bool]:
    """(u, peer multipliers, feasible): the nearest u to u_want with A u >= b (peers), G u >= h (limits)."""
    n_peer = A.shape[0]
    # In x = u - u_want: [A; G] x >= [b; h] - [A; G] u_want.
    M = np.vstack([A, G])
    c = np.concatenate([b, h]) - M @ u_want
    x, w = _ldp(M, c)
    if x is not None:
        return u_want + x, w[:n_peer], True
    # Soften the peer rows with one slack s (variable z = s sqrt(W), so |x|^2 + W s^2 = |(x, z)|^2).
    slack_col = np.concatenate([np.full(n_peer, 1.0 / math.sqrt(SLACK_WEIGHT)), np.zeros(G.shape[0])])
    x, w = _ldp(np.hstack([M, slack_col[:, None]]), c)
    if x is None:  # unreachable: u = 0 meets the limits and a large slack every peer row
        return np.zeros(3), np.zeros(n_peer), False
    return u_want + x[0:3], w[:n_peer], False


def _ldp(G: FloatArray, h: FloatArray) -> tuple[FloatArray | None, FloatArray]:
    """min |x| s.t. G x >= h by Lawson and Hanson's NNLS route; (None, w) when infeasible."""
    n = G.shape[1]
    E = np.vstack([G.T, h[None, :]])
    f = np.zeros(n + 1)
    f[n] = 1.0
    w, _ = nnls(E, f)
    r = E @ w - f
    if abs(r[n]) < 1e-12:
        return None, w
    return -r[0:n] / r[n], w
