"""The swarm target mission: its search pattern, and its phases in a kinematic closed loop where the forward
camera's detections of the world's targets are made by projecting them (the bench camera's pinhole) and
geolocated by the mission itself."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from edge.core.missions.local_targets import LocalGreedyAssigner, LocalTargetMap
from edge.core.missions.search import (
    SearchArea,
    SearchPatternError,
    roster_index,
    search_waypoints,
    strip,
)
from edge.core.missions.swarm_targets import Assignment, SwarmTargets, SwarmTargetsParams
from hil.sim.world import Arena, Target, World, builtin_world
from tests.edge.core.swarm_mission_sim import (
    Kinematic,
    LossyBus,
    fly,
    swarm_assigners,
    true_target,
)

S = 1_000_000_000
AREA = SearchArea(0.0, 60.0, 0.0, 60.0)


# ----------------------------------------------------------------------------- the search pattern
@pytest.mark.parametrize("count", [1, 3, 5, 8])
def test_the_strips_cover_the_area_once_and_their_lanes_are_a_spacing_apart(count: int) -> None:
    strips = [strip(AREA, i, count) for i in range(count)]
    assert sum((s.e_max_m - s.e_min_m) * (s.n_max_m - s.n_min_m) for s in strips) == pytest.approx(3600.0)
    assert all(a.e_max_m == pytest.approx(b.e_min_m) for a, b in itertools.pairwise(strips))
    lanes: list[float] = []
    for i in range(count):
        wps = search_waypoints(AREA, i, count, 10.0, (0.0, 0.0))
        assert all(AREA.contains(p) for p in wps)
        lanes += sorted({e for _, e in wps})
        # A boustrophedon: lanes along north, each flown end to end, alternating.
        assert [n for n, _ in wps[:4]] == [0.0, 60.0, 60.0, 0.0] or len(wps) == 2
    gaps = np.diff(sorted(lanes))
    assert gaps.max() <= 10.0 + 1e-9
    assert lanes[0] <= 5.0 + 1e-9 and lanes[-1] >= 55.0 - 1e-9  # half a spacing from the edges


def test_the_search_starts_at_the_strip_end_nearest_the_vehicle() -> None:
    wps = search_waypoints(AREA, 0, 1, 20.0, (60.0, 60.0))
    assert wps[0] == pytest.approx((60.0, 50.0))
    tall = SearchArea(0.0, 90.0, 0.0, 30.0)  # cut across its longer side (north): lanes along east
    wps = search_waypoints(tall, 1, 3, 10.0, (0.0, 0.0))
    assert all(30.0 <= n <= 60.0 for n, _ in wps) and {e for _, e in wps} == {0.0, 30.0}


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: strip(AREA, 0, 0), r"count must be >= 1, got 0"),
        (lambda: strip(AREA, 3, 3), r"index 3 outside 0\.\.2"),
        (lambda: SearchArea(0.0, 0.0, 0.0, 1.0), r"must have n_max_m > n_min_m"),
        (lambda: SearchArea(0.0, math.nan, 0.0, 1.0), r"n_max_m must be finite"),
        (lambda: search_waypoints(AREA, 0, 1, 0.0, (0.0, 0.0)), r"lane_spacing_m must be a positive number"),
        (lambda: roster_index(4, [1, 2, 3]), r"vehicle 4 is not in the roster \[1, 2, 3\]"),
        (
            lambda: SwarmTargetsParams(0, 60, 0, 60, vehicle_index=2, vehicle_count=2),
            r"^vehicle_index: expected 0\.\.1 \(vehicle_count 2\), got 2$",
        ),
        (
            lambda: SwarmTargetsParams(0, 60, 5, 5),
            r"^area_e_max_m: expected more than area_e_min_m \(5\), got 5",
        ),
        (
            lambda: SwarmTargetsParams(0, 60, 0, 60, service_radius_m=0.0),
            r"^service_radius_m: expected a positive",
        ),
        (lambda: SwarmTargetsParams(0, 60, 0, 60, service_s=-1.0), r"^service_s: expected a number >= 0"),
        (lambda: SwarmTargetsParams(0, math.inf, 0, 60), r"^area_n_max_m: expected a finite number"),
        (
            lambda: SwarmTargetsParams(0, 60, 0, 60, target_height_m=math.nan),
            r"^target_height_m: expected a finite number >= 0 and below search_height_m \(6\), got nan",
        ),
        (lambda: SwarmTargetsParams(0, 60, 0, 60, target_height_m=math.inf), r"^target_height_m: .* got inf"),
        (lambda: SwarmTargetsParams(0, 60, 0, 60, target_height_m=-0.1), r"^target_height_m: .* got -0\.1"),
        (lambda: SwarmTargetsParams(0, 60, 0, 60, target_height_m=6.0), r"^target_height_m: .* got 6\.0"),
    ],
)
def test_bad_search_values_name_what_was_wrong(call: object, message: str) -> None:
    with pytest.raises(SearchPatternError, match=message):
        call()  # type: ignore[operator]


def test_the_roster_index_is_the_same_on_every_daemon() -> None:
    assert [roster_index(i, [7, 3, 5]) for i in (3, 5, 7)] == [0, 1, 2]


# ----------------------------------------------------------------------------- the closed loop
def target_world() -> World:
    """The built-in target field without its obstacles (the kinematic vehicles fly through them)."""
    w = builtin_world("targets")
    return World(
        "field",
        w.origin_lat_deg,
        w.origin_lon_deg,
        w.origin_alt_msl_m,
        Arena(-10, 80, -10, 80, 40),
        (),
        w.targets,
    )


@pytest.mark.slow  # a whole kinematic mission, 270-300 sim s: 5-10 s of CPU
def test_one_vehicle_searches_finds_services_every_target_and_lands_at_home() -> None:
    world = target_world()
    p = SwarmTargetsParams(0.0, 60.0, 0.0, 60.0, service_s=2.0)
    f = fly(world, [(0.0, 0.0)], [p], [LocalGreedyAssigner()], seed=1)
    (m,), (v,), t_end = f.missions, f.vehicles, f.t_end_s
    assert m.phase == "done", m.phase
    assert len(m.serviced_ids) == 6, m.summary()
    assert math.dist(v.pos, (0.0, 0.0)) <= p.home_radius_m
    # Each serviced track is one of the world's targets (the walker where it walked): the map put every
    # track within 1.5 m of a true target at its last fix.
    assigner = m.assigner
    assert isinstance(assigner, LocalGreedyAssigner)
    for tid in m.serviced_ids:
        tr = assigner.map.tracks[tid]
        truth = world.at(tr.last_t_ns / S).targets
        assert min(math.dist(tr.pos_ne_m, t.pos_ned_m[:2]) for t in truth) < 1.5, tr
    assert m.allocation_changes == 0 and t_end < 400.0


@pytest.mark.slow  # a whole kinematic mission, 270-300 sim s: 5-10 s of CPU
def test_greedy_vehicles_each_for_itself_service_every_target_and_some_twice() -> None:
    """Three vehicles, each on its own strip and its own map: every target is serviced, and a target a
    vehicle sees from its neighbour's strip is serviced by both (what the shared allocation is for)."""
    world = target_world()
    starts = [(0.0, 0.0), (0.0, 3.0), (0.0, 6.0)]
    params = [
        SwarmTargetsParams(0.0, 60.0, 0.0, 60.0, vehicle_index=i, vehicle_count=3, service_s=2.0)
        for i in range(3)
    ]
    f = fly(world, starts, params, [LocalGreedyAssigner() for _ in starts], seed=2)
    missions, vehicles = f.missions, f.vehicles
    assert all(m.phase == "done" for m in missions), [m.phase for m in missions]
    served = [true_target(world, t, ne) for m in missions for t, _, ne in m.services]
    assert max(err for _, err in served) < 1.5, served
    names = [name for name, _ in served]
    assert set(names) == {t.name for t in world.targets}
    assert len(names) > len(set(names)), f"no target serviced twice: {names}"
    for v, start in zip(vehicles, starts, strict=True):
        assert math.dist(v.pos, start) <= 0.5


class Scripted:
    """An assigner that hands out a fixed sequence of assignments by time (to walk the phases)."""

    def __init__(self, plan: list[tuple[float, Assignment | None]]) -> None:
        self.plan = plan
        self.serviced_at: list[tuple[int, int]] = []

    def note_frame(self, t_ns: int, own_ne_m: tuple[float, float], fixes: object, sees: object) -> None:
        return

    def assignment(self, t_ns: int, own_ne_m: tuple[float, float]) -> Assignment | None:
        now = [a for t, a in self.plan if t * S <= t_ns]
        current = now[-1] if now else None
        if current is not None and any(tid == current.target_id for _, tid in self.serviced_at):
            return None
        return current

    def serviced(self, t_ns: int, target_id: int) -> None:
        self.serviced_at.append((t_ns, target_id))


def test_a_reallocation_mid_transit_is_counted_and_flown() -> None:
    a, b = Assignment(1, (10.0, 0.0)), Assignment(2, (0.0, 10.0))
    assigner = Scripted([(0.0, a), (4.0, b)])
    m = SwarmTargets(SwarmTargetsParams(0.0, 60.0, 0.0, 60.0, service_s=3.0), assigner)
    v = Kinematic([0.0, 0.0], height=6.0, mode=4, armed=True)
    m.phase = "takeoff"
    notes = []
    t = 0.0
    while t < 40.0 and m.phase not in ("landing", "done"):
        out = m.step(v.view(t, None))
        if out.note:
            notes.append((round(t, 1), out.phase, out.note))
        v.apply(out, 0.1)
        t += 0.1
    phases = [p for _, p, _ in notes]
    assert phases[:3] == ["search", "transit", "transit"], notes
    assert "assigned target 1 -> target 2" in notes[2][2]
    assert m.allocation_changes == 1 and m.serviced_ids == [2]
    assert [tid for _, tid in assigner.serviced_at] == [2]


def flown_notes(m: SwarmTargets, v: Kinematic, until_s: float) -> list[tuple[float, str, str]]:
    notes = []
    t = 0.0
    while t < until_s and m.phase not in ("landing", "done"):
        out = m.step(v.view(t, None))
        if out.note:
            notes.append((round(t, 1), out.phase, out.note))
        v.apply(out, 0.1)
        t += 0.1
    return notes


def test_leaving_the_radius_restarts_the_hold_and_a_lost_target_is_looked_for() -> None:
    """The target jumps 3 m away 1 s into the hold (a walker the map corrected): back to transit, and the
    service needs a whole service_s again; then target 2 is withdrawn for good: grace, look around, search."""
    here, moved = Assignment(1, (4.0, 0.0)), Assignment(1, (4.0, 3.0))
    other = Assignment(2, (58.0, 58.0))  # too far to reach before it is withdrawn
    m = SwarmTargets(SwarmTargetsParams(0.0, 60.0, 0.0, 60.0, service_s=3.0), Scripted([]))
    v = Kinematic([0.0, 0.0], height=6.0, mode=4, armed=True)
    m.phase = "takeoff"
    t_service: list[float] = []

    class Jumpy(Scripted):
        def assignment(self, t_ns: int, own_ne_m: tuple[float, float]) -> Assignment | None:
            if any(tid == 1 for _, tid in self.serviced_at):
                return other if t_ns < 30 * S else None
            if m.phase == "service" and not t_service:
                t_service.append(t_ns / S)
            return moved if t_service and t_ns / S >= t_service[0] + 1.0 else here

    m.assigner = Jumpy([])
    notes = flown_notes(m, v, 60.0)
    phases = [p for _, p, _ in notes]
    i = phases.index("service")
    assert phases[i + 1] == "transit" and "hold restarts" in notes[i + 1][2], notes
    t_done = next(t for t, _, n in notes if "target 1 serviced" in n)
    t_back = next(t for t, p, _ in notes[i + 2 :] if p == "service")
    assert t_done - t_back == pytest.approx(3.0, abs=0.15)
    assert m.serviced_ids == [1]
    lost = next(k for k, (_, p, _) in enumerate(notes) if p == "reacquire")
    assert notes[lost][0] == pytest.approx(31.0, abs=0.15)  # withdrawn at 30 s, believed 1 s later
    assert notes[lost + 1][1] == "search" and notes[lost + 1][0] == pytest.approx(36.0, abs=0.15)


def test_the_local_map_confirms_after_k_fixes_and_forgets_a_false_positive() -> None:
    from edge.core.estimation.geolocation import GroundFix

    cov = ((0.04, 0.0), (0.0, 0.04))
    m = LocalTargetMap()
    for k in range(3):
        m.add(GroundFix(k * S // 10, "target", 0.9, (5.0 + 0.05 * k, 5.0), cov, 0.5, 8.0))
    m.add(GroundFix(S // 10, "target", 0.9, (20.0, 20.0), cov, 0.5, 8.0))  # a decoy seen once
    assert [tr.fixes for tr in m.confirmed()] == [3]
    m.prune(10 * S)
    assert len(m.tracks) == 1
    assert m.add(GroundFix(0, "target", 0.9, (math.nan, 0.0), cov, 0.5, 8.0)) is None
    assert m.add(GroundFix(0, "target", 0.9, (1.0, 0.0), ((0.0, 0.0), (0.0, 0.0)), 0.5, 8.0)) is None
    assert m.dropped_fixes == 2


@pytest.mark.slow  # a whole kinematic mission, 270-300 sim s: 5-10 s of CPU
def test_a_decoy_seen_on_a_few_frames_is_never_serviced() -> None:
    """The detector takes a patch of ground 10 m ahead for a target on four frames (0.4 s) as the search
    starts: the track is confirmed and assigned, but when the camera looks there again it sees nothing,
    the track dies (negative evidence) and the vehicle goes on: every real target serviced, the decoy not."""
    world = target_world()
    decoy = Target("decoy", "target", (10.0, 6.0, -0.5), 1.0)
    p = SwarmTargetsParams(0.0, 60.0, 0.0, 60.0, service_s=2.0)
    f = fly(world, [(0.0, 0.0)], [p], [LocalGreedyAssigner()], seed=3, decoy=(7.0, 7.4, decoy))
    (m,) = f.missions
    assert m.phase == "done"
    served = [true_target(world, t, ne) for t, _, ne in m.services]
    assert sorted(name for name, _ in served) == sorted(t.name for t in world.targets)
    assert all(math.dist(ne, decoy.pos_ned_m[:2]) > 2.0 for _, _, ne in m.services)
    assert m.allocation_changes == 1 and 1 not in m.serviced_ids  # the decoy's track, assigned then dropped


def test_swarm_assigners_share_their_fixes_and_split_the_targets_over_the_peer_link() -> None:
    """Two daemons' assigners: each sees one of two targets; their observations and claims travel on the
    bus; within a few rounds each holds a different target (the nearer), the same id on both maps, and a
    service by one is known to the other."""
    from edge.core.estimation.geolocation import GroundFix

    a, b = swarm_assigners(2, 2.0)
    bus = LossyBus([a, b], 0.0, 0)
    where = [Kinematic([0.0, 0.0]), Kinematic([0.0, 20.0])]
    cov = ((0.04, 0.0), (0.0, 0.04))
    got: dict[int, int | None] = {}
    for k in range(20):
        t = k * S // 10
        a.note_frame(
            t,
            (0.0, 0.0),
            [GroundFix(t, "target", 0.9, (10.0, 20.0), cov, 0.5, 10.0)],
            lambda ne, h=None: False,
        )
        b.note_frame(
            t,
            (0.0, 20.0),
            [GroundFix(t, "target", 0.9, (10.0, 0.0), cov, 0.5, 10.0)],
            lambda ne, h=None: False,
        )
        got = {}
        for x, v in ((a, where[0]), (b, where[1])):
            asg = x.assignment(t, (v.pos[0], v.pos[1]))
            got[x.vehicle_id] = None if asg is None else asg.target_id
        bus.step(k / 10, where)
    assert {tr.track_id for tr in a.map.confirmed()} == {tr.track_id for tr in b.map.confirmed()}
    assert len(a.map.confirmed()) == 2
    ta, tb = got[1], got[2]
    assert ta is not None and tb is not None and ta != tb
    assert a.map.track(ta).pos_ned_m[:2] == pytest.approx((10.0, 0.0), abs=0.1)  # type: ignore[union-attr]
    a.serviced(2 * S, ta)
    for k in range(20, 25):
        a.assignment(k * S // 10, (0.0, 0.0))
        b.assignment(k * S // 10, (0.0, 20.0))
        bus.step(k / 10, where)
    assert ta in b.auction.serviced and a.assignment(3 * S, (0.0, 0.0)) is None
    assert bus.lost == 0 and bus.sent > 0


def test_a_swarm_track_looked_at_without_a_fix_is_refuted_until_a_fix_comes_again() -> None:
    """SwarmAssigner's negative evidence: a confirmed target is assigned; five frames that look where it is
    and fix nothing refute it (out of the allocation); a peer's fix of it brings it back. Frames that do
    not look there, or a fix between the misses, do not count. Before, the assigner ignored `sees`: a
    decoy seen on four frames was flown to and serviced (hil.bench.swarm_mission's decoy flight)."""
    from edge.core.estimation.geolocation import GroundFix
    from edge.core.missions.swarm_assigner import SwarmAssignerParams
    from edge.core.types import GeoObservation, PeerTargets

    a, _ = swarm_assigners(2, 2.0)  # vehicle 2: the peer whose fix comes later
    cov = ((0.04, 0.0), (0.0, 0.04))
    t = 0

    def frame(fixed: bool, looks: bool) -> None:
        nonlocal t
        t += S // 5
        fixes = [GroundFix(t, "target", 0.9, (10.0, 0.0), cov, 0.5, 8.0)] if fixed else []
        a.note_frame(t, (0.0, 0.0), fixes, lambda ne, h=None: looks)

    def held() -> int | None:
        nonlocal t
        for _ in range(5):  # a second of rounds: the assigner's settle_s
            t += S // 5
            got = a.assignment(t, (0.0, 0.0))
        return None if got is None else got.target_id

    for _ in range(3):
        frame(True, True)
    tid = held()
    assert tid is not None
    for k in range(8):  # looking elsewhere, and four misses broken by a fix: not refuted
        frame(k == 4, k < 4)
    for _ in range(4):
        frame(False, True)
    assert tid not in a.refuted and held() == tid
    frame(False, True)  # the fifth miss in a row
    assert tid in a.refuted and held() is None and tid not in a.auction.targets
    c3 = ((0.04, 0.0, 0.0), (0.0, 0.04, 0.0), (0.0, 0.0, 0.04))
    a.peer_input(PeerTargets(t, 2, (GeoObservation(t, 2, 0, (10.0, 0.0, -0.5), c3, 0.9, tid),)))
    assert tid not in a.refuted and held() == tid
    with pytest.raises(ValueError, match="max_misses must be >= 1, got 0"):
        SwarmAssignerParams(max_misses=0)


@pytest.mark.parametrize("height_m", [4.0, 2.5])
def test_a_raised_track_is_looked_for_at_its_own_height(height_m: float) -> None:
    """The negative evidence looks for a 3-D track where it is, not on the ground below it: the JSBSim
    decoy flight (seed 1) had an obstacle taken for a target on three frames, fixed at the height band's
    4 m top 2-3 m ahead of the vehicle; looked for on the ground there (below the forward camera's view)
    it was never refuted, was flown to and serviced 8.4 m from any target. Here five frames of the bench's
    camera (45 degrees down, 6 m up) look 1.5 m ahead and fix nothing: the raised track is refuted, a
    ground track at the same place (out of view) is not. Before, both stayed."""
    from edge.core.estimation.geolocation import CapturePose, GeolocationParams, GroundFix, in_view

    gp = GeolocationParams(focal_px=160.0)  # 320 px across 90 degrees, as the bench's camera
    yaw = 0.5
    pos = (14.6, 11.2)
    ahead = (pos[0] + 1.5 * math.cos(yaw), pos[1] + 1.5 * math.sin(yaw))
    cov2 = ((0.04, 0.0), (0.0, 0.04))
    cov3 = ((0.04, 0.0, 0.0), (0.0, 0.04, 0.0), (0.0, 0.0, 0.04))
    a, _ = swarm_assigners(2, 2.0)
    ground, _ = swarm_assigners(2, 2.0)
    t = 0

    def frame(fixed: bool) -> None:
        nonlocal t
        t += S // 5
        pose = CapturePose(t, pos, 6.0, (0.0, 0.0, yaw))

        def sees(ne: tuple[float, float], h: float | None = None, /) -> bool:
            return in_view(pose, gp, ne, gp.view_height_m if h is None else h)

        up = (ahead[0], ahead[1], -height_m)
        fix = GroundFix(t, "target", 0.9, ahead, cov2, height_m, 1.5, up, cov3)
        low = GroundFix(t, "target", 0.9, ahead, cov2, 0.5, 1.5)
        a.note_frame(t, pos, [fix] if fixed else [], sees)
        ground.note_frame(t, pos, [low] if fixed else [], sees)

    for _ in range(3):
        frame(True)
    (raised,) = a.map.confirmed()
    (low,) = ground.map.confirmed()
    assert raised.pos_ned_m[2] == pytest.approx(-height_m, abs=0.01)
    for _ in range(5):
        frame(False)
    assert raised.track_id in a.refuted
    assert low.track_id not in ground.refuted  # under the camera: not looked at
    assert a.assignment(t, pos) is None


def test_an_assignment_outside_the_search_area_is_refused_and_counted() -> None:
    """A track carried off (a bad velocity, a bad fix) is never flown to: the search goes on."""
    far = Assignment(1, (60.0 + 6.0, 30.0))  # 6 m outside, beyond the 5 m margin
    m = SwarmTargets(SwarmTargetsParams(0.0, 60.0, 0.0, 60.0), Scripted([(0.0, far)]))
    v = Kinematic([0.0, 0.0], height=6.0, mode=4, armed=True)
    m.phase = "takeoff"
    notes = flown_notes(m, v, 5.0)
    assert [p for _, p, _ in notes] == ["search"] and m.current is None
    assert m.refused_assignments > 0


@pytest.mark.parametrize("rename_after_s", [0.0, 1.5])
def test_a_track_renamed_under_way_stays_the_same_target_to_the_mission(rename_after_s: float) -> None:
    """A daemon's own track of a target is renamed (a peer's observation of it, with the peer's smaller
    id, reaches the map: the map's id rule) while its vehicle flies to it (rename_after_s 0: the tick
    it is first given) or holds over it (1.5 s into the hold): the mission keeps flying and holding
    under the id it was given, no allocation change, the hold ends service_s after it began, and the
    service marks the track under its new id too, so no vehicle is given it again. Before, the rename
    dropped the assignment for the settle time (0.6 s), then gave the new id: an allocation change, a
    new transit and a hold restarted (on the kinematic mission_field swarm, N = 5, the last target's
    track was renamed twice and its vehicle sat 0.9 s in the mission's reacquire)."""
    from edge.core.estimation.geolocation import GroundFix
    from edge.core.types import GeoObservation, PeerTargets

    _, b = swarm_assigners(2, 2.0)  # vehicle 2: its own ids are the larger ones
    m = SwarmTargets(SwarmTargetsParams(0.0, 60.0, 0.0, 60.0, service_s=3.0), b)
    v = Kinematic([0.0, 0.0], height=6.0, mode=4, armed=True)
    m.phase = "takeoff"
    cov = ((0.04, 0.0), (0.0, 0.04))
    c3 = ((0.04, 0.0, 0.0), (0.0, 0.04, 0.0), (0.0, 0.0, 0.04))
    target = (8.0, 4.0)
    given: int | None = None
    hold_t: float | None = None
    renamed_t: float | None = None
    notes: list[tuple[float, str, str]] = []
    for k in range(300):
        t_s = k / 10
        t = k * S // 10
        b.heard(1, t)
        b.note_peer(1, (0.0, 30.0))
        if k % 2 == 0:  # a 5 Hz camera that sees the target every frame
            fix = GroundFix(t, "target", 0.9, target, cov, 0.5, 8.0)
            b.note_frame(t, (v.pos[0], v.pos[1]), [fix], lambda ne, h=None: False)
        out = m.step(v.view(t_s, None))
        if out.note:
            notes.append((round(t_s, 1), out.phase, out.note))
        v.apply(out, 0.1)
        if given is None and m.current is not None:
            given = m.current.target_id
        if hold_t is None and m.phase == "service":
            hold_t = t_s
        due = hold_t if rename_after_s else (t_s if given is not None else None)
        if renamed_t is None and due is not None and t_s >= due + rename_after_s:
            peer = GeoObservation(t, 1, 0, (*target, -0.5), c3, 0.9, 0)
            b.peer_input(PeerTargets(t, 1, (peer,)))
            renamed_t = t_s
        if m.services:
            break
    assert given is not None and renamed_t is not None and hold_t is not None, notes
    now = b.map.current_id(given)
    assert now is not None and now != given, "the peer's observation renamed the track"
    assert m.allocation_changes == 0, notes
    assert [tid for _, tid, _ in m.services] == [given], notes
    assert m.services[0][0] / S - hold_t == pytest.approx(3.0, abs=0.15), notes
    assert now in b.auction.serviced and b.map.track(now).serviced  # type: ignore[union-attr]
    for k in range(300, 320):
        assert b.assignment(k * S // 10, (v.pos[0], v.pos[1])) is None


@pytest.mark.parametrize("how", ["given_away", "refuted"])
def test_a_target_given_to_a_peer_is_no_reacquire_but_a_lost_one_is(how: str) -> None:
    """Vehicle 2 flies to the target its camera found; then either vehicle 1 comes to hover beside it (the
    auction gives it to vehicle 1: vehicle 2 goes straight back to its search) or vehicle 2's frames look
    at it and fix nothing (refuted, the track lost: vehicle 2 holds and looks around, reacquire). Before,
    both were a reacquire: on the JSBSim mission_field swarm (N = 5, seed 1) a vehicle that lost a
    contended target held and turned for reacquire_s (5 s) and found nothing of its own."""
    from edge.core.estimation.geolocation import GroundFix

    a, b = swarm_assigners(2, 2.0)
    bus = LossyBus([a, b], 0.0, 0)
    m = SwarmTargets(SwarmTargetsParams(0.0, 60.0, 0.0, 60.0, service_s=3.0), b)
    va, vb = Kinematic([0.0, 40.0], height=6.0), Kinematic([0.0, 0.0], height=6.0, mode=4, armed=True)
    m.phase = "takeoff"
    cov = ((0.04, 0.0), (0.0, 0.04))
    target = (14.0, 4.0)
    notes: list[tuple[float, str, str]] = []
    changed_t: float | None = None
    for k in range(150):
        t_s, t = k / 10, k * S // 10
        if k % 2 == 0:  # b's 5 Hz camera: sees the target until the change; then, refuted, looks and misses
            looks = how == "refuted" and changed_t is not None
            fixes = [] if changed_t is not None else [GroundFix(t, "target", 0.9, target, cov, 0.5, 8.0)]
            b.note_frame(t, (vb.pos[0], vb.pos[1]), fixes, lambda ne, h=None, looks=looks: looks)
        a.assignment(t, (va.pos[0], va.pos[1]))
        out = m.step(vb.view(t_s, None))
        if out.note:
            notes.append((round(t_s, 1), out.phase, out.note))
        vb.apply(out, 0.1)
        if changed_t is None and m.phase == "transit" and t_s > 2.0:
            changed_t = t_s
            if how == "given_away":
                va.pos = [target[0], target[1] + 1.0]  # hovering beside it: the cheaper vehicle
        bus.step(t_s, [va, vb])
        if changed_t is not None and m.phase in ("search", "reacquire") and t_s > changed_t:
            break
    assert changed_t is not None, notes
    last = notes[-1]
    if how == "given_away":
        assert a.auction.assigned_target() is not None and b.auction.assigned_target() is None
        assert last[1] == "search" and "given to another vehicle" in last[2], notes
    else:
        assert b.refuted and last[1] == "reacquire" and "looking around" in last[2], notes
    assert m.allocation_changes == 1 and not m.services
