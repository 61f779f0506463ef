"""The last stage before the wire: limits, geofence, estimator health and separation from the other
vehicles, applied to what the mission wants.

The safety layer never invents motion of its own accord: it clips a setpoint (speed and climb limits, no
velocity that leaves the fence), replaces it with a hold (zero velocity) while an estimate is unhealthy,
or stops streaming and commands the autopilot's LAND (fence breach, or an estimate unhealthy for longer
than `unhealthy_hold_s`), whose own estimator and land detector then take over. Where collision
prevention is on (`collision_prevention_m`, off by default, as PX4's CP_DIST) it slows a velocity towards
a ranger return. The one exception is separation: every velocity setpoint that leaves the layer while
flying on a healthy estimate (a mission's, or a mission hold's) is filtered against the peer tracks by
`edge.core.separation` (a control barrier function), which may slow, turn or back the vehicle away from
a peer; each decision carries what the filter did (`SafetyDecision.separation`) and the reason names the
peer that bound it. While the own estimate is unhealthy the hold is not filtered: where the vehicle is,
is what is not known.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from edge.core.estimation.peers import PeerTrack
from edge.core.separation import (
    LostPeers,
    SeparationParams,
    SeparationReport,
    brake_for_obstacles,
    filter_velocity,
)
from edge.core.types import Command, CommandKind, ObstacleScan, Setpoint, Vec3

log = logging.getLogger(__name__)

NS = 1_000_000_000


@dataclass(frozen=True, slots=True)
class SafetyParams:
    """Limits in the local NED frame (north/east bounds of the fence, heights above home)."""

    max_speed_mps: float = 3.0
    max_climb_mps: float = 1.5
    max_descent_mps: float = 1.0
    fence_n_min_m: float = -50.0
    fence_n_max_m: float = 50.0
    fence_e_min_m: float = -50.0
    fence_e_max_m: float = 50.0
    fence_max_height_m: float = 20.0
    # How long an estimate may be unhealthy (holding) before landing.
    unhealthy_hold_s: float = 3.0
    # Separation from the peer tracks (edge.core.separation): the closest two vehicles may come (3-D, at
    # the F450's scale), each peer's keep-out inflated by k sigma of both positions, the barrier's rate.
    separation_enabled: bool = True
    min_separation_m: float = 2.0
    separation_sigma_k: float = 2.0
    separation_gamma_per_s: float = 1.0
    # A peer that has not broadcast for this long is stale: its keep-out grows by the margin (its sigma
    # already grows with the track's age); no keep-out is larger than max_keepout_m.
    separation_stale_after_s: float = 1.0
    separation_stale_margin_m: float = 2.0
    separation_max_keepout_m: float = 10.0
    # Peers further than this are not considered.
    separation_consider_within_m: float = 30.0
    # Closing on a keep-out within the horizon: the desired velocity turns right by this fraction of its
    # speed (0: off), so two vehicles head-on pass instead of stopping nose to nose.
    separation_keep_right: float = 0.3
    separation_conflict_horizon_s: float = 2.0
    # A peer whose track the tracker dropped (nothing heard of it for its drop_after_s: its companion gone)
    # stays a keep-out this long around where its track last had an input, not moving, its uncertainty
    # growing at the rate (edge.core.separation, "Lost peers"); 0: forgotten with its track.
    separation_lost_hold_s: float = 30.0
    separation_lost_growth_mps: float = 0.5
    # A peer that has had no input for this long is taken to have flown on at its last velocity this long
    # and stopped: an autopilot whose companion died holds its last velocity setpoint until its own
    # timeout (ArduPilot GUID_TIMEOUT, 3 s on the bench; PX4 COM_OF_LOSS_T) and then brakes
    # (edge.core.separation, "Lost peers"); 0: stopped at its last input.
    separation_lost_coast_s: float = 3.0
    # The filter never adds descent towards the ground below this height (a peer above makes "down" its
    # cheapest way out); the mission's own descent, a landing's, passes (edge.core.separation, "The floor").
    separation_floor_m: float = 1.0
    # Nor does it add motion towards a ranger return closer than obstacle_stop_m, and it slows what it adds
    # towards one within obstacle_within_m (edge.core.separation, "The walls"); within 0: walls not seen.
    separation_obstacle_stop_m: float = 1.0
    separation_obstacle_within_m: float = 5.0
    # Collision prevention (PX4's CP_DIST), for every mission: the commanded velocity towards a ranger
    # return d away is at most collision_prevention_gain_per_s (d - collision_prevention_m), so the
    # vehicle slows near an obstacle and stops this far from it (edge.core.separation.brake_for_obstacles);
    # along or away from it is free. 0: off.
    collision_prevention_m: float = 0.0
    collision_prevention_gain_per_s: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "min_separation_m",
            "separation_gamma_per_s",
            "separation_max_keepout_m",
            "separation_consider_within_m",
            "separation_conflict_horizon_s",
            "collision_prevention_gain_per_s",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"SafetyParams.{name} must be a number > 0, got {value!r}")
        for name in (
            "separation_sigma_k",
            "separation_stale_after_s",
            "separation_stale_margin_m",
            "separation_keep_right",
            "separation_lost_hold_s",
            "separation_lost_growth_mps",
            "separation_lost_coast_s",
            "separation_floor_m",
            "separation_obstacle_stop_m",
            "separation_obstacle_within_m",
            "collision_prevention_m",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"SafetyParams.{name} must be a number >= 0, got {value!r}")
        if self.separation_max_keepout_m < self.min_separation_m:
            raise ValueError(
                f"SafetyParams.separation_max_keepout_m ({self.separation_max_keepout_m}) must be at least "
                f"min_separation_m ({self.min_separation_m})"
            )

    def separation(self) -> SeparationParams:
        return SeparationParams(
            min_separation_m=self.min_separation_m,
            sigma_k=self.separation_sigma_k,
            gamma_per_s=self.separation_gamma_per_s,
            stale_after_s=self.separation_stale_after_s,
            stale_margin_m=self.separation_stale_margin_m,
            max_keepout_m=self.separation_max_keepout_m,
            consider_within_m=self.separation_consider_within_m,
            keep_right=self.separation_keep_right,
            conflict_horizon_s=self.separation_conflict_horizon_s,
            max_speed_mps=self.max_speed_mps,
            max_climb_mps=self.max_climb_mps,
            max_descent_mps=self.max_descent_mps,
            lost_hold_s=self.separation_lost_hold_s,
            lost_growth_mps=self.separation_lost_growth_mps,
            lost_coast_s=self.separation_lost_coast_s,
            floor_height_m=self.separation_floor_m,
            obstacle_stop_m=self.separation_obstacle_stop_m,
            obstacle_within_m=self.separation_obstacle_within_m,
        )


@dataclass(frozen=True, slots=True)
class SafetyView:
    t_ns: int
    flying: bool
    pos_ne_m: tuple[float, float] | None
    height_m: float | None
    altitude_healthy: bool
    horizontal_healthy: bool
    # The own position in the swarm's shared NED frame and its uncertainty (sqrt of the covariance's
    # trace), and the peer tracks at t_ns: what the separation filter keeps apart. None / (): no filtering.
    own_pos_ned_m: Vec3 | None = None
    own_pos_sigma_m: float = 0.0
    peers: tuple[PeerTrack, ...] = ()
    # The horizontal ranger returns as (north, east) unit direction and distance: the separation filter
    # never adds motion towards one (edge.core.separation, "The walls"). (): none known.
    obstacles: tuple[tuple[float, float, float], ...] = ()


def scan_obstacles(
    scan: ObstacleScan | None, yaw_rad: float | None, t_ns: int, max_age_s: float = 0.5
) -> tuple[tuple[float, float, float], ...]:
    """An obstacle scan (body angles clockwise from forward) as `SafetyView.obstacles` at heading
    `yaw_rad`: the returns short of the scan's reach, from a scan no older than `max_age_s`."""
    if scan is None or yaw_rad is None or not math.isfinite(yaw_rad) or t_ns - scan.t_ns > max_age_s * NS:
        return ()
    out = []
    for angle, d in zip(scan.angles_rad, scan.distances_m, strict=True):
        if d is None or not (math.isfinite(d) and math.isfinite(angle)) or d >= scan.max_m or d < 0:
            continue
        out.append((math.cos(yaw_rad + angle), math.sin(yaw_rad + angle), float(d)))
    return tuple(out)


@dataclass(frozen=True, slots=True)
class SafetyDecision:
    setpoint: Setpoint | None
    commands: tuple[Command, ...]
    reason: str  # empty when the mission's output went through unchanged (clipping aside)
    land: bool = False  # safety has taken over: the mission is over
    separation: SeparationReport | None = None  # what the separation filter did (None: it did not run)


class SafetyLayer:
    def __init__(self, params: SafetyParams) -> None:
        self.p = params
        self._unhealthy_since_ns: int | None = None
        self._landing_commanded = False
        self._mission_hold = ""
        self._separation = params.separation()
        self._lost = LostPeers(
            params.separation_lost_hold_s, params.separation_lost_growth_mps, params.separation_lost_coast_s
        )
        self._ghosts: tuple[PeerTrack, ...] = ()
        self.reason = ""

    def apply(self, view: SafetyView, setpoint: Setpoint | None, mission_hold: str = "") -> SafetyDecision:
        # Every tick, flying or not: a peer lost while this vehicle waits on the ground is kept out too.
        self._ghosts = self._lost.update(view.t_ns, view.peers)
        if self._landing_commanded:
            return SafetyDecision(None, (), self.reason, land=True)
        if not view.flying:
            return SafetyDecision(setpoint, (), "")
        if not (view.altitude_healthy and view.horizontal_healthy):
            # Hold first (a 2 s link loss starves the estimators), land if it lasts.
            which = "altitude" if not view.altitude_healthy else "horizontal"
            if self._unhealthy_since_ns is None:
                self._unhealthy_since_ns = view.t_ns
                log.warning("%s estimate unhealthy: holding", which)
            if view.t_ns - self._unhealthy_since_ns > self.p.unhealthy_hold_s * NS:
                return self._land(view.t_ns, f"{which} estimate unhealthy for too long")
            return SafetyDecision(
                Setpoint(view.t_ns, (0.0, 0.0, 0.0)), (), f"{which} estimate unhealthy: hold"
            )
        self._unhealthy_since_ns = None
        if view.pos_ne_m is not None and view.height_m is not None:
            breach = self._fence_breach(view.pos_ne_m, view.height_m)
            if breach:
                return self._land(view.t_ns, f"geofence breach: {breach}")
        if mission_hold:
            # The mission cannot fly on its input: no horizontal motion, whatever its setpoint says; its
            # height correction and heading are kept.
            if mission_hold != self._mission_hold:
                log.warning("safety: mission holds position: %s", mission_hold)
            self._mission_hold = mission_hold
            vd = setpoint.vel_ned_mps[2] if setpoint is not None and setpoint.vel_ned_mps is not None else 0.0
            yaw = setpoint.yaw_rad if setpoint is not None else None
            hold = Setpoint(view.t_ns, (0.0, 0.0, vd), yaw_rad=yaw)
            return self._separate(self._clip(hold, view), view, f"mission hold: {mission_hold}")
        self._mission_hold = ""
        if setpoint is None or setpoint.vel_ned_mps is None:
            return SafetyDecision(setpoint, (), "")
        sp, why = self._prevent_collision(self._clip(setpoint, view), view)
        return self._separate(sp, view, why)

    def _prevent_collision(self, sp: Setpoint, view: SafetyView) -> tuple[Setpoint, str]:
        """Slow a (clipped) velocity setpoint towards the ranger returns (`collision_prevention_m`)."""
        if self.p.collision_prevention_m <= 0 or sp.vel_ned_mps is None or not view.obstacles:
            return sp, ""
        brake = brake_for_obstacles(
            sp.vel_ned_mps,
            view.obstacles,
            self.p.collision_prevention_m,
            self.p.collision_prevention_gain_per_s,
        )
        if not brake.changed:
            return sp, ""
        why = f"collision prevention: obstacle {brake.binding_m:.1f} m"
        return Setpoint(sp.t_ns, brake.filtered_ned_mps, sp.pos_ned_m, sp.yaw_rad), why

    def _separate(self, sp: Setpoint, view: SafetyView, reason: str) -> SafetyDecision:
        """Filter a (clipped) velocity setpoint against the peer tracks; the reason names a binding peer."""
        if not self.p.separation_enabled or view.own_pos_ned_m is None or sp.vel_ned_mps is None:
            return SafetyDecision(sp, (), reason)
        report = filter_velocity(
            view.t_ns,
            sp.vel_ned_mps,
            view.own_pos_ned_m,
            view.own_pos_sigma_m,
            view.peers,
            self._separation,
            self._ghosts,
            own_height_m=view.height_m,
            obstacles=view.obstacles,
        )
        if report.changed:
            who = f"peer {report.binding_peer}" if report.binding_peer is not None else "keep right"
            if report.binding_peer is not None and report.binding_peer in report.lost_peers:
                who += " (lost: kept out where it was last)"
            word = "separation" if report.feasible else "separation (boxed in)"
            reason = f"{reason}; {word}: {who}" if reason else f"{word}: {who}"
            sp = Setpoint(sp.t_ns, report.filtered_ned_mps, sp.pos_ned_m, sp.yaw_rad)
        return SafetyDecision(sp, (), reason, separation=report)

    def _fence_breach(self, ne: tuple[float, float], height_m: float) -> str:
        p = self.p
        n, e = ne
        if not p.fence_n_min_m <= n <= p.fence_n_max_m or not p.fence_e_min_m <= e <= p.fence_e_max_m:
            return f"position ({n:.1f}, {e:.1f}) outside the fence"
        if height_m > p.fence_max_height_m:
            return f"height {height_m:.1f} m above {p.fence_max_height_m} m"
        return ""

    def _clip(self, sp: Setpoint, view: SafetyView) -> Setpoint:
        p = self.p
        vn, ve, vd = sp.vel_ned_mps if sp.vel_ned_mps is not None else (0.0, 0.0, 0.0)
        if not all(math.isfinite(v) for v in (vn, ve, vd)):
            return Setpoint(sp.t_ns, (0.0, 0.0, 0.0))
        speed = math.hypot(vn, ve)
        if speed > p.max_speed_mps:
            vn, ve = vn * p.max_speed_mps / speed, ve * p.max_speed_mps / speed
        vd = min(max(vd, -p.max_climb_mps), p.max_descent_mps)
        # Do not fly towards a fence we are within a second of.
        if view.pos_ne_m is not None:
            n, e = view.pos_ne_m
            if (n + vn > p.fence_n_max_m and vn > 0) or (n + vn < p.fence_n_min_m and vn < 0):
                vn = 0.0
            if (e + ve > p.fence_e_max_m and ve > 0) or (e + ve < p.fence_e_min_m and ve < 0):
                ve = 0.0
        if view.height_m is not None and view.height_m - vd > p.fence_max_height_m and vd < 0:
            vd = 0.0
        return Setpoint(sp.t_ns, (vn, ve, vd), sp.pos_ned_m, sp.yaw_rad)

    def _land(self, t_ns: int, why: str) -> SafetyDecision:
        log.error("safety: %s -> LAND", why)
        self._landing_commanded = True
        self.reason = why
        return SafetyDecision(None, (Command(t_ns, CommandKind.LAND),), why, land=True)
