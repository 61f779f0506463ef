"""The auction between moving vehicles (issue 20): costs change every round while an epoch's prices stay, so
a vehicle the warm start left idle must not take a target from its holder on an exact tie or as both
fly, and the assigner prices its own switches by the target its vehicle is flying to. Each of these
was a re-allocation with two vehicles flying to one target on the kinematic mission_field swarm
(tests.edge.core.swarm_field_sim)."""

from __future__ import annotations

from edge.core.allocation.auction import AuctionParams, AuctionVehicle, Claim, ClaimSet
from edge.core.allocation.cost import CostModel, CostParams
from edge.core.allocation.exchange import RoundExchange
from edge.core.allocation.paths import PathPlanner
from edge.core.estimation.geolocation import GroundFix
from edge.core.missions.swarm_assigner import SwarmAssigner

S = 1_000_000_000
T = 101


def pair(c1: float, c2: float) -> tuple[AuctionVehicle, AuctionVehicle, RoundExchange]:
    """Vehicles 1 and 2 and one target T, each seeing both rows exactly."""
    a1, a2 = AuctionVehicle(1, [1, 2], AuctionParams()), AuctionVehicle(2, [1, 2], AuctionParams())
    for a in (a1, a2):
        a.set_targets([T], 0)
    cost(a1, a2, c1, c2)
    return a1, a2, RoundExchange({1: a1, 2: a2}, seed=0)


def cost(a1: AuctionVehicle, a2: AuctionVehicle, c1: float, c2: float) -> None:
    a1.set_costs({T: c1}, {2: {T: c2}})
    a2.set_costs({T: c2}, {1: {T: c1}})


def test_the_vehicle_the_warm_start_left_idle_does_not_take_the_target_on_its_tie() -> None:
    """The warm start's least price of T makes vehicle 2 (10 s away) exactly indifferent: net 0 on T, as
    idle. Idle is worth 0 and a bid must beat it by more than eps_s: before, vehicle 2 bid on that 0 at
    its first round and took T from vehicle 1 (2 s away) until vehicle 1 bid it back."""
    a1, a2, ex = pair(2.0, 10.0)
    for _ in range(10):
        ex.step()
        assert a1.assigned_target() == T and a2.assigned_target() is None
    assert a2.stats.bids == 0 and a1.stats.assignment_changes == 1


def test_the_holder_s_price_follows_its_cost_down_so_a_peer_flying_alike_does_not_take_it() -> None:
    """Both fly towards T at the same speed (each cost 0.2 s less a round), vehicle 2 0.2 s behind. The
    epoch's price was set by vehicle 2's cost at the warm start; vehicle 1 holding T raises its price as
    its own cost falls, so vehicle 2's net on T stays where it was. Before, vehicle 2's net grew 0.2 s a
    round and it took T after three rounds (the two flipped T back and forth as they flew)."""
    a1, a2, ex = pair(4.5, 4.7)
    for k in range(20):
        cost(a1, a2, 4.5 - 0.2 * k, 4.7 - 0.2 * k)
        ex.step()
        assert a1.assigned_target() == T and a2.assigned_target() is None, k
    assert a2.stats.bids == 0 and a1.stats.raises > 0


def test_a_peer_that_really_comes_closer_still_takes_the_target() -> None:
    """The raise is no lock: vehicle 2 closing 0.4 s a round against vehicle 1's 0.2 s passes it and
    takes T, and vehicle 1 is left idle (no two on T)."""
    a1, a2, ex = pair(4.5, 4.7)
    for k in range(10):
        cost(a1, a2, 4.5 - 0.2 * k, 4.7 - 0.4 * k)
        ex.step()
    assert a2.assigned_target() == T and a1.assigned_target() is None
    assert ex.conflict_free()


def test_outbid_for_a_round_the_vehicle_over_its_target_prices_the_others_with_the_switch() -> None:
    """Vehicle 2 flies to target X (settled, handed to the mission) with Y farther on. A peer's claim
    outbids it on X for a round: its vector holds nothing, but the vehicle still flies to X, so its own
    cost of Y keeps the switching cost (5 s) and it bids X back. Before, the own row's switching term
    came from the vector: outbid, Y was 5 s cheaper and the vehicle over X bid for Y instead (the
    kinematic swarm, N = 3: a vehicle in its hold over a target left it for its neighbour's)."""
    costs = CostModel(PathPlanner(()), CostParams(cruise_speed_mps=2.0))
    b = SwarmAssigner(2, [1, 2], costs)
    x, y = (2.0, 0.0), (12.0, 0.0)
    cov = ((0.04, 0.0), (0.0, 0.04))
    here = (0.0, 0.0)
    ids: dict[tuple[float, float], int] = {}
    held = None
    for k in range(20):
        t = k * S // 10
        b.heard(1, t)
        b.note_peer(1, (40.0, 40.0))
        if k < 4:
            fixes = [GroundFix(t, "target", 0.9, p, cov, 0.5, 8.0) for p in (x, y)]
            b.note_frame(t, here, fixes, lambda ne, h=None: False)
        got = b.assignment(t, here)
        held = None if got is None else got.target_id
    for tr in b.map.confirmed():
        ids[min((x, y), key=lambda p: abs(p[0] - tr.pos_ned_m[0]))] = tr.track_id
    assert held == ids[x] and b.auction.assigned_target() == ids[x]
    au = b.auction
    price = au.prices[ids[x]]
    t = 20 * S // 10
    au.receive(1, ClaimSet(au.epoch[0], au.epoch[1], (Claim(ids[x], price + 0.1, 1),)), t)
    assert au.assigned_target() is None  # outbid in its vector
    b.heard(1, t)
    got = b.assignment(t, here)
    assert au.costs[ids[y]] == 12.0 / 2.0 + 5.0  # flight time and the switch away from X
    assert au.assigned_target() == ids[x] and got is not None and got.target_id == ids[x]
