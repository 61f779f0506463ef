"""Replay of a recorded flight (MCAP bag + tlog) through the current core, and its acceptance checks.

Inputs: the raw MAVLink the edge received, from the flight's `.tlog`, decoded by the same
`MavlinkEndpoint` and handed to a fresh `Core` built from the config stored in the bag, plus the
detector's results (`VisionFrame`s, not MAVLink) from the bag; the core is ticked at the recorded tick
times (the altitude estimate is recorded every tick). Outputs compared with
the recorded ones, bit for bit: altitude and horizontal estimates, setpoints, commands.

Bit-exact replay needs the tlog on the core's clock: bench logs stamp their tlog with sim microseconds,
which are the core's input times exactly (sim steps are multiples of 4 us). A live daemon's tlog is on
the wall clock, which the core never sees; such a log is replayed for its thresholds only and the
bit-exact check is reported as not applicable.

Threshold checks (from the recording, with the truth the bench logs beside it): landing deviation,
altitude error against the truth, setpoint rate while in GUIDED, and the geofence.
"""

from __future__ import annotations

import math
import struct
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from edge.core.dispatch import TypeRouter
from edge.core.mission import FixedPointLanding
from edge.core.pipeline import Core, CoreConfig
from edge.core.types import (
    AltitudeEstimate,
    Command,
    GpsFix,
    HorizontalEstimate,
    PeerRange,
    PeerState,
    Setpoint,
    VisionFrame,
)
from edge.links.mavlink_endpoint import MavlinkEndpoint
from edge.policy.errors import PolicyError
from edge.policy.navigation_mission import NavigationMission
from edge.service.bagcodec import MissionStateChange, ModeChange, PeerLinkStatsSample, TruthSample
from edge.service.flightlog import FlightLogError, open_flight_log
from edge.service.tlog import LINK_RECEIVED, mavlink_packet_length

__all__ = ["LINK_RECEIVED", "ReplayError", "read_tlog", "replay_flight"]
from hil.bench.plan import is_plan, parse_run_config
from hil.errors import ConfigError, HilError
from hil.sim.modes import GUIDED_MODE_NAMES

NS: Final = 1_000_000_000
_TIMESTAMP: Final = struct.Struct(">Q")


class ReplayError(HilError):
    """A log cannot be replayed (missing, truncated beyond use, of the wrong format); names the file."""


@dataclass(frozen=True, slots=True)
class TlogRecord:
    usec: int
    link: int
    packet: bytes


def read_tlog(path: Path) -> tuple[list[TlogRecord], int]:
    """Every whole record of a tlog, and the number of trailing bytes that were not one (a torn end)."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read tlog: {exc.strerror or exc}") from None
    out: list[TlogRecord] = []
    i = 0
    while i + _TIMESTAMP.size < len(data):
        (stamp,) = _TIMESTAMP.unpack_from(data, i)
        body = data[i + _TIMESTAMP.size :]
        try:
            n = mavlink_packet_length(body[:12])
        except ValueError:
            if not out:
                raise ReplayError(
                    f"{path}: not a tlog (the record at byte {i} is not a timestamp and a MAVLink packet)"
                ) from None
            break
        if n > len(body):
            break
        out.append(TlogRecord(stamp & ~3, stamp & 3, bytes(body[:n])))
        i += _TIMESTAMP.size + n
    return out, len(data) - i


@dataclass(slots=True)
class Recorded:
    """What the bag holds, by kind, in log order."""

    config_text: str = ""
    altitude: list[AltitudeEstimate] = field(default_factory=list)
    horizontal: list[HorizontalEstimate] = field(default_factory=list)
    setpoints: list[Setpoint] = field(default_factory=list)
    commands: list[Command] = field(default_factory=list)
    fixes: list[GpsFix] = field(default_factory=list)
    truth: list[TruthSample] = field(default_factory=list)
    modes: list[ModeChange] = field(default_factory=list)
    phases: list[MissionStateChange] = field(default_factory=list)
    vision: list[VisionFrame] = field(default_factory=list)
    peers: list[PeerState | PeerRange] = field(default_factory=list)
    link_stats: list[PeerLinkStatsSample] = field(default_factory=list)  # once a second, its counters
    recovered: bool = False

    def router(self) -> TypeRouter:
        """Each record type to the list it is kept in (the other records of a log are passed over)."""
        return TypeRouter(
            {
                AltitudeEstimate: self.altitude.append,
                HorizontalEstimate: self.horizontal.append,
                Setpoint: self.setpoints.append,
                Command: self.commands.append,
                GpsFix: self.fixes.append,
                TruthSample: self.truth.append,
                ModeChange: self.modes.append,
                MissionStateChange: self.phases.append,
                VisionFrame: self.vision.append,
                PeerState: self.peers.append,
                PeerRange: self.peers.append,
                PeerLinkStatsSample: self.link_stats.append,
            }
        )


def read_bag(bag: Path, recover_into: Path | None = None) -> Recorded:
    """Everything a flight log holds. An unfinished bag is recovered into `recover_into` (kept) or a
    temporary folder: the log's own folder is never written."""
    rec = Recorded()
    try:
        with open_flight_log(bag, recover_into=recover_into) as flight:
            rec.recovered = flight.recovered
            rec.config_text = flight.config_text or ""
            records = rec.router()
            for r in flight.records():
                records.route(r)
    except FlightLogError as exc:
        raise ReplayError(f"{bag}: {exc}") from None
    except Exception as exc:
        # rosbags and the MCAP reader raise their own types on a damaged file; all mean "cannot read".
        raise ReplayError(f"{bag}: cannot read the flight log: {type(exc).__name__}: {exc}") from None
    if not rec.config_text:
        raise ReplayError(f"{bag}: the flight log has no /edge/config message: cannot rebuild its core")
    return rec


ReplayMission = FixedPointLanding | NavigationMission


def landing_target(mission: ReplayMission) -> tuple[float, float, float]:
    """Where the mission lands (north, east) and the slack its own arrival rule allows: the pad and 0
    for the fixed-point landing, the goal and the arrival radius (C) for a navigation flight."""
    if isinstance(mission, NavigationMission):
        p = mission.params
        return p.goal_n_m, p.goal_e_m, mission.arrive_radius_m
    return mission.params.target_n_m, mission.params.target_e_m, 0.0


def build_core(text: str, source: str) -> tuple[Core, ReplayMission, str, Mapping[str, Any]]:
    """The core a log was flown with, from its config text: a bench run config or an `edge run` config."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ReplayError(f"{source}: the recorded config is not TOML: {exc}") from None
    if "bench" in doc or is_plan(doc):
        try:
            cfg = parse_run_config(text, source)
        except ConfigError as exc:
            raise ReplayError(str(exc)) from None
        try:
            mission = cfg.build_mission()
        except PolicyError as exc:
            raise ReplayError(f"{source}: the recorded navigation policy cannot be loaded: {exc}") from None
        return Core(cfg.core, mission), mission, "bench", cfg.bench
    from edge.service.config import ConfigError as EdgeConfigError
    from edge.service.config import parse_config

    try:
        # The model and video files it names need not be here: replay feeds the recorded detections.
        edge = parse_config(text, source, check_files=False)
    except EdgeConfigError as exc:
        raise ReplayError(f"{source}: the recorded edge config does not parse: {exc}") from None
    try:
        built = edge.build_mission()
    except (EdgeConfigError, PolicyError) as exc:
        raise ReplayError(f"{source}: the recorded mission cannot be built: {exc}") from None
    if not isinstance(built, FixedPointLanding | NavigationMission):
        raise ReplayError(
            f"{source}: mission {edge.mission.kind!r}: replay knows fixed_point_landing and navigation"
        )
    return Core(edge.core_config(), built), built, "edge", {}


@dataclass(slots=True)
class ReplayOutputs:
    altitude: list[AltitudeEstimate] = field(default_factory=list)
    horizontal: list[HorizontalEstimate] = field(default_factory=list)
    setpoints: list[Setpoint] = field(default_factory=list)
    commands: list[Command] = field(default_factory=list)


def replay_core(
    core: Core,
    tick_ns: list[int],
    received: list[tuple[int, bytes]],
    companion: int,
    vision: list[VisionFrame] | None = None,
    target: int = 1,
    peers: list[PeerState | PeerRange] | None = None,
) -> ReplayOutputs:
    """Feed the received packets and tick at the recorded times, as the lockstep driver does:
    everything received up to and including a tick's time is handled before that tick. The live
    daemon hands a VisionFrame over just before the tick it is stamped with, after that tick's packets.
    The peer inputs (a swarm run's PeerStates, at their arrival, and PeerRanges) are handed over before
    the tick that follows them, in log order, as the lockstep driver's poll hands them; the core queues
    them for that tick."""
    endpoint = MavlinkEndpoint(sysid=companion, target_sysid=target)
    out = ReplayOutputs()
    frames = vision or []
    peer_inputs = peers or []
    p = 0
    i = j = 0
    for t in tick_ns:
        while i < len(received) and received[i][0] <= t:
            t_rx, packet = received[i]
            for x in endpoint.feed(packet, t_rx):
                core.handle(x)
            i += 1
        while j < len(frames) and frames[j].t_ns <= t:
            core.handle(frames[j])
            j += 1
        while p < len(peer_inputs) and _input_time(peer_inputs[p]) <= t:
            core.handle(peer_inputs[p])
            p += 1
        tick = core.tick(t)
        out.altitude.append(tick.altitude)
        out.horizontal.append(tick.horizontal)
        if tick.setpoint is not None:
            out.setpoints.append(tick.setpoint)
        out.commands.extend(s.command for s in tick.sends if s.confirmation == 0)
    return out


def _input_time(x: PeerState | PeerRange) -> int:
    """When a peer input reached the core: a broadcast at its arrival, a range at its measurement."""
    return x.received_t_ns if isinstance(x, PeerState) else x.t_ns


def first_difference(name: str, replayed: list[Any], recorded: list[Any]) -> str:
    for k, (a, b) in enumerate(zip(replayed, recorded, strict=False)):
        if a != b:
            return f"{name}[{k}] at t={b.t_ns / NS:.3f} s: replayed {a!r} != recorded {b!r}"
    if len(replayed) != len(recorded):
        return f"{name}: {len(replayed)} replayed, {len(recorded)} recorded"
    return ""


def locate(log: Path) -> tuple[Path, Path | None]:
    """The bag directory and its tlog for a bench run directory, a bag directory, or a bag's .mcap."""
    if log.is_file() and log.suffix == ".mcap":
        log = log.parent
    if not log.exists():
        raise ReplayError(f"{log}: no such flight log")
    if (log / "flight").is_dir():
        return log / "flight", (log / "flight.tlog") if (log / "flight.tlog").is_file() else None
    if log.is_dir():
        for tlog in (log.with_suffix(".tlog"), log.parent / "flight.tlog"):
            if tlog.is_file() and log.name in (tlog.stem, "flight"):
                return log, tlog
        return log, None
    raise ReplayError(f"{log}: not a flight log (expected a bag directory or a bench run directory)")


@dataclass(slots=True)
class Check:
    name: str
    passed: bool | None  # None: not applicable to this log
    value: float | None
    limit: str
    detail: str


@dataclass(slots=True)
class ReplayResult:
    log: Path
    source: str  # "bench" | "edge"
    checks: list[Check]
    info: dict[str, Any]

    @property
    def passed(self) -> bool:
        return all(c.passed is not False for c in self.checks)


DEFAULT_THRESHOLDS: Final[Mapping[str, float]] = {
    "landing_deviation_max_m": 0.15,
    "altitude_error_rms_max_m": 0.10,
    "setpoint_rate_min_hz": 40.0,
}
_LIMIT_OF: Final = {
    "landing_deviation": "landing_deviation_max_m",
    "altitude_error_rms": "altitude_error_rms_max_m",
    "setpoint_rate": "setpoint_rate_min_hz",
    "geofence": "",
}


def replay_flight(
    log: Path, thresholds: Mapping[str, float] | None = None, *, recover_into: Path | None = None
) -> ReplayResult:
    """Replay one flight through the current core and run every check on it. Nothing is written beside
    the log: an unfinished bag is recovered into `recover_into` (kept) or a temporary folder."""
    limits = {**DEFAULT_THRESHOLDS, **(thresholds or {})}
    bag, tlog = locate(log)
    rec = read_bag(bag, recover_into)
    core, mission, source, bench = build_core(rec.config_text, str(bag))
    checks: list[Check] = []
    info: dict[str, Any] = {
        "bag": str(bag),
        "tlog": str(tlog) if tlog else None,
        "recovered": rec.recovered,
        "ticks": len(rec.altitude),
        "bench": dict(bench),
    }
    checks.append(_bit_exact(core, rec, tlog, source, bench, info))
    for c in _threshold_checks(core.config, landing_target(mission), rec, limits):
        if limits.get(_LIMIT_OF[c.name], 0.0) < 0:
            # The manifest says this check does not apply to this flight (a fault flight's landing).
            c.passed, c.detail = None, f"not applicable to this flight (manifest); measured: {c.detail}"
        checks.append(c)
    return ReplayResult(log, source, checks, info)


def _bit_exact(
    core: Core, rec: Recorded, tlog: Path | None, source: str, bench: Mapping[str, Any], info: dict[str, Any]
) -> Check:
    limit = "replayed outputs == recorded outputs"
    if tlog is None:
        return Check("bit_exact", None, None, limit, "no tlog beside the bag: no raw inputs to replay")
    records, torn = read_tlog(tlog)
    info["tlog_records"] = len(records)
    info["tlog_torn_bytes"] = torn
    received = [(r.usec * 1000, r.packet) for r in records if r.link == LINK_RECEIVED]
    sysid = int(bench.get("sysid", 1))  # a bench run of several vehicles: this log's vehicle
    companion = int(bench.get("companion_sysid", 1))
    # On the core's clock when the tlog's packets, decoded at their stamps, give the recorded fixes' times
    # (a fix is stamped with its sample time once a TIMESYNC answer is in, its arrival before: both come
    # out of the same packets and stamps again); a live daemon's tlog is on the wall clock.
    fix_times = {f.t_ns for f in rec.fixes}
    on_core_clock = bool(fix_times) and fix_times <= _decoded_fix_times(received, companion, sysid)
    if source != "bench" or not on_core_clock:
        return Check(
            "bit_exact",
            None,
            None,
            limit,
            "the tlog is on the wall clock, not the core's: thresholds only (live-daemon log)",
        )
    if not rec.altitude:
        return Check("bit_exact", False, None, limit, "the bag holds no ticks")
    tick_ns = [a.t_ns for a in rec.altitude]
    # A recovered (killed) log ends at its last flush; replay as far as both the bag and the tlog reach.
    last_rx = received[-1][0] if received else 0
    tick_ns = [t for t in tick_ns if t <= last_rx]
    out = replay_core(core, tick_ns, received, companion, rec.vision, sysid, rec.peers)
    n = len(tick_ns)
    t_end = tick_ns[-1] if tick_ns else 0
    diffs = [
        first_difference("altitude", out.altitude, rec.altitude[:n]),
        first_difference("horizontal", out.horizontal, rec.horizontal[:n]),
        first_difference("setpoints", out.setpoints, [s for s in rec.setpoints if s.t_ns <= t_end]),
        first_difference("commands", out.commands, [c for c in rec.commands if c.t_ns <= t_end]),
    ]
    bad = [d for d in diffs if d]
    counts = f"{n} ticks, {len(out.setpoints)} setpoints, {len(out.commands)} commands"
    return Check("bit_exact", not bad, float(len(bad)), limit, "; ".join(bad) if bad else f"equal: {counts}")


def _decoded_fix_times(received: list[tuple[int, bytes]], companion: int, target: int) -> set[int]:
    """The time stamps the endpoint gives the GPS fixes of these packets fed at their stamps."""
    endpoint = MavlinkEndpoint(sysid=companion, target_sysid=target)
    return {x.t_ns for t, packet in received for x in endpoint.feed(packet, t) if isinstance(x, GpsFix)}


def _nearest(ts: list[int], t: int) -> int:
    import bisect

    i = bisect.bisect_left(ts, t)
    if i == 0:
        return 0
    if i == len(ts):
        return len(ts) - 1
    return i if ts[i] - t < t - ts[i - 1] else i - 1


def _threshold_checks(
    config: CoreConfig, target: tuple[float, float, float], rec: Recorded, limits: Mapping[str, float]
) -> list[Check]:
    target_n, target_e, slack = target
    checks: list[Check] = []
    # Landing deviation: the truth where the vehicle disarmed after its flight (bench logs only).
    truth = rec.truth
    lim = limits["landing_deviation_max_m"] + slack
    if not truth:
        checks.append(Check("landing_deviation", None, None, f"<= {lim} m", "no /bench/truth in this log"))
    else:
        flew = [m for m in rec.modes if m.armed]
        disarm = next((m for m in rec.modes if not m.armed and flew and m.t_ns > flew[0].t_ns), None)
        t_td = disarm.t_ns if disarm is not None else truth[-1].t_ns
        td = truth[_nearest([s.t_ns for s in truth], t_td)].pos_ned_m
        dev = math.hypot(td[0] - target_n, td[1] - target_e)
        landed = disarm is not None and -td[2] < 0.2
        checks.append(
            Check(
                "landing_deviation",
                landed and dev <= lim,
                dev,
                f"<= {lim} m",
                f"touchdown ({td[0]:.3f}, {td[1]:.3f}), {dev:.3f} m from ({target_n}, {target_e})"
                + (f" (arrival radius {slack} m included)" if slack else "")
                + ("" if landed else "; the vehicle did not land and disarm"),
            )
        )
    # Altitude error: the recorded fused height against the truth at the truth's instants, airborne.
    lim = limits["altitude_error_rms_max_m"]
    if truth and rec.altitude:
        alt_t = [a.t_ns for a in rec.altitude]
        # Only while the core was estimating: a killed daemon's log ends before the bench's truth does.
        errs = [
            rec.altitude[_nearest(alt_t, s.t_ns)].height_m + s.pos_ned_m[2]
            for s in truth
            if -s.pos_ned_m[2] > 0.3 and alt_t[0] <= s.t_ns <= alt_t[-1]
        ]
        rms = math.sqrt(sum(e * e for e in errs) / len(errs)) if errs else math.nan
        checks.append(
            Check(
                "altitude_error_rms",
                bool(errs) and rms <= lim,
                rms,
                f"<= {lim} m",
                f"fused height vs truth over {len(errs)} airborne samples, "
                f"worst {max(map(abs, errs), default=0):.3f} m",
            )
        )
    else:
        checks.append(Check("altitude_error_rms", None, None, f"<= {lim} m", "no truth or no estimates"))
    # Setpoint rate while the autopilot was armed in the mode that flies the companion's setpoints (GUIDED,
    # OFFBOARD; mode changes are recorded as they happen, by the firmware's own names).
    lim = limits["setpoint_rate_min_hz"]
    guided_s, spans = 0.0, []
    for k, m in enumerate(rec.modes):
        end = (
            rec.modes[k + 1].t_ns
            if k + 1 < len(rec.modes)
            else (rec.altitude[-1].t_ns if rec.altitude else m.t_ns)
        )
        if m.mode_name in GUIDED_MODE_NAMES and m.armed:  # ArduPilot's GUIDED, PX4's OFFBOARD
            spans.append((m.t_ns, end))
            guided_s += (end - m.t_ns) / NS
    # The takeoff climb is the autopilot's own: the mission streams setpoints from its transit on.
    t_first = rec.setpoints[0].t_ns if rec.setpoints else None
    if t_first is not None:
        spans = [(max(a, t_first), b) for a, b in spans if b > t_first]
        guided_s = sum((b - a) / NS for a, b in spans)
    inside = sum(any(a <= s.t_ns <= b for a, b in spans) for s in rec.setpoints)
    rate = inside / guided_s if guided_s > 0 else math.nan
    checks.append(
        Check(
            "setpoint_rate",
            guided_s > 0 and rate >= lim,
            rate if guided_s > 0 else None,
            f">= {lim} Hz",
            f"{inside} setpoints over {guided_s:.1f} s armed in GUIDED after the first one",
        )
    )
    # Geofence: every horizontal estimate and every truth sample inside the core's fence.
    s = config.safety
    outside = [
        h.t_ns
        for h in rec.horizontal
        if not (
            s.fence_n_min_m <= h.pos_ne_m[0] <= s.fence_n_max_m
            and s.fence_e_min_m <= h.pos_ne_m[1] <= s.fence_e_max_m
        )
    ]
    outside += [
        t.t_ns
        for t in truth
        if not (
            s.fence_n_min_m <= t.pos_ned_m[0] <= s.fence_n_max_m
            and s.fence_e_min_m <= t.pos_ned_m[1] <= s.fence_e_max_m
        )
    ]
    checks.append(
        Check(
            "geofence",
            not outside,
            float(len(outside)),
            "0 samples outside",
            f"fence n [{s.fence_n_min_m}, {s.fence_n_max_m}] e [{s.fence_e_min_m}, {s.fence_e_max_m}]: "
            + (f"{len(outside)} outside, first at t={min(outside) / NS:.2f} s" if outside else "all inside"),
        )
    )
    return checks
