"""The record of one vehicle's bench run that metrics and checks read: truth, estimates, events, outcome.

Both drivers build the same `RunTrace` (lockstep directly, process mode from the vehicle process's
truth file and the edge daemon's flight log), so a metric or check cannot tell which mode made it. It
is written beside the vehicle's flight logs as `trace.json` (times in sim seconds since the run's start);
a run of several vehicles has one per vehicle, in the vehicle's folder.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final

from hil.errors import ConfigError
from hil.sim.modes import GUIDED_MODE_NAMES

TRACE_SCHEMA: Final = "hil.bench.trace/1"
Estimates = tuple[tuple[float, float], float, tuple[float, float], float]
NO_ESTIMATES: Final[Estimates] = ((math.nan, math.nan), math.nan, (math.nan, math.nan), math.nan)


@dataclass(slots=True)
class Sample:
    """Truth and the core's estimates at one instant (NaN where the core had none)."""

    t_s: float
    truth_ned_m: tuple[float, float, float]
    truth_vel_ned_mps: tuple[float, float, float]
    armed: bool
    mode: str
    on_ground: bool
    fused_ne_m: tuple[float, float]
    fused_h_m: float
    raw_ne_m: tuple[float, float]
    raw_h_m: float


@dataclass(slots=True)
class LocalizationSample:
    """Estimate minus truth during the hover, per axis (x north, y east, z up), fused and raw."""

    t_s: float
    fused_err_m: tuple[float, float, float]
    raw_err_m: tuple[float, float, float]


@dataclass(slots=True)
class PeerErrorSample:
    """One vehicle's relative position error of one peer at t_s (sim), 3-D metres, per tracker (NaN: that
    tracker had no track); hil.bench.peer_tracks records and reads them."""

    t_s: float
    peer: int
    fused_m: float
    broadcast_m: float
    ranging_m: float
    fused_along_m: float = math.nan
    """|error| along the true line of sight (what a range measures), per tracker."""
    broadcast_along_m: float = math.nan
    ranging_along_m: float = math.nan
    fused_sigmas: float = math.nan
    """The fused error in the track's own sigmas as the separation filter counts them: |e| / sqrt(the
    track's pos_sigma_m^2 + the own position's), the filter keeping out by k of them."""

    def of(self, tracker: str, part: str = "") -> float:
        """This tracker's error: the 3-D norm, or (part "along") its size along the line of sight."""
        value: float = getattr(self, f"{tracker}_{part}_m" if part else f"{tracker}_m")
        return value


@dataclass(slots=True)
class RunTrace:
    run_id: str
    variant: str
    seed: int
    mode: str
    start_ned_m: tuple[float, float, float]
    target_ne_m: tuple[float, float]
    climb_alt_m: float
    samples: list[Sample] = field(default_factory=list)
    localization: list[LocalizationSample] = field(default_factory=list)
    peer_errors: list[PeerErrorSample] = field(default_factory=list)
    phases: list[tuple[float, str]] = field(default_factory=list)
    modes: list[tuple[float, str, bool]] = field(default_factory=list)
    safety: list[tuple[float, str]] = field(default_factory=list)
    statustext: list[tuple[float, str]] = field(default_factory=list)
    faults: list[tuple[float, str, str, tuple[float, float, float]]] = field(default_factory=list)
    kill_t_s: float | None = None
    log_readback: dict[str, Any] = field(default_factory=dict)
    t_end_s: float = 0.0
    wall_s: float = 0.0
    crash: str = ""
    mission_phase: str = ""
    mission_failure: str = ""
    landed: bool = False
    touchdown_ned_m: tuple[float, float, float] | None = None
    setpoints_sent: int = 0
    guided_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    map_seed: int | None = None  # navigation: the map the run flew
    vehicle: str = "uav1"  # which vehicle of the run this is the record of
    sysid: int = 1
    # Several vehicles: this vehicle's peer link counters at the end (hil.bench.peers.VehiclePeers.counters)
    # and, under a peer_forgery fault, the forged messages put in its queue by the reason it must drop them.
    peer_link: dict[str, Any] = field(default_factory=dict)
    forged: dict[str, int] = field(default_factory=dict)

    # ------------------------------------------------------------------ derived
    def fault_start(self, index: int = 0) -> tuple[float, tuple[float, float, float]] | None:
        starts = [(t, pos) for t, _, what, pos in self.faults if what == "start"]
        return starts[index] if index < len(starts) else None

    def fault_end(self, index: int = 0) -> float | None:
        ends = [t for t, _, what, _ in self.faults if what == "end"]
        return ends[index] if index < len(ends) else None

    def deviation_ne_m(self) -> tuple[float, float] | None:
        """Touchdown minus the mission target, north and east (None when it never landed)."""
        if self.touchdown_ned_m is None:
            return None
        return (
            self.touchdown_ned_m[0] - self.target_ne_m[0],
            self.touchdown_ned_m[1] - self.target_ne_m[1],
        )

    # ------------------------------------------------------------------ files
    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["schema"] = TRACE_SCHEMA
        out: dict[str, Any] = _finite(d)
        return out

    def write(self, path: Path) -> None:
        path.write_text(json.dumps(self.to_json(), separators=(",", ":")), encoding="utf-8")

    @classmethod
    def read(cls, path: Path) -> RunTrace:
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{path}: cannot read run trace: {exc}") from None
        if d.pop("schema", None) != TRACE_SCHEMA:
            raise ConfigError(f"{path}: not a {TRACE_SCHEMA} run trace")
        return cls.from_json(d)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> RunTrace:
        d = dict(d)
        d.pop("schema", None)
        d["samples"] = [_sample(s) for s in d["samples"]]
        d["localization"] = [
            LocalizationSample(s["t_s"], _tup(s["fused_err_m"]), _tup(s["raw_err_m"]))
            for s in d["localization"]
        ]
        d["peer_errors"] = [
            PeerErrorSample(s["t_s"], s["peer"], *(_nan(v) for k, v in s.items() if k not in ("t_s", "peer")))
            for s in d.get("peer_errors", [])
        ]
        d["start_ned_m"] = _tup(d["start_ned_m"])
        d["target_ne_m"] = _tup(d["target_ne_m"])
        d["phases"] = [tuple(x) for x in d["phases"]]
        d["modes"] = [tuple(x) for x in d["modes"]]
        d["safety"] = [tuple(x) for x in d["safety"]]
        d["statustext"] = [tuple(x) for x in d["statustext"]]
        d["faults"] = [(t, k, w, _tup(p)) for t, k, w, p in d["faults"]]
        if d["touchdown_ned_m"] is not None:
            d["touchdown_ned_m"] = _tup(d["touchdown_ned_m"])
        return cls(**d)


def _tup(x: Any) -> Any:
    return tuple(math.nan if v is None else float(v) for v in x)


def _num(x: Any) -> float:
    return math.nan if x is None else float(x)


def _sample(s: dict[str, Any]) -> Sample:
    return Sample(
        t_s=s["t_s"],
        truth_ned_m=_tup(s["truth_ned_m"]),
        truth_vel_ned_mps=_tup(s["truth_vel_ned_mps"]),
        armed=s["armed"],
        mode=s["mode"],
        on_ground=s["on_ground"],
        fused_ne_m=_tup(s["fused_ne_m"]),
        fused_h_m=_num(s["fused_h_m"]),
        raw_ne_m=_tup(s["raw_ne_m"]),
        raw_h_m=_num(s["raw_h_m"]),
    )


def finite_json(x: Any) -> Any:
    """x with NaN and infinities as null (JSON has none), floats to micro-units."""
    return _finite(x)


def _nan(x: float | None) -> float:
    """A JSON null (what _finite wrote for NaN) back to NaN."""
    return math.nan if x is None else float(x)


def _finite(x: Any) -> Any:
    """JSON has no NaN: NaN and infinities become null; micrometres and microseconds are plenty."""
    if isinstance(x, float):
        return round(x, 6) if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


class VehicleTracer:
    """The vehicle side of a trace, stepped with the physics in either driver: truth samples, autopilot
    modes, touchdown. Estimates are filled in by the lockstep driver as it goes, and by the process
    driver afterwards from the edge's flight log."""

    AIRBORNE_M: Final = 0.5
    # Disarmed on the ground this long after a flight: the run is over. Long enough for the core to hear
    # the disarm when a 1 Hz HEARTBEAT or two is lost (fault_packet_loss loses 20 % both ways).
    SETTLED_S: Final = 3.0

    def __init__(self, trace: RunTrace, every_s: float) -> None:
        self.trace = trace
        self.every_s = every_s
        self._next_s = 0.0
        self._mode = ""
        self._armed = False
        self.airborne = False
        self._disarmed_at: float | None = None
        self._last_t: float | None = None

    def step(
        self,
        t_s: float,
        pos_ned_m: tuple[float, float, float],
        vel_ned_mps: tuple[float, float, float],
        on_ground: bool,
        armed: bool,
        mode: str,
        estimates: Estimates | None = None,
    ) -> bool:
        """Record this physics step; True once the flight is over (landed, disarmed, settled)."""
        tr = self.trace
        if mode != self._mode or armed != self._armed:
            tr.modes.append((t_s, mode, armed))
            if self._armed and not armed and self.airborne and tr.touchdown_ned_m is None:
                tr.touchdown_ned_m = pos_ned_m
            self._mode, self._armed = mode, armed
        if -pos_ned_m[2] > self.AIRBORNE_M:
            self.airborne = True
        if armed and self.airborne and mode in GUIDED_MODE_NAMES and not on_ground:
            tr.guided_s += 0.0 if self._last_t is None else t_s - self._last_t
        self._last_t = t_s
        if t_s + 1e-9 >= self._next_s:
            self._next_s += self.every_s
            fused_ne, fused_h, raw_ne, raw_h = estimates or NO_ESTIMATES
            tr.samples.append(
                Sample(t_s, pos_ned_m, vel_ned_mps, armed, mode, on_ground, fused_ne, fused_h, raw_ne, raw_h)
            )
        tr.t_end_s = t_s
        if self.airborne and not armed and on_ground:
            if self._disarmed_at is None:
                self._disarmed_at = t_s
            return t_s - self._disarmed_at >= self.SETTLED_S
        self._disarmed_at = None
        return False

    def finish(self, on_ground: bool, armed: bool, pos_ned_m: tuple[float, float, float]) -> None:
        tr = self.trace
        tr.landed = self.airborne and on_ground and not armed
        if tr.landed and tr.touchdown_ned_m is None:
            tr.touchdown_ned_m = pos_ned_m
