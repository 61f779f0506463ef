"""Refutations shared on the peer link (edge.core.missions.swarm_assigner, "refutations"): a track one daemon
refutes leaves every daemon's allocation, a later fix brings it back everywhere, and bad refutations are
dropped and counted, never raised."""

from __future__ import annotations

import math

from edge.core.allocation import ClaimSet, Refutation
from edge.core.estimation.geolocation import GroundFix
from edge.core.missions.swarm_targets import Sees
from edge.core.types import GeoObservation, PeerClaims, PeerTargets
from tests.edge.core.swarm_mission_sim import Kinematic, LinkBus, swarm_assigners

S = 1_000_000_000
TICK = S // 10
DECOY = (10.0, 0.0)
COV2 = ((0.04, 0.0), (0.0, 0.04))
COV3 = ((0.04, 0.0, 0.0), (0.0, 0.04, 0.0), (0.0, 0.0, 0.04))


class Swarm:
    """Three assigners over the lockstep link (signed, CDR) at fixed places: vehicle 1 at the origin, next
    to the decoy at (10, 0); vehicles 2 and 3 30 m to either side. Only vehicle 1's camera looks at it."""

    def __init__(self) -> None:
        self.a = swarm_assigners(3, 2.0)
        self.where = [Kinematic([0.0, 0.0]), Kinematic([0.0, 30.0]), Kinematic([0.0, -30.0])]
        self.bus = LinkBus(self.a, 0.0, 1, b"k" * 32)
        self.t = S
        self.held: list[set[int | None]] = [set(), set(), set()]  # what each was given, from `watch` on
        self.watch = False

    def tick(self, frames: dict[int, bool] | None = None) -> None:
        """One tenth of a second: the frames (vehicle index -> fixes the decoy) looking at it, every
        other vehicle's frame looking elsewhere; the assignments; the link."""
        self.t += TICK
        for k, a in enumerate(self.a):
            fixed = (frames or {}).get(k)
            looks = fixed is not None
            fixes = [GroundFix(self.t, "target", 0.9, DECOY, COV2, 0.5, 8.0)] if fixed else []
            ne = (self.where[k].pos[0], self.where[k].pos[1])
            a.note_frame(self.t, ne, fixes, _looks(looks))
            got = a.assignment(self.t, ne)
            if self.watch:
                self.held[k].add(None if got is None else got.target_id)
        self.bus.step(self.t / S, self.where)


def _looks(looks: bool) -> Sees:
    return lambda ne, h=None: looks


def _decoy_seen_and_refuted_by_vehicle_1(sw: Swarm) -> int:
    for _ in range(4):
        sw.tick({0: True})
    for _ in range(10):
        sw.tick()
    tid = sw.a[0].map.tracks()[0].track_id
    assert all(a.map.current_id(tid) == tid and a.map.track(tid).confirmed for a in sw.a)  # type: ignore[union-attr]
    assert sw.a[0].auction.assigned_target() == tid  # the nearest holds it
    for _ in range(5):  # vehicle 1 looks at it and fixes nothing
        sw.tick({0: False})
    assert tid in sw.a[0].refuted
    return tid


def test_a_refutation_reaches_the_peers_and_none_flies_to_the_decoy() -> None:
    """Before, the refutation stayed in vehicle 1: the decoy stayed in 2's and 3's allocation and the
    next one flew to it (on the JSBSim decoy flight three vehicles in turn)."""
    sw = Swarm()
    tid = _decoy_seen_and_refuted_by_vehicle_1(sw)
    sw.watch = True
    for _ in range(30):  # three seconds of rounds
        sw.tick()
    for k, a in enumerate(sw.a):
        assert tid in a.refuted and tid not in a.auction.targets, k
        assert sw.held[k] == {None}, k  # nobody given the decoy
    assert [a.shared["refutations_taken"] for a in sw.a] == [0, 1, 1]
    assert all(n == 0 for a in sw.a for n in a.all_drops().values())


def test_a_later_fix_brings_the_refuted_track_back_on_every_daemon() -> None:
    sw = Swarm()
    tid = _decoy_seen_and_refuted_by_vehicle_1(sw)
    for _ in range(5):
        sw.tick()
    assert all(tid in a.refuted for a in sw.a)
    sw.tick({2: True})  # vehicle 3's camera fixes it, after the refuting frames
    for _ in range(10):
        sw.tick()
    assert all(tid not in a.refuted and tid in a.auction.targets for a in sw.a)
    # The refutation vehicle 1 sent before it had heard of the fix, arriving again: older than the fix.
    late = ClaimSet(0, 0, (), (), (Refutation(tid, 1.6),))
    sw.a[1].peer_input(PeerClaims(sw.t, 1, late))
    assert tid not in sw.a[1].refuted and sw.a[1].drops["stale_refutation"] == 1
    sw.a[1].peer_input(PeerClaims(sw.t + TICK, 1, late))  # the same peer repeating it: counted once
    assert sw.a[1].drops["stale_refutation"] == 1


def test_a_refutation_of_an_id_before_the_merge_is_taken_once_the_map_holds_it() -> None:
    """Vehicle 2 refutes track 7, which vehicle 1's map does not hold yet (the peer's observations not
    heard, or its track not yet merged with this map's own): not taken (counted once), then taken from the
    same peer's next claims once the map holds the track; an id this map merged is taken under its id now."""
    a = swarm_assigners(2, 2.0)[0]
    ref = ClaimSet(0, 0, (), (), (Refutation(7, 0.1),))
    a.peer_input(PeerClaims(S, 2, ref))
    a.peer_input(PeerClaims(S + TICK, 2, ref))
    assert a.drops["unknown_track"] == 1 and not a.refuted
    obs = tuple(GeoObservation(S // 2 + k, 2, k, (*DECOY, -0.5), COV3, 0.9, 7) for k in range(3))
    a.peer_input(PeerTargets(S, 2, obs))
    tid = a.map.tracks()[0].track_id
    a.peer_input(PeerClaims(S + 2 * TICK, 2, ClaimSet(0, 0, (), (), (Refutation(tid, 0.1),))))
    assert a.refuted == {tid} and a.drops["unknown_track"] == 1


def test_bad_refutations_are_dropped_and_counted_never_raised() -> None:
    a = swarm_assigners(3, 2.0)[0]
    obs = tuple(GeoObservation(S // 2 + k, 2, k, (*DECOY, -0.5), COV3, 0.9, 0) for k in range(3))
    a.peer_input(PeerTargets(S, 2, obs))
    tid = a.map.tracks()[0].track_id

    def claims(*refuted: Refutation) -> ClaimSet:
        return ClaimSet(0, 0, (), (), refuted)

    a.peer_input(PeerClaims(S, 2, claims(Refutation(tid, math.nan))))
    a.peer_input(PeerClaims(S, 3, claims(Refutation(tid, -1.0), Refutation(tid + 100, 0.1))))
    a.peer_input(PeerClaims(S, 9, claims(Refutation(tid, 0.1))))  # outside the roster
    a.peer_input(PeerClaims(S, 1, claims(Refutation(tid, 0.1))))  # this vehicle's own id
    a.receive_refutations(9, (Refutation(tid, 0.1),), S)
    a.peer_input(PeerClaims(S, 2, claims(Refutation(tid, 0.6))))  # its frame before the peer's last fix
    assert not a.refuted
    d = a.drops
    assert (d["bad_refutation"], d["unknown_track"], d["unknown_sender"], d["own_id"]) == (2, 1, 2, 1)
    assert d["stale_refutation"] == 1
    assert a.all_drops()["bad_refutation"] == 2
    a.peer_input(PeerClaims(S, 3, claims(Refutation(tid, 0.1))))  # a good one still taken
    assert a.refuted == {tid} and a.refutations(S + S // 2) == (Refutation(tid, 0.6),)
    assert a.auction.stats.drops["bad_value"] == 0  # the auction's own checks untouched
