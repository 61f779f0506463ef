"""Target allocation: path costs around obstacles, the Hungarian oracle, and the distributed auction run as
real per-vehicle state machines over a seeded lossy exchange (optimality, loss, partition, loss of a
vehicle, bad input)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import numpy.typing as npt
import pytest

from edge.core.allocation import (
    UNASSIGNED,
    AllocationError,
    AuctionParams,
    AuctionVehicle,
    BoxObstacle,
    Claim,
    ClaimSet,
    CostModel,
    CostParams,
    CylinderObstacle,
    PathPlanner,
    equilibrium_prices,
    hungarian,
    sequential_greedy,
)
from edge.core.allocation.exchange import RoundExchange, graph_diameter

S = 1_000_000_000


# ----------------------------------------------------------------------------- paths and costs
def test_a_clear_line_is_straight_and_a_cylinder_is_flown_around_not_through() -> None:
    p = PathPlanner([CylinderObstacle(0.0, 0.0, 2.0, 10.0)], margin_m=1.0)
    got = p.lengths([[-10.0, 0.0]], [[10.0, 0.0], [-10.0, 5.0]])
    assert got[0, 1] == pytest.approx(5.0)
    # The detour around a circle of radius 3 (tangents and arc) is the least it can be; the octagon
    # circumscribing it is a little longer.
    r = 3.0
    circle = 2 * math.sqrt(100 - r * r) + 2 * r * (math.pi / 2 - math.acos(r / 10))
    assert circle < got[0, 0] < circle * 1.02


def test_a_wall_is_passed_at_its_end_and_a_low_obstacle_is_flown_over() -> None:
    wall = BoxObstacle(0.0, 0.0, 4.0, 20.0, 10.0)
    got = PathPlanner([wall], margin_m=1.0).lengths([[-10.0, 0.0]], [[10.0, 0.0]])[0, 0]
    corner = 11.0 + 0.05  # half the wall's length, the margin, the node clearance
    assert got == pytest.approx(2 * math.hypot(10.0 - 3.05, corner) + 6.1)
    low = PathPlanner([BoxObstacle(0.0, 0.0, 4.0, 20.0, 2.0)], margin_m=1.0, altitude_m=5.0)
    assert low.lengths([[-10.0, 0.0]], [[10.0, 0.0]])[0, 0] == pytest.approx(20.0)


def test_a_target_inside_an_obstacle_is_a_clear_error_naming_it() -> None:
    p = PathPlanner([BoxObstacle(5.0, 5.0, 4.0, 4.0, 3.0)], margin_m=1.0)
    p.check_targets([[0.0, 0.0], [5.0, 7.5]], ["t1", "t2"])  # t2 is in the margin, not inside: fine
    with pytest.raises(AllocationError, match=r"t2 at \(n 5, e 6\) m lies inside obstacle 0"):
        p.check_targets([[0.0, 0.0], [5.0, 6.0]], ["t1", "t2"])


def test_switching_and_crowding_costs() -> None:
    model = CostModel(
        PathPlanner([]), CostParams(cruise_speed_mps=2.0, switching_cost_s=5.0, crowd_cost_s=10.0)
    )
    c = model.matrix([[0.0, 0.0], [20.0, 0.0]], [[0.0, 10.0], [20.0, 1.0]], holding=[0, None])
    assert c[0, 0] == pytest.approx(5.0)  # held: flight time only
    # Vehicle 1 hovers 1 m from target 1 (crowd 10 * (1 - 1/6)); vehicle 0 pays that and switching.
    assert c[0, 1] == pytest.approx(math.hypot(20, 1) / 2 + 5.0 + 10.0 * (1 - 1 / 6))
    assert c[1, 1] == pytest.approx(0.5)
    rows = model.rows({7: (0.0, 0.0), 9: (20.0, 0.0)}, {101: (0.0, 10.0)}, holding={7: 101})
    assert rows[7][101] == pytest.approx(5.0) and set(rows) == {7, 9}


# ----------------------------------------------------------------------------- oracle
def brute_force(c: npt.NDArray[np.float64]) -> float:
    n, m = c.shape
    k = min(n, m)
    best = math.inf
    for rows in itertools.combinations(range(n), k):
        for cols in itertools.permutations(range(m), k):
            best = min(best, sum(c[r, q] for r, q in zip(rows, cols, strict=True)))
    return best if k else 0.0


@pytest.mark.parametrize("seed", range(6))
def test_hungarian_is_the_optimum_on_square_and_rectangular_instances(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for n, m in ((3, 3), (2, 4), (4, 2), (1, 3), (3, 1)):
        c = rng.uniform(1.0, 100.0, (n, m))
        a = hungarian(c)
        assert a.total_cost == pytest.approx(brute_force(c))
        assert len([t for t in a.target_of if t != UNASSIGNED]) == min(n, m)
        assert sequential_greedy(c).total_cost >= a.total_cost - 1e-9
        v = 1000.0 - c
        p = equilibrium_prices(v, a.target_of)
        for i, j in a.pairs:
            assert v[i, j] - p[j] >= np.max(v[i] - p) - 1e-9


def test_hungarian_handles_empty_problems_and_unreachable_pairs() -> None:
    assert hungarian(np.zeros((3, 0))).target_of == (UNASSIGNED,) * 3
    assert hungarian(np.zeros((0, 2))).target_of == ()
    c = np.array([[1.0, math.inf], [math.inf, math.inf]])
    assert hungarian(c).target_of == (0, UNASSIGNED)
    with pytest.raises(ValueError, match="NaN"):
        hungarian(np.array([[math.nan]]))


# ----------------------------------------------------------------------------- the auction
def swarm(
    cost: npt.NDArray[np.float64],
    *,
    seed: int = 0,
    view_noise_s: float = 0.0,
    params: AuctionParams | None = None,
) -> tuple[dict[int, AuctionVehicle], list[int], list[int]]:
    """One AuctionVehicle a row (ids 1..N), targets 101..; each sees its own row exactly and its peers'
    with Gaussian noise of `view_noise_s` (its peer tracks' error)."""
    rng = np.random.default_rng(seed)
    n, m = cost.shape
    ids, tids = list(range(1, n + 1)), list(range(101, 101 + m))
    out = {}
    for i, vid in enumerate(ids):
        a = AuctionVehicle(vid, ids, params or AuctionParams(eps_s=0.05, lost_after_s=1.0))
        a.set_targets(tids, 0)
        noisy = np.abs(cost + rng.normal(0.0, view_noise_s, cost.shape)) if view_noise_s else cost
        view = {ids[k]: dict(zip(tids, noisy[k].tolist(), strict=True)) for k in range(n) if k != i}
        a.set_costs(dict(zip(tids, cost[i].tolist(), strict=True)), view)
        out[vid] = a
    return out, ids, tids


def held_cost(ex: RoundExchange, cost: npt.NDArray[np.float64], ids: list[int], tids: list[int]) -> float:
    got = ex.assignment()
    return sum(cost[ids.index(v), tids.index(t)] for v, t in got.items() if t is not None)


def random_cost(rng: np.random.Generator, n: int, m: int) -> npt.NDArray[np.float64]:
    v, t = rng.uniform(0, 100, (n, 2)), rng.uniform(0, 100, (m, 2))
    return np.asarray(np.linalg.norm(v[:, None] - t[None], axis=2) / 3.0)


@pytest.mark.parametrize("seed", range(4))
def test_the_cold_auction_ends_conflict_free_within_n_eps_of_the_optimum(seed: int) -> None:
    """Bertsekas' bound, with no warm start: every vehicle bids from zero prices."""
    rng = np.random.default_rng(100 + seed)
    eps = 0.05
    # More vehicles than targets: the losers bid prices up to the value horizon before they give up,
    # so a horizon near the costs keeps that short.
    for n, m in ((3, 3), (5, 5), (4, 6), (6, 4)):
        cost = random_cost(rng, n, m)
        params = AuctionParams(eps_s=eps, warm_start=False, lost_after_s=100, value_horizon_s=60.0)
        vehicles, ids, tids = swarm(cost, seed=seed, params=params)
        ex = RoundExchange(vehicles, seed=seed)
        assert ex.run_until_settled(2000) is not None
        assert ex.conflict_free()
        assert sum(t is not None for t in ex.assignment().values()) == min(n, m)
        assert held_cost(ex, cost, ids, tids) <= hungarian(cost).total_cost + n * eps + 1e-9


@pytest.mark.parametrize("seed", range(4))
def test_the_warm_started_auction_is_within_3_percent_from_noisy_views_in_few_rounds(seed: int) -> None:
    """Each vehicle's view of its peers' costs is off by 0.5 s (their tracked positions): the first
    claims are its view's optimum, the auction settles the conflicts."""
    rng = np.random.default_rng(100 + seed)
    eps = 0.05
    for n, m in ((3, 3), (5, 5), (4, 6), (6, 4), (8, 8)):
        cost = random_cost(rng, n, m)
        params = AuctionParams(eps_s=eps, lost_after_s=100)
        vehicles, ids, tids = swarm(cost, seed=seed, view_noise_s=0.5, params=params)
        ex = RoundExchange(vehicles, seed=seed)
        rounds = ex.run_until_settled(400)
        assert rounds is not None and rounds <= 3 * n
        assert ex.conflict_free()
        assert sum(t is not None for t in ex.assignment().values()) == min(n, m)
        assert held_cost(ex, cost, ids, tids) <= 1.03 * hungarian(cost).total_cost + n * eps


@pytest.mark.parametrize("seed", range(3))
def test_with_30_percent_loss_it_still_converges_on_a_line_graph(seed: int) -> None:
    rng = np.random.default_rng(200 + seed)
    cost = random_cost(rng, 6, 6)
    vehicles, ids, tids = swarm(
        cost, seed=seed, view_noise_s=0.5, params=AuctionParams(eps_s=0.05, lost_after_s=100)
    )
    line = [(i, i + 1) for i in range(1, 6)]
    assert graph_diameter(ids, line) == 5
    ex = RoundExchange(vehicles, loss=0.3, seed=seed, links=line)
    assert ex.run_until_settled(300) is not None
    assert ex.conflict_free()
    assert held_cost(ex, cost, ids, tids) <= 1.03 * hungarian(cost).total_cost + 6 * 0.05


def test_a_partition_heals_into_one_conflict_free_assignment() -> None:
    rng = np.random.default_rng(7)
    cost = random_cost(rng, 6, 6)
    vehicles, ids, tids = swarm(cost, params=AuctionParams(eps_s=0.05, lost_after_s=1.0))
    ex = RoundExchange(vehicles, seed=3, period_s=0.2)
    ex.partition([1, 2, 3], [4, 5, 6])
    for _ in range(25):  # 5 s apart: each side loses the other and re-allocates among itself
        ex.step()
    assert all(v.lost for v in vehicles.values())
    ex.set_links(None)
    assert ex.run_until_settled(200) is not None
    assert ex.conflict_free() and not any(v.lost for v in vehicles.values())
    assert sum(t is not None for t in ex.assignment().values()) == 6
    assert held_cost(ex, cost, ids, tids) <= hungarian(cost).total_cost + 6 * 0.05 + 1e-9


def test_a_lost_vehicle_s_target_is_re_allocated_within_the_lost_time_and_a_few_rounds() -> None:
    rng = np.random.default_rng(11)
    cost = random_cost(rng, 4, 5)
    vehicles, ids, tids = swarm(cost, params=AuctionParams(eps_s=0.05, lost_after_s=1.0))
    ex = RoundExchange(vehicles, seed=1, period_s=0.2)
    assert ex.run_until_settled(100) is not None
    victim = 2
    orphan = vehicles[victim].assigned_target()
    assert orphan is not None
    ex.kill(victim)
    for k in range(1, 20):  # noqa: B007 - k is the round it took
        ex.step()
        if ex.agreed() and orphan in ex.assignment().values():
            break
    assert k * 0.2 <= 1.0 + 5 * 0.2, f"re-allocated after {k * 0.2:.1f} s"
    live = [vehicles[v] for v in ids if v != victim]
    assert all(victim in v.lost for v in live)
    remaining = np.delete(cost, ids.index(victim), axis=0)
    got = {v: t for v, t in ex.assignment().items()}
    assert set(got.values()) >= {orphan} and ex.conflict_free()
    total = sum(
        remaining[[i for i in ids if i != victim].index(v), tids.index(t)] for v, t in got.items() if t
    )
    assert total <= hungarian(remaining).total_cost + 4 * 0.05 + 1e-9


def test_hysteresis_a_small_cost_change_keeps_the_epoch_a_large_one_restarts() -> None:
    cost = np.array([[10.0, 20.0], [20.0, 10.0]])
    vehicles, _ids, _tids = swarm(cost, params=AuctionParams(eps_s=0.05, hysteresis_s=5.0, lost_after_s=100))
    ex = RoundExchange(vehicles, seed=1)
    assert ex.run_until_settled(50) is not None
    v1 = vehicles[1]
    epoch = v1.epoch
    v1.set_costs({101: 12.0, 102: 18.0})  # target 102 only 4 s better than it was: within hysteresis
    ex.run_until_settled(50)
    assert v1.epoch == epoch and v1.assigned_target() == 101
    v1.set_costs({101: 40.0, 102: 5.0})  # the target moved away: 102 is now far better
    vehicles[2].set_costs({101: 20.0, 102: 30.0})
    assert ex.run_until_settled(50) is not None
    assert v1.epoch > epoch and ex.assignment() == {1: 102, 2: 101}


def test_a_serviced_target_is_never_taken_again_and_the_news_spreads() -> None:
    cost = np.array([[5.0, 9.0, 30.0], [9.0, 5.0, 30.0]])
    vehicles, _ids, _tids = swarm(cost, params=AuctionParams(eps_s=0.05, lost_after_s=100))
    ex = RoundExchange(vehicles, seed=2)
    ex.run_until_settled(50)
    assert ex.assignment() == {1: 101, 2: 102}
    vehicles[1].mark_serviced(101)
    assert ex.run_until_settled(50) is not None
    assert ex.assignment() == {1: 103, 2: 102}
    assert vehicles[2].serviced == {101}


def test_one_vehicle_and_no_targets_are_handled() -> None:
    solo = AuctionVehicle(1, [1])
    solo.set_targets([5, 6], 0)
    solo.set_costs({5: 9.0, 6: 3.0})
    solo.step(0)
    assert solo.assigned_target() == 6
    idle = AuctionVehicle(1, [1, 2])
    idle.set_targets([], 0)
    msg = idle.step(0)
    assert idle.assigned_target() is None and msg.claims == ()


def test_bad_claims_are_dropped_and_counted_never_raised() -> None:
    a = AuctionVehicle(1, [1, 2])
    a.set_targets([5], 0)
    a.set_costs({5: 10.0})
    a.step(0)
    a.receive(9, ClaimSet(0, 0, (Claim(5, 1e6, 9),)), 1)  # a sender outside the roster
    a.receive(2, ClaimSet(0, 0, (Claim(5, math.nan, 2),)), 1)
    a.receive(2, ClaimSet(0, 0, (Claim(5, -1.0, 2),)), 1)
    a.receive(2, ClaimSet(0, 0, (Claim(5, 1e6, 9),)), 1)  # a winner outside the roster
    a.receive(2, ClaimSet(3, 9, ()), 1)  # an epoch started by an unknown vehicle
    a.receive(1, ClaimSet(0, 0, (Claim(5, 1e6, 1),)), 1)
    assert a.stats.drops == {"unknown_sender": 1, "own_id": 1, "unknown_winner": 2, "bad_value": 2}
    assert a.assigned_target() == 5 and a.epoch == (0, 0)
    a.set_costs({5: math.nan})  # a NaN cost is unreachable, not an error
    assert a.costs == {}


def test_peers_are_given_lost_after_s_from_the_first_step_on_any_clock() -> None:
    a = AuctionVehicle(1, [1, 2], AuctionParams(lost_after_s=1.0))
    t0 = 123_456 * S  # a monotonic clock far from zero
    a.step(t0)
    assert a.lost == frozenset()
    a.step(t0 + 2 * S)
    assert a.lost == {2}
    a.heard(2, t0 + 2 * S + 1)
    assert a.lost == frozenset()


def test_a_lost_peer_stays_lost_on_its_old_time_and_its_claims_are_void_in_every_merge() -> None:
    """The core hands in a dead peer's last broadcast time every tick until its track is dropped: that old
    time does not bring it back (only news does). A survivor still in the epoch before the loss passes
    the dead vehicle's claim on: merged, it is void (the rule every daemon applies), so the orphan is
    bid for at once. `loss_due` says when a round would count the holder lost."""
    a = AuctionVehicle(1, [1, 2, 3], AuctionParams(lost_after_s=1.0, eps_s=0.5))
    a.set_targets([5, 6], 0)
    a.set_costs({5: 10.0, 6: 12.0})
    a.heard(2, 0)
    a.heard(3, 0)
    a.step(0)
    a.receive(2, ClaimSet(0, 0, (Claim(5, 9.0, 2), Claim(6, 1.0, 1))), S // 10)
    assert a.winners == {5: 2, 6: 1} and a.assigned_target() == 6
    last = S // 10  # vehicle 2's last message
    for k in range(1, 16):  # 1.5 s of 0.1 s ticks: vehicle 3 heard, vehicle 2's old time handed in
        t = last + k * S // 10
        a.heard(2, last)
        assert (2 in a.lost) == (t - last > S + S // 10), f"{t / S:.1f} s: lost {sorted(a.lost)}"
        a.heard(3, t)
        # Due (the assigner then runs its round at once) exactly when the holder's loss is: not before,
        # and not again once it is counted.
        assert a.loss_due(t) == (t - last > S and 2 not in a.lost), f"{t / S:.1f} s"
        a.step(t)
        assert (2 in a.lost) == (t - last > S), f"{t / S:.1f} s: lost {sorted(a.lost)}"
        assert not a.loss_due(t)
    epoch = a.epoch
    assert epoch > (0, 0) and 2 not in a.winners.values()  # re-allocated once, without it
    t += S // 10
    a.receive(3, ClaimSet(epoch[0], epoch[1], (Claim(5, 50.0, 2),)), t)  # a stale relay of its claim
    assert a.winners.get(5) != 2 and 2 not in a.assignment()
    a.step(t)
    assert a.epoch == epoch  # no restart: the old time and the relay changed nothing
    a.heard(2, t + 1)  # news from it: it rejoins, and the allocation restarts with it
    assert 2 not in a.lost
    a.step(t + 2)
    assert a.epoch > epoch


def test_a_target_that_appears_restarts_the_allocation_and_is_taken() -> None:
    cost = np.array([[5.0, 9.0], [6.0, 4.0]])
    vehicles, _, _ = swarm(cost[:, :1].copy(), params=AuctionParams(eps_s=0.05, lost_after_s=100))
    ex = RoundExchange(vehicles, seed=4)
    ex.run_until_settled(50)
    assert ex.assignment() == {1: 101, 2: None}
    epoch = vehicles[1].epoch
    for vid, v in vehicles.items():  # only vehicle 1's map has confirmed it so far
        v.set_costs({101: cost[vid - 1, 0], 102: cost[vid - 1, 1]})
    vehicles[1].set_targets([101, 102], 0)
    for _ in range(3):
        ex.step()
    assert vehicles[2].epoch == vehicles[1].epoch > epoch  # the restart spread
    vehicles[2].set_targets([101, 102], 0)  # and now vehicle 2's map has it too
    assert ex.run_until_settled(50) is not None
    assert ex.assignment() == {1: 101, 2: 102}
