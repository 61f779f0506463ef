"""The swarm's assigner for the target mission: the shared target map and the consensus auction behind the
mission's `TargetAssigner` interface, one per daemon.

    own frame      note_frame: each ground fix becomes a `GeoObservation` (observer = this vehicle, its own
                   sequence), fused into this daemon's `TargetMap` (edge.core.estimation.targets) and put in
                   the outbox with the track id it went to, for the peers; a track the camera looked at
                   (`sees`) on `max_misses` frames in a row with no fix of it (own or a peer's) in between
                   is refuted: out of the allocation until a fix of it comes again (a decoy the detector
                   took for a target on a few frames, a walker its track lost)
    peer messages  receive_observations / receive_claims / heard: a peer's observations into the same map,
                   its `ClaimSet` into the `AuctionVehicle` (edge.core.allocation.auction)
    refutations    shared: every round's claims carry the tracks this daemon refutes (`Refutation`: the
                   track id, the age of the last frame that looked at it without a fix; its own and those
                   it took from peers, so they spread over several hops), and a peer's are taken like its
                   own (`receive_refutations`): refuted here from that frame on (dated on this clock:
                   arrival less the age, so late by the link's latency), out of the allocation and the
                   resync, until a fix captured after it, own or a peer's, brings the track back on every
                   daemon (the fix travels as any observation). Not taken: a refutation whose frame is
                   older than a fix of the track this map has (`stale_refutation`: the track came back
                   since, and the peer, not told yet, repeats it; a replay on the wire is the link's to
                   drop, by sequence number); a NaN, infinite or negative age (`bad_refutation`); an id
                   this map does not hold (`unknown_track`: the peer's track not heard of yet, or not yet
                   merged here with this map's own track of the target; taken from the same peer's next
                   claims once the map holds it: an id this map merged is taken under its id now). Each
                   is counted once a sender and episode (when the sender first names the track, or for
                   another reason), not at every round it repeats it. Before, a refutation stayed local:
                   on the JSBSim decoy flight three vehicles flew to the decoy in turn
    peer positions note_peer: where each peer is (its track), for the peers' estimated cost rows
    assignment     every `round_s` (and at once when a peer holding a claim is due to be counted lost):
                   the map's confirmed unserviced targets to the auction, own costs and
                   the peers' estimated rows from `CostModel` (flight time around the known obstacles,
                   switching and crowding; the own row's by the target this vehicle flies to, the
                   peers' by their claims), one auction round, its `ClaimSet` to the outbox; the target
                   the auction gives this vehicle, where the map has it now
    serviced       the map and the auction mark it; the claims carry it to every peer (a grow-only set)
    resync         a peer heard again after `resync_after_s` unheard (a partition healed, its daemon came
                   back), or heard first while this map holds confirmed targets (a late joiner): at the next
                   round, and once more `resync_repeat_s` later, this daemon re-sends the observations it
                   made itself since resync_after_s before that peer went silent (all it kept, for a late
                   joiner) of every track it believes in (`believed`: confirmed, not refuted, serviced
                   ones too), each with the track's id now, in messages of at most
                   MAX_OBSERVATIONS_PER_MESSAGE; a track this vehicle is flying to, or looked at without
                   a fix since its last one, is held back until its own camera has serviced it or seen
                   it again (then sent) or refuted it (never sent). Observations are sent once each on
                   a live link, so a target one side saw only during a cut stayed unknown to the other
                   side's map until somebody saw it again. The receiver fuses an observation once
                   (`TargetMap`'s observation ids: one it had is a `duplicate`, hits and covariance
                   unchanged), and a re-sent fix older than the frame that refuted a track does not
                   bring it back. Kept: at most `resync_kept_per_track` own observations a track
                   (thinned to every other one when full, so they still span its history)
    refresh        every `refresh_s` (10 s), on a live link too: of every track believed now and not
                   serviced, `refresh_per_track` (3) own observations spread over those kept, in the same
                   messages as a resync (`refresh` counts them). A peer that has the track drops them as
                   duplicates; one that lacks it (a resync lost twice, a target seen only during a cut
                   and by nobody since) confirms it from one refresh: before, it stayed unknown there until
                   somebody saw it again. Bounded: 56 B x refresh_per_track a track, every refresh_s (5
                   believed unserviced targets: 870 B, 87 B/s a vehicle)

The outbox (`take_outbox`, the mission's `peer_outbox`) is what the driver sends on the peer link: the
core's `PeerTargets` (kind "targets") and `PeerClaims` (kind "claims"). What arrives comes in as the
same types (`peer_input`, the core's `edge.core.missions.base.PeerAware` hook); the peers' positions and
liveness from the core's peer tracks (`peer_tracks`). Bad input from peers is dropped and counted, never
raised: a sender outside the roster or this vehicle's own id, an observation whose observer is not its
sender (`drops`), and inside the map and the auction a NaN, an unknown observer or winner (`map.drops`,
`auction.stats.drops`; `all_drops` sums them by reason). Each fix goes out as the geolocation made it, a
3-D point and its 3x3 covariance (`GroundFix.ned`: along its ray when the target's height is not known,
on the plane of the mission's `target_height_m` when it is; the swarm's shared NED frame: down is minus
the height above the origin's ground), so every daemon's map triangulates the same rays.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from edge.core.allocation.auction import AuctionParams, AuctionVehicle, ClaimSet, Refutation
from edge.core.allocation.cost import CostModel
from edge.core.estimation.geolocation import GroundFix
from edge.core.estimation.targets import TargetMap, TargetMapParams, TargetTrack
from edge.core.missions.search import NE
from edge.core.missions.swarm_targets import Assignment, Sees
from edge.core.types import GeoObservation, PeerClaims, PeerTargets

if TYPE_CHECKING:
    from edge.core.estimation.peers import PeerTrack

NS = 1_000_000_000
#: Observations in one re-sent `PeerTargets`: edge.swarm.messages.MAX_TARGET_OBSERVATIONS, a message of
#: 30 + 56 x 64 = 3,614 bytes in CDR (the codec's limit is 16,384).
MAX_OBSERVATIONS_PER_MESSAGE = 64
#: Refuted tracks in one claims message: edge.swarm.messages.MAX_CLAIMS (16 bytes each).
MAX_REFUTED = 256
#: A track is moved on at its velocity for at most this long past its last update (s).
MAX_PREDICT_S = 5.0

Outgoing = PeerTargets | PeerClaims


@dataclass(frozen=True, slots=True)
class SwarmAssignerParams:
    round_s: float = 0.2
    """One auction round (and claims broadcast) this often."""
    settle_s: float = 0.6
    """The auction's target for this vehicle is handed to the mission once it has held this long (0: at
    once): after a restart an idle vehicle bids for a target a closer peer then outbids it for, a round
    or two later, and the mission flew back and forth. An orphan (a target whose holder was just counted
    lost) is handed over at once: every survivor re-allocates it on the same loss, and the settle made
    the re-allocation 2.14 s after a kill on the JSBSim bench (aim: 2 s)."""

    max_misses: int = 5
    """Frames in a row that looked at a track (`sees`) without a fix of it, own or a peer's, before it is
    refuted (out of the allocation until a fix of it comes again): the negative evidence the greedy
    baseline's map has too. Without it a decoy seen on four frames was confirmed, allocated and serviced
    (the kinematic swarm of tests.edge.core.swarm_mission_sim: a service 8.9 m from any target)."""

    resync_after_s: float = 1.0
    """A peer unheard for longer and then heard again (a partition healed) gets this daemon's own
    observations again (see the module docstring: resync). Ten state broadcasts (10 Hz): at 30 % loss ten
    in a row are lost about once in 17,000 s (the claims, every round_s, count as heard too); a needless
    resync costs bytes only (the receiver drops what it had as duplicates)."""
    resync_kept_per_track: int = 32
    """Own observations kept per track for a resync (at least the map's confirm_hits, 3, so a receiver
    that never had the target confirms it from them alone): 32 x 56 B = 1.8 kB a track at most."""
    resync_repeat_s: float = 1.0
    """The resync is sent again this long after the first (0: once): a lossy link may lose the first."""
    refresh_s: float = 10.0
    """The low-rate refresh (0: none): this often, `refresh_per_track` own observations of every track
    believed and not serviced, so a resync lost twice (or a target one side saw only during a cut, when
    nobody sees it again) is repaired within refresh_s; see the module docstring."""
    refresh_per_track: int = 3
    """Own observations a track in each refresh, spread over those kept (oldest and newest among them):
    the map's confirm_hits (3), so a receiver that never had the target confirms it from one refresh."""

    def __post_init__(self) -> None:
        if self.refresh_per_track < 1:
            raise ValueError(
                f"SwarmAssignerParams.refresh_per_track must be >= 1, got {self.refresh_per_track!r}"
            )
        if self.resync_kept_per_track < 1:
            raise ValueError(
                f"SwarmAssignerParams.resync_kept_per_track must be >= 1, got {self.resync_kept_per_track!r}"
            )
        for name in ("resync_after_s", "resync_repeat_s", "refresh_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"SwarmAssignerParams.{name} must be a finite number >= 0, got {v!r}")
        if self.max_misses < 1:
            raise ValueError(f"SwarmAssignerParams.max_misses must be >= 1, got {self.max_misses!r}")
        if not (math.isfinite(self.round_s) and self.round_s > 0):
            raise ValueError(f"SwarmAssignerParams.round_s must be a finite number > 0, got {self.round_s!r}")
        if not (math.isfinite(self.settle_s) and self.settle_s >= 0):
            raise ValueError(
                f"SwarmAssignerParams.settle_s must be a finite number >= 0, got {self.settle_s!r}"
            )


class SwarmAssigner:
    """The target map and auction of one daemon behind the mission's assigner interface."""

    def __init__(
        self,
        vehicle_id: int,
        roster: Iterable[int],
        costs: CostModel,
        params: SwarmAssignerParams | None = None,
        map_params: TargetMapParams | None = None,
        auction_params: AuctionParams | None = None,
    ) -> None:
        self.vehicle_id = vehicle_id
        self.roster = frozenset(roster) | {vehicle_id}
        self.params = params or SwarmAssignerParams()
        self.costs = costs
        self.map = TargetMap(map_params or TargetMapParams(), vehicle_id, self.roster)
        self.auction = AuctionVehicle(vehicle_id, self.roster, auction_params)
        self.peers_ne_m: dict[int, NE] = {}
        self.outbox: list[Outgoing] = []
        self.changes = 0
        """How often the target the auction gives this vehicle changed (the mission counts its own too)."""
        self.drops: dict[str, int] = {
            "own_id": 0,
            "unknown_sender": 0,
            "observer_mismatch": 0,
            "bad_refutation": 0,
            "unknown_track": 0,
            "stale_refutation": 0,
        }
        """Peer messages dropped here (the map and the auction count their own)."""
        self._seq = 0
        self._next_round_ns: int | None = None
        self._held: int | None = None
        self._candidate: int | None = None  # the auction's target for this vehicle, and since when
        self._candidate_since_ns = 0
        self._stable: int | None = None  # the last one that held for settle_s
        self._handed: int | None = None  # the id the mission was last given (renames keep it)
        self._holders: dict[int, int] = {}  # target -> the vehicle that held it at the last round
        self._orphans: frozenset[int] = frozenset()  # targets whose holder this round counted lost
        self._misses: dict[int, int] = {}  # track -> frames in a row that looked at it and saw nothing
        self.refuted: set[int] = set()
        """Tracks the camera looked at max_misses frames in a row without a fix: not allocated."""
        self._miss_ns: dict[int, int] = {}  # track -> the last frame that looked at it and saw nothing
        self._fix_ns: dict[int, int] = {}  # track -> the newest capture time of a fix of it (own or a peer's)
        # peer -> the track ids its last claims refuted, and why each was not taken (None: taken)
        self._peer_refuted: dict[int, dict[int, str | None]] = {}
        self.shared: dict[str, int] = {"refutations_taken": 0}
        """Peers' refutations taken here (a track this daemon did not refute yet)."""
        self._own: dict[int, list[GeoObservation]] = {}  # track -> own observations of it (thinned)
        self._last_heard: dict[int, int] = {}  # peer -> the newest time heard of it
        self._resync_ns: list[int] = []  # when a resync is due
        self._resync_since_ns: int | None = None  # own observations from then on (None: all kept)
        self._held_back: dict[int, tuple[int | None, int]] = {}  # track a resync held back -> since, when
        self.resync: dict[str, int] = {"resyncs": 0, "messages": 0, "observations": 0}
        """Resyncs sent (see the module docstring), their messages and observations."""
        self.refresh: dict[str, int] = {"refreshes": 0, "messages": 0, "observations": 0}
        """Refreshes sent (refresh_s), their messages and observations."""
        self._next_refresh_ns: int | None = None

    # ------------------------------------------------------------------ the mission's interface
    def note_frame(self, t_ns: int, own_ne_m: NE, fixes: Sequence[GroundFix], sees: Sees) -> None:
        obs = []
        for f in fixes:
            pos, cov = f.ned()
            obs.append(GeoObservation(f.t_ns, self.vehicle_id, self._seq, pos, cov, f.confidence))
            self._seq += 1
        ids = self.map.update(obs) if obs else []
        self._hit(ids, [o.t_ns for o in obs])
        # Negative evidence: a track this frame looked at without a fix of it, at the track's own height.
        # Looked for on the ground under a 3-D track, the frame looks at another pixel: on the JSBSim decoy
        # flight (seed 1) an obstacle's top taken for a target (three fixes at the band's 4 m top, 2-3 m
        # ahead of the vehicle) made a track moving with it, its ground point 1.4-2.2 m ahead (at the bottom
        # of the forward camera's view or below it); never refuted, it was serviced 8.4 m from any target.
        hit = set(ids)
        for tr in self.map.tracks():
            tid = tr.track_id
            if tid in hit or tr.serviced or not sees(_now(tr, t_ns), max(0.0, -tr.pos_ned_m[2])):
                continue
            self._misses[tid] = k = self._misses.get(tid, 0) + 1
            self._miss_ns[tid] = t_ns
            if k >= self.params.max_misses:
                self.refuted.add(tid)
        if not obs:
            return
        # The peers get each observation with the track it went to here: the map's id rule then gives the
        # target one id on every daemon.
        sent = tuple(
            GeoObservation(o.t_ns, o.observer_id, o.seq, o.pos_ned_m, o.cov_m2, o.confidence, tid or 0)
            for o, tid in zip(obs, ids, strict=True)
        )
        self.outbox.append(PeerTargets(t_ns, self.vehicle_id, sent))
        for o in sent:
            if o.track_id:
                self._keep_own(o.track_id, [o])

    def _hit(self, ids: Iterable[int | None], times: Iterable[int]) -> None:
        """Tracks a fix went to (own or a peer's) at its capture time: seen; not refuted, unless the fix is
        older than a frame that looked at the track and saw nothing (a peer's re-sent observation)."""
        for tid, t in zip(ids, times, strict=True):
            if tid is not None:
                self._misses.pop(tid, None)
                self._fix_ns[tid] = max(t, self._fix_ns.get(tid, t))
                if t > self._miss_ns.get(tid, -1):
                    self.refuted.discard(tid)

    def assignment(self, t_ns: int, own_ne_m: NE) -> Assignment | None:
        if self._next_round_ns is None or t_ns >= self._next_round_ns or self.auction.loss_due(t_ns):
            self._round(t_ns, own_ne_m)
            self._next_round_ns = t_ns + round(self.params.round_s * NS)
        held = self._settled(t_ns, self.auction.assigned_target())
        if held != self._held:
            self.changes += self._held is not None and not self._renamed(self._held, held)
            self._held = held
        if held is None:
            return None
        tr = self.map.track(held)
        if tr is None or tr.serviced or held in self.refuted:
            return None
        # A track renamed (a peer's observations with a smaller id reached this map, or two tracks of the
        # target merged) is the same target: the mission is given the id it knows, so its transit or hold
        # goes on (a new id was an allocation change to it, and restarted a hold under way).
        if self._handed is None or not self._renamed(self._handed, held):
            self._handed = held
        # Past MAX_PREDICT_S the target is no longer moved on: its velocity is not flown either (a walker's
        # lost track kept a vehicle creeping after it at the stopped position's error less the feed-forward).
        moving = (t_ns - tr.t_ns) / NS < MAX_PREDICT_S
        return Assignment(self._handed, _now(tr, t_ns), tr.vel_ne_mps if moving else (0.0, 0.0))

    def target_lost(self, target_id: int) -> bool:
        """Whether a target this assigner gave (by the id it gave) is lost to the swarm: its track gone from
        the map or refuted. A target held by a peer now, serviced, or unclaimed for a round is not
        (the mission's `KnowsTargets`: back to the search, no reacquire)."""
        tid = self.map.current_id(target_id)
        if tid is None:
            return True
        tr = self.map.track(tid)
        return tr is None or (not tr.serviced and tid in self.refuted)

    def _renamed(self, old: int | None, new: int | None) -> bool:
        """Whether track id `old` is `new` now (merged or renamed into it); False for the same id."""
        return old is not None and new is not None and old != new and self.map.current_id(old) == new

    def _settled(self, t_ns: int, target: int | None) -> int | None:
        """The auction's target for this vehicle once it has held for settle_s (until then the last one
        that did): a bid that a closer peer outbids a round or two later is not flown to. A rename of the
        track (merged, or a peer's smaller id reached this map) is the same target: it neither restarts
        the wait nor drops the settled one (on the kinematic mission_field swarm, N = 5, the last target's
        track renamed twice dropped its vehicle's assignment for 1.9 s, 0.9 s of it in the mission's
        reacquire hold)."""
        if target != self._candidate and not self._renamed(self._candidate, target):
            self._candidate_since_ns = t_ns
        self._candidate = target
        if target is not None and target in self._orphans:
            self._stable = target  # a lost vehicle's target: re-allocated on the loss, flown at once
        elif t_ns - self._candidate_since_ns >= round(self.params.settle_s * NS) or self._renamed(
            self._stable, target
        ):
            self._stable = target
        stable = self._stable
        if stable is not None and stable not in self.auction.serviced and self.map.track(stable) is None:
            self._stable = stable = self.map.current_id(stable)  # merged or renamed since
        if stable is not None and (
            stable in self.auction.serviced or self.map.track(stable) is None or stable in self.refuted
        ):
            self._stable = stable = None
        return stable

    def serviced(self, t_ns: int, target_id: int) -> None:
        self.map.mark_serviced(target_id)
        self.auction.mark_serviced(target_id)
        now = self.map.current_id(target_id)  # the mission's id may be an older name of the track
        if now is not None and now != target_id:
            self.auction.mark_serviced(now)

    # ------------------------------------------------------------------ the peer link
    def heard(self, peer_id: int, t_ns: int) -> None:
        """Any message from a peer (its state broadcast): it is alive."""
        self._alive(peer_id, t_ns)
        self.auction.heard(peer_id, t_ns)

    def _alive(self, peer_id: int, t_ns: int) -> None:
        """A peer heard at t_ns: a resync is due when it was unheard for resync_after_s (or is heard first
        while this map holds confirmed targets)."""
        if peer_id == self.vehicle_id or peer_id not in self.roster:
            return
        prev = self._last_heard.get(peer_id)
        if prev is not None and t_ns <= prev:
            return
        self._last_heard[peer_id] = t_ns
        gap = round(self.params.resync_after_s * NS)
        if prev is None:
            if not any(tr.confirmed for tr in self.map.tracks()):
                return
            since = None
        elif t_ns - prev > gap:
            since = prev - gap
        else:
            return
        # one pending already: it sends what both would
        self._resync_since_ns = _earliest(since, self._resync_since_ns) if self._resync_ns else since
        repeat = round(self.params.resync_repeat_s * NS)
        self._resync_ns = sorted({t_ns, *((t_ns + repeat,) if repeat else ())})

    def note_peer(self, peer_id: int, pos_ne_m: NE) -> None:
        """Where a peer is now (its track), for its estimated cost row."""
        if peer_id in self.roster and peer_id != self.vehicle_id and all(math.isfinite(x) for x in pos_ne_m):
            self.peers_ne_m[peer_id] = pos_ne_m

    def receive_observations(self, sender_id: int, observations: Sequence[GeoObservation], t_ns: int) -> None:
        self.heard(sender_id, t_ns)
        self._hit(self.map.update(observations), [o.t_ns for o in observations])

    def receive_claims(self, sender_id: int, claims: ClaimSet, t_ns: int) -> None:
        self._alive(sender_id, t_ns)
        self.auction.receive(sender_id, claims, t_ns)
        self.receive_refutations(sender_id, claims.refuted, t_ns)

    def receive_refutations(self, sender_id: int, refuted: Sequence[Refutation], t_ns: int) -> None:
        """A peer's refutations (its claims' `refuted`, received at t_ns on this clock), taken like this
        daemon's own; see the module docstring. Never raises: what is not taken is counted."""
        if sender_id == self.vehicle_id or sender_id not in self.roster:
            self.drops["own_id" if sender_id == self.vehicle_id else "unknown_sender"] += 1
            return
        before = self._peer_refuted.get(sender_id, {})
        named: dict[int, str | None] = {}
        for r in refuted:
            why = self._take_refutation(r, t_ns)
            tid = r.track_id if isinstance(r.track_id, int) else -1
            if why is not None and before.get(tid, "") != why:
                self.drops[why] += 1
            named[tid] = why
        self._peer_refuted[sender_id] = named

    def _take_refutation(self, r: Refutation, t_ns: int) -> str | None:
        """One peer refutation taken (None) or why not."""
        age = r.age_s
        if not (
            isinstance(r.track_id, int) and isinstance(age, int | float) and math.isfinite(age) and age >= 0
        ):
            return "bad_refutation"
        tid = self.map.current_id(r.track_id)
        track = None if tid is None else self.map.track(tid)
        if tid is None or track is None:
            return "unknown_track"
        if track.serviced:
            return None
        frame_ns = t_ns - round(age * NS)
        if self._fix_ns.get(tid, frame_ns - 1) >= frame_ns:
            return "stale_refutation"
        if tid not in self.refuted:
            self.refuted.add(tid)
            self.shared["refutations_taken"] += 1
        self._miss_ns[tid] = max(frame_ns, self._miss_ns.get(tid, frame_ns))
        return None

    def refutations(self, t_ns: int) -> tuple[Refutation, ...]:
        """What this daemon's claims carry at t_ns: every track it refutes (own or taken), ids ascending."""
        return tuple(
            Refutation(tid, max(0.0, (t_ns - self._miss_ns[tid]) / NS))
            for tid in sorted(self.refuted)
            if tid in self._miss_ns
        )[:MAX_REFUTED]

    def take_outbox(self) -> list[Outgoing]:
        out, self.outbox = self.outbox, []
        return out

    # ------------------------------------------------------------------ the core's hooks (PeerAware)
    def peer_tracks(self, t_ns: int, tracks: Sequence[PeerTrack]) -> None:
        """The core's peer tracks at a tick: where each peer is, and when its state was last heard (a
        track whose broadcasts stopped no longer keeps its vehicle alive in the auction)."""
        for tr in tracks:
            if tr.peer_id not in self.roster or tr.peer_id == self.vehicle_id:
                continue
            self.note_peer(tr.peer_id, (tr.pos_ned_m[0], tr.pos_ned_m[1]))
            if tr.last_broadcast_t_ns is not None:
                self.heard(tr.peer_id, tr.last_broadcast_t_ns)

    def peer_input(self, x: PeerTargets | PeerClaims) -> None:
        """One message from the peer link; a sender outside the roster (or this vehicle's own id) and
        observations another vehicle made are dropped and counted."""
        if x.sender_id == self.vehicle_id:
            self.drops["own_id"] += 1
            return
        if x.sender_id not in self.roster:
            self.drops["unknown_sender"] += 1
            return
        if isinstance(x, PeerClaims):
            self.receive_claims(x.sender_id, x.claims, x.t_ns)
            return
        own = tuple(o for o in x.observations if o.observer_id == x.sender_id)
        self.drops["observer_mismatch"] += len(x.observations) - len(own)
        self.receive_observations(x.sender_id, own, x.t_ns)

    def peer_outbox(self) -> list[Outgoing]:
        return self.take_outbox()

    def all_drops(self) -> dict[str, int]:
        """Every peer input dropped so far, by reason (here, in the map, in the auction)."""
        out: dict[str, int] = {}
        for d in (self.drops, self.map.drops, self.auction.stats.drops):
            for k, v in d.items():
                out[k] = out.get(k, 0) + v
        return out

    # ------------------------------------------------------------------ internals
    def _round(self, t_ns: int, own_ne_m: NE) -> None:
        m = self.map
        m.prune(t_ns)
        for sid in self.auction.serviced:
            m.mark_serviced(sid)  # learnt from a peer's claims
        live = {tr.track_id for tr in m.tracks()}
        self.refuted &= live  # merged away or dropped
        self._misses = {t: k for t, k in self._misses.items() if t in live}
        self._miss_ns = {t: k for t, k in self._miss_ns.items() if t in live}
        self._fix_ns = {t: k for t, k in self._fix_ns.items() if t in live}
        self._rekey_own()
        if self._resync_ns and t_ns >= self._resync_ns[0]:
            self._resync_ns = [t for t in self._resync_ns if t > t_ns]
            self._send_resync(t_ns)
        elif self._held_back:
            self._send_held_back(t_ns)
        elif self._refresh_due(t_ns):
            self._send(t_ns, self.refresh_observations(), self.refresh, "refreshes")
        targets = {tr.track_id: _now(tr, t_ns) for tr in m.confirmed() if tr.track_id not in self.refuted}
        self.auction.set_targets(targets, t_ns)
        # A lost peer is neither a bidder nor a crowd: its track coasts on for seconds after its daemon
        # died (the vehicle landing where it was, near the target it held), and its crowding cost made
        # that target dearer for every survivor.
        lost = self.auction.lost
        positions = {
            self.vehicle_id: own_ne_m,
            **{p: ne for p, ne in self.peers_ne_m.items() if p not in lost},
        }
        holding = {v: t for v, t in self.auction.assignment().items() if t in targets}
        # Own switching and crowd terms by the target this vehicle is flying to (the settled one), not by
        # its vector's claim: outbid for a round, the vehicle over its target found the others 5 s cheaper.
        flying = None if self._held is None else self.map.current_id(self._held)
        holding.pop(self.vehicle_id, None)
        if flying in targets:
            holding[self.vehicle_id] = flying
        rows = self.costs.rows(positions, targets, holding) if targets else {}
        own = rows.pop(self.vehicle_id, {})
        self.auction.set_costs(own, rows)
        claims = self.auction.step(t_ns)
        refuted = self.refutations(t_ns)
        if refuted:
            claims = ClaimSet(claims.epoch, claims.epoch_origin, claims.claims, claims.serviced, refuted)
        self.outbox.append(PeerClaims(t_ns, self.vehicle_id, claims))
        lost = self.auction.lost
        self._orphans = frozenset(t for t, v in self._holders.items() if v in lost)
        self._holders = {t: v for v, t in self.auction.assignment().items()}

    def _keep_own(self, tid: int, obs: Sequence[GeoObservation]) -> None:
        """Own observations of track tid kept for a resync: at most resync_kept_per_track, thinned to every
        other one (oldest first) when full."""
        q = self._own.setdefault(tid, [])
        q.extend(obs)
        if len(obs) > 1:
            q.sort(key=lambda o: (o.t_ns, o.seq))
        while len(q) > self.params.resync_kept_per_track:
            q[:] = q[-1::-2][::-1]  # every other one, the newest kept

    def _rekey_own(self) -> None:
        """Own observations under the id their track has now (merged tracks' together); those of tracks gone
        from the map forgotten."""
        moved = {tid: self.map.current_id(tid) for tid in self._own}
        if all(cur == tid for tid, cur in moved.items()):
            return
        old, self._own = self._own, {}
        for tid, q in old.items():
            cur = moved[tid]
            if cur is not None:
                self._keep_own(cur, q)

    def believed(self, track: TargetTrack, after_ns: int) -> bool | None:
        """Whether a resync due at after_ns sends this track: True; None, not yet (held back: a frame looked
        at it without a fix since its last one, or this vehicle is flying to it and has not seen it since
        after_ns: its own camera will see, service or refute it); False, never (tentative, refuted). A
        decoy this vehicle held at the heal was re-sent, the peer (which had never looked there) took it
        once this vehicle had refuted it, and serviced it (the decoy and partition flight of
        tests.hil.bench.test_swarm_mission)."""
        tid = track.track_id
        if not track.confirmed or tid in self.refuted:
            return False
        if track.serviced:
            return True
        if self._misses.get(tid, 0):
            return None
        if self.auction.assigned_target() == tid:
            own = self._own.get(tid)
            if not own or own[-1].t_ns <= after_ns:
                return None
        return True

    def resync_observations(self, since_ns: int | None = None) -> list[GeoObservation]:
        """What a resync sends now: the own observations (from since_ns on; None: all kept) of every track
        `believed` (True, any own fix counted as seen since), each with the track's id now, oldest first."""
        return self._observations_of([t.track_id for t in self.map.tracks() if self.believed(t, 0)], since_ns)

    def _observations_of(self, tids: Iterable[int], since_ns: int | None) -> list[GeoObservation]:
        out = [
            replace(o, track_id=tid)
            for tid in tids
            for o in self._own.get(tid, ())
            if since_ns is None or o.t_ns >= since_ns
        ]
        return sorted(out, key=lambda o: (o.t_ns, o.seq))

    def _send_resync(self, t_ns: int) -> None:
        """The resync due now, and the tracks it held back that are believed now (those refuted or gone
        are dropped)."""
        since = self._resync_since_ns
        tids: list[int] = []
        for track in self.map.tracks():
            b = self.believed(track, t_ns)
            if b:
                tids.append(track.track_id)
            elif b is None:
                tid = track.track_id
                old, due = self._held_back.get(tid, (since, t_ns))  # the first hold's time stays
                self._held_back[tid] = (_earliest(since, old), due)
        self._send(t_ns, self._observations_of(tids, since), self.resync, "resyncs")

    def _send_held_back(self, t_ns: int) -> None:
        obs: list[GeoObservation] = []
        for tid, (since, due_ns) in list(self._held_back.items()):
            cur = self.map.current_id(tid)
            track = None if cur is None else self.map.track(cur)
            b = None if track is None else self.believed(track, due_ns)
            if b is None and track is not None:
                continue
            del self._held_back[tid]
            if b and cur is not None:
                obs.extend(self._observations_of([cur], since))
        self._send(t_ns, sorted(obs, key=lambda o: (o.t_ns, o.seq)), self.resync, "resyncs")

    def _refresh_due(self, t_ns: int) -> bool:
        """Whether the refresh is due at this round (the first refresh_s after the first round)."""
        period = round(self.params.refresh_s * NS)
        if not period:
            return False
        if self._next_refresh_ns is None:
            self._next_refresh_ns = t_ns + period
        if t_ns < self._next_refresh_ns:
            return False
        self._next_refresh_ns = t_ns + period
        return True

    def refresh_observations(self) -> list[GeoObservation]:
        """What a refresh sends now: of every track `believed` now (True) and not serviced (the claims carry
        that), refresh_per_track own observations spread over those kept, each with the track's id now."""
        k = self.params.refresh_per_track
        out: list[GeoObservation] = []
        for track in self.map.tracks():
            if track.serviced or not self.believed(track, 0):
                continue
            own = self._own.get(track.track_id, [])
            if len(own) > k:
                last = len(own) - 1
                own = [own[last]] if k == 1 else [own[round(i * last / (k - 1))] for i in range(k)]
            out.extend(replace(o, track_id=track.track_id) for o in own)
        return sorted(out, key=lambda o: (o.t_ns, o.seq))

    def _send(self, t_ns: int, obs: Sequence[GeoObservation], counts: dict[str, int], sends: str) -> None:
        """obs in messages of at most MAX_OBSERVATIONS_PER_MESSAGE, counted in `counts` (`resync` or
        `refresh`: one more of `sends`, and the messages and observations)."""
        if not obs:
            return
        n = MAX_OBSERVATIONS_PER_MESSAGE
        chunks = [tuple(obs[k : k + n]) for k in range(0, len(obs), n)]
        self.outbox.extend(PeerTargets(t_ns, self.vehicle_id, c) for c in chunks)
        counts[sends] += 1
        counts["messages"] += len(chunks)
        counts["observations"] += len(obs)


def _now(tr: TargetTrack, t_ns: int) -> NE:
    """Where a track's target is at t_ns: its position moved on at its velocity since its last update, for
    at most MAX_PREDICT_S (a target unseen for a minute is not carried off by its last velocity)."""
    dt = min(max(0.0, (t_ns - tr.t_ns) / NS), MAX_PREDICT_S)
    return (tr.pos_ned_m[0] + tr.vel_ne_mps[0] * dt, tr.pos_ned_m[1] + tr.vel_ne_mps[1] * dt)


def _earliest(a: int | None, b: int | None) -> int | None:
    """The earlier of two "own observations from then on" times, None meaning all of them."""
    return None if a is None or b is None else min(a, b)
