"""What every mission shares: the view it reads, the output it returns, and the phase machine that issues
its commands (mode, arm, takeoff, LAND) with their retries, launches and hands over to LAND.

A mission sees a `MissionView` (the fused estimate, the autopilot's state and the last horizontal
ranging scan) and returns a `MissionOutput` (at most one setpoint, any commands, and its phase for the
flight log). It keeps its own state and reads no clock but the view's `t_ns`.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from edge.core.commands import CommandOutcome
from edge.core.types import (
    AttitudeReading,
    Command,
    CommandKind,
    ObstacleScan,
    PeerClaims,
    PeerTargets,
    Setpoint,
    VisionFrame,
)

if TYPE_CHECKING:
    from edge.core.estimation.peers import PeerTrack
    from edge.mapping.builder import MapView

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
    # The newest view of the occupancy map the daemon builds off the control path (None: no [mapping],
    # or no view finished yet).
    map_view: MapView | None = None
    # The roster's peers this vehicle has no broadcast track of (its daemon not heard yet, or lost): the
    # launch waits for them, since where an unheard peer is, is not known.
    peers_unheard: tuple[int, ...] = ()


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


@runtime_checkable
class PeerTracking(Protocol):
    """A mission that reads the peer tracks (the exploration mission's frontier split): the core calls
    `peer_tracks` with the tick's tracks before each `step`."""

    def peer_tracks(self, t_ns: int, tracks: Sequence[PeerTrack]) -> None: ...


@runtime_checkable
class PeerAware(PeerTracking, Protocol):
    """A mission that talks to its peers beyond the states every vehicle broadcasts (the swarm target
    mission: target observations and the allocation's claims). The core calls, in each tick before `step`,
    `peer_tracks` with the tick's peer tracks and `peer_input` with every such message received since the
    last tick (in arrival order); after `step` it takes `peer_outbox` into `TickOutput.peer_sends`, which
    the driver (the daemon, the lockstep bench) sends on the peer link. Bad messages are dropped and
    counted by the mission, never raised on."""

    def peer_tracks(self, t_ns: int, tracks: Sequence[PeerTrack]) -> None: ...

    def peer_input(self, x: PeerTargets | PeerClaims) -> None: ...

    def peer_outbox(self) -> list[PeerTargets | PeerClaims]: ...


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
            ready = view.connected and view.estimate_healthy and view.mode is not None
            if ready and not view.peers_unheard:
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

    def _in_guided_flight(self, view: MissionView) -> MissionOutput | None:
        """The failure output when the vehicle is no longer armed in GUIDED (a mission's own flying phases
        need both), else None."""
        if not view.armed:
            return self._fail(f"disarmed in {self.phase}")
        if view.mode != MODE_GUIDED:
            return self._fail(f"autopilot left GUIDED (mode {view.mode}) in {self.phase}")
        return None

    def _start_landing(self, t_ns: int, note: str = "") -> MissionOutput:
        """Hand over to the autopilot's LAND: enter "landing" and issue LAND (once; `_land` retries it)."""
        self._go("landing", t_ns)
        return MissionOutput(
            self.phase, commands=self._once("land", Command(t_ns, CommandKind.LAND)), note=note
        )

    def _land(self, view: MissionView) -> MissionOutput:
        """The "landing" phase: LAND until the autopilot disarms, then done."""
        if not view.armed:
            self._go("done", view.t_ns)
            return MissionOutput(self.phase, done=True)
        return self._command(view, CommandKind.LAND, "land")


def hold_height_setpoint(
    t_ns: int, vel_ne_mps: tuple[float, float], climb_mps: float, yaw_rad: float | None = None
) -> Setpoint:
    """A velocity setpoint: horizontal `vel_ne_mps`, up at `climb_mps` (NED down is its negative)."""
    return Setpoint(t_ns, (vel_ne_mps[0], vel_ne_mps[1], -climb_mps), yaw_rad=yaw_rad)


def height_climb_mps(gain_per_s: float, target_m: float, height_m: float) -> float:
    """The climb rate that holds `target_m`: gain_per_s times the height error."""
    return gain_per_s * (target_m - height_m)
