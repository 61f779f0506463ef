"""The swarm's joint state: the one conversion of own state, peer tracks and targets into the array a
collaborative policy reads, for training and the daemon (the multi-vehicle twin of `observation.py`).

Frame. Everything about others is relative to this vehicle and turned into its heading frame: forward
along the heading w (a NED yaw, clockwise from north), right, down. A policy then sees the same array
whichever way the swarm faces. Peers are the k nearest by estimated distance, nearest first.

One step (float32, STEP_DIM = 1 + OWN_DIM + k_peers * PEER_DIM + k_targets * TARGET_DIM; with the
default k_peers = 3, k_targets = 3: 57), every element in [-1, 1]:

    index              name            unit    normalisation
    [0]                step_valid      -       1 for a step that was filled, 0 for history not yet seen
    own block, OWN_DIM = 8, at [1:9]:
    [1], [2]           own n, e        m       n / pos_scale_m, e / pos_scale_m, clipped to [-1, 1]
    [3]                own height      m       height / height_scale_m, clipped to [-1, 1]
    [4], [5], [6]      own vel f, r, d m/s     v / max_speed_mps (heading frame), clipped
    [7], [8]           cos w, sin w    -       the heading (NED yaw)
    peer slot i = 0..k_peers-1, PEER_DIM = 10, at [9 + 10 i : 19 + 10 i]:
    +0                 mask            -       1 when the slot holds a peer, else the slot is all 0
    +1, +2, +3         rel pos f, r, d m       (p_peer - p_own) / peer_reach_m, clipped
    +4, +5, +6         rel vel f, r, d m/s     (v_peer - v_own) / (2 max_speed_mps), clipped
    +7                 range           m       r / (r + peer_scale_m), r = |p_peer - p_own|
    +8                 uncertainty     m       s / (s + sigma_scale_m), s = sqrt(trace of the track's P)
    +9                 age             s       min(age / max_age_s, 1), since the track's last input
    target slot j = 0..k_targets-1, TARGET_DIM = 6, after the peers:
    +0                 mask            -       1 when the slot holds a target (none yet: next issue)
    +1, +2, +3         rel pos f, r, d m       (p_target - p_own) / target_reach_m, clipped
    +4                 range           m       r / (r + target_scale_m)
    +5                 uncertainty     m       s / (s + sigma_scale_m)

The joint state is the last `history` steps, oldest first: an array [history, STEP_DIM] (`flat` gives
the [history * STEP_DIM] vector an MLP takes). Before `history` steps have been pushed, the older rows
are zeros (step_valid 0). The masks are part of the array: a policy (or an attention layer) reads them
there; `masks` returns them as booleans [history, k_peers + k_targets] too.

`step_features` is the batch conversion (no validation: the training environment calls it every step on
values it made); the daemon goes through `joint_step`, which validates first and raises ObservationError
(the caller holds position) on NaN or infinite own values; a track with a non-finite value is left out.

Target order (TARGET_ORDERS; a swarm policy file names the one it was trained with in its info's
`target_order`). 'assigned' (the training default): slot 0 holds the one target the least-total-distance
assignment (`assign_targets`, Hungarian on horizontal distance) of this vehicle and its flying peers,
as this vehicle believes them (its own position and its peer tracks), to the open targets gives this
vehicle; the other slots are masked. When the assignment leaves it none (more flying vehicles than open
targets) slot 0 holds its nearest open target. 'nearest': every open target, nearest first (horizontal
distance). 'given': the caller's order. `joint_step` takes the open targets in any order, the peers that
are parked (in the world, seen in the peer slots, but no longer flying to a target, so not assigned) and,
optionally, the target the daemon's own allocation gives it (`assigned`), which then fills slot 0 in place
of the Hungarian one. The training environment (hil.learn.swarm.env) solves the same `assign_targets` on
the same beliefs, so the daemon's slot 0 is training's.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Collection, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any, Final

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

from edge.core.estimation.peers import PeerTrack
from edge.core.types import Vec3
from edge.policy.errors import ObservationError

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

OWN_DIM: Final = 8
PEER_DIM: Final = 10
TARGET_DIM: Final = 6
OWN_AT: Final = 1
TARGET_ORDERS: Final = ("assigned", "nearest")
"""How a swarm policy's target slots are filled (module docstring); joint_step also takes 'given'."""


@dataclass(frozen=True, slots=True)
class JointStateSpec:
    """The sizes and scales of the joint state, carried by a policy file so a daemon builds the same array."""

    k_peers: int = 3
    """Peer slots: the k nearest peers (fewer present: the rest masked)."""
    k_targets: int = 3
    """Target slots (filled by the target issue; masked until then)."""
    history: int = 4
    """Steps kept, oldest first."""
    pos_scale_m: float = 50.0
    """Own position scale (the arena's half size)."""
    height_scale_m: float = 10.0
    max_speed_mps: float = 3.0
    peer_reach_m: float = 20.0
    """Relative positions are divided by this and clipped: a peer beyond it reads at the edge."""
    peer_scale_m: float = 10.0
    """Peer range squashing r / (r + peer_scale_m)."""
    sigma_scale_m: float = 1.0
    max_age_s: float = 5.0
    target_reach_m: float = 50.0
    target_scale_m: float = 20.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("k_peers", "k_targets", "history"):
                low = 1 if f.name == "history" else 0
                if isinstance(value, bool) or not isinstance(value, int) or value < low:
                    raise ObservationError(
                        f"JointStateSpec.{f.name} = {value!r}: expected an integer >= {low}"
                    )
            elif not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ObservationError(f"JointStateSpec.{f.name} = {value!r}: expected a positive number")

    @property
    def step_dim(self) -> int:
        return 1 + OWN_DIM + self.k_peers * PEER_DIM + self.k_targets * TARGET_DIM

    @property
    def peers_at(self) -> int:
        return OWN_AT + OWN_DIM

    @property
    def targets_at(self) -> int:
        return self.peers_at + self.k_peers * PEER_DIM

    def to_dict(self) -> dict[str, float | int]:
        return dict(asdict(self))

    @classmethod
    def from_dict(cls, data: Any, where: str) -> JointStateSpec:
        """The spec stored in a policy file; a missing or extra key is named with the file."""
        if not isinstance(data, dict):
            raise ObservationError(f"{where}: joint state spec is {type(data).__name__}, expected a mapping")
        names = {f.name for f in fields(cls)}
        missing, extra = sorted(names - data.keys()), sorted(data.keys() - names)
        if missing or extra:
            raise ObservationError(f"{where}: joint state spec keys missing {missing}, unexpected {extra}")
        return cls(**{k: data[k] for k in names})


@dataclass(frozen=True, slots=True)
class OwnState:
    """This vehicle at one step: shared-frame NED position and velocity, height above home, heading."""

    pos_ned_m: Vec3
    vel_ned_mps: Vec3
    height_m: float
    yaw_rad: float


@dataclass(frozen=True, slots=True)
class TargetSlot:
    """A target as the target issue will hand it: position in the shared NED frame and its uncertainty."""

    pos_ned_m: Vec3
    sigma_m: float


def _heading_frame(vec_ned: F64, yaw: F64) -> F64:
    """[N, ..., 3] NED vectors in the heading frame (forward, right, down) of yaw [N]."""
    c, s = np.cos(yaw), np.sin(yaw)
    while c.ndim < vec_ned.ndim - 1:
        c, s = c[..., None], s[..., None]
    n, e, d = vec_ned[..., 0], vec_ned[..., 1], vec_ned[..., 2]
    return np.stack([c * n + s * e, -s * n + c * e, d], axis=-1)


def step_features(
    own_pos_ned_m: F64,
    own_vel_ned_mps: F64,
    own_height_m: F64,
    own_yaw_rad: F64,
    peer_pos_ned_m: F64,
    peer_vel_ned_mps: F64,
    peer_sigma_m: F64,
    peer_age_s: F64,
    peer_present: npt.NDArray[np.bool_],
    *,
    spec: JointStateSpec,
    target_pos_ned_m: F64 | None = None,
    target_sigma_m: F64 | None = None,
    target_present: npt.NDArray[np.bool_] | None = None,
) -> F32:
    """One step's arrays [N, STEP_DIM] for N vehicles with P candidate peers (and T targets) each.

    Shapes: own [N, 3] / [N]; peers [N, P, 3] / [N, P]; targets [N, T, 3] / [N, T]. The k nearest present
    peers fill the slots, nearest first; targets fill theirs in the order given. No validation.
    """
    n = own_pos_ned_m.shape[0]
    out = np.zeros((n, spec.step_dim), dtype=np.float32)
    out[:, 0] = 1.0
    o = OWN_AT
    out[:, o] = np.clip(own_pos_ned_m[:, 0] / spec.pos_scale_m, -1.0, 1.0)
    out[:, o + 1] = np.clip(own_pos_ned_m[:, 1] / spec.pos_scale_m, -1.0, 1.0)
    out[:, o + 2] = np.clip(own_height_m / spec.height_scale_m, -1.0, 1.0)
    out[:, o + 3 : o + 6] = np.clip(
        _heading_frame(own_vel_ned_mps, own_yaw_rad) / spec.max_speed_mps, -1.0, 1.0
    )
    out[:, o + 6] = np.cos(own_yaw_rad)
    out[:, o + 7] = np.sin(own_yaw_rad)
    k = spec.k_peers
    if k and peer_pos_ned_m.shape[1]:
        rel = peer_pos_ned_m - own_pos_ned_m[:, None, :]
        dist = np.linalg.norm(rel, axis=-1)
        order = np.argsort(np.where(peer_present, dist, np.inf), axis=1, kind="stable")[:, :k]
        rows = np.arange(n)[:, None]
        present = peer_present[rows, order]
        rel_h = _heading_frame(rel[rows, order], own_yaw_rad)
        vel_h = _heading_frame(peer_vel_ned_mps[rows, order] - own_vel_ned_mps[:, None, :], own_yaw_rad)
        r = dist[rows, order]
        sig = peer_sigma_m[rows, order]
        block = np.zeros((n, order.shape[1], PEER_DIM))
        block[..., 0] = 1.0
        block[..., 1:4] = np.clip(rel_h / spec.peer_reach_m, -1.0, 1.0)
        block[..., 4:7] = np.clip(vel_h / (2.0 * spec.max_speed_mps), -1.0, 1.0)
        block[..., 7] = r / (r + spec.peer_scale_m)
        block[..., 8] = sig / (sig + spec.sigma_scale_m)
        block[..., 9] = np.clip(peer_age_s[rows, order] / spec.max_age_s, 0.0, 1.0)
        block[~present] = 0.0
        at = spec.peers_at
        out[:, at : at + order.shape[1] * PEER_DIM] = block.reshape(n, -1)
    if (
        spec.k_targets
        and target_pos_ned_m is not None
        and target_present is not None
        and target_sigma_m is not None
    ):
        m = min(spec.k_targets, target_pos_ned_m.shape[1])
        rel = target_pos_ned_m[:, :m] - own_pos_ned_m[:, None, :]
        r = np.linalg.norm(rel, axis=-1)
        sig = target_sigma_m[:, :m]
        block = np.zeros((n, m, TARGET_DIM))
        block[..., 0] = 1.0
        block[..., 1:4] = np.clip(_heading_frame(rel, own_yaw_rad) / spec.target_reach_m, -1.0, 1.0)
        block[..., 4] = r / (r + spec.target_scale_m)
        block[..., 5] = sig / (sig + spec.sigma_scale_m)
        block[~target_present[:, :m]] = 0.0
        at = spec.targets_at
        out[:, at : at + m * TARGET_DIM] = block.reshape(n, -1)
    return out


def assign_targets(
    pos: F64, flying: npt.NDArray[np.bool_], targets: F64, open_: npt.NDArray[np.bool_]
) -> I64:
    """Per vehicle the index of the open target the least-total-distance assignment of the flying vehicles
    to the open targets gives it (scipy's linear_sum_assignment on the distances), -1 for a vehicle not
    flying or left without one. pos [N, 2], flying [N], targets [T, 2], open_ [T] -> [N]."""
    out = np.full(pos.shape[0], -1, dtype=np.int64)
    uavs, free = np.flatnonzero(flying), np.flatnonzero(open_)
    if len(uavs) and len(free):
        cost = np.linalg.norm(pos[uavs][:, None, :] - targets[free][None, :, :], axis=-1)
        rows, cols = linear_sum_assignment(cost)
        out[uavs[rows]] = free[cols]
    return out


def order_targets(
    own_ne_m: tuple[float, float],
    flying_peers_ne_m: Sequence[tuple[float, float]],
    targets: Sequence[TargetSlot],
    order: str,
    assigned: int | None = None,
) -> list[TargetSlot]:
    """The open `targets` in the slot order `order` (module docstring): for 'assigned' the one target
    this vehicle is assigned (targets[assigned] when the caller's allocation gives it, else the Hungarian
    assignment of this vehicle, row 0, and its flying peers), for 'nearest' all nearest first, for
    'given' as they came. Horizontal (north, east) distances, as the training environment measures them."""
    if order not in (*TARGET_ORDERS, "given"):
        raise ObservationError(f"target order {order!r}: expected one of {[*TARGET_ORDERS, 'given']}")
    if assigned is not None and not 0 <= assigned < len(targets):
        raise ObservationError(
            f"assigned target {assigned!r}: expected an index into the {len(targets)} targets"
        )
    if order == "given" or not targets:
        return list(targets)
    own = np.asarray(own_ne_m, dtype=np.float64)
    tne = np.array([t.pos_ned_m[:2] for t in targets], dtype=np.float64).reshape(-1, 2)
    nearest = np.argsort(np.hypot(*(tne - own).T), kind="stable")
    if order == "nearest":
        return [targets[int(i)] for i in nearest]
    if assigned is None:
        pos = np.vstack([own[None, :], np.asarray(flying_peers_ne_m, dtype=np.float64).reshape(-1, 2)])
        mine = int(assign_targets(pos, np.ones(len(pos), bool), tne, np.ones(len(tne), bool))[0])
        assigned = mine if mine >= 0 else int(nearest[0])
    return [targets[assigned]]


def _finite(name: str, values: Sequence[float], where: str) -> None:
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise ObservationError(f"{where}: {name}[{i}] = {v!r}: expected a finite number")


def joint_step(
    own: OwnState,
    peers: Sequence[PeerTrack],
    spec: JointStateSpec,
    targets: Sequence[TargetSlot] = (),
    where: str = "joint state",
    *,
    target_order: str = "assigned",
    parked_peer_ids: Collection[int] = (),
    assigned: int | None = None,
) -> F32:
    """One validated step [STEP_DIM] from the own state, the peer tracks and the open targets (the
    daemon's conversion), the target slots in `target_order` (module docstring: 'assigned', training's
    default, 'nearest' or 'given'); `parked_peer_ids` are peers seen but not flying (left out of the
    assignment), `assigned` an index into `targets` from the daemon's own allocation (None: the
    Hungarian assignment on these beliefs)."""
    _finite("own.pos_ned_m", own.pos_ned_m, where)
    _finite("own.vel_ned_mps", own.vel_ned_mps, where)
    _finite("own.height_m", (own.height_m,), where)
    _finite("own.yaw_rad", (own.yaw_rad,), where)
    good = [
        t
        for t in peers
        if all(math.isfinite(v) for v in (*t.pos_ned_m, *t.vel_ned_mps, t.pos_sigma_m, t.age_s))
    ]
    if assigned is not None and not 0 <= assigned < len(targets):
        raise ObservationError(
            f"{where}: assigned target {assigned!r}: expected an index into the {len(targets)} targets"
        )
    finite_t = [all(math.isfinite(v) for v in (*t.pos_ned_m, t.sigma_m)) for t in targets]
    if assigned is not None and not finite_t[assigned]:
        raise ObservationError(f"{where}: assigned target {assigned} {targets[assigned]!r} is not finite")
    goods_t = [t for t, ok in zip(targets, finite_t, strict=True) if ok]
    mine = None if assigned is None else sum(finite_t[:assigned])
    flying = [(t.pos_ned_m[0], t.pos_ned_m[1]) for t in good if t.peer_id not in parked_peer_ids]
    try:
        goods_t = order_targets((own.pos_ned_m[0], own.pos_ned_m[1]), flying, goods_t, target_order, mine)
    except ObservationError as exc:
        raise ObservationError(f"{where}: {exc}") from None
    p = max(len(good), 1)
    q = max(len(goods_t), 1)
    peer_pos = np.zeros((1, p, 3))
    peer_vel = np.zeros((1, p, 3))
    sigma = np.zeros((1, p))
    age = np.zeros((1, p))
    present = np.zeros((1, p), dtype=bool)
    for i, t in enumerate(good):
        peer_pos[0, i], peer_vel[0, i] = t.pos_ned_m, t.vel_ned_mps
        sigma[0, i], age[0, i], present[0, i] = t.pos_sigma_m, t.age_s, True
    tpos, tsig, tpres = np.zeros((1, q, 3)), np.zeros((1, q)), np.zeros((1, q), dtype=bool)
    for i, ts in enumerate(goods_t):
        tpos[0, i], tsig[0, i], tpres[0, i] = ts.pos_ned_m, ts.sigma_m, True
    arr = step_features(
        np.asarray([own.pos_ned_m], dtype=np.float64),
        np.asarray([own.vel_ned_mps], dtype=np.float64),
        np.asarray([own.height_m], dtype=np.float64),
        np.asarray([own.yaw_rad], dtype=np.float64),
        peer_pos,
        peer_vel,
        sigma,
        age,
        present,
        spec=spec,
        target_pos_ned_m=tpos,
        target_sigma_m=tsig,
        target_present=tpres,
    )
    return np.asarray(arr[0], dtype=np.float32)


class JointStateHistory:
    """The last `spec.history` steps, oldest first, zero rows (step_valid 0) before there were enough."""

    def __init__(self, spec: JointStateSpec) -> None:
        self.spec = spec
        self._steps: deque[F32] = deque(maxlen=spec.history)

    def reset(self) -> None:
        self._steps.clear()

    def push(self, step: F32) -> F32:
        """Add one step [STEP_DIM]; the joint state [history, STEP_DIM] after it."""
        if step.shape != (self.spec.step_dim,):
            raise ObservationError(
                f"joint state step of shape {step.shape}: expected ({self.spec.step_dim},)"
            )
        self._steps.append(np.asarray(step, dtype=np.float32))
        return self.array()

    def array(self) -> F32:
        out = np.zeros((self.spec.history, self.spec.step_dim), dtype=np.float32)
        if self._steps:
            out[self.spec.history - len(self._steps) :] = np.stack(list(self._steps))
        return out


def flat(state: F32) -> F32:
    """The joint state [history, STEP_DIM] as one vector [history * STEP_DIM] (row-major, oldest first)."""
    return np.asarray(state.reshape(-1), dtype=np.float32)


def masks(state: F32, spec: JointStateSpec) -> npt.NDArray[np.bool_]:
    """Which slots hold something, per step: [history, k_peers + k_targets] (peers first)."""
    peer = state[..., spec.peers_at : spec.targets_at : PEER_DIM] > 0.5
    target = state[..., spec.targets_at :: TARGET_DIM] > 0.5
    return np.concatenate([peer, target], axis=-1)


@dataclass(frozen=True, slots=True)
class PeerSlotView:
    """One filled peer slot read back in domain units (heading frame), for tests and classical code."""

    rel_pos_frd_m: Vec3
    rel_vel_frd_mps: Vec3
    range_m: float
    sigma_m: float
    age_s: float


def read_peer_slots(step: F32, spec: JointStateSpec) -> list[PeerSlotView]:
    """The inverse of the peer part of `step_features` for what it keeps (clipped values stay clipped)."""
    out = []
    for i in range(spec.k_peers):
        s = step[spec.peers_at + i * PEER_DIM : spec.peers_at + (i + 1) * PEER_DIM].astype(np.float64)
        if s[0] < 0.5:
            continue
        g = np.clip(s[7:9], 0.0, 1.0 - 1e-6)
        pos = s[1:4] * spec.peer_reach_m
        vel = s[4:7] * 2.0 * spec.max_speed_mps
        out.append(
            PeerSlotView(
                rel_pos_frd_m=(float(pos[0]), float(pos[1]), float(pos[2])),
                rel_vel_frd_mps=(float(vel[0]), float(vel[1]), float(vel[2])),
                range_m=float(spec.peer_scale_m * g[0] / (1.0 - g[0])),
                sigma_m=float(spec.sigma_scale_m * g[1] / (1.0 - g[1])),
                age_s=float(s[9]) * spec.max_age_s,
            )
        )
    return out
