"""Fault injection: truth-based triggers, the link shaper (loss, packet loss, latency) and sensor faults.

The same `FaultSchedule` runs inside the lockstep loop and inside the process-mode vehicle process, on
the simulator's truth and clock, so a fault starts at the same point of the flight in both modes. Link
faults act on datagrams between the edge and the vehicle (`LinkShaper`); sensor faults call the sensor
hooks of `hil.sim.sensors`; `edge_kill` is carried out by the driver (`LockstepDaemon.kill()` or SIGKILL).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Final

import numpy as np

from hil.bench.scenario import FaultSpec
from hil.sim.state import VehicleTruth
from hil.sim.vehicle import VirtualVehicle

TRIGGERS: Final = ("time", "airborne", "moving", "at_target", "descending")
AIRBORNE_M: Final = 1.0
MOVING_MPS: Final = 0.5
AT_TARGET_M: Final = 0.3
DESCENDING_MPS: Final = 0.2


@dataclass(frozen=True, slots=True)
class FaultKind:
    """One kind of fault: what it does (doc) and what its spec must hold."""

    doc: str
    validate: Callable[[FaultSpec], list[str]]
    link: bool = False  # acts on the edge <-> vehicle datagrams


def _needs_duration(spec: FaultSpec) -> list[str]:
    return [] if spec.duration_s > 0 else [f"{spec.kind} needs duration_s > 0"]


def _needs_probability(spec: FaultSpec) -> list[str]:
    return [] if spec.probability > 0 else [f"{spec.kind} needs probability in (0, 1]"]


def _latency(spec: FaultSpec) -> list[str]:
    return [] if spec.latency_s > 0 else ["latency needs latency_s > 0"]


def _glitch(spec: FaultSpec) -> list[str]:
    jump = math.hypot(*spec.offset_ned_m)
    return _needs_duration(spec) + ([] if jump > 0 else ["gps_glitch needs a non-zero offset_ned_m"])


def _no_duration(spec: FaultSpec) -> list[str]:
    return [] if spec.duration_s == 0 else ["edge_kill has no duration_s: a killed daemon stays dead"]


FAULT_KINDS: Final[dict[str, FaultKind]] = {
    "link_loss": FaultKind("every datagram both ways is lost for duration_s", _needs_duration, link=True),
    "packet_loss": FaultKind(
        "each datagram either way is lost with `probability` (duration_s 0: to the end)",
        _needs_probability,
        link=True,
    ),
    "latency": FaultKind(
        "each datagram either way arrives latency_s late (duration_s 0: to the end)", _latency, link=True
    ),
    "edge_kill": FaultKind("the edge daemon is killed (SIGKILL in process mode)", _no_duration),
    "gps_glitch": FaultKind("every fix jumps by offset_ned_m for duration_s", _glitch),
    "gps_outage": FaultKind("no positioning fix for duration_s", _needs_duration),
    "sonar_dropouts": FaultKind(
        "each ultrasonic echo is lost with `probability` for duration_s (0: to the end)", _needs_probability
    ),
    "sonar_stuck": FaultKind(
        "the ultrasonic reads value_m for duration_s (value_m 0: the reading at the trigger)",
        _needs_duration,
    ),
    "peer_forgery": FaultKind(
        "forged peer messages about the fault's vehicle on the peer link for duration_s (lockstep, several "
        "vehicles): bad tag, outside the roster, replayed, claimed id (hil.bench.forgery)",
        _needs_duration,
    ),
    "peer_link_loss": FaultKind(
        "the vehicle hears none of its peers on the peer link, nor they it, for duration_s (lockstep)",
        _needs_duration,
    ),
    "uwb_nlos_burst": FaultKind(
        "every UWB exchange of the vehicle's radio reads non-line-of-sight for duration_s (lockstep)",
        _needs_duration,
    ),
    "ranger_dropouts": FaultKind(
        "each horizontal ranger's reading is lost with `probability` for duration_s (0: to the end); "
        "OBSTACLE_DISTANCE says UINT16_MAX ('unknown') for it",
        _needs_probability,
    ),
}


@dataclass(frozen=True, slots=True)
class FaultEvent:
    """A fault that started (or ended) at t_s, with the truth position then."""

    t_s: float
    kind: str
    what: str  # "start" | "end"
    pos_ned_m: tuple[float, float, float]


class FaultSchedule:
    """Decides, step by step on the truth, when each fault of a scenario starts and ends."""

    def __init__(
        self,
        faults: tuple[FaultSpec, ...],
        target_ne_m: tuple[float, float],
        climb_alt_m: float,
    ) -> None:
        self.faults = faults
        self.target_ne_m = target_ne_m
        self.climb_alt_m = climb_alt_m
        self._reached_target = False
        self._armed_at: list[float | None] = [None] * len(faults)  # trigger seen: start at this time
        self._start: list[float | None] = [None] * len(faults)
        self._ended = [False] * len(faults)
        self.events: list[FaultEvent] = []

    def _triggered(self, trigger: str, truth: VehicleTruth) -> bool:
        height = -truth.pos_ned_m[2]
        if trigger == "time":
            return True
        if trigger == "airborne":
            return height > AIRBORNE_M
        if trigger == "moving":
            return height > AIRBORNE_M and math.hypot(*truth.vel_ned_mps[:2]) > MOVING_MPS
        if trigger == "at_target":
            return self._reached_target
        # descending
        return self._reached_target and truth.vel_ned_mps[2] > DESCENDING_MPS

    def step(self, truth: VehicleTruth) -> Iterator[tuple[int, FaultSpec, str]]:
        """The (index, fault, "start" | "end") transitions at this truth's time."""
        t = truth.t_s
        n, e, d = truth.pos_ned_m
        if not self._reached_target and (
            math.hypot(n - self.target_ne_m[0], e - self.target_ne_m[1]) < AT_TARGET_M
            and abs(-d - self.climb_alt_m) < AT_TARGET_M
        ):
            self._reached_target = True
        for i, f in enumerate(self.faults):
            if self._ended[i]:
                continue
            start = self._start[i]
            if start is None:
                armed = self._armed_at[i]
                if armed is None and self._triggered(f.trigger, truth):
                    armed = self._armed_at[i] = t + f.after_s
                if armed is not None and t >= armed:
                    self._start[i] = t
                    self.events.append(FaultEvent(t, f.kind, "start", truth.pos_ned_m))
                    yield i, f, "start"
                    if f.kind == "edge_kill":
                        self._ended[i] = True
            elif f.duration_s > 0 and t >= start + f.duration_s:
                self._ended[i] = True
                self.events.append(FaultEvent(t, f.kind, "end", truth.pos_ned_m))
                yield i, f, "end"

    def active(self, kind: str) -> list[FaultSpec]:
        """The faults of this kind that have started and not ended."""
        return [
            f
            for i, f in enumerate(self.faults)
            if f.kind == kind and self._start[i] is not None and not self._ended[i]
        ]


def apply_sensor_fault(vehicle: VirtualVehicle, fault: FaultSpec, t_s: float) -> None:
    """Start a sensor fault on the vehicle (it ends by itself at t_s + duration_s)."""
    until = t_s + fault.duration_s if fault.duration_s > 0 else math.inf
    sensors = vehicle.sensors
    if fault.kind == "gps_glitch":
        sensors.positioning.glitch(fault.offset_ned_m, until)
    elif fault.kind == "gps_outage":
        sensors.positioning.outage(until)
    elif fault.kind == "sonar_dropouts":
        sensors.ultrasonic.dropouts(fault.probability, until)
    elif fault.kind == "ranger_dropouts":
        sensors.ranging.dropouts(fault.probability, until)
    elif fault.kind == "sonar_stuck":
        # 0 freezes the reading the sonar gives now (to its 1 cm step): a driver that stopped updating.
        value = fault.value_m or round(vehicle.truth.alt_agl_m, 2)
        sensors.ultrasonic.stuck(value, until)


class LinkShaper:
    """Loses and delays datagrams between the edge and the vehicle as the link faults say.

    Each direction has its own seeded random stream, so the same seed loses the same datagrams. A
    delayed datagram is held in a queue ordered by due time (then by arrival, so order is kept) and let
    through by `release` once the clock reaches it.
    """

    def __init__(self, schedule: FaultSchedule, seed: int) -> None:
        self.schedule = schedule
        streams = np.random.SeedSequence([seed, 0x11CC]).spawn(2)
        self._rng = {"up": np.random.default_rng(streams[0]), "down": np.random.default_rng(streams[1])}
        self._held: dict[str, list[tuple[float, int, bytes]]] = {"up": [], "down": []}
        self._last_due = {"up": -math.inf, "down": -math.inf}
        self._seq = 0
        self.lost = {"up": 0, "down": 0}
        self.delayed = {"up": 0, "down": 0}

    def offer(self, direction: str, data: bytes, t_s: float) -> bytes | None:
        """A datagram going `direction` ("up": edge to vehicle, "down": vehicle to edge): pass, hold, drop."""
        sched = self.schedule
        # One draw per datagram whatever happens, so a fault does not shift the later draws.
        u = float(self._rng[direction].random())
        if sched.active("link_loss"):
            self.lost[direction] += 1
            return None
        for f in sched.active("packet_loss"):
            if u < f.probability:
                self.lost[direction] += 1
                return None
        latency = sum(f.latency_s for f in sched.active("latency"))
        held = self._held[direction]
        if latency > 0 or held:
            # FIFO: never due before what is already held (a latency that ended keeps the order).
            due = max(t_s + latency, self._last_due[direction])
            self._last_due[direction] = due
            self._seq += 1
            heapq.heappush(held, (due, self._seq, data))
            self.delayed[direction] += 1
            return None
        return data

    def release(self, direction: str, t_s: float) -> list[bytes]:
        """Held datagrams now due, in order."""
        held = self._held[direction]
        out: list[bytes] = []
        while held and held[0][0] <= t_s + 1e-9:
            out.append(heapq.heappop(held)[2])
        return out
