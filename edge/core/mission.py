"""The mission layer: what the vehicle should do next, from the fused state. Missions plug in here.

A mission sees a `MissionView` (the fused estimate, the autopilot's state and the last horizontal
ranging scan) and returns a `MissionOutput` (at most one setpoint, any commands, and its phase for the
flight log). It keeps its own state and reads no clock but the view's `t_ns`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Protocol

from edge.core.commands import CommandOutcome
from edge.core.types import Command, CommandKind, ObstacleScan, Setpoint, VisionFrame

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


@dataclass(frozen=True, slots=True)
class MissionOutput:
    phase: str
    setpoint: Setpoint | None = None
    commands: tuple[Command, ...] = ()
    done: bool = False
    failed: str = ""


class Mission(Protocol):
    name: str

    def step(self, view: MissionView) -> MissionOutput: ...


@dataclass(frozen=True, slots=True)
class FixedPointLandingParams:
    """The paper's fixed-point takeoff and landing, every number configurable.

    Take off to `climb_alt_m`, fly to the pre-landing point `(target_n_m, target_e_m)` at that height,
    settle, descend on the fused altitude (ultrasonic near the ground), hand over to the autopilot's LAND
    for the last `handover_height_m`, and wait for the disarm.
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


@dataclass
class FixedPointLanding:
    """Arm, take off, climb, fly to the point, settle, descend on the fused height, land, disarm."""

    params: FixedPointLandingParams = field(default_factory=FixedPointLandingParams)
    name: str = "fixed_point_landing"
    phase: str = "wait_vehicle"
    _phase_t_ns: int = 0
    _sent: dict[str, int] = field(default_factory=dict)
    _attempts: dict[str, int] = field(default_factory=dict)
    _settled_since_ns: int | None = None
    _failure: str = ""

    def _go(self, phase: str, t_ns: int) -> None:
        log.info("mission %s: %s -> %s", self.name, self.phase, phase)
        self.phase = phase
        self._phase_t_ns = t_ns

    def _once(self, key: str, cmd: Command) -> tuple[Command, ...]:
        """Issue a command once per phase entry; the tracker does the low-level retries."""
        if key in self._sent:
            return ()
        self._sent[key] = cmd.t_ns
        self._attempts[key] = self._attempts.get(key, 0) + 1
        return (cmd,)

    def _retry_after_failure(self, view: MissionView, kind: CommandKind, key: str) -> str:
        """A refused or timed-out command is tried again a few times, then the mission fails."""
        for o in view.outcomes:
            if o.command.kind == kind and not o.accepted:
                if self._attempts.get(key, 0) >= self.params.command_attempts:
                    return f"{kind.value} failed {self._attempts[key]} times (last result {o.result})"
                self._sent.pop(key, None)
        return ""

    def step(self, view: MissionView) -> MissionOutput:
        p = self.params
        t = view.t_ns
        if self.phase == "wait_vehicle":
            if view.connected and view.estimate_healthy and view.mode is not None:
                self._go("set_guided", t)
            return MissionOutput(self.phase)
        if self.phase == "set_guided":
            if view.mode == MODE_GUIDED:
                self._go("arm", t)
                return MissionOutput(self.phase)
            err = self._retry_after_failure(view, CommandKind.SET_MODE, "mode")
            if err:
                return self._fail(err)
            return MissionOutput(self.phase, commands=self._once("mode", Command(t, CommandKind.SET_MODE, 4)))
        if self.phase == "arm":
            if view.armed:
                self._go("takeoff", t)
                return MissionOutput(self.phase)
            err = self._retry_after_failure(view, CommandKind.ARM, "arm")
            if err:
                return self._fail(err)
            return MissionOutput(self.phase, commands=self._once("arm", Command(t, CommandKind.ARM)))
        if self.phase == "takeoff":
            if not view.armed:
                return self._fail("disarmed during takeoff")
            # The autopilot's takeoff height is measured from its own home, which can be off by the GPS's
            # vertical noise: once it says it is in the air and halfway up, transit corrects the height
            # on the fused estimate instead of waiting for a height it may never reach.
            in_air = view.landed_state == MAV_LANDED_IN_AIR
            high_enough = view.height_m is not None and (
                view.height_m >= p.climb_alt_m - 0.15 or (in_air and view.height_m >= 0.5 * p.climb_alt_m)
            )
            if high_enough:
                self._go("transit", t)
            else:
                err = self._retry_after_failure(view, CommandKind.TAKEOFF, "takeoff")
                if err:
                    return self._fail(err)
                cmd = Command(t, CommandKind.TAKEOFF, p.climb_alt_m)
                return MissionOutput(self.phase, commands=self._once("takeoff", cmd))
        if self.phase in ("transit", "settle", "descend"):
            if not view.armed:
                return self._fail(f"disarmed in {self.phase}")
            if view.mode != MODE_GUIDED:
                return self._fail(f"autopilot left GUIDED (mode {view.mode}) in {self.phase}")
            return self._fly(view)
        if self.phase == "landing":
            if not view.armed:
                self._go("done", t)
                return MissionOutput(self.phase, done=True)
            err = self._retry_after_failure(view, CommandKind.LAND, "land")
            if err:
                return self._fail(err)
            return MissionOutput(self.phase, commands=self._once("land", Command(t, CommandKind.LAND)))
        return MissionOutput(self.phase, done=self.phase == "done", failed=self._failure)

    def _fly(self, view: MissionView) -> MissionOutput:
        p = self.params
        t = view.t_ns
        if view.pos_ne_m is None or view.height_m is None:
            # No estimate: ask for nothing, the safety layer and the autopilot's timeout take over.
            return MissionOutput(self.phase)
        en = p.target_n_m - view.pos_ne_m[0]
        ee = p.target_e_m - view.pos_ne_m[1]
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
                return MissionOutput(self.phase, commands=self._once("land", Command(t, CommandKind.LAND)))
        sp = Setpoint(t, (vn, ve, -climb))
        return MissionOutput(self.phase, setpoint=sp)

    def _fail(self, why: str) -> MissionOutput:
        log.warning("mission %s failed: %s", self.name, why)
        self.phase = "failed"
        self._failure = why
        return MissionOutput(self.phase, failed=why)
