"""The daemon's pure core: time-stamped inputs in, setpoints and commands out, on an injected clock.

    inputs -> estimation (altitude KF, horizontal KF, peer tracks) -> mission -> safety -> command delivery
           -> outputs

`handle(x)` takes one decoded input; `tick(t_ns)` runs the decision chain once and returns what to send.
Peer inputs (a peer's broadcast `PeerState`, a UWB `PeerRange`) are kept in arrival order and fused into
the peer tracks at the next tick, after the own estimates, because a range is measured from the own
fused position; the tick's `uav` detections go in then too. The tracks feed the safety layer's separation
filter and leave in `TickOutput.peers` (with what the filter did in `TickOutput.separation`). The roster's
peers without a track of their own broadcasts reach the mission as `MissionView.peers_unheard`: no mission
launches before every peer is heard (a daemon started late is otherwise flown over while still on the
ground, where nothing yet knows it is).
A mission that reads the peer tracks (`PeerTracking`: the exploration mission, for its frontier split)
gets the tick's tracks before it steps; one that also talks to its peers (`PeerAware`: the swarm target
mission) gets the target observations and claims (`PeerTargets`, `PeerClaims`) received since the last
tick too, before it steps; what it has for them leaves in `TickOutput.peer_sends`, for the driver to
send on the peer link.
No I/O, no sleeps, no wall clock: the live daemon, the lockstep bench and log replay all drive this same
object, so a recorded flight replays to the same outputs.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from edge.core.commands import CommandOutcome, CommandTracker
from edge.core.dispatch import TypeRouter
from edge.core.estimation import (
    AltitudeFilter,
    AltitudeFilterParams,
    GeodeticOrigin,
    HorizontalFilter,
    HorizontalFilterParams,
    fix_to_ne,
)
from edge.core.estimation.peers import OwnPose, PeerTrack, PeerTracker, PeerTrackerParams
from edge.core.missions.base import Mission, MissionView, PeerAware, PeerTracking
from edge.core.safety import SafetyLayer, SafetyParams, SafetyView, scan_obstacles
from edge.core.separation import SeparationReport
from edge.core.types import (
    AltitudeEstimate,
    AttitudeReading,
    AutopilotPosition,
    BaroReading,
    Command,
    CommandAck,
    CommandKind,
    CoreInput,
    GpsFix,
    HorizontalEstimate,
    ImuReading,
    LandedStateReading,
    ObstacleScan,
    PeerClaims,
    PeerRange,
    PeerState,
    PeerTargets,
    RangeReading,
    Setpoint,
    StatusText,
    VehicleStatus,
    VisionFrame,
)

if TYPE_CHECKING:
    from edge.mapping.feed import MapFeed

log = logging.getLogger(__name__)

NS = 1_000_000_000
# MAV_CMD numbers are MAVLink's, and the ACK names only the number; ARM and DISARM share one.
MAV_CMD_BY_KIND = {
    CommandKind.ARM: 400,
    CommandKind.DISARM: 400,
    CommandKind.SET_MODE: 176,
    CommandKind.TAKEOFF: 22,
    CommandKind.LAND: 21,
}
MAV_LANDED_ON_GROUND = 1
# Peer inputs held for the next tick; beyond this (a tick not run for seconds) the oldest are dropped.
PEER_QUEUE_MAX = 4096


@dataclass(frozen=True, slots=True)
class CoreConfig:
    """What the core needs to know about the world it flies in."""

    origin: GeodeticOrigin
    # MSL altitude of the ground the vehicle takes off from (the altitude filter's zero).
    ground_alt_msl_m: float
    # "fused" flies on the Kalman estimates; "raw" on the last positioning fix alone (a baseline).
    position_source: str = "fused"
    link_timeout_s: float = 3.0
    altitude: AltitudeFilterParams = field(default_factory=AltitudeFilterParams)
    horizontal: HorizontalFilterParams = field(default_factory=HorizontalFilterParams)
    safety: SafetyParams = field(default_factory=SafetyParams)
    # The swarm: this vehicle's id and its peers' (the roster less itself; empty: flying alone, and every
    # peer input is refused as from an unknown vehicle), and the peer tracker's numbers.
    vehicle_id: int = 1
    peer_ids: tuple[int, ...] = ()
    peers: PeerTrackerParams = field(default_factory=PeerTrackerParams)


@dataclass(frozen=True, slots=True)
class CommandSend:
    """One transmission of a command (confirmation = how many times it was sent before)."""

    command: Command
    confirmation: int


@dataclass(frozen=True, slots=True)
class TickOutput:
    t_ns: int
    setpoint: Setpoint | None
    sends: tuple[CommandSend, ...]
    altitude: AltitudeEstimate
    horizontal: HorizontalEstimate
    phase: str
    outcomes: tuple[CommandOutcome, ...]
    safety_reason: str
    done: bool
    failed: str
    note: str = ""
    """The mission's word on the phase it entered this tick (MissionOutput.note)."""
    peers: tuple[PeerTrack, ...] = ()
    """The peer tracks at t_ns (by peer id)."""
    separation: SeparationReport | None = None
    """What the separation filter did to this tick's setpoint (None: it did not run)."""
    peer_sends: tuple[PeerTargets | PeerClaims, ...] = ()
    """What the mission has for its peers this tick (target observations, claims): the driver sends each
    on the peer link (kind "targets", "claims")."""

    @property
    def phase_detail(self) -> str:
        """What the flight log says of a phase change: the failure, else the safety reason, else the note."""
        return self.failed or self.safety_reason or self.note


class Core:
    """Estimation, mission, safety and command delivery for one vehicle."""

    def __init__(self, config: CoreConfig, mission: Mission, map_feed: MapFeed | None = None) -> None:
        if config.position_source not in ("fused", "raw"):
            raise ValueError(f"position_source {config.position_source!r}: expected 'fused' or 'raw'")
        self.config = config
        self.mission = mission
        self.altitude = AltitudeFilter(config.altitude, config.ground_alt_msl_m)
        self.horizontal = HorizontalFilter(config.horizontal)
        self.safety = SafetyLayer(config.safety)
        self.commands = CommandTracker()
        self.status: VehicleStatus | None = None
        self.landed_state: int | None = None
        self._last_heartbeat_ns: int | None = None
        self._last_fix: GpsFix | None = None
        self._last_fix_ne: tuple[float, float] | None = None
        self._outcomes: list[CommandOutcome] = []
        self.statustext: list[StatusText] = []
        self.last_scan: ObstacleScan | None = None
        self.vision: VisionFrame | None = None
        self.attitude: AttitudeReading | None = None
        self.rejected_inputs = 0
        self.peers = PeerTracker(config.peers, config.vehicle_id, config.peer_ids)
        self._unheard: tuple[int, ...] = ()
        self._peer_inputs: deque[PeerState | PeerRange] = deque()
        self.peer_inputs_dropped = 0
        # Target observations and claims: the mission's (PeerAware), handed over at the next tick.
        self._mission_peer_inputs: deque[PeerTargets | PeerClaims] = deque()
        self.mission_peer_inputs_unused = 0  # arrived for a mission that takes none
        self._talker: PeerAware | None = mission if isinstance(mission, PeerAware) else None
        self._tracking: PeerTracking | None = mission if isinstance(mission, PeerTracking) else None
        # The occupancy map (edge.mapping.feed): scans in at the tick, the newest view to the mission.
        self.map_feed = map_feed
        self._inputs = self._input_routes()

    # ------------------------------------------------------------------ inputs
    def handle(self, x: CoreInput) -> None:
        """Take one input. Bad values are refused inside the filters (counted), never raised."""
        self._inputs.route(x)

    def _input_routes(self) -> TypeRouter:
        """Where each input type goes: the filters' updates, or what the core keeps of it."""
        return TypeRouter(
            {
                ImuReading: self.altitude.update_imu,
                AttitudeReading: self._on_attitude,
                AutopilotPosition: self.horizontal.update_velocity,
                GpsFix: self._on_fix,
                BaroReading: self.altitude.update_baro,
                RangeReading: self._on_range,
                VehicleStatus: self._on_status,
                LandedStateReading: self._on_landed_state,
                CommandAck: self._on_ack,
                StatusText: self._on_statustext,
                ObstacleScan: self._on_scan,
                VisionFrame: self._on_vision,
                PeerState: self._on_peer_input,
                PeerRange: self._on_peer_input,
                PeerTargets: self._on_mission_peer_input,
                PeerClaims: self._on_mission_peer_input,
            }
        )

    def _on_attitude(self, x: AttitudeReading) -> None:
        self.altitude.update_attitude(x)
        self.attitude = x

    def _on_fix(self, x: GpsFix) -> None:
        self.altitude.update_gps(x)
        self.horizontal.update_gps(x, self.config.origin)
        if x.fix_type >= 3 and math.isfinite(x.lat_deg) and math.isfinite(x.lon_deg):
            self._last_fix = x
            self._last_fix_ne = fix_to_ne(x, self.config.origin)

    def _on_status(self, x: VehicleStatus) -> None:
        if self.status is not None and self.status.mode != x.mode:
            log.info("autopilot mode %d -> %d", self.status.mode, x.mode)
        self.status = x
        self._last_heartbeat_ns = x.t_ns

    def _on_landed_state(self, x: LandedStateReading) -> None:
        self.landed_state = x.landed_state

    def _on_ack(self, x: CommandAck) -> None:
        outcome = self.commands.on_ack(x.mav_cmd, x.result, x.t_ns)
        if outcome is not None:
            self._outcomes.append(outcome)

    def _on_statustext(self, x: StatusText) -> None:
        self.statustext.append(x)
        del self.statustext[:-50]

    def _on_range(self, x: RangeReading) -> None:
        self.altitude.update_range(x)
        if self.map_feed is not None:
            self.map_feed.on_range(x)

    def _on_scan(self, x: ObstacleScan) -> None:
        self.last_scan = x
        if self.map_feed is not None:
            self.map_feed.on_scan(x)

    def _on_vision(self, x: VisionFrame) -> None:
        self.vision = x

    def _on_peer_input(self, x: PeerState | PeerRange) -> None:
        if len(self._peer_inputs) >= PEER_QUEUE_MAX:
            self._peer_inputs.popleft()
            self.peer_inputs_dropped += 1
        self._peer_inputs.append(x)

    def _on_mission_peer_input(self, x: PeerTargets | PeerClaims) -> None:
        if self._talker is None:
            self.mission_peer_inputs_unused += 1
            return
        if len(self._mission_peer_inputs) >= PEER_QUEUE_MAX:
            self._mission_peer_inputs.popleft()
            self.peer_inputs_dropped += 1
        self._mission_peer_inputs.append(x)

    def connected(self, t_ns: int) -> bool:
        hb = self._last_heartbeat_ns
        return hb is not None and t_ns - hb <= self.config.link_timeout_s * NS

    # ------------------------------------------------------------------ decisions
    def tick(self, t_ns: int) -> TickOutput:
        alt = self.altitude.estimate(t_ns)
        hor = self.horizontal.estimate(t_ns)
        pos_ne, vel_ne, height, climb, healthy_h, healthy_a = self._position(t_ns, alt, hor)
        own = self._own_pose(t_ns, alt, hor, pos_ne, vel_ne, height, climb, healthy_a and healthy_h)
        tracks = self._track_peers(t_ns, own)
        unheard = self._unheard_peers(tracks)
        self._outcomes.extend(self.commands.expire(t_ns))
        outcomes = tuple(self._outcomes)
        self._outcomes.clear()
        status = self.status
        armed = status.armed if status is not None else False
        map_view = None
        if self.map_feed is not None:
            # The map's frame: local NED with z = -height above the take-off ground (what missions fly).
            at = (pos_ne[0], pos_ne[1], -height) if pos_ne is not None and height is not None else None
            map_view = self.map_feed.step(t_ns, at if healthy_a and healthy_h else None, self.attitude)
        view = MissionView(
            t_ns=t_ns,
            connected=self.connected(t_ns),
            mode=status.mode if status is not None else None,
            armed=armed,
            landed_state=self.landed_state,
            pos_ne_m=pos_ne,
            vel_ne_mps=vel_ne,
            height_m=height,
            climb_mps=climb,
            estimate_healthy=healthy_a and healthy_h,
            outcomes=outcomes,
            obstacle_scan=self.last_scan,
            vision=self.vision,
            attitude=self.attitude,
            map_view=map_view,
            peers_unheard=unheard,
        )
        mission = self.mission
        talker = self._talker
        if self._tracking is not None:
            self._tracking.peer_tracks(t_ns, tracks)
        if talker is not None:
            while self._mission_peer_inputs:
                talker.peer_input(self._mission_peer_inputs.popleft())
        out = mission.step(view)
        peer_sends = tuple(talker.peer_outbox()) if talker is not None else ()
        flying = armed and self.landed_state not in (None, MAV_LANDED_ON_GROUND)
        own_sigma = _own_sigma_m(alt, hor)
        decision = self.safety.apply(
            SafetyView(
                t_ns,
                flying,
                pos_ne,
                height,
                healthy_a,
                healthy_h,
                own.pos_ned_m if own is not None else None,
                own_sigma,
                tracks,
                scan_obstacles(
                    self.last_scan, self.attitude.euler_rad[2] if self.attitude is not None else None, t_ns
                ),
            ),
            None if out.done or out.failed else out.setpoint,
            out.hold,
        )
        for cmd in (*out.commands, *decision.commands):
            self.commands.submit(cmd, MAV_CMD_BY_KIND[cmd.kind])
        sends = tuple(CommandSend(c, n) for c, _, n in self.commands.due(t_ns))
        return TickOutput(
            t_ns=t_ns,
            setpoint=decision.setpoint,
            sends=sends,
            altitude=alt,
            horizontal=hor,
            phase=out.phase if not decision.land else f"safety_land ({decision.reason})",
            outcomes=outcomes,
            safety_reason=decision.reason,
            done=out.done,
            failed=out.failed,
            note=out.note,
            peers=tracks,
            separation=decision.separation,
            peer_sends=peer_sends,
        )

    def _own_pose(
        self,
        t_ns: int,
        alt: AltitudeEstimate,
        hor: HorizontalEstimate,
        pos_ne: tuple[float, float] | None,
        vel_ne: tuple[float, float] | None,
        height: float | None,
        climb: float | None,
        healthy: bool,
    ) -> OwnPose | None:
        """Where this vehicle is in the swarm's shared NED frame (down from the origin's altitude, not the
        home ground's), what ranges and detections are measured from; None without a healthy estimate."""
        if not healthy or pos_ne is None or vel_ne is None or height is None or climb is None:
            return None
        down = -(height + self.config.ground_alt_msl_m - self.config.origin.alt_msl_m)
        P = hor.covariance
        pos_cov = ((P[0], P[1], 0.0), (P[4], P[5], 0.0), (0.0, 0.0, alt.covariance[0][0]))
        att = self.attitude
        return OwnPose(
            t_ns,
            (pos_ne[0], pos_ne[1], down),
            (vel_ne[0], vel_ne[1], -climb),
            pos_cov,
            att.euler_rad if att is not None else None,
            att.t_ns if att is not None else None,
        )

    def _track_peers(self, t_ns: int, own: OwnPose | None) -> tuple[PeerTrack, ...]:
        """Fuse the peer inputs received since the last tick and this tick's detections; the tracks."""
        peers = self.peers
        # The tracks go to the tick's time first: the inputs, measured before it, are then fused there
        # with their delay compensated, and each track is predicted once a tick.
        peers.predict_to(t_ns)
        while self._peer_inputs:
            x = self._peer_inputs.popleft()
            if isinstance(x, PeerState):
                peers.update_state(x, own)
            else:
                peers.update_range(x, own)
        peers.update_vision(self.vision, own)
        return peers.tracks()

    def _unheard_peers(self, tracks: tuple[PeerTrack, ...]) -> tuple[int, ...]:
        """The roster's peers with no track from their own broadcasts (the launch waits for them); logged
        when the set changes."""
        heard = {tr.peer_id for tr in tracks if tr.last_broadcast_t_ns is not None}
        unheard = tuple(pid for pid in self.config.peer_ids if pid not in heard)
        if unheard != self._unheard:
            if unheard:
                log.info("peers not heard from: %s", ", ".join(map(str, unheard)))
            else:
                log.info("every peer heard from (%d)", len(self.config.peer_ids))
            self._unheard = unheard
        return unheard

    def _position(
        self, t_ns: int, alt: AltitudeEstimate, hor: HorizontalEstimate
    ) -> tuple[
        tuple[float, float] | None, tuple[float, float] | None, float | None, float | None, bool, bool
    ]:
        """The position the mission flies on: the fused estimates, or the raw fix as a baseline."""
        if self.config.position_source == "raw":
            fix = self._last_fix
            if fix is None or self._last_fix_ne is None:
                return None, None, None, None, False, False
            fresh = t_ns - fix.t_ns <= NS
            height = fix.alt_msl_m - self.config.ground_alt_msl_m
            return self._last_fix_ne, hor.vel_ne_mps, height, alt.climb_mps, fresh, fresh
        return hor.pos_ne_m, hor.vel_ne_mps, alt.height_m, alt.climb_mps, hor.healthy, alt.healthy


def _own_sigma_m(alt: AltitudeEstimate, hor: HorizontalEstimate) -> float:
    """sqrt of the trace of the own position covariance (north, east, height)."""
    var = hor.covariance[0] + hor.covariance[5] + alt.covariance[0][0]
    return math.sqrt(var) if math.isfinite(var) and var > 0 else 0.0
