"""The swarm target mission: take off, search a strip, fly to the target allocated to this vehicle, service
it, take the next, and land at home when there is nothing left for it.

Phases (each entry logged, with what changed in the note: the flight log's phase detail):

    wait_vehicle, set_guided, arm, takeoff   the launch every mission shares (to `search_height_m`)
    search      the vehicle's lawnmower over its strip of the area (`edge.core.missions.search`), yawed
                along its track so the forward camera looks ahead; every new vision frame's target
                detections are geolocated (`edge.core.estimation.geolocation`: 3-D points along their
                rays, or cut with the plane of a known `target_height_m`) and handed to the assigner
    transit     towards the target the assigner gives this vehicle, at the same height; the target's
                position is re-read every tick (a walking target is followed); another target or none
                given is an allocation change (counted, logged)
    reacquire   none given any more because the target's track was lost: hold and turn around for
                `reacquire_s`, the camera sweeping, then back to the search; a target the assigner gave
                another vehicle (`KnowsTargets`: the swarm's assigner says so) is no reacquire, the
                vehicle goes straight back to its search
    service     within `service_radius_m` of the target (horizontally): held there for `service_s`
                without leaving the radius (leaving restarts the hold); then reported serviced
    return      the search is done and nothing is assigned: back to the launch point
    landing     LAND until the autopilot disarms; then done

The assigner (`TargetAssigner`) is the swarm's shared target map and allocation: in a swarm the consensus
auction over the peer link (edge.core.allocation), or `LocalGreedyAssigner`, the baseline where each
vehicle flies to the nearest target it has seen itself, with no sharing. The mission reads no clock but
the view's, never raises on its inputs, and after `max_mission_s` in the air returns home whatever is left.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from edge.core.estimation.geolocation import GeolocationParams, GroundFix, TargetGeolocator, in_view
from edge.core.missions.base import (
    LAUNCH_PHASES,
    NS,
    MissionOutput,
    MissionView,
    PeerAware,
    PhasedMission,
    height_climb_mps,
    hold_height_setpoint,
)
from edge.core.missions.search import NE, SearchArea, SearchPatternError, search_waypoints
from edge.core.types import PeerClaims, PeerTargets, Setpoint

if TYPE_CHECKING:
    from edge.core.estimation.peers import PeerTrack

log = logging.getLogger(__name__)

#: SwarmTargetsParams.assigner's values.
ASSIGNERS = ("auto", "auction", "greedy")


@dataclass(frozen=True, slots=True)
class Assignment:
    """The target this vehicle is to service now: its id in the swarm's map and where it is (local frame)."""

    target_id: int
    pos_ne_m: NE
    vel_ne_mps: NE = (0.0, 0.0)
    """The target's velocity as the map has it: flown as a feed-forward, so a walker is kept up with."""


class Sees(Protocol):
    """What a frame looked at: whether its camera would see a target at `ne` well, the target's centre
    `height_m` above the ground (None: a target on the ground, GeolocationParams.view_height_m)."""

    def __call__(self, ne: NE, height_m: float | None = None, /) -> bool: ...


class TargetAssigner(Protocol):
    """What the mission needs of the swarm's target map and allocation."""

    def note_frame(self, t_ns: int, own_ne_m: NE, fixes: Sequence[GroundFix], sees: Sees) -> None:
        """One new frame of this vehicle's camera, captured at t_ns: its geolocated target detections (none
        is news too) and what it looked at (`sees(ne, height_m)`: whether a target there would have been
        seen well), the negative evidence that lets a target that is not there (a decoy, one walked off)
        die out."""

    def assignment(self, t_ns: int, own_ne_m: NE) -> Assignment | None:
        """The target this vehicle is to service now, or None."""

    def serviced(self, t_ns: int, target_id: int) -> None:
        """This vehicle has held over the target for the service time."""


@runtime_checkable
class KnowsTargets(Protocol):
    """An assigner that can tell a target it withdrew because the swarm no longer believes in it from one
    it gave another vehicle (or a peer serviced): the swarm's assigner. The mission looks around for the
    first (reacquire) and goes straight back to its search for the second."""

    def target_lost(self, target_id: int) -> bool:
        """Whether target_id (an id this assigner gave) is lost: its track gone or refuted."""
        ...


@dataclass(frozen=True, slots=True)
class SwarmTargetsParams:
    """Every number of the swarm target mission (metres, seconds, m/s, in the local frame)."""

    area_n_min_m: float
    area_n_max_m: float
    area_e_min_m: float
    area_e_max_m: float
    vehicle_index: int = 0
    """This vehicle's strip: its position in the sorted roster (search.roster_index)."""
    vehicle_count: int = 1
    """How many strips the area is cut into: the roster's size."""
    lane_spacing_m: float = 10.0
    search_height_m: float = 6.0
    """Search and transit height above home: the forward camera sees a 1 m target 3-14 m ahead from here."""
    cruise_speed_mps: float = 2.0
    position_gain_per_s: float = 0.8
    height_gain_per_s: float = 1.0
    waypoint_radius_m: float = 1.0
    """A search waypoint is passed within this distance."""
    service_radius_m: float = 1.0
    """C: servicing means holding within this horizontal distance of the target."""
    service_s: float = 3.0
    """T: for this long without leaving the radius."""
    assignment_grace_s: float = 1.0
    """The assigner giving nothing for the current target is believed only after this long (s)."""
    reacquire_s: float = 5.0
    """A target lost before it was serviced (its track dropped, or given to another vehicle with none in
    its place): hold and turn around for this long, looking for it, before going back to the search."""
    home_radius_m: float = 0.5
    """Back at the launch point within this distance: LAND."""
    max_mission_s: float = 600.0
    """After this long since the takeoff the vehicle returns home whatever is left."""
    command_attempts: int = 3
    focal_px: float = 160.0
    """The target camera's focal length (90 degrees across 320 px), for the geolocation's pixel error."""
    camera_pitch_rad: float = -math.pi / 4
    camera_offset_body_m: tuple[float, float, float] = (0.10, 0.0, 0.05)
    target_height_m: float | None = None
    """The targets' height where it is known, a prior: their centres' height above the home ground (m).
    Set, each detection's ray is cut with the plane this high (a 1 m ball on the ground: 0.5; a ball on a
    2 m post: 2.5) and the camera's view of a target (its negative evidence) is taken there. None (the
    default): each detection is a 3-D point along its ray (its size-based range and the band up to
    max_target_height_m) and the target map triangulates every target's height from its views, so the
    ground and posts can be mixed. Finite, >= 0, below search_height_m."""
    max_target_height_m: float = 4.0
    """The highest a target's centre may be when target_height_m is not given (the top of the band along
    each ray; above the camera, the band starts at the camera). Finite, > 0."""
    area_margin_m: float = 5.0
    """An assignment further than this outside the search area is not flown to (counted)."""
    max_fix_range_m: float = 20.0
    """Detections cut further than this from the camera are not used: the detector finds a 1 m target
    out to 14 m; beyond, a box is a few pixels and its ray's cut metres off."""
    assigner: str = "auto"
    """Who allocates the targets: "auction" (the swarm's shared target map and consensus auction over the
    peer link; the daemon needs a [swarm] section), "greedy" (each vehicle for itself on its own
    detections, the baseline), "auto" (the auction with a [swarm] section, else greedy)."""

    def __post_init__(self) -> None:
        # Each complaint starts with the field's name, so the daemon's config reports it at mission.<field>.
        for name in ("area_n_min_m", "area_n_max_m", "area_e_min_m", "area_e_max_m", "camera_pitch_rad"):
            if not math.isfinite(getattr(self, name)):
                raise SearchPatternError(f"{name}: expected a finite number, got {getattr(self, name)!r}")
        for lo, hi in (("area_n_min_m", "area_n_max_m"), ("area_e_min_m", "area_e_max_m")):
            if not getattr(self, hi) > getattr(self, lo):
                raise SearchPatternError(
                    f"{hi}: expected more than {lo} ({getattr(self, lo):g}), got {getattr(self, hi)!r}"
                )
        if self.vehicle_count < 1:
            raise SearchPatternError(f"vehicle_count: expected at least 1, got {self.vehicle_count!r}")
        if not 0 <= self.vehicle_index < self.vehicle_count:
            raise SearchPatternError(
                f"vehicle_index: expected 0..{self.vehicle_count - 1} (vehicle_count {self.vehicle_count}), "
                f"got {self.vehicle_index!r}"
            )
        for name in (
            "lane_spacing_m",
            "search_height_m",
            "cruise_speed_mps",
            "position_gain_per_s",
            "height_gain_per_s",
            "waypoint_radius_m",
            "service_radius_m",
            "home_radius_m",
            "max_mission_s",
            "focal_px",
            "reacquire_s",
            "max_fix_range_m",
        ):
            _positive(self, name)
        for name in ("service_s", "assignment_grace_s", "area_margin_m"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise SearchPatternError(f"{name}: expected a number >= 0, got {value!r}")
        h = self.target_height_m
        if h is not None and not (
            isinstance(h, int | float) and math.isfinite(h) and 0 <= h < self.search_height_m
        ):
            raise SearchPatternError(
                f"target_height_m: expected a finite number >= 0 and below search_height_m "
                f"({self.search_height_m:g}), got {h!r}"
            )
        h = self.max_target_height_m
        if not (isinstance(h, int | float) and math.isfinite(h) and h > 0):
            raise SearchPatternError(f"max_target_height_m: expected a finite number > 0, got {h!r}")
        if self.assigner not in ASSIGNERS:
            raise SearchPatternError(
                f"assigner: expected one of {', '.join(ASSIGNERS)}, got {self.assigner!r}"
            )
        if self.command_attempts < 1:
            raise SearchPatternError(f"command_attempts: expected at least 1, got {self.command_attempts!r}")
        self.geolocation()

    def area(self) -> SearchArea:
        return SearchArea(self.area_n_min_m, self.area_n_max_m, self.area_e_min_m, self.area_e_max_m)

    def waypoints(self, start_ne_m: NE) -> list[NE]:
        """This vehicle's search: the lawnmower over its strip, from the end nearest start_ne_m."""
        return search_waypoints(
            self.area(), self.vehicle_index, self.vehicle_count, self.lane_spacing_m, start_ne_m
        )

    def geolocation(self) -> GeolocationParams:
        return GeolocationParams(
            focal_px=self.focal_px,
            mount_euler_rad=(0.0, self.camera_pitch_rad, 0.0),
            camera_offset_body_m=self.camera_offset_body_m,
            max_range_m=self.max_fix_range_m,
            target_height_m=self.target_height_m,
            max_target_height_m=self.max_target_height_m,
        )


def _positive(p: SwarmTargetsParams, name: str) -> None:
    value = getattr(p, name)
    if not (value > 0 and math.isfinite(value)):
        raise SearchPatternError(f"{name}: expected a positive number, got {value!r}")


@dataclass
class SwarmTargets(PhasedMission):
    """Search, allocate, fly, service, next, home; see the module docstring."""

    params: SwarmTargetsParams
    assigner: TargetAssigner
    name: str = "swarm_targets"
    phase: str = "wait_vehicle"
    _phase_t_ns: int = 0
    _sent: dict[str, int] = field(default_factory=dict)
    _attempts: dict[str, int] = field(default_factory=dict)
    _failure: str = ""
    home_ne_m: NE | None = None
    waypoints: list[NE] = field(default_factory=list)
    next_waypoint: int = 0
    current: Assignment | None = None
    allocation_changes: int = 0
    """How often this vehicle's assignment changed to another target or to none before it was serviced."""
    serviced_ids: list[int] = field(default_factory=list)
    services: list[tuple[int, int, NE]] = field(default_factory=list)
    """(t_ns, target id, where the target was) of every service, for the flight log and the scenario."""
    distance_m: float = 0.0
    """Horizontal distance flown since the takeoff (metres)."""
    peer_inputs_unused: int = 0
    """Peer target observations and claims handed to a mission whose assigner does not use them."""
    refused_assignments: int = 0
    """Assignments refused because the target was outside the search area by more than area_margin_m."""
    _airborne_t_ns: int | None = None
    _hold_since_ns: int | None = None
    _last_pos: NE | None = None
    _yaw_rad: float | None = None
    _time_up: bool = False
    _last_frame_t_ns: int | None = None
    _unassigned_since_ns: int | None = None
    geolocator: TargetGeolocator = field(init=False)

    def __post_init__(self) -> None:
        self.geolocator = TargetGeolocator(self.params.geolocation())

    @property
    def command_attempts(self) -> int:
        return self.params.command_attempts

    def step(self, view: MissionView) -> MissionOutput:
        if self.phase in LAUNCH_PHASES:
            # Home is where the estimate puts the vehicle once it is healthy: the first ticks' position can
            # be the filter's start (the origin) before the first fix (the bench's vehicles landed there).
            if self.home_ne_m is None and view.pos_ne_m is not None and view.estimate_healthy:
                self.home_ne_m = view.pos_ne_m
            launching = self._launch(view, self.params.search_height_m)
            if launching is not None:
                return launching
            return self._start_search(view)
        if self.phase in ("search", "transit", "service", "reacquire", "return"):
            return self._in_guided_flight(view) or self._fly(view)
        if self.phase == "landing":
            return self._land(view)
        return MissionOutput(self.phase, done=self.phase == "done", failed=self._failure)

    # ------------------------------------------------------------------ phases
    def _start_search(self, view: MissionView) -> MissionOutput:
        start = view.pos_ne_m or self.home_ne_m or (0.0, 0.0)
        self.waypoints = self.params.waypoints(start)
        self.next_waypoint = 0
        self._airborne_t_ns = view.t_ns
        self._go("search", view.t_ns)
        note = f"searching strip {self.params.vehicle_index + 1} of {self.params.vehicle_count}: "
        note += f"{len(self.waypoints)} waypoints"
        return MissionOutput(self.phase, note=note)

    def _fly(self, view: MissionView) -> MissionOutput:
        t = view.t_ns
        pos = view.pos_ne_m
        if pos is None or view.height_m is None:
            return MissionOutput(self.phase)  # no estimate: the safety layer and the autopilot take over
        if self._last_pos is not None:
            self.distance_m += math.dist(self._last_pos, pos)
        self._last_pos = pos
        self._perceive(view, pos)
        p = self.params
        note = ""
        if (
            not self._time_up
            and self._airborne_t_ns is not None
            and t - self._airborne_t_ns > p.max_mission_s * NS
        ):
            self._time_up = True
            note = self._go_home(t, f"mission time {p.max_mission_s:g} s is up")
        if not self._time_up:
            # Returning home too: a target given up by a lost peer may be re-allocated to this vehicle.
            note = self._allocate(t, pos)
        if self.phase in ("transit", "service"):
            done = self._service(t, pos)
            if done and self.phase == "search":  # serviced: the next one at once
                done = "; ".join(x for x in (done, self._allocate(t, pos)) if x)
            note = done or note
        if self.phase == "reacquire" and t - self._phase_t_ns >= p.reacquire_s * NS:
            self._go("search", t)
            note = "nothing re-acquired; back to the search"
        if self.phase == "reacquire":
            # Hold here and turn: always a quarter turn ahead of the heading, the autopilot's yaw rate
            # limit sets the pace, so the forward camera sweeps all around.
            assert view.height_m is not None
            self._yaw_rad = (
                view.attitude.euler_rad[2] if view.attitude else (self._yaw_rad or 0.0)
            ) + math.pi / 2
            climb = height_climb_mps(p.height_gain_per_s, p.search_height_m, view.height_m)
            return MissionOutput(
                self.phase, setpoint=hold_height_setpoint(t, (0.0, 0.0), climb, self._yaw_rad), note=note
            )
        if self.phase == "search" and self._search_goal(pos) is None:
            note = self._go_home(t, "search done and nothing assigned")
        if self.phase == "return":
            home = self.home_ne_m or pos
            if math.dist(pos, home) <= p.home_radius_m:
                return self._start_landing(t, note=self.summary())
            goal = home
        elif self.phase == "search":
            goal = self.waypoints[self.next_waypoint]
        else:
            assert self.current is not None
            goal = self.current.pos_ne_m
            feed = self.current.vel_ne_mps
            return MissionOutput(self.phase, setpoint=self._toward(view, pos, goal, feed), note=note)
        return MissionOutput(self.phase, setpoint=self._toward(view, pos, goal), note=note)

    def _perceive(self, view: MissionView, pos: NE) -> None:
        g = self.geolocator
        g.note_pose(view.t_ns, pos, view.height_m)
        if view.attitude is not None:
            g.note_attitude(view.attitude)
        frame = view.vision
        if frame is None or frame.frame_t_ns == self._last_frame_t_ns:
            return
        self._last_frame_t_ns = frame.frame_t_ns
        fixes = g.update(frame)
        pose = g.capture_pose(frame.frame_t_ns) if frame.healthy else None
        if pose is None:
            return  # an unhealthy frame, or no pose for it: it says nothing of what is there
        gp = g.params

        def sees(ne: NE, height_m: float | None = None, /) -> bool:
            return in_view(pose, gp, ne, gp.view_height_m if height_m is None else height_m)

        self.assigner.note_frame(frame.frame_t_ns, pos, fixes, sees)

    def _allocate(self, t: int, pos: NE) -> str:
        """Take the assigner's word for this tick; the note of a change ('' when none)."""
        new = self.assigner.assignment(t, pos)
        if new is not None and not self.params.area().contains(new.pos_ne_m, self.params.area_margin_m):
            # A track carried off by a bad velocity or a bad fix: never flown to outside the search area.
            self.refused_assignments += 1
            new = None
        old = self.current
        if new is None and old is not None:
            # A consensus in progress or a track renamed can leave a vehicle without its target for a
            # round or two: keep flying to where it was last given, for the grace time.
            if self._unassigned_since_ns is None:
                self._unassigned_since_ns = t
            if t - self._unassigned_since_ns < self.params.assignment_grace_s * NS:
                return ""
        self._unassigned_since_ns = None
        if new is None and old is None:
            return ""
        if new is None and self.phase == "return":
            return ""
        if new is not None and old is not None and new.target_id == old.target_id:
            self.current = new  # the same target, perhaps moved
            return ""
        self.current = new
        if old is not None:
            self.allocation_changes += 1
        if new is None:
            assert old is not None
            self._hold_since_ns = None
            if isinstance(self.assigner, KnowsTargets) and not self.assigner.target_lost(old.target_id):
                # Given to another vehicle (or serviced by one): nothing to look for here. Before, the
                # vehicle held and turned for reacquire_s each time the auction gave its target away.
                self._go("search", t)
                return f"target {old.target_id} given to another vehicle; back to the search"
            self._go("reacquire", t)
            return f"target {old.target_id} no longer assigned; looking around"
        was = f"target {old.target_id} -> " if old is not None else ""
        self._hold_since_ns = None
        self._go("transit", t)
        log.info(
            "mission %s: assigned %starget %d at (%.1f, %.1f)", self.name, was, new.target_id, *new.pos_ne_m
        )
        return f"assigned {was}target {new.target_id} at ({new.pos_ne_m[0]:.1f}, {new.pos_ne_m[1]:.1f})"

    def _search_goal(self, pos: NE) -> NE | None:
        wps = self.waypoints
        while (
            self.next_waypoint < len(wps)
            and math.dist(pos, wps[self.next_waypoint]) <= self.params.waypoint_radius_m
        ):
            self.next_waypoint += 1
        return wps[self.next_waypoint] if self.next_waypoint < len(wps) else None

    def _service(self, t: int, pos: NE) -> str:
        """Transit and service: the hold's timer; the note of a phase change ('' when none)."""
        p = self.params
        assert self.current is not None
        inside = math.dist(pos, self.current.pos_ne_m) <= p.service_radius_m
        if not inside:
            self._hold_since_ns = None
            if self.phase == "service":
                self._go("transit", t)
                return f"left target {self.current.target_id}'s radius; the hold restarts"
            return ""
        if self._hold_since_ns is None:
            self._hold_since_ns = t
            if self.phase == "transit":
                self._go("service", t)
                return f"over target {self.current.target_id}; holding {p.service_s:g} s"
        if t - self._hold_since_ns < p.service_s * NS:
            return ""
        done = self.current.target_id
        self.serviced_ids.append(done)
        self.services.append((t, done, self.current.pos_ne_m))
        self.assigner.serviced(t, done)
        self.current = None
        self._hold_since_ns = None
        self._go("search", t)  # the next assignment, or the rest of the search
        log.info("mission %s: target %d serviced", self.name, done)
        return f"target {done} serviced"

    def _go_home(self, t: int, why: str) -> str:
        self.current = None
        self._go("return", t)
        return f"{why}; returning home"

    def _toward(self, view: MissionView, pos: NE, goal: NE, feed_ne_mps: NE = (0.0, 0.0)) -> Setpoint:
        """Towards goal at up to the cruise speed, plus the goal's own velocity (a walking target)."""
        p = self.params
        en, ee = goal[0] - pos[0], goal[1] - pos[1]
        dist = math.hypot(en, ee)
        speed = min(p.position_gain_per_s * dist, p.cruise_speed_mps)
        vn, ve = (en / dist * speed, ee / dist * speed) if dist > 1e-9 else (0.0, 0.0)
        vn, ve = vn + feed_ne_mps[0], ve + feed_ne_mps[1]
        total = math.hypot(vn, ve)
        limit = p.cruise_speed_mps + math.hypot(*feed_ne_mps)
        if total > limit:
            vn, ve = vn / total * limit, ve / total * limit
        if speed > 0.3:
            self._yaw_rad = math.atan2(ve, vn)  # the camera looks where the vehicle goes
        assert view.height_m is not None
        climb = height_climb_mps(p.height_gain_per_s, p.search_height_m, view.height_m)
        return hold_height_setpoint(view.t_ns, (vn, ve), climb, self._yaw_rad)

    # ------------------------------------------------------------------ the peer link (PeerAware)
    def peer_tracks(self, t_ns: int, tracks: Sequence[PeerTrack]) -> None:
        """The tick's peer tracks, for an assigner that talks to its peers (the others ignore them)."""
        if isinstance(self.assigner, PeerAware):
            self.assigner.peer_tracks(t_ns, tracks)

    def peer_input(self, x: PeerTargets | PeerClaims) -> None:
        if isinstance(self.assigner, PeerAware):
            self.assigner.peer_input(x)
        else:
            self.peer_inputs_unused += 1

    def peer_outbox(self) -> list[PeerTargets | PeerClaims]:
        return self.assigner.peer_outbox() if isinstance(self.assigner, PeerAware) else []

    def summary(self) -> str:
        """One line for the flight log at the landing: what this vehicle did."""
        ids = ", ".join(str(i) for i in self.serviced_ids) or "none"
        counts = sorted(
            self.geolocator.counts.snapshot().items(), key=lambda kv: (kv[0][0].value, kv[0][1].value)
        )
        geo = ", ".join(f"{src.value} {verdict.value} {n}" for (src, verdict), n in counts) or "nothing seen"
        return (
            f"serviced {len(self.serviced_ids)} targets ({ids}), {self.allocation_changes} allocation "
            f"changes, {self.distance_m:.0f} m flown; geolocation: {geo}"
        )
