"""The mission layer: what the vehicle should do next, from the fused state. Missions plug in here.

A mission sees a `MissionView` (the fused estimate, the autopilot's state and the last horizontal
ranging scan) and returns a `MissionOutput` (at most one setpoint, any commands, and its phase for the
flight log). It keeps its own state and reads no clock but the view's `t_ns`.
"""

from __future__ import annotations

import logging
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Final, Protocol

from edge.core.commands import CommandOutcome
from edge.core.estimation.common import EstimationError
from edge.core.estimation.landing_target import LandingTargetFilter, LandingTargetParams
from edge.core.types import AttitudeReading, Command, CommandKind, ObstacleScan, Setpoint, VisionFrame

log = logging.getLogger(__name__)

NS = 1_000_000_000
MODE_GUIDED = 4
MODE_LAND = 9
MAV_LANDED_IN_AIR = 2


@dataclass(frozen=True, slots=True)
class MissionView:
    t_ns: int
    connected: bool
    mode: int | None
    armed: bool
    landed_state: int | None
    pos_ne_m: tuple[float, float] | None
    vel_ne_mps: tuple[float, float] | None
    height_m: float | None
    climb_mps: float | None
    estimate_healthy: bool
    outcomes: tuple[CommandOutcome, ...] = ()
    # The last OBSTACLE_DISTANCE the core received (None before the first); missions check its age.
    obstacle_scan: ObstacleScan | None = None
    # The detector's latest result and health (None: no [perception], or nothing from it yet).
    vision: VisionFrame | None = None
    # The autopilot's latest attitude (None before the first).
    attitude: AttitudeReading | None = None


@dataclass(frozen=True, slots=True)
class MissionOutput:
    phase: str
    setpoint: Setpoint | None = None
    commands: tuple[Command, ...] = ()
    done: bool = False
    failed: str = ""
    hold: str = ""
    """Non-empty: the mission cannot fly on its input (a bad scan, no position) and asks the safety layer
    to hold position, for this reason; the core's TickOutput.safety_reason then says so."""
    note: str = ""
    """What the mission has to say on entering this phase (the flight log's detail of the phase change)."""


class Mission(Protocol):
    name: str

    def step(self, view: MissionView) -> MissionOutput: ...


LAUNCH_PHASES = ("wait_vehicle", "set_guided", "arm", "takeoff")


class PhasedMission(ABC):
    """The phase machine every mission shares: commands, the launch and the hand-over to LAND.

    A mission (a dataclass) declares the attributes below and calls `_launch` while `phase` is one of
    LAUNCH_PHASES (wait for the vehicle, GUIDED, arm, take off) and `_land` in its "landing" phase. Each
    command is issued once per phase entry (the command tracker does the low-level retries); a refused or
    timed-out one is tried again `command_attempts` times, then the mission fails.
    """

    name: str
    phase: str
    _phase_t_ns: int
    _sent: dict[str, int]
    _attempts: dict[str, int]
    _failure: str

    @property
    @abstractmethod
    def command_attempts(self) -> int:
        """How often a refused or timed-out command is tried before the mission fails."""

    def _go(self, phase: str, t_ns: int) -> None:
        log.info("mission %s: %s -> %s", self.name, self.phase, phase)
        self.phase = phase
        self._phase_t_ns = t_ns

    def _once(self, key: str, cmd: Command) -> tuple[Command, ...]:
        """Issue a command once per phase entry."""
        if key in self._sent:
            return ()
        self._sent[key] = cmd.t_ns
        self._attempts[key] = self._attempts.get(key, 0) + 1
        return (cmd,)

    def _refused(self, view: MissionView, kind: CommandKind, key: str) -> str:
        """Why to give up on `key` (after too many refusals), or "" (and a refusal re-arms `_once`)."""
        for o in view.outcomes:
            if o.command.kind == kind and not o.accepted:
                if self._attempts.get(key, 0) >= self.command_attempts:
                    return f"{kind.value} failed {self._attempts[key]} times (last result {o.result})"
                self._sent.pop(key, None)
        return ""

    def _command(self, view: MissionView, kind: CommandKind, key: str, value: float = 0.0) -> MissionOutput:
        err = self._refused(view, kind, key)
        if err:
            return self._fail(err)
        return MissionOutput(self.phase, commands=self._once(key, Command(view.t_ns, kind, value)))

    def _fail(self, why: str) -> MissionOutput:
        log.warning("mission %s failed: %s", self.name, why)
        self.phase = "failed"
        self._failure = why
        return MissionOutput(self.phase, failed=why)

    def _launch(self, view: MissionView, climb_alt_m: float) -> MissionOutput | None:
        """This tick's output while launching; None once in the air and high enough to go on."""
        t = view.t_ns
        if self.phase == "wait_vehicle":
            if view.connected and view.estimate_healthy and view.mode is not None:
                self._go("set_guided", t)
            return MissionOutput(self.phase)
        if self.phase == "set_guided":
            if view.mode == MODE_GUIDED:
                self._go("arm", t)
                return MissionOutput(self.phase)
            return self._command(view, CommandKind.SET_MODE, "mode", float(MODE_GUIDED))
        if self.phase == "arm":
            if view.armed:
                self._go("takeoff", t)
                return MissionOutput(self.phase)
            return self._command(view, CommandKind.ARM, "arm")
        if not view.armed:
            return self._fail("disarmed during takeoff")
        # The autopilot's takeoff height is measured from its own home, which can be off by the GPS's
        # vertical noise: once it says it is in the air and halfway up, the mission corrects the height on
        # the fused estimate instead of waiting for a height the autopilot's takeoff may never reach.
        in_air = view.landed_state == MAV_LANDED_IN_AIR
        if view.height_m is not None and (
            view.height_m >= climb_alt_m - 0.15 or (in_air and view.height_m >= 0.5 * climb_alt_m)
        ):
            return None
        return self._command(view, CommandKind.TAKEOFF, "takeoff", climb_alt_m)

    def _land(self, view: MissionView) -> MissionOutput:
        """The "landing" phase: LAND until the autopilot disarms, then done."""
        if not view.armed:
            self._go("done", view.t_ns)
            return MissionOutput(self.phase, done=True)
        return self._command(view, CommandKind.LAND, "land")


@dataclass(frozen=True, slots=True)
class FixedPointLandingParams:
    """The paper's fixed-point takeoff and landing, every number configurable.

    Take off to `climb_alt_m`, fly to the pre-landing point `(target_n_m, target_e_m)` at that height,
    settle, descend on the fused altitude (ultrasonic near the ground), hand over to the autopilot's LAND
    for the last `handover_height_m`, and wait for the disarm.

    Precision landing (`precision_landing = true`, needs [perception] with a downward camera): once the
    landing pad has been seen `LandingTargetParams.min_measurements` times between `pad_min_height_m` and
    20 m, within `pad_max_offset_m` of the configured point, the mission settles and descends onto the pad
    as the camera sees it instead of onto the configured point (`edge.core.estimation.landing_target`;
    `pad_angle_sigma_rad` is the error of one box centre's ray, `pad_drift_sigma_mps` how fast the flight
    estimate drifts against the ground; the defaults fit the bench's 120 degree downward camera). A pad
    never seen leaves the configured point, as PX4's opportunistic precision landing does.
    """

    target_n_m: float = 8.0
    target_e_m: float = 8.0
    climb_alt_m: float = 3.0
    cruise_speed_mps: float = 1.5
    position_gain_per_s: float = 0.8
    arrive_radius_m: float = 0.10
    settle_s: float = 3.0
    descent_speed_mps: float = 0.5
    slow_descent_speed_mps: float = 0.25
    slow_below_m: float = 1.0
    handover_height_m: float = 0.25
    height_gain_per_s: float = 1.0
    command_attempts: int = 3
    precision_landing: bool = False
    pad_min_height_m: float = 0.9
    pad_max_offset_m: float = 2.0
    pad_angle_sigma_rad: float = 0.03
    pad_drift_sigma_mps: float = 0.005
    camera_offset_body_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        self.landing_target()  # bad pad_* values are refused with the parameters, not at mission start

    def landing_target(self) -> LandingTargetParams:
        """The pad estimator's parameters; an EstimationError names the mission's own key."""
        try:
            return LandingTargetParams(**{name: getattr(self, key) for name, key in _PAD_KEYS.items()})
        except EstimationError as exc:
            msg = str(exc)
            for name, key in _PAD_KEYS.items():
                msg = msg.replace(f"LandingTargetParams.{name}", key)
            raise EstimationError(msg) from None


#: LandingTargetParams field -> the FixedPointLandingParams key that sets it.
_PAD_KEYS: Final = {
    "min_height_m": "pad_min_height_m",
    "max_offset_m": "pad_max_offset_m",
    "angle_sigma_rad": "pad_angle_sigma_rad",
    "drift_sigma_mps": "pad_drift_sigma_mps",
    "camera_offset_body_m": "camera_offset_body_m",
}


@dataclass
class FixedPointLanding(PhasedMission):
    """Arm, take off, climb, fly to the point, settle, descend on the fused height, land, disarm."""

    params: FixedPointLandingParams = field(default_factory=FixedPointLandingParams)
    name: str = "fixed_point_landing"
    phase: str = "wait_vehicle"
    _phase_t_ns: int = 0
    _sent: dict[str, int] = field(default_factory=dict)
    _attempts: dict[str, int] = field(default_factory=dict)
    _settled_since_ns: int | None = None
    _failure: str = ""
    pad: LandingTargetFilter | None = None

    def __post_init__(self) -> None:
        p = self.params
        if p.precision_landing:
            self.pad = LandingTargetFilter(p.landing_target(), (p.target_n_m, p.target_e_m))

    @property
    def command_attempts(self) -> int:
        return self.params.command_attempts

    def step(self, view: MissionView) -> MissionOutput:
        if self.phase in LAUNCH_PHASES:
            launching = self._launch(view, self.params.climb_alt_m)
            if launching is not None:
                return launching
            self._go("transit", view.t_ns)
        if self.phase in ("transit", "settle", "descend"):
            if not view.armed:
                return self._fail(f"disarmed in {self.phase}")
            if view.mode != MODE_GUIDED:
                return self._fail(f"autopilot left GUIDED (mode {view.mode}) in {self.phase}")
            return self._fly(view)
        if self.phase == "landing":
            return self._land(view)
        return MissionOutput(self.phase, done=self.phase == "done", failed=self._failure)

    def _fly(self, view: MissionView) -> MissionOutput:
        p = self.params
        t = view.t_ns
        if view.pos_ne_m is None or view.height_m is None:
            # No estimate: ask for nothing, the safety layer and the autopilot's timeout take over.
            return MissionOutput(self.phase)
        target_n, target_e = self._target(view)
        en = target_n - view.pos_ne_m[0]
        ee = target_e - view.pos_ne_m[1]
        dist = math.hypot(en, ee)
        speed = min(p.position_gain_per_s * dist, p.cruise_speed_mps)
        vn, ve = (en / dist * speed, ee / dist * speed) if dist > 1e-9 else (0.0, 0.0)
        if self.phase == "transit":
            climb = p.height_gain_per_s * (p.climb_alt_m - view.height_m)
            if dist < p.arrive_radius_m:
                self._go("settle", t)
                self._settled_since_ns = t
        elif self.phase == "settle":
            climb = p.height_gain_per_s * (p.climb_alt_m - view.height_m)
            if dist > 2 * p.arrive_radius_m:
                self._settled_since_ns = t
            elif self._settled_since_ns is not None and t - self._settled_since_ns >= p.settle_s * NS:
                self._go("descend", t)
        else:
            rate = p.slow_descent_speed_mps if view.height_m < p.slow_below_m else p.descent_speed_mps
            climb = -rate
            if view.height_m <= p.handover_height_m:
                self._go("landing", t)
                return MissionOutput(
                    self.phase,
                    commands=self._once("land", Command(t, CommandKind.LAND)),
                    note="" if self.pad is None else self.pad.tally(),
                )
        sp = Setpoint(t, (vn, ve, -climb))
        return MissionOutput(self.phase, setpoint=sp)

    def _target(self, view: MissionView) -> tuple[float, float]:
        """Where to land: the pad as the camera sees it once it has been seen enough, else the point."""
        p = self.params
        pad = self.pad
        if pad is None:
            return p.target_n_m, p.target_e_m
        pad.note_pose(view.t_ns, view.pos_ne_m, view.height_m)
        if view.attitude is not None:
            pad.note_attitude(view.attitude)
        was_ready = pad.ready
        pad.update(view.vision)
        est = pad.estimate
        if not pad.ready or est is None:
            return p.target_n_m, p.target_e_m
        if not was_ready:
            log.info(
                "mission %s: landing pad seen at (%.3f, %.3f) m, %.3f m from the configured point; "
                "landing on it",
                self.name,
                *est.pos_ne_m,
                math.hypot(est.pos_ne_m[0] - p.target_n_m, est.pos_ne_m[1] - p.target_e_m),
            )
        return est.pos_ne_m
