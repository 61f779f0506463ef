"""The exploration mission: take off, explore the mission box at one height, come back, land.

It reads the map the daemon builds off the control path (`MissionView.map_view`, an `edge.mapping`
`MapView`) and flies one of three strategies, all through the same path planner (`edge.mapping.planner`:
A* at the flight height round the occupied cells, re-planned every `replan_s`):

- `tour`: the frontier clusters ordered by a global tour from the vehicle (length over gain, 2-opt; the
  FUEL-like ordering of `edge.mapping.frontiers.order_frontiers`); the first reachable one is the goal.
- `nearest`: the nearest reachable frontier viewpoint.
- `lawnmower`: a boustrophedon sweep of the box at `lane_spacing_m`, blind to the map except for the
  planner's detours (the baseline).

A goal is dropped when reached, when the planner finds no path to it, or after `goal_timeout_s`; a
frontier goal also when it is no longer a frontier. Exploration ends when no reachable frontier is left
(or the sweep is done), when the map's known fraction of the box reaches `known_fraction_target`, or
after `max_explore_s`; the vehicle then flies back over its start and lands there. Velocity setpoints at
the fixed height, yawed along the flight direction so the forward depth camera looks where it goes,
slowed near obstacles and goals. With no map view for `max_hold_s`, the mission holds and then fails.

In a swarm, `frontier_share` (`edge.mapping.sharing.FrontierSplit`, the Voronoi split by the vehicles'
last known positions) gives this vehicle's share of the frontiers: they are ordered and tried first, the
others' only when none of its own is usable; None (one vehicle) takes them all. The mission is
`PeerTracking`: the core hands it the tick's peer tracks before each step and it passes them to the
split. `exploration_mission` builds it so for the daemon (`[mission] kind = "exploration"` with `[swarm]`
and `split_frontiers`, the default) and for the benches alike.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from edge.core.missions.base import (
    LAUNCH_PHASES,
    NS,
    MissionOutput,
    MissionView,
    PhasedMission,
    height_climb_mps,
    hold_height_setpoint,
)
from edge.core.types import Setpoint
from edge.mapping.builder import FrontierSettings, MapView
from edge.mapping.frontiers import Frontier, order_frontiers
from edge.mapping.occupancy import MapError
from edge.mapping.planner import (
    FlightPlane,
    PlanParams,
    flight_plane,
    look_ahead,
    path_length_m,
    plan_path,
)
from edge.mapping.scans import DepthCamera
from edge.mapping.sharing import FrontierSplit

if TYPE_CHECKING:
    from edge.core.estimation.peers import PeerTrack

log = logging.getLogger(__name__)

STRATEGIES = ("tour", "nearest", "lawnmower")


@dataclass(frozen=True, slots=True)
class ExplorationMissionParams:
    box_min_ne_m: tuple[float, float]
    box_max_ne_m: tuple[float, float]
    altitude_m: float = 3.0
    cruise_speed_mps: float = 2.0
    strategy: str = "tour"
    lane_spacing_m: float = 4.0
    """Lawnmower: distance between lanes."""
    lane_margin_m: float = 1.5
    """Lawnmower: lanes start this far inside the box."""
    replan_s: float = 1.0
    goal_timeout_s: float = 40.0
    stall_s: float = 0.0
    """Explore: a goal whose planned path has not shortened by `stall_progress_m` in this long is
    dropped (the brake holding the vehicle short of a wall beside it); 0: off, the default: at 4 s on
    the bench, nearest-frontier seed 2 got new goals while braked at a shelf's face and hit it."""
    stall_progress_m: float = 0.5
    goal_margin_m: float = 0.0
    """Frontier goals are kept this far inside the box (0: anywhere in it). The walls round a box that
    ends at them lie outside its grid, so the planner never blocks them, and the brake stops the
    vehicle short of a goal beside one (the bench's warehouse scenarios set 1.5 m)."""
    arrive_radius_m: float = 0.8
    look_ahead_m: float = 3.0
    viewpoint_search_m: float = 3.0
    """A frontier viewpoint inside the planner's clearance moves to the nearest free cell within this."""
    min_goal_distance_m: float = 1.5
    """A frontier goal is at least this far from the vehicle and from every goal reached or dropped."""
    stop_distance_m: float = 0.6
    """The flight slows to a stop this far from a ray return within brake_cone_deg of its direction."""
    brake_gain_per_s: float = 1.5
    brake_cone_deg: float = 25.0
    brake_half_width_m: float = 0.6
    """And from a return within this of the flight line ahead (the body's swept width with a margin),
    whatever its bearing: the rangers are 22.5 deg apart, and a shelf's corner beside the flight line
    lies outside the cone."""
    camera_viewpoints: bool = False
    """The map's frontier viewpoints are the depth camera's (`edge.mapping.viewpoints`: set back from
    the cluster, with a yaw): the daemon's config and the benches build the map so when set
    (`exploration_frontiers`; the daemon's needs a [mapping.depth] camera). The mission turns to a
    viewpoint's yaw near it (`face_goal_m`) and on arrival, before the goal counts as reached (at most
    `turn_s`)."""
    face_goal_m: float = 2.0
    face_max_off_deg: float = 50.0
    """Turn to the goal's yaw on the way in only while the flight direction stays within this of it
    (the rangers that brake cover +-60 deg of the nose); else on arrival, stopped."""
    yaw_tolerance_deg: float = 20.0
    turn_s: float = 3.0
    goal_speed_floor_mps: float = 0.3
    """The slow-down for a goal ends at this speed (0.8 /s times the distance left, plus this)."""
    tour_gain_exponent: float = 0.5
    """`tour`: a leg costs its length over the gain at its end to this power (0: length only, FUEL's)."""
    known_fraction_target: float = 1.0
    """Stop exploring once this fraction of the box's grid is known (1.0: only when no frontier is left)."""
    max_explore_s: float = 600.0
    height_gain_per_s: float = 1.0
    max_hold_s: float = 5.0
    plan: PlanParams = field(default_factory=PlanParams)
    command_attempts: int = 3
    split_frontiers: bool = True
    """In a swarm (`exploration_mission` with more than one vehicle): split the frontiers with the peers
    (`edge.mapping.sharing.FrontierSplit`); off, every vehicle takes them all."""
    split_stale_after_s: float = 5.0
    """A peer whose track had no input for this long leaves the split (its cell is shared out again)."""

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise MapError(f"exploration mission: strategy {self.strategy!r}: expected one of {STRATEGIES}")
        for name in ("altitude_m", "cruise_speed_mps", "lane_spacing_m", "replan_s", "arrive_radius_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise MapError(f"exploration mission: {name} = {v!r}: expected a positive number")
        for name in ("face_goal_m", "face_max_off_deg", "yaw_tolerance_deg", "turn_s", "tour_gain_exponent"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise MapError(f"exploration mission: {name} = {v!r}: expected a number >= 0")
        if not (math.isfinite(self.goal_speed_floor_mps) and self.goal_speed_floor_mps > 0):
            raise MapError(
                f"exploration mission: goal_speed_floor_mps = {self.goal_speed_floor_mps!r}: expected a "
                "positive speed (the cruise speed still caps it)"
            )
        if not (math.isfinite(self.split_stale_after_s) and self.split_stale_after_s > 0):
            raise MapError(
                "split_stale_after_s: expected a positive number of seconds, got "
                f"{self.split_stale_after_s!r}"
            )
        lo, hi = self.box_min_ne_m, self.box_max_ne_m
        if not (hi[0] - lo[0] > 2 * self.lane_margin_m and hi[1] - lo[1] > 2 * self.lane_margin_m):
            raise MapError(f"exploration mission: box {lo} .. {hi} has no room inside its lane margin")


class FrontierShare(Protocol):
    """A swarm's split of the frontiers (`edge.mapping.sharing.FrontierSplit`)."""

    def __call__(self, frontiers: list[Frontier], own_ne_m: tuple[float, float]) -> list[Frontier]:
        """(frontiers, own north-east position) -> this vehicle's share."""
        ...

    def peer_tracks(self, t_ns: int, tracks: Sequence[PeerTrack]) -> None:
        """The tick's peer tracks: where the peers are."""
        ...


@dataclass
class ExplorationMission(PhasedMission):
    params: ExplorationMissionParams
    name: str = "exploration"
    phase: str = "wait_vehicle"
    goals_reached: int = 0
    goals_dropped: int = 0
    end_reason: str = ""
    _sent: dict[str, int] = field(default_factory=dict)
    _attempts: dict[str, int] = field(default_factory=dict)
    _phase_t_ns: int = 0
    _failure: str = ""
    _start_ne_m: tuple[float, float] | None = None
    _explore_t0_ns: int = 0
    _goal: tuple[float, float] | None = None
    _goal_is_frontier: bool = False
    _goal_yaw: float | None = None
    _arrived_t_ns: int | None = None
    _goal_t_ns: int = 0
    _best_to_goal_m: float = math.inf
    _progress_t_ns: int = 0
    _path: list[tuple[float, float]] = field(default_factory=list)
    _plane: FlightPlane | None = None
    _next_plan_ns: int = 0
    _lanes: list[tuple[float, float]] = field(default_factory=list)
    _no_map_since_ns: int | None = None
    _heading_rad: float = 0.0
    _visited: list[tuple[float, float]] = field(default_factory=list)
    """Goals reached or dropped: not chosen again (a frontier still there was not seen from there)."""
    frontier_share: FrontierShare | None = None
    """A swarm's split: (frontiers, own position) -> this vehicle's share (module docstring)."""

    @property
    def command_attempts(self) -> int:
        return self.params.command_attempts

    def peer_tracks(self, t_ns: int, tracks: Sequence[PeerTrack]) -> None:
        """`PeerTracking`: the core's tracks of the peers, before each step, to the frontier split."""
        if self.frontier_share is not None:
            self.frontier_share.peer_tracks(t_ns, tracks)

    def step(self, view: MissionView) -> MissionOutput:
        if self.phase in LAUNCH_PHASES:
            launching = self._launch(view, self.params.altitude_m)
            if launching is not None:
                return launching
            self._go("explore", view.t_ns)
            self._explore_t0_ns = view.t_ns
            self._start_ne_m = view.pos_ne_m
            self._lanes = self._lawnmower_lanes()
            return MissionOutput(self.phase, note=f"strategy {self.params.strategy}")
        if self.phase in ("explore", "return"):
            return self._in_guided_flight(view) or self._fly(view)
        if self.phase == "landing":
            return self._land(view)
        return MissionOutput(self.phase, done=self.phase == "done", failed=self._failure)

    # ------------------------------------------------------------------ flight
    def _fly(self, view: MissionView) -> MissionOutput:
        p = self.params
        t = view.t_ns
        pos = view.pos_ne_m
        if pos is None or not all(math.isfinite(x) for x in pos):
            return self._hold(view, f"no usable position estimate ({pos!r})")
        mv = view.map_view
        if mv is None:
            return self._hold(view, "no map yet")
        self._no_map_since_ns = None
        if t >= self._next_plan_ns or self._plane is None:
            self._plane = flight_plane(mv, -p.altitude_m, p.plan)
            self._next_plan_ns = t + round(p.replan_s * NS)
            if self.phase == "explore":
                ended = self._choose_goal(mv, pos, t)
                if ended:
                    return self._begin_return(view, ended)
            if self._goal is not None:
                path = plan_path(self._plane, pos, self._goal, p.plan)
                if path is None:
                    return self._drop_goal(view, "no path")
                self._path = path
                left = path_length_m(path)  # from here along the path: a detour is progress too
                if left < self._best_to_goal_m - p.stall_progress_m:
                    self._best_to_goal_m, self._progress_t_ns = left, t
        if self._goal is None:
            return self._begin_return(view, "no goal")
        if math.hypot(self._goal[0] - pos[0], self._goal[1] - pos[1]) <= p.arrive_radius_m:
            if self.phase == "return":
                return self._start_landing(t, note="back over the start")
            if self._goal_yaw is not None and self._turning(view, self._goal_yaw, t):
                self._heading_rad = self._goal_yaw
                return MissionOutput(self.phase, setpoint=self._setpoint(view, (0.0, 0.0)))
            self.goals_reached += 1
            self._visited.append(self._goal)
            self._goal = None
            self._next_plan_ns = t  # choose the next goal now
            return MissionOutput(self.phase, setpoint=self._setpoint(view, (0.0, 0.0)))
        if t - self._goal_t_ns > p.goal_timeout_s * NS:
            return self._drop_goal(view, "timeout")
        if self.phase == "explore" and p.stall_s > 0 and t - self._progress_t_ns > p.stall_s * NS:
            return self._drop_goal(view, f"no progress for {p.stall_s:g} s")
        target = look_ahead(self._plane, self._path, pos, p.look_ahead_m) if self._path else self._goal
        dn, de = target[0] - pos[0], target[1] - pos[1]
        dist = math.hypot(dn, de)
        to_goal = math.hypot(self._goal[0] - pos[0], self._goal[1] - pos[1])
        floor = p.goal_speed_floor_mps if self._goal_is_frontier else 0.3
        corner = dist + 1e-6 < to_goal  # the look-ahead point short of the goal: a turn of the path
        speed = min(p.cruise_speed_mps, 0.8 * to_goal + floor, 0.8 * dist + (0.3 if corner else floor))
        speed = min(speed, self._ray_speed_limit(view, math.atan2(de, dn)))
        if dist < 1e-6:
            return MissionOutput(self.phase, setpoint=self._setpoint(view, (0.0, 0.0)))
        bearing = math.atan2(de, dn)
        self._heading_rad = bearing
        yaw = self._goal_yaw
        if (
            yaw is not None
            and to_goal <= p.face_goal_m
            and abs(math.remainder(yaw - bearing, math.tau)) <= math.radians(p.face_max_off_deg)
        ):
            self._heading_rad = yaw
        return MissionOutput(
            self.phase, setpoint=self._setpoint(view, (speed * dn / dist, speed * de / dist))
        )

    def _turning(self, view: MissionView, yaw: float, t: int) -> bool:
        """At a goal with a yaw: still turning to it (the yaw off by more than the tolerance, for at
        most `turn_s` since arrival)."""
        if self._arrived_t_ns is None:
            self._arrived_t_ns = t
        if t - self._arrived_t_ns > self.params.turn_s * NS:
            return False
        now = view.attitude.euler_rad[2] if view.attitude is not None else self._heading_rad
        return not math.isfinite(now) or abs(math.remainder(yaw - now, math.tau)) > math.radians(
            self.params.yaw_tolerance_deg
        )

    def _ray_speed_limit(self, view: MissionView, bearing_rad: float) -> float:
        """The speed that stops short of the nearest ray return ahead: within `brake_cone_deg` of the
        flight direction, or within `brake_half_width_m` of the flight line (its distance along the
        line then counts). The map lags the rangers by its view period, and a pillar first seen up
        close must still be missed."""
        return ray_speed_limit(view, bearing_rad, self.params, self._heading_rad)

    def _choose_goal(self, mv: MapView, pos: tuple[float, float], t: int) -> str:
        """Pick the next goal when there is none (or a frontier goal went stale); "" or why exploring ends."""
        p = self.params
        if t - self._explore_t0_ns > p.max_explore_s * NS:
            return f"explored for {p.max_explore_s:g} s"
        if p.known_fraction_target < 1.0 and mv.known_fraction() >= p.known_fraction_target:
            return f"known fraction {mv.known_fraction():.3f} reached the target"
        if p.strategy == "lawnmower":
            if self._goal is None:
                if not self._lanes:
                    return "sweep done"
                self._set_goal(self._lanes.pop(0), False, t)
            return ""
        if self._goal is not None and self._goal_is_frontier and self._still_frontier(mv, self._goal):
            return ""
        here = np.array([pos[0], pos[1], -p.altitude_m])
        assert self._plane is not None
        groups = [list(mv.frontiers)]
        if self.frontier_share is not None:  # this vehicle's share first, then the others' (none usable)
            mine = self.frontier_share(groups[0], pos)
            groups = [mine, [f for f in groups[0] if f not in mine]]
        for group in groups:
            for f in order_frontiers(group, here, p.strategy, p.tour_gain_exponent):
                ne = self._plane.nearest_free(self._inside_box(f.viewpoint_ned_m), p.viewpoint_search_m)
                if ne is None or math.dist(ne, pos) < p.min_goal_distance_m:
                    continue
                if any(math.dist(ne, a) < p.min_goal_distance_m for a in self._visited):
                    continue
                self._set_goal(ne, True, t)
                self._goal_yaw = f.yaw_rad if p.camera_viewpoints else None
                return ""
        return "no reachable frontier left"

    def _inside_box(self, ned_m: tuple[float, float, float]) -> tuple[float, float]:
        """The point's (north, east) moved `goal_margin_m` inside the box (its middle if narrower)."""
        p = self.params
        out = []
        for k in range(2):
            lo, hi = p.box_min_ne_m[k] + p.goal_margin_m, p.box_max_ne_m[k] - p.goal_margin_m
            out.append(min(max(ned_m[k], lo), hi) if lo <= hi else 0.5 * (lo + hi))
        return (out[0], out[1])

    def _still_frontier(self, mv: MapView, goal: tuple[float, float]) -> bool:
        reach = 1.5 + self.params.viewpoint_search_m
        return any(math.dist(goal, f.viewpoint_ned_m[:2]) < reach for f in mv.frontiers)

    def _set_goal(self, ne: tuple[float, float], frontier: bool, t: int) -> None:
        self._goal = ne
        self._goal_is_frontier = frontier
        self._goal_yaw = None
        self._arrived_t_ns = None
        self._goal_t_ns = t
        self._best_to_goal_m = math.inf
        self._progress_t_ns = t
        self._path = []

    def _drop_goal(self, view: MissionView, why: str) -> MissionOutput:
        if self._goal is not None:
            log.info("mission %s: goal (%.1f, %.1f) dropped: %s", self.name, *self._goal, why)
            self._visited.append(self._goal)
        self.goals_dropped += 1
        if self.phase == "return":
            return self._start_landing(view.t_ns, note=f"cannot reach the start ({why}): landing here")
        self._goal = None
        self._next_plan_ns = view.t_ns
        return MissionOutput(self.phase, setpoint=self._setpoint(view, (0.0, 0.0)))

    def _begin_return(self, view: MissionView, why: str) -> MissionOutput:
        self.end_reason = why
        log.info("mission %s: exploration ends: %s", self.name, why)
        self._go("return", view.t_ns)
        start = self._start_ne_m or view.pos_ne_m or (0.0, 0.0)
        self._set_goal(start, False, view.t_ns)
        self._next_plan_ns = view.t_ns
        return MissionOutput(self.phase, setpoint=self._setpoint(view, (0.0, 0.0)), note=why)

    def _hold(self, view: MissionView, why: str) -> MissionOutput:
        t = view.t_ns
        if self._no_map_since_ns is None:
            self._no_map_since_ns = t
        if t - self._no_map_since_ns > self.params.max_hold_s * NS:
            return self._fail(f"held position for more than {self.params.max_hold_s} s: {why}")
        return MissionOutput(
            f"{self.phase} (hold: {why})", setpoint=self._setpoint(view, (0.0, 0.0)), hold=why
        )

    def _setpoint(self, view: MissionView, vel_ne_mps: tuple[float, float]) -> Setpoint:
        h = view.height_m if view.height_m is not None else self.params.altitude_m
        climb = height_climb_mps(self.params.height_gain_per_s, self.params.altitude_m, h)
        return hold_height_setpoint(view.t_ns, vel_ne_mps, climb, self._heading_rad)

    def _lawnmower_lanes(self) -> list[tuple[float, float]]:
        p = self.params
        lo_n, lo_e = p.box_min_ne_m[0] + p.lane_margin_m, p.box_min_ne_m[1] + p.lane_margin_m
        hi_n, hi_e = p.box_max_ne_m[0] - p.lane_margin_m, p.box_max_ne_m[1] - p.lane_margin_m
        lanes = max(1, math.ceil((hi_e - lo_e) / p.lane_spacing_m) + 1)
        points: list[tuple[float, float]] = []
        for k in range(lanes):
            e = min(hi_e, lo_e + k * p.lane_spacing_m)
            ends = [(lo_n, e), (hi_n, e)]
            points.extend(ends if k % 2 == 0 else ends[::-1])
        return points


def ray_speed_limit(
    view: MissionView, bearing_rad: float, p: ExplorationMissionParams, heading_rad: float = 0.0
) -> float:
    """`ExplorationMission._ray_speed_limit` (the yaw is `heading_rad` when the view has no attitude)."""
    scan = view.obstacle_scan
    if scan is None or view.t_ns - scan.t_ns > 0.5 * NS:
        return p.cruise_speed_mps
    yaw = view.attitude.euler_rad[2] if view.attitude is not None else heading_rad
    cone = math.radians(p.brake_cone_deg)
    nearest = math.inf
    for angle, d in zip(scan.angles_rad, scan.distances_m, strict=True):
        if d is None or not math.isfinite(d) or d >= scan.max_m:
            continue
        off = (yaw + angle - bearing_rad + math.pi) % (2 * math.pi) - math.pi
        if abs(off) <= cone:
            nearest = min(nearest, d)
        elif abs(off) < math.pi / 2 and d * abs(math.sin(off)) <= p.brake_half_width_m:
            nearest = min(nearest, d * math.cos(off))
    return min(p.cruise_speed_mps, max(0.0, p.brake_gain_per_s * (nearest - p.stop_distance_m)))


def exploration_mission(
    params: ExplorationMissionParams,
    vehicle_id: int = 1,
    roster: Sequence[int] = (),
    name: str = "exploration",
) -> ExplorationMission:
    """The exploration mission for vehicle `vehicle_id` of the swarm `roster` (all its ids; empty or one:
    flying alone): with peers and `params.split_frontiers`, its `frontier_share` is a `FrontierSplit` for
    this vehicle, fed by the core's peer tracks (`ExplorationMission.peer_tracks`). The daemon's config
    (`edge.service.config`) and the benches build it here."""
    mission = ExplorationMission(params, name=name)
    if params.split_frontiers and any(i != vehicle_id for i in roster):
        mission.frontier_share = FrontierSplit(vehicle_id, stale_after_s=params.split_stale_after_s)
    return mission


def exploration_frontiers(params: ExplorationMissionParams, camera: DepthCamera | None) -> FrontierSettings:
    """How the map this mission flies on places its frontier viewpoints: in the flight band of its one
    height (z = -altitude_m), and with `camera_viewpoints` those of the vehicle's depth `camera` (set back
    from the cluster, with the yaw the mission turns to). The daemon's config (`edge.service.config`) and
    the benches build their maps with these (`FrontierSettings.builder`). MapError when
    `camera_viewpoints` is set and there is no camera (the config refuses that at load, naming the key)."""
    if params.camera_viewpoints and camera is None:
        raise MapError(
            "camera_viewpoints: the viewpoints are the depth camera's, and there is no depth camera"
        )
    z = -params.altitude_m
    return FrontierSettings((z, z), camera if params.camera_viewpoints else None)
