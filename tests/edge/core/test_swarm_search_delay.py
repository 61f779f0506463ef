"""The search in the allocation (issue 20): a vehicle still searching its strip pays, on a target, the time
its search is delayed by flying there and servicing it, so a target beside a peer's lane goes to that peer
rather than to a vehicle a little nearer whose own lane runs elsewhere; and a vehicle that turned off to a
target just before a corner of its search does not fly back to that corner afterwards. On the kinematic
mission_field swarm (tests.edge.core.swarm_field_sim, N = 3) the walker was found 9 s late: its lane's
vehicle, back from its first target, flew 10 m back down its lane to the lane's start."""

from __future__ import annotations

import math

import pytest

from edge.core.allocation.cost import CostModel, CostParams
from edge.core.allocation.paths import PathPlanner
from edge.core.estimation.geolocation import GroundFix
from edge.core.missions.search import SearchArea, passed_waypoints, remaining_m, search_delay_m
from edge.core.missions.swarm_assigner import SwarmAssigner, SwarmSearch
from edge.core.missions.swarm_targets import Assignment, SwarmTargets, SwarmTargetsParams
from tests.edge.core.swarm_mission_sim import Kinematic

S = 1_000_000_000
AREA = SearchArea(0.0, 40.0, 0.0, 40.0)
LANE = [(0.0, 10.0), (40.0, 10.0)]


def test_the_search_delay_of_a_target_is_the_detour_it_adds_to_what_is_left_of_the_search() -> None:
    here = (10.0, 10.0)
    assert remaining_m(here, LANE, 1) == pytest.approx(30.0)
    assert remaining_m(here, LANE, 2) == 0.0
    # Ahead on the lane: no delay; 4 m beside it: out and back on the way (2 x 4 m less the shortcut).
    assert search_delay_m(here, (25.0, 10.0), LANE, 1, 5.0) == pytest.approx(0.0)
    beside = search_delay_m(here, (20.0, 14.0), LANE, 1, 5.0)
    assert beside == pytest.approx(math.hypot(10, 4) + math.hypot(20, 4) - 30.0)
    # Behind it: there and back again.
    assert search_delay_m(here, (4.0, 10.0), LANE, 1, 5.0) == pytest.approx(12.0)
    # Nothing left to search: no delay, the vehicle pays its flight alone.
    assert search_delay_m(here, (20.0, 14.0), LANE, 2, 5.0) == 0.0
    # Turned off 3 m before the lane's start: that corner is passed (leave radius 5 m), the search goes on
    # up the lane from the target; within the waypoint radius (1 m) alone it would fly back to it.
    near = (-3.0, 10.0)
    assert passed_waypoints(near, LANE, 0, 1.0) == 0 and passed_waypoints(near, LANE, 0, 5.0) == 1
    assert search_delay_m(near, (10.0, 8.0), LANE, 0, 5.0) == pytest.approx(
        math.hypot(13, 2) + math.hypot(30, 2) - 43.0
    )


def _flown(search: SwarmSearch | None) -> dict[int, int | None]:
    """Vehicles 1 (lane e = 10) and 2 (lane e = 30) of a 40 x 40 m area, each up its lane; vehicle 1 is at
    (18, 10), vehicle 2 at (4, 30), when vehicle 1's camera fixes a target at (24, 25): 16.2 m from vehicle
    1 (18 m off its lane) and 20.6 m from vehicle 2 (5 m beside its lane, ahead). What each daemon's auction
    gives each vehicle after 3 s of rounds over a lossless link."""
    costs = CostModel(PathPlanner(()), CostParams(cruise_speed_mps=2.0))
    a = {v: SwarmAssigner(v, [1, 2], costs, search=search) for v in (1, 2)}
    path = {1: [(-4.0, 10.0), (0.0, 10.0), (18.0, 10.0)], 2: [(-4.0, 30.0), (0.0, 30.0), (4.0, 30.0)]}
    cov = ((0.04, 0.0), (0.0, 0.04))
    target = (24.0, 25.0)
    for k in range(40):
        t = k * S // 10
        pos = {v: path[v][min(k // 3, 2)] for v in (1, 2)}
        for v, other in ((1, 2), (2, 1)):
            a[v].heard(other, t)
            a[v].note_peer(other, pos[other])
        if 6 <= k < 10:
            a[1].note_frame(
                t, pos[1], [GroundFix(t, "target", 0.9, target, cov, 0.5, 8.0)], lambda ne, h=None: False
            )
        for v in (1, 2):
            a[v].assignment(t, pos[v])
        for v, other in ((1, 2), (2, 1)):
            for msg in a[v].take_outbox():
                a[other].peer_input(msg)
    return {v: a[v].auction.assigned_target() for v in (1, 2)}


def test_a_target_beside_a_peer_s_lane_goes_to_that_peer_not_to_a_nearer_vehicle_off_its_own() -> None:
    """By flight time alone vehicle 1 takes it (8.1 s against 10.3 s) and leaves its lane 18 m behind; with
    the search priced, vehicle 1 would delay its search 8.1 s + 3 s of service, vehicle 2 0.7 s + 3 s."""
    before = _flown(None)
    assert before[1] is not None and before[2] is None
    search = SwarmSearch(AREA, 20.0, 1.0, 10.0, 3.0, 2.0)
    after = _flown(search)
    assert after[2] is not None and after[1] is None
    assert after[2] == before[1]


def test_a_vehicle_whose_search_is_done_pays_its_flight_alone() -> None:
    """Past its lane's last waypoint a vehicle has nothing left to delay: its own cost of a target is the
    flight time (and the peer searching still pays its delay)."""
    costs = CostModel(PathPlanner(()), CostParams(cruise_speed_mps=2.0, crowd_cost_s=0.0))
    search = SwarmSearch(AREA, 20.0, 1.0, 10.0, 3.0, 2.0)
    b = SwarmAssigner(1, [1, 2], costs, search=search)
    cov = ((0.04, 0.0), (0.0, 0.04))
    target = (30.0, 20.0)
    own = [(-4.0, 10.0), (0.0, 10.0), (40.0, 10.0)] + [(40.0, 10.0)] * 5
    peer = [(-4.0, 30.0), (0.0, 30.0)] + [(10.0, 30.0)] * 6
    for k, (here, there) in enumerate(zip(own, peer, strict=True)):
        t = k * S // 5  # a round each
        b.heard(2, t)
        b.note_peer(2, there)
        b.note_frame(t, here, [GroundFix(t, "target", 0.9, target, cov, 0.5, 8.0)], lambda ne, h=None: False)
        b.assignment(t, here)
    tid = next(iter(b.auction.costs))
    assert b.search_progress(1) == ([(0.0, 10.0), (40.0, 10.0)], 2)
    assert b.auction.costs[tid] == pytest.approx(math.dist((40.0, 10.0), target) / 2.0)
    estimated = b.auction.view[2][tid]
    flight = math.dist((10.0, 30.0), target) / 2.0
    delay = search_delay_m((10.0, 30.0), target, [(0.0, 30.0), (40.0, 30.0)], 1, 10.0) / 2.0
    assert delay > 0 and estimated == pytest.approx(flight + delay + 3.0)


def test_back_from_a_target_taken_just_before_its_lane_s_start_the_vehicle_goes_on_up_the_lane() -> None:
    """The vehicle turns off to a target 2.5 m before its lane's first waypoint (0, 10); after the service
    it flies on up the lane (to (60, 10)), never south of the target again. Before, it flew back to (0, 10)
    first: 10 m back down the ground its camera had seen."""
    p = SwarmTargetsParams(0.0, 60.0, 0.0, 60.0, lane_spacing_m=20.0, service_s=3.0)
    given = Assignment(1, (10.0, 12.0))

    class Once:
        served = False

        def note_frame(self, *a: object) -> None:
            return

        def assignment(self, t_ns: int, own: tuple[float, float]) -> Assignment | None:
            return None if self.served or t_ns < 1 * S else given

        def serviced(self, t_ns: int, target_id: int) -> None:
            self.served = True

    m = SwarmTargets(p, Once())
    v = Kinematic([-4.0, 10.0], height=6.0, mode=4, armed=True)
    m.phase = "takeoff"
    t, after, served_t = 0.0, [], None
    while t < 30.0 and m.phase not in ("landing", "done", "return"):
        out = m.step(v.view(t, None))
        v.apply(out, 0.1)
        if m.services and served_t is None:
            served_t = t
        if served_t is not None:
            after.append(tuple(v.pos))
        t += 0.1
    assert served_t is not None and m.waypoints[:2] == [(0.0, 10.0), (60.0, 10.0)]
    assert min(n for n, _ in after) >= 9.0
    assert m.next_waypoint == 1 and max(n for n, _ in after) > 30.0
