"""The peer link's one small interface, and the code every implementation shares: sign, check, decode, clock.

    link.send(kind, payload, now_ns) -> wire bytes (None: refused, counted)
    link.poll(now_ns) -> [PeerMessage, ...]   what arrived since, authenticated, decoded, on this clock
    link.take_sent() -> [SentMessage, ...]    what went out since (for the flight log), timesync included
    link.stats                                bytes and messages both ways, drops per DropReason
    link.close()

Key expressions are `swarm/<swarm_name>/<vehicle_id>/<kind>` (kinds: edge.swarm.kinds). Implementations
only move bytes: `ZenohPeerLink` (edge.swarm.zenoh_link) over a zenoh session, `LockstepPeerLink`
(edge.swarm.lockstep) over an in-process bus on simulated time. Both run this module's code on the same
bytes, so the lockstep bench exercises the real schema, signatures and clock estimate.

`poll` also sends this link's `timesync` message when one is due (every `timesync_period_s`), so a
driver only has to poll regularly (the daemon does at every tick). A received `state` message is handed
over as the core's `PeerState`; `uav` as `UavSightings` with its times on this clock; `timesync` as it is;
`claims` (the allocation auction's `ClaimSet`) as it is; `targets` as `TargetReports` whose observations
carry the sender as observer and their capture times on this clock. `core_input` turns an accepted
message into what the core takes (`PeerState`, `PeerTargets`, `PeerClaims`), `outgoing` the core's
`TickOutput.peer_sends` into what `send` takes; the daemon and the lockstep bench both use them.
Nothing here raises on what arrives: each message is accepted or dropped and counted.
"""

from __future__ import annotations

import abc
import dataclasses
import logging
import re
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Final

from edge.core.allocation.auction import ClaimSet
from edge.core.types import PeerClaims, PeerState, PeerTargets
from edge.mapping.diffs import MapDiff
from edge.swarm.auth import DropReason, SwarmAuth
from edge.swarm.clock import ClockSync
from edge.swarm.kinds import CLAIMS, KINDS, MAPDIFF, STATE, TARGETS, TIMESYNC, UAV
from edge.swarm.messages import (
    MAX_MESSAGE_BYTES,
    BadValueError,
    MalformedMessageError,
    OwnState,
    Payload,
    TargetReports,
    TimeSync,
    UavSightings,
    decode,
    encode,
)

log = logging.getLogger(__name__)

NS: Final = 1_000_000_000
KEY_PREFIX: Final = "swarm"
SWARM_NAME_RE: Final = re.compile(r"[A-Za-z0-9_-]{1,64}")
MAX_VEHICLE_ID: Final = 65535
_SENT_KEPT: Final = 4096


def key_expr(swarm_name: str, vehicle_id: int, kind: str) -> str:
    return f"{KEY_PREFIX}/{swarm_name}/{vehicle_id}/{kind}"


def subscription(swarm_name: str) -> str:
    """The key expression that matches every message of one swarm."""
    return f"{KEY_PREFIX}/{swarm_name}/*/*"


def parse_key(key: str, swarm_name: str) -> tuple[int, str] | None:
    """(sender id, kind) of a key expression of this swarm; None when it is not one."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != KEY_PREFIX or parts[1] != swarm_name:
        return None
    sid = parts[2]
    if not (sid.isascii() and sid.isdigit()) or len(sid) > 5 or (len(sid) > 1 and sid[0] == "0"):
        return None
    vid = int(sid)
    return (vid, parts[3]) if vid <= MAX_VEHICLE_ID else None


@dataclass(frozen=True, slots=True)
class PeerMessage:
    """One authenticated message from a peer, decoded, its time stamp put on this daemon's clock."""

    kind: str
    sender_id: int
    seq: int
    sent_t_ns: int  # the sender's stamp (its clock)
    t_ns: int  # that instant on this daemon's clock
    received_t_ns: int  # when it arrived (this daemon's clock)
    payload: PeerState | UavSightings | TimeSync | ClaimSet | TargetReports | MapDiff
    wire: bytes  # exactly what arrived


@dataclass(frozen=True, slots=True)
class SentMessage:
    kind: str
    t_ns: int
    wire: bytes


@dataclass(slots=True)
class LinkStats:
    """Counters since the link opened. `bytes_received` counts every message that arrived, dropped or not."""

    messages_sent: int = 0
    bytes_sent: int = 0
    send_refused: int = 0  # a payload that must not go out (NaN...), or the middleware refused it
    messages_received: int = 0  # accepted
    bytes_received: int = 0
    drops: dict[str, int] = field(default_factory=lambda: {r.value: 0 for r in DropReason})

    @property
    def dropped(self) -> int:
        return sum(self.drops.values())


class PeerLink(abc.ABC):
    """What a driver uses; subclasses move bytes (`_put`, `_take`) and nothing else."""

    def __init__(
        self,
        *,
        swarm_name: str,
        vehicle_id: int,
        roster: Iterable[int],
        key: bytes,
        wall_clock_ns: Callable[[], int],
        timesync_period_s: float = 1.0,
        max_clock_skew_s: float = 60.0,
    ) -> None:
        if not SWARM_NAME_RE.fullmatch(swarm_name):
            raise ValueError(f"swarm name {swarm_name!r}: 1-64 letters, digits, '_' or '-'")
        if not timesync_period_s > 0:
            raise ValueError(f"timesync_period_s must be > 0, got {timesync_period_s!r}")
        self.swarm_name = swarm_name
        self.vehicle_id = vehicle_id
        self.auth = SwarmAuth(key, vehicle_id, roster, max_clock_skew_s=max_clock_skew_s)
        self.roster = self.auth.roster
        self.clocks = ClockSync(vehicle_id)
        self.stats = LinkStats()
        self.wall_clock_ns = wall_clock_ns
        self._timesync_ns = round(timesync_period_s * NS)
        self._next_timesync: int | None = None
        self._sent: deque[SentMessage] = deque(maxlen=_SENT_KEPT)
        self._refusals_logged = 0

    # ------------------------------------------------------------------ the interface
    def send(self, kind: str, payload: Payload, now_ns: int) -> bytes | None:
        """Sign and publish one message stamped `now_ns`; the wire bytes, or None when it was refused."""
        if kind not in KINDS:
            raise KeyError(f"unknown message kind {kind!r}; known: {', '.join(KINDS)}")
        self._at(now_ns)
        seq = self.auth.next_seq(self.wall_clock_ns())
        try:
            wire = self.auth.sign(encode(kind, seq, now_ns, self.vehicle_id, payload))
        except (BadValueError, OverflowError, ValueError) as exc:
            self._refused(kind, f"not sent: {exc}")
            return None
        try:
            self._put(key_expr(self.swarm_name, self.vehicle_id, kind), wire, now_ns)
        except Exception as exc:
            self._refused(kind, f"the middleware refused it: {type(exc).__name__}: {exc}")
            return None
        self.stats.messages_sent += 1
        self.stats.bytes_sent += len(wire)
        self._sent.append(SentMessage(kind, now_ns, wire))
        return wire

    def poll(self, now_ns: int) -> list[PeerMessage]:
        """What arrived since the last poll, in arrival order; sends the timesync message when due."""
        self._at(now_ns)
        due = self._next_timesync
        # A clock that jumped back re-arms the schedule from now rather than waiting it out.
        if due is None or now_ns >= due or due - now_ns > self._timesync_ns:
            self.send(TIMESYNC, TimeSync(self.clocks.entries()), now_ns)
            self._next_timesync = now_ns + self._timesync_ns
        out = []
        for key, data, arrival_ns in self._take(now_ns):
            msg = self._receive(key, data, arrival_ns)
            if isinstance(msg, DropReason):
                self.stats.drops[msg.value] += 1
            else:
                out.append(msg)
        return out

    def take_sent(self) -> list[SentMessage]:
        """What this link sent since the last call (the newest few thousand)."""
        out = list(self._sent)
        self._sent.clear()
        return out

    @abc.abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> PeerLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ what implementations provide
    def _at(self, now_ns: int) -> None:  # noqa: B027 - a hook most links need not override
        """Called first by `send` and `poll` with the caller's time (the lockstep twin's clock follows it)."""

    @abc.abstractmethod
    def _put(self, key: str, data: bytes, now_ns: int) -> None:
        """Publish `data` on `key` (may raise; the caller counts)."""

    @abc.abstractmethod
    def _take(self, now_ns: int) -> list[tuple[str, bytes, int]]:
        """(key, bytes, arrival time on this clock) of what arrived, oldest first."""

    # ------------------------------------------------------------------ the shared receive path
    def _refused(self, kind: str, why: str) -> None:
        self.stats.send_refused += 1
        self._refusals_logged += 1
        if self._refusals_logged <= 3:
            log.warning("peer link: %s message %s (refusals are counted: link.stats.send_refused)", kind, why)

    def _receive(self, key: str, data: bytes, arrival_ns: int) -> PeerMessage | DropReason:
        self.stats.bytes_received += len(data)
        parsed = parse_key(key, self.swarm_name)
        if parsed is None or len(data) > MAX_MESSAGE_BYTES:
            return DropReason.MALFORMED
        sender, kind = parsed
        if kind not in KINDS:
            return DropReason.UNKNOWN_KIND
        header = self.auth.check(sender, kind, data, self.wall_clock_ns())
        if isinstance(header, DropReason):
            return header
        try:
            payload = decode(kind, data)
            if isinstance(payload, UavSightings) and payload.frame_t_ns > header.stamp_ns:
                raise BadValueError(f"uav: frame captured at {payload.frame_t_ns}, after it was sent")
            if isinstance(payload, TargetReports) and any(
                o.t_ns > header.stamp_ns for o in payload.observations
            ):
                raise BadValueError("targets: an observation captured after it was sent")
        except BadValueError:
            return DropReason.BAD_VALUE
        except MalformedMessageError:
            return DropReason.MALFORMED
        self.auth.accept(header)
        self.clocks.on_message(sender, header.stamp_ns, arrival_ns)
        t_ns = self.clocks.to_local(sender, header.stamp_ns, arrival_ns)
        handed: PeerState | UavSightings | TimeSync | ClaimSet | TargetReports | MapDiff
        if isinstance(payload, OwnState):
            handed = PeerState(
                t_ns=t_ns,
                received_t_ns=arrival_ns,
                sent_t_ns=header.stamp_ns,
                vehicle_id=sender,
                pos_ned_m=payload.pos_ned_m,
                vel_ned_mps=payload.vel_ned_mps,
                pos_cov_m2=payload.pos_cov_m2,
                vel_cov_m2s2=payload.vel_cov_m2s2,
                yaw_rad=payload.yaw_rad,
                phase=payload.phase,
                healthy=payload.healthy,
            )
        elif isinstance(payload, UavSightings):
            frame = self.clocks.to_local(sender, payload.frame_t_ns, arrival_ns)
            handed = UavSightings(
                frame,
                payload.euler_rad,
                tuple(dataclasses.replace(o, t_ns=frame) for o in payload.observations),
            )
        elif isinstance(payload, TargetReports):
            handed = TargetReports(
                tuple(
                    dataclasses.replace(o, t_ns=self.clocks.to_local(sender, o.t_ns, arrival_ns))
                    for o in payload.observations
                )
            )
        elif isinstance(payload, ClaimSet | MapDiff):
            handed = payload
        else:
            self.clocks.on_timesync(sender, payload.entries, header.stamp_ns, arrival_ns)
            handed = payload
        self.stats.messages_received += 1
        return PeerMessage(kind, sender, header.seq, header.stamp_ns, t_ns, arrival_ns, handed, data)


def core_input(m: PeerMessage) -> PeerState | PeerTargets | PeerClaims | None:
    """What the core's `handle` takes of an accepted message, as both drivers (the daemon over zenoh, the
    lockstep bench over its twin) hand it over: a peer's state, its target observations, its claims;
    None for the kinds the core does not take (timesync, uav, mapdiff)."""
    p = m.payload
    if isinstance(p, PeerState):
        return p
    if isinstance(p, TargetReports):
        return PeerTargets(m.received_t_ns, m.sender_id, p.observations)
    if isinstance(p, ClaimSet):
        return PeerClaims(m.received_t_ns, m.sender_id, p)
    return None


def outgoing(x: PeerTargets | PeerClaims) -> tuple[str, TargetReports | ClaimSet]:
    """The (kind, payload) to send for one of the core's `TickOutput.peer_sends`."""
    if isinstance(x, PeerTargets):
        return TARGETS, TargetReports(x.observations)
    return CLAIMS, x.claims


__all__ = [
    "CLAIMS",
    "MAPDIFF",
    "STATE",
    "TARGETS",
    "TIMESYNC",
    "UAV",
    "LinkStats",
    "PeerLink",
    "PeerMessage",
    "SentMessage",
    "core_input",
    "key_expr",
    "outgoing",
    "parse_key",
    "subscription",
]
