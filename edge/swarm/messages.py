"""The wire schema between daemons: ROS 2 message types in CDR, one per kind, each signed by its sender.

Encoding. Every message is a ROS 2 message (`edge/service/msg/Peer*.msg`, package `edge_msgs`)
serialized as little-endian CDR (XCDR1, the encapsulation ROS 2 and rmw_zenoh put on the wire) with the
rosbags typestore the flight log already uses. Why CDR and ROS 2 types: the bytes are typed, versioned
data that a ROS 2 user's own tools (rosbags, rclpy, Foxglove) decode from the published definitions, and
the flight log stores the very bytes that travelled (`/edge/swarm/tx/*`, `/edge/swarm/rx/*`), so
Foxglove shows them without a translation layer. A kind is one message type; there is no inner payload
blob: every type starts with `PeerHeader header` and ends with `uint8[6] tag`.

    offset  bytes  field (after the 4-byte encapsulation 00 01 00 00)
    0       8      header.seq         uint64, per sender strictly increasing (see edge.swarm.auth)
    8       8      header.stamp_ns    int64, send time on the sender's clock
    16      2      header.sender_id   uint16
    18      1      header.version     uint8, WIRE_VERSION
    19      1      header.kind        uint8, edge.swarm.kinds code
    20      ...    the kind's fields
    -6      6      tag                HMAC-SHA256(swarm key, every byte before it)[:6]

The header sits at fixed offsets, so the receiver checks roster, tag and sequence with `struct` before
the CDR decoder sees a byte. Sizes: a state message is 96 bytes with a phase name of 8 characters
(`state_message_size`; 88 + the phase's length), 960 B/s at 10 Hz before the middleware's framing. That
is why its covariances travel as binary16 (float32 would make it 120 bytes): see PeerVehicleState.msg.
A time-sync message is 42 bytes + 18 a peer (+ alignment), uav detections 58 + 20 a sighting, claims
(the allocation auction, edge.core.allocation) 58 bytes + about 18 a target (206 with 8) + 8 a serviced
one + 16 a refuted one (+ alignment), target observations (geolocated detections,
edge.core.estimation.targets) 30 + 56 an observation (34 with none), map diffs (edge.mapping.diffs) 70
bytes + 7 a run (+ alignment), at most MAX_RUNS_PER_MESSAGE runs.

Refutations travel in the claims (`PeerClaims.msg`'s `refuted`, `PeerRefutation.msg`: uint64 track_id,
float64 age_s): the targets the sender refutes now, each with the age of the last frame that looked at it
without a fix, at most MAX_CLAIMS, sent every round while they hold (state, like the serviced set: a lost
or partitioned message is repaired by the next round, a revived track leaves the set). An age and not a
time, so the receiver dates the frame on its own clock (arrival less the age: late by the link's
latency) without the sender's clock. A NaN, infinite or negative age is a BadValueError both ways.

Decoding validates every field (finite numbers, non-negative variances, lengths, a phase of at most
PHASE_MAX_BYTES) and raises `MalformedMessageError` or `BadValueError`; the link counts and drops.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Final, cast

import numpy as np
from rosbags.typesys.store import Typestore

from edge.core.allocation.auction import Claim, ClaimSet, Refutation
from edge.core.types import (
    AltitudeEstimate,
    Cov3,
    GeoObservation,
    HorizontalEstimate,
    TargetObservation,
    Vec3,
)
from edge.mapping.diffs import MAX_RUNS_PER_MESSAGE, MapDiff
from edge.service.bagcodec import edge_typestore
from edge.swarm.kinds import CLAIMS, KIND_BY_CODE, KINDS, MAPDIFF, STATE, TARGETS, TIMESYNC, UAV

WIRE_VERSION: Final = 1
TAG_LEN: Final = 6
CDR_LE: Final = b"\x00\x01\x00\x00"
# Encapsulation + PeerHeader, at fixed offsets.
HEADER: Final = struct.Struct("<4sQqHBB")
MIN_MESSAGE_BYTES: Final = HEADER.size + TAG_LEN
# Far above any message here (a time sync for 255 peers is 4.6 kB); the zenoh link refuses larger.
MAX_MESSAGE_BYTES: Final = 16_384
PHASE_MAX_BYTES: Final = 32
MAX_SIGHTINGS: Final = 64
MAX_SYNC_PEERS: Final = 255
MAX_CLAIMS: Final = 256  # targets in one claims message (and serviced ones)
MAX_TARGET_OBSERVATIONS: Final = 64
F16_MAX: Final = 65504.0
UINT16_MAX: Final = 65535
_UPPER: Final = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


class MalformedMessageError(ValueError):
    """The bytes are not a message of the kind they claim to be."""


class BadValueError(ValueError):
    """The message decodes but a field is unusable (NaN, infinite, negative variance, too long)."""


# ----------------------------------------------------------------------------- what travels
@dataclass(frozen=True, slots=True)
class Header:
    seq: int
    stamp_ns: int
    sender_id: int
    kind: str


@dataclass(frozen=True, slots=True)
class OwnState:
    """What a vehicle broadcasts of itself (kind "state"), measured at the message's stamp."""

    pos_ned_m: Vec3
    vel_ned_mps: Vec3
    pos_cov_m2: Cov3
    vel_cov_m2s2: Cov3
    yaw_rad: float
    phase: str
    healthy: bool


@dataclass(frozen=True, slots=True)
class UavSightings:
    """A vehicle's detections of class `uav` in one frame (kind "uav").

    `frame_t_ns` and each observation's `t_ns` are the capture time: on the sender's clock when sent, on
    the receiver's clock in what the link hands over. Bearings are in the sender's body frame at
    `euler_rad` (roll, pitch, yaw).
    """

    frame_t_ns: int
    euler_rad: Vec3
    observations: tuple[TargetObservation, ...]


@dataclass(frozen=True, slots=True)
class SyncEntry:
    """The newest message heard from `peer_id`: its stamp (that peer's clock), when it arrived (ours)."""

    peer_id: int
    peer_stamp_ns: int
    received_t_ns: int


@dataclass(frozen=True, slots=True)
class TimeSync:
    """The clock exchange (kind "timesync"), sent by the link itself about once a second."""

    entries: tuple[SyncEntry, ...]


@dataclass(frozen=True, slots=True)
class TargetReports:
    """A vehicle's geolocated target detections (kind "targets"). On sending, each observation's
    `observer_id` must be the sender's; on receiving, the link sets it from the authenticated header and
    puts `t_ns` on this daemon's clock."""

    observations: tuple[GeoObservation, ...]


Payload = OwnState | UavSightings | TimeSync | ClaimSet | TargetReports | MapDiff
PAYLOAD_TYPES: Final[dict[str, type[Any]]] = {
    STATE: OwnState,
    UAV: UavSightings,
    TIMESYNC: TimeSync,
    CLAIMS: ClaimSet,
    TARGETS: TargetReports,
    MAPDIFF: MapDiff,
}


def own_state(
    alt: AltitudeEstimate, hor: HorizontalEstimate, yaw_rad: float, phase: str, ground_down_m: float
) -> OwnState:
    """A vehicle's broadcast from its core's estimates: the horizontal filter's (n, e, vn, ve) with their
    covariance, the altitude filter's height and climb (up positive) turned to down, `ground_down_m` the
    take-off ground's down coordinate in the shared frame (origin altitude minus ground altitude). The
    two filters are independent, so the horizontal-vertical covariances are zero. The phase is sent by
    its name alone ("safety_land (...)" as "safety_land")."""
    P = hor.covariance  # row-major 4x4 over (n, e, vn, ve)
    A = alt.covariance  # 3x3 over (height, climb, gps bias)
    pos_cov: Cov3 = ((P[0], P[1], 0.0), (P[4], P[5], 0.0), (0.0, 0.0, A[0][0]))
    vel_cov: Cov3 = ((P[10], P[11], 0.0), (P[14], P[15], 0.0), (0.0, 0.0, A[1][1]))
    return OwnState(
        pos_ned_m=(hor.pos_ne_m[0], hor.pos_ne_m[1], ground_down_m - alt.height_m),
        vel_ned_mps=(hor.vel_ne_mps[0], hor.vel_ne_mps[1], -alt.climb_mps),
        pos_cov_m2=pos_cov,
        vel_cov_m2s2=vel_cov,
        yaw_rad=yaw_rad,
        phase=phase.split(" (", 1)[0],
        healthy=alt.healthy and hor.healthy,
    )


# ----------------------------------------------------------------------------- helpers
@functools.cache
def _store() -> Typestore:
    return edge_typestore()


def _cls(msgtype: str) -> Callable[..., Any]:
    return cast("Callable[..., Any]", _store().types[msgtype])


def _finite(values: Sequence[float], what: str) -> None:
    for v in values:
        if not math.isfinite(v):
            raise BadValueError(f"{what}: {tuple(values)!r} is not finite")


def _f32(values: Sequence[float]) -> Any:
    return np.asarray(values, dtype=np.float32)


def _cov_to_f16(cov: Cov3, what: str) -> Any:
    m = np.asarray(cov, dtype=np.float64)
    if m.shape != (3, 3):
        raise BadValueError(f"{what}: expected 3x3, got shape {m.shape}")
    upper = np.array([m[i, j] for i, j in _UPPER])
    _finite(upper.tolist(), what)
    if min(upper[0], upper[3], upper[5]) < 0:
        raise BadValueError(f"{what}: negative variance {upper[[0, 3, 5]].tolist()}")
    return np.clip(upper, -F16_MAX, F16_MAX).astype(np.float16).view(np.uint16)


def _cov_from_f16(bits: Any, what: str) -> Cov3:
    upper = np.asarray(bits, dtype=np.uint16).view(np.float16).astype(np.float64).tolist()
    _finite(upper, what)
    if min(upper[0], upper[3], upper[5]) < 0:
        raise BadValueError(f"{what}: negative variance {[upper[0], upper[3], upper[5]]}")
    xx, xy, xz, yy, yz, zz = upper
    return ((xx, xy, xz), (xy, yy, yz), (xz, yz, zz))


def _vec3(a: Any) -> Vec3:
    return float(a[0]), float(a[1]), float(a[2])


def _phase(phase: str) -> str:
    """The phase name as sent: at most PHASE_MAX_BYTES of UTF-8, cut at a character boundary."""
    return phase.encode("utf-8")[:PHASE_MAX_BYTES].decode("utf-8", errors="ignore")


def state_message_size(phase: str) -> int:
    """Bytes of a state message with this phase name (CDR: 4-aligned string, then the bool and tag)."""
    return 88 + len(_phase(phase).encode("utf-8"))


# ----------------------------------------------------------------------------- encoding
def encode(kind: str, seq: int, stamp_ns: int, sender_id: int, payload: Payload) -> bytearray:
    """The CDR bytes of one message with an all-zero tag (edge.swarm.auth signs it in place).

    Raises BadValueError for a payload that must not go out (NaN, negative variance) and TypeError for a
    payload of another kind.
    """
    spec = KINDS.get(kind)
    if spec is None:
        raise KeyError(f"unknown message kind {kind!r}; known: {', '.join(KINDS)}")
    if not isinstance(payload, PAYLOAD_TYPES[kind]):
        raise TypeError(f"a {kind!r} message carries a {PAYLOAD_TYPES[kind].__name__}, got {payload!r}")
    header = _cls("edge_msgs/msg/PeerHeader")(seq, stamp_ns, sender_id, WIRE_VERSION, spec.code)
    tag = np.zeros(TAG_LEN, dtype=np.uint8)
    msg: Any
    if isinstance(payload, OwnState):
        _finite((*payload.pos_ned_m, *payload.vel_ned_mps, payload.yaw_rad), "state")
        msg = _cls(spec.msgtype)(
            header,
            _f32(payload.pos_ned_m),
            _f32(payload.vel_ned_mps),
            _cov_to_f16(payload.pos_cov_m2, "state.pos_cov_m2"),
            _cov_to_f16(payload.vel_cov_m2s2, "state.vel_cov_m2s2"),
            float(payload.yaw_rad),
            _phase(payload.phase),
            bool(payload.healthy),
            tag,
        )
    elif isinstance(payload, UavSightings):
        _finite(payload.euler_rad, "uav.euler_rad")
        if len(payload.observations) > MAX_SIGHTINGS:
            raise BadValueError(f"uav: {len(payload.observations)} sightings, at most {MAX_SIGHTINGS}")
        obs = _cls("edge_msgs/msg/PeerUavObservation")
        sightings = []
        for o in payload.observations:
            _finite((o.bearing_rad, o.elevation_rad, o.confidence), "uav.observation")
            rng = math.nan if o.range_m is None else o.range_m
            sigma = math.nan if o.range_sigma_m is None or o.range_m is None else o.range_sigma_m
            sightings.append(obs(o.bearing_rad, o.elevation_rad, rng, sigma, o.confidence))
        msg = _cls(spec.msgtype)(header, payload.frame_t_ns, _f32(payload.euler_rad), sightings, tag)
    elif isinstance(payload, ClaimSet):
        msg = _claims_msg(spec.msgtype, header, payload, tag)
    elif isinstance(payload, TargetReports):
        msg = _targets_msg(spec.msgtype, header, sender_id, payload, tag)
    elif isinstance(payload, MapDiff):
        msg = _mapdiff_msg(spec.msgtype, header, payload, tag)
    else:
        if len(payload.entries) > MAX_SYNC_PEERS:
            raise BadValueError(f"timesync: {len(payload.entries)} peers, at most {MAX_SYNC_PEERS}")
        e = payload.entries
        msg = _cls(spec.msgtype)(
            header,
            np.array([x.peer_id for x in e], dtype=np.uint16),
            np.array([x.peer_stamp_ns for x in e], dtype=np.int64),
            np.array([x.received_t_ns for x in e], dtype=np.int64),
            tag,
        )
    return bytearray(_store().serialize_cdr(msg, spec.msgtype))


def _claims_msg(msgtype: str, header: Any, p: ClaimSet, tag: Any) -> Any:
    if len(p.claims) > MAX_CLAIMS or len(p.serviced) > MAX_CLAIMS:
        raise BadValueError(
            f"claims: {len(p.claims)} targets, {len(p.serviced)} serviced, at most {MAX_CLAIMS}"
        )
    prices = [c.price_s for c in p.claims]
    _finite(prices, "claims.prices_s")
    if any(v < 0 for v in prices):
        raise BadValueError(f"claims.prices_s: negative price in {prices!r}")
    if len(p.refuted) > MAX_CLAIMS:
        raise BadValueError(f"claims: {len(p.refuted)} refuted targets, at most {MAX_CLAIMS}")
    ref = _cls("edge_msgs/msg/PeerRefutation")
    refuted = []
    for r in p.refuted:
        _check_refutation(r.track_id, r.age_s)
        refuted.append(ref(r.track_id, float(r.age_s)))
    return _cls(msgtype)(
        header,
        p.epoch,
        p.epoch_origin,
        np.array([c.target_id for c in p.claims], dtype=np.uint64),
        np.array(prices, dtype=np.float64),
        np.array([c.winner_id for c in p.claims], dtype=np.uint16),
        np.array(p.serviced, dtype=np.uint64),
        refuted,
        tag,
    )


def _check_refutation(track_id: int, age_s: float) -> None:
    if not (isinstance(track_id, int) and 0 <= track_id < 2**64):
        raise BadValueError(f"claims.refuted: track id {track_id!r} is not a uint64")
    if not (math.isfinite(age_s) and age_s >= 0):
        raise BadValueError(f"claims.refuted: track {track_id}'s age {age_s!r} s is not a finite number >= 0")


def _targets_msg(msgtype: str, header: Any, sender_id: int, p: TargetReports, tag: Any) -> Any:
    if len(p.observations) > MAX_TARGET_OBSERVATIONS:
        raise BadValueError(f"targets: {len(p.observations)} observations, at most {MAX_TARGET_OBSERVATIONS}")
    obs = _cls("edge_msgs/msg/PeerTargetObservation")
    out = []
    for o in p.observations:
        if o.observer_id != sender_id:
            raise BadValueError(f"targets: observation by {o.observer_id} sent as {sender_id}")
        _finite((*o.pos_ned_m, o.confidence), "targets.observation")
        if not 0.0 <= o.confidence <= 1.0:
            raise BadValueError(f"targets.observation: confidence {o.confidence}")
        cov = _cov_to_f16(o.cov_m2, "targets.observation.cov_m2")
        out.append(obs(o.t_ns, o.seq, o.track_id, _f32(o.pos_ned_m), cov, float(o.confidence)))
    return _cls(msgtype)(header, out, tag)


def _mapdiff_msg(msgtype: str, header: Any, p: MapDiff, tag: Any) -> Any:
    n = p.runs
    if n > MAX_RUNS_PER_MESSAGE:
        raise BadValueError(f"mapdiff: {n} runs, at most {MAX_RUNS_PER_MESSAGE} (split the diff)")
    if p.run_lengths.shape[0] != n or p.run_values.shape[0] != n:
        raise BadValueError(
            f"mapdiff: {n} starts, {p.run_lengths.shape[0]} lengths, {p.run_values.shape[0]} values"
        )
    _finite((p.resolution_m, *p.grid_lo_ned_m), "mapdiff.grid")
    if not all(0 < s <= UINT16_MAX for s in p.shape):
        raise BadValueError(f"mapdiff.shape: {p.shape}")
    return _cls(msgtype)(
        header,
        p.diff_seq,
        float(p.resolution_m),
        _f32(p.grid_lo_ned_m),
        np.asarray(p.shape, dtype=np.uint16),
        np.asarray(p.run_starts, dtype=np.uint32),
        np.asarray(p.run_lengths, dtype=np.uint16),
        np.asarray(p.run_values, dtype=np.int8),
        tag,
    )


# ----------------------------------------------------------------------------- decoding
def peek_header(data: bytes) -> Header | None:
    """The header at its fixed offsets; None when the bytes cannot be a message of this schema."""
    if len(data) < MIN_MESSAGE_BYTES:
        return None
    encapsulation, seq, stamp_ns, sender_id, version, code = HEADER.unpack_from(data)
    kind = KIND_BY_CODE.get(code)
    if encapsulation != CDR_LE or version != WIRE_VERSION or kind is None:
        return None
    return Header(seq, stamp_ns, sender_id, kind)


def decode(kind: str, data: bytes) -> Payload:
    """The payload of a message whose header and tag were already checked; see the module docstring."""
    spec = KINDS[kind]
    try:
        msg: Any = _store().deserialize_cdr(data, spec.msgtype)
    except Exception as exc:
        raise MalformedMessageError(f"not a {spec.msgtype}: {type(exc).__name__}: {exc}") from None
    # The tag is the last field: any byte between the fields and the tag would show here.
    if bytes(np.asarray(msg.tag, dtype=np.uint8)) != bytes(data[-TAG_LEN:]):
        raise MalformedMessageError(f"{len(data)} bytes, but a {spec.msgtype} does not end where they do")
    if kind == STATE:
        pos, vel = _vec3(msg.pos_ned_m), _vec3(msg.vel_ned_mps)
        yaw = float(msg.yaw_rad)
        _finite((*pos, *vel, yaw), "state")
        if len(msg.phase.encode("utf-8")) > PHASE_MAX_BYTES:
            raise BadValueError(f"state.phase: longer than {PHASE_MAX_BYTES} bytes")
        return OwnState(
            pos,
            vel,
            _cov_from_f16(msg.pos_cov_m2_f16, "state.pos_cov_m2"),
            _cov_from_f16(msg.vel_cov_m2s2_f16, "state.vel_cov_m2s2"),
            yaw,
            str(msg.phase),
            bool(msg.healthy),
        )
    if kind == UAV:
        euler = _vec3(msg.euler_rad)
        _finite(euler, "uav.euler_rad")
        frame_t_ns = int(msg.frame_t_ns)
        if len(msg.observations) > MAX_SIGHTINGS:
            raise BadValueError(f"uav: {len(msg.observations)} sightings, at most {MAX_SIGHTINGS}")
        out = []
        for o in msg.observations:
            b, el, c = float(o.bearing_rad), float(o.elevation_rad), float(o.confidence)
            _finite((b, el, c), "uav.observation")
            rng, sigma = float(o.range_m), float(o.range_sigma_m)
            if not 0.0 <= c <= 1.0 or math.isinf(rng) or (not math.isnan(rng) and rng < 0):
                raise BadValueError(f"uav.observation: confidence {c}, range {rng}")
            known = not math.isnan(rng)
            if known and not (math.isfinite(sigma) and sigma >= 0):
                raise BadValueError(f"uav.observation: range sigma {sigma}")
            out.append(
                TargetObservation(
                    frame_t_ns, "uav", c, b, el, rng if known else None, sigma if known else None
                )
            )
        return UavSightings(frame_t_ns, euler, tuple(out))
    if kind == CLAIMS:
        return _claims_payload(msg)
    if kind == TARGETS:
        return _targets_payload(msg, int(msg.header.sender_id))
    if kind == MAPDIFF:
        return _mapdiff_payload(msg)
    n = len(msg.peer_ids)
    if n != len(msg.peer_stamp_ns) or n != len(msg.received_t_ns) or n > MAX_SYNC_PEERS:
        raise BadValueError(
            f"timesync: {n} ids, {len(msg.peer_stamp_ns)} stamps, {len(msg.received_t_ns)} arrivals"
        )
    return TimeSync(
        tuple(
            SyncEntry(int(i), int(s), int(r))
            for i, s, r in zip(msg.peer_ids, msg.peer_stamp_ns, msg.received_t_ns, strict=True)
        )
    )


def _claims_payload(msg: Any) -> ClaimSet:
    n = len(msg.target_ids)
    if n != len(msg.prices_s) or n != len(msg.winners) or n > MAX_CLAIMS or len(msg.serviced) > MAX_CLAIMS:
        raise BadValueError(
            f"claims: {n} targets, {len(msg.prices_s)} prices, {len(msg.winners)} winners, "
            f"{len(msg.serviced)} serviced (parallel, at most {MAX_CLAIMS})"
        )
    prices = [float(v) for v in msg.prices_s]
    _finite(prices, "claims.prices_s")
    if any(v < 0 for v in prices):
        raise BadValueError(f"claims.prices_s: negative price in {prices!r}")
    claims = tuple(
        Claim(int(t), p, int(w)) for t, p, w in zip(msg.target_ids, prices, msg.winners, strict=True)
    )
    if len(msg.refuted) > MAX_CLAIMS:
        raise BadValueError(f"claims: {len(msg.refuted)} refuted targets, at most {MAX_CLAIMS}")
    refuted = []
    for r in msg.refuted:
        tid, age = int(r.track_id), float(r.age_s)
        _check_refutation(tid, age)
        refuted.append(Refutation(tid, age))
    serviced = tuple(int(t) for t in msg.serviced)
    return ClaimSet(int(msg.epoch), int(msg.epoch_origin), claims, serviced, tuple(refuted))


def _targets_payload(msg: Any, sender_id: int) -> TargetReports:
    if len(msg.observations) > MAX_TARGET_OBSERVATIONS:
        raise BadValueError(
            f"targets: {len(msg.observations)} observations, at most {MAX_TARGET_OBSERVATIONS}"
        )
    out = []
    for o in msg.observations:
        pos = _vec3(o.pos_ned_m)
        c = float(o.confidence)
        _finite((*pos, c), "targets.observation")
        if not 0.0 <= c <= 1.0:
            raise BadValueError(f"targets.observation: confidence {c}")
        cov = _cov_from_f16(o.cov_m2_f16, "targets.observation.cov_m2")
        out.append(GeoObservation(int(o.t_ns), sender_id, int(o.seq), pos, cov, c, int(o.track_id)))
    return TargetReports(tuple(out))


def _mapdiff_payload(msg: Any) -> MapDiff:
    """A diff's fields as sent; whether they fit the receiver's grid is `edge.mapping.diffs.check_diff`'s
    to say (the receiver drops and counts)."""
    n = len(msg.run_starts)
    if n != len(msg.run_lengths) or n != len(msg.run_values) or n > MAX_RUNS_PER_MESSAGE:
        raise BadValueError(
            f"mapdiff: {n} starts, {len(msg.run_lengths)} lengths, {len(msg.run_values)} values "
            f"(parallel, at most {MAX_RUNS_PER_MESSAGE})"
        )
    res = float(msg.resolution_m)
    lo = _vec3(msg.grid_lo_ned_m)
    _finite((res, *lo), "mapdiff.grid")
    shape = tuple(int(x) for x in msg.shape)
    return MapDiff(
        int(msg.diff_seq),
        res,
        lo,
        (shape[0], shape[1], shape[2]),
        np.asarray(msg.run_starts, dtype=np.uint32),
        np.asarray(msg.run_lengths, dtype=np.uint16),
        np.asarray(msg.run_values, dtype=np.int8),
    )
