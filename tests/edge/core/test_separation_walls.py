"""Separation: the walls. The filter never adds motion towards a ranger return (edge.core.separation,
"The walls"): on the lockstep swarm exploration bench a peer to the north pushed a vehicle at 1.7 m/s into
the warehouse's south wall."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from edge.core.estimation.peers import PeerTrack
from edge.core.safety import SafetyLayer, SafetyParams, SafetyView, scan_obstacles
from edge.core.separation import filter_velocity, obstacle_rows
from edge.core.types import Cov3, ObstacleScan, Setpoint, Vec3

NS = 1_000_000_000
T_NS = 100 * NS
PARAMS = SafetyParams(max_speed_mps=3.0, separation_keep_right=0.0)
SEP = PARAMS.separation()
OWN: Vec3 = (0.5, 5.6, -3.0)
"""Half a metre north of the warehouse's south wall (north 0), as vehicle 2 of seed 1 was."""


def cov(sigma: float) -> Cov3:
    s = sigma * sigma
    return ((s, 0.0, 0.0), (0.0, s, 0.0), (0.0, 0.0, s))


def track(peer: int, pos: Vec3, vel: Vec3 = (0.0, 0.0, 0.0)) -> PeerTrack:
    return PeerTrack(peer, T_NS, pos, vel, cov(0.05), cov(0.05), T_NS, T_NS, None, None, 0.0)


def south_wall_scan(distance_m: float, t_ns: int = T_NS) -> ObstacleScan:
    """Nine rangers, 22.5 deg apart round the nose (yaw 0: facing north); the one straight back sees the
    wall, the rest nothing."""
    angles = tuple(math.radians(a) for a in (-90, -67.5, -45, -22.5, 0, 22.5, 45, 67.5, 180))
    return ObstacleScan(t_ns, angles, (None,) * 8 + (distance_m,), 8.0)


def view(obstacles: tuple[tuple[float, float, float], ...], peers: tuple[PeerTrack, ...]) -> SafetyView:
    return SafetyView(T_NS, True, OWN[:2], 3.0, True, True, OWN, 0.05, peers, obstacles)


PEER_NORTH = track(1, (OWN[0] + 1.5, OWN[1] - 0.2, -3.0), (0.0, -1.6, 0.0))
"""A peer 1.5 m to the north, inside the 2 m keep-out (the bench's vehicle 1 at 8.4 s)."""


def test_a_peer_inside_the_keepout_does_not_push_the_vehicle_into_a_wall_behind_it() -> None:
    layer = SafetyLayer(PARAMS)
    desired = Setpoint(T_NS, (1.4, -0.4, 0.0))
    blind = layer.apply(view((), (PEER_NORTH,)), desired)
    assert blind.setpoint is not None and blind.setpoint.vel_ned_mps is not None
    assert blind.setpoint.vel_ned_mps[0] < -0.5  # without the scan: south, into the wall
    walls = scan_obstacles(south_wall_scan(0.5), 0.0, T_NS)
    seen = SafetyLayer(PARAMS).apply(view(walls, (PEER_NORTH,)), desired)
    assert seen.setpoint is not None and seen.setpoint.vel_ned_mps is not None
    assert seen.setpoint.vel_ned_mps[0] >= -1e-6  # nothing towards a wall inside the stop distance
    assert seen.separation is not None and seen.separation.changed
    assert "separation" in seen.reason


def test_the_safety_params_set_the_walls_and_within_zero_the_filter_does_not_see_them() -> None:
    """`separation_obstacle_within_m` / `_stop_m` (the daemon's [safety] keys) reach the filter: within 0
    it is blind to the wall as before the walls were added; a stop distance past the wall holds the
    vehicle off it even at 2 m."""
    walls = scan_obstacles(south_wall_scan(0.5), 0.0, T_NS)
    desired = Setpoint(T_NS, (1.4, -0.4, 0.0))
    blind = SafetyLayer(replace(PARAMS, separation_obstacle_within_m=0.0)).apply(
        view(walls, (PEER_NORTH,)), desired
    )
    assert blind.setpoint is not None and blind.setpoint.vel_ned_mps is not None
    assert blind.setpoint.vel_ned_mps[0] < -0.5
    far = scan_obstacles(south_wall_scan(2.0), 0.0, T_NS)
    pushed = SafetyLayer(PARAMS).apply(view(far, (PEER_NORTH,)), desired)
    assert pushed.setpoint is not None and pushed.setpoint.vel_ned_mps is not None
    assert pushed.setpoint.vel_ned_mps[0] < -0.3  # 2 m off, 1 m beyond the default stop: some room
    kept = SafetyLayer(replace(PARAMS, separation_obstacle_stop_m=2.5)).apply(
        view(far, (PEER_NORTH,)), desired
    )
    assert kept.setpoint is not None and kept.setpoint.vel_ned_mps is not None
    assert kept.setpoint.vel_ned_mps[0] >= -1e-6


def test_towards_a_wall_beyond_the_stop_distance_at_most_gamma_times_the_room_left() -> None:
    walls = scan_obstacles(south_wall_scan(1.3), 0.0, T_NS)
    r = filter_velocity(
        T_NS, (1.4, -0.4, 0.0), OWN, 0.05, [PEER_NORTH], SEP, own_height_m=3.0, obstacles=walls
    )
    allowed = SEP.gamma_per_s * (1.3 - SEP.obstacle_stop_m)
    assert r.filtered_ned_mps[0] >= -allowed - 1e-6
    free = filter_velocity(T_NS, (1.4, -0.4, 0.0), OWN, 0.05, [PEER_NORTH], SEP, own_height_m=3.0)
    assert free.filtered_ned_mps[0] < -allowed - 0.1  # the row binds: without it, faster south


def test_the_missions_own_motion_towards_a_wall_passes_unchanged() -> None:
    # The mission's ranger brake decides its speed; the filter only adds nothing towards the wall.
    walls = scan_obstacles(south_wall_scan(0.8), 0.0, T_NS)
    far_peer = track(1, (OWN[0] + 10.0, OWN[1], -3.0))
    r = filter_velocity(T_NS, (-0.5, 0.0, 0.0), OWN, 0.05, [far_peer], SEP, own_height_m=3.0, obstacles=walls)
    assert r.filtered_ned_mps == (-0.5, 0.0, 0.0) and not r.changed


def test_a_wall_beyond_reach_of_the_filter_changes_nothing() -> None:
    walls = scan_obstacles(south_wall_scan(SEP.obstacle_within_m + 0.5), 0.0, T_NS)
    a = filter_velocity(
        T_NS, (1.4, -0.4, 0.0), OWN, 0.05, [PEER_NORTH], SEP, own_height_m=3.0, obstacles=walls
    )
    b = filter_velocity(T_NS, (1.4, -0.4, 0.0), OWN, 0.05, [PEER_NORTH], SEP, own_height_m=3.0)
    assert a.filtered_ned_mps == b.filtered_ned_mps


def test_scan_obstacles_turns_body_angles_by_the_heading_and_drops_what_is_no_return() -> None:
    scan = ObstacleScan(
        T_NS,
        (0.0, math.pi / 2, 0.1, 0.2, 0.3, 0.4, float("nan")),
        (2.0, 3.0, None, float("nan"), float("inf"), 8.0, 1.0),
        8.0,
    )
    out = scan_obstacles(scan, math.pi / 2, T_NS)  # facing east
    assert len(out) == 2  # None, NaN, inf, at the reach, a NaN angle: none of them a return
    assert np.allclose(out[0], (0.0, 1.0, 2.0), atol=1e-12)  # the nose: east
    assert np.allclose(out[1], (-1.0, 0.0, 3.0), atol=1e-12)  # 90 deg clockwise of east: south
    negative = ObstacleScan(T_NS, (0.0,), (-1.0,), 8.0)
    assert scan_obstacles(negative, 0.0, T_NS) == ()
    assert scan_obstacles(scan, None, T_NS) == ()
    assert scan_obstacles(scan, float("nan"), T_NS) == ()
    assert scan_obstacles(None, 0.0, T_NS) == ()
    assert scan_obstacles(scan, 0.0, T_NS + NS) == ()  # a second old: stale


def test_obstacle_rows_skip_bad_directions_and_distances() -> None:
    u = np.array([1.0, 0.0, 0.0])
    bad = [(float("nan"), 0.0, 1.0), (0.0, 0.0, 1.0), (1.0, 0.0, float("inf")), (1.0, 0.0, float("nan"))]
    W, w = obstacle_rows(u, bad, SEP)
    assert W.shape == (0, 3) and w.shape == (0,)
    W, w = obstacle_rows(u, [(2.0, 0.0, 0.5)], SEP)  # not unit: normalised
    assert np.allclose(W, [[-1.0, 0.0, 0.0]]) and np.allclose(w, [-1.0])  # the mission's own 1 m/s kept
