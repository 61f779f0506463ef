"""Which telemetry messages the virtual autopilot streams, how often, and the bookkeeping of when each is due.

Defaults follow ArduPilot: the status messages belong to the SRn_ stream groups (EXT_STAT, POSITION, EXTRA1,
EXTRA3, RAW_SENS) and take the group's rate in Hz from the vehicle's parameters, the highest over SR0..SR6
because every message goes out on every link. A group with no SRn_ parameter at all takes the rate in
`FALLBACK_HZ` (what MAVProxy's default `streamrate 4` gets from ArduPilot SITL, with 1-2 Hz for the slow
groups). HEARTBEAT, EXTENDED_SYS_STATE, HOME_POSITION and MISSION_CURRENT go at 1 Hz. Sensor messages go
out once per sample (the sensor's own rate), except the IMU: SCALED_IMU at the RAW_SENS rate, HIGHRES_IMU
only when asked for. SET_MESSAGE_INTERVAL overrides any of these; REQUEST_DATA_STREAM sets a whole group.

Intervals: -1 disabled, 0 "every sample" (sensor messages only), otherwise seconds between messages.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hil.errors import ConfigError

DISABLED = -1.0
EVERY_SAMPLE = 0.0
# Float slack when comparing a step time with a due time (25 * 0.004 must count as 0.1).
EPS_S = 1e-6

FALLBACK_HZ: Mapping[str, float] = {
    "RAW_SENS": 4.0,
    "EXT_STAT": 2.0,
    "POSITION": 4.0,
    "EXTRA1": 4.0,
    "EXTRA3": 2.0,
}
_SR_INSTANCES = range(7)


@dataclass(frozen=True, slots=True)
class StreamSpec:
    """A message the server can send: its id, its SRn_ group, and how it is driven.

    `fixed_default_s` is the default of a message outside the SRn_ groups; a grouped one takes its group's.
    """

    name: str
    msgid: int
    group: str | None
    fixed_default_s: float
    sample_driven: bool


def _spec(name: str, group: str | None, fixed_default_s: float, *, sample: bool = False) -> StreamSpec:
    cls = getattr(mavlink, f"MAVLink_{name.lower()}_message")
    return StreamSpec(name, int(cls.id), group, fixed_default_s, sample)


SPECS: tuple[StreamSpec, ...] = (
    _spec("HEARTBEAT", None, 1.0),
    _spec("SYS_STATUS", "EXT_STAT", 0.5),
    _spec("EXTENDED_SYS_STATE", None, 1.0),
    _spec("ATTITUDE", "EXTRA1", 0.25),
    _spec("LOCAL_POSITION_NED", "POSITION", 0.25),
    _spec("GLOBAL_POSITION_INT", "POSITION", 0.25),
    _spec("HOME_POSITION", None, 1.0),
    _spec("BATTERY_STATUS", "EXTRA3", 0.5),
    _spec("SYSTEM_TIME", "EXTRA3", 0.5),
    _spec("MISSION_CURRENT", None, 1.0),
    _spec("GPS_RAW_INT", None, EVERY_SAMPLE, sample=True),
    _spec("DISTANCE_SENSOR", None, EVERY_SAMPLE, sample=True),
    _spec("OBSTACLE_DISTANCE", None, EVERY_SAMPLE, sample=True),
    _spec("SCALED_PRESSURE", None, EVERY_SAMPLE, sample=True),
    _spec("SCALED_IMU", "RAW_SENS", 0.25, sample=True),
    _spec("HIGHRES_IMU", None, DISABLED, sample=True),
)
BY_NAME: Mapping[str, StreamSpec] = {s.name: s for s in SPECS}
BY_MSGID: Mapping[int, StreamSpec] = {s.msgid: s for s in SPECS}

# REQUEST_DATA_STREAM's stream ids and the messages ArduPilot puts in each (GCS_MAVLink_Parameters.cpp).
DATA_STREAMS: Mapping[int, tuple[str, ...]] = {
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: ("SCALED_IMU", "SCALED_PRESSURE"),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "MISSION_CURRENT", "GPS_RAW_INT"),
    mavlink.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    mavlink.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME", "DISTANCE_SENSOR", "BATTERY_STATUS"),
}


def check_intervals(intervals_s: Mapping[str, float]) -> dict[str, float]:
    """Validate user-given default intervals by message name; ConfigError names the bad entry."""
    out: dict[str, float] = {}
    for name, value in intervals_s.items():
        spec = BY_NAME.get(name)
        if spec is None:
            close = difflib.get_close_matches(name, list(BY_NAME), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else f"; known: {', '.join(BY_NAME)}"
            raise ConfigError(f"telemetry interval for unknown message {name!r}{hint}")
        v = float(value)
        if not math.isfinite(v) or (v < 0 and v != DISABLED):
            raise ConfigError(f"telemetry interval for {name}: {value!r} (expected seconds > 0, 0 or -1)")
        if v == EVERY_SAMPLE and not spec.sample_driven:
            raise ConfigError(f"telemetry interval for {name}: 0 ('every sample') is for sensor messages")
        out[name] = v
    return out


def default_interval_s(
    spec: StreamSpec, has_param: Callable[[str], bool], get: Callable[[str], float]
) -> float:
    """The default interval of a stream from the SRn_ parameters, else from the built-in table."""
    if spec.group is None:
        return spec.fixed_default_s
    names = [f"SR{n}_{spec.group}" for n in _SR_INSTANCES]
    present = [get(n) for n in names if has_param(n)]
    hz = max(present) if present else FALLBACK_HZ[spec.group]
    return DISABLED if not (math.isfinite(hz) and hz > 0) else 1.0 / hz


@dataclass(slots=True)
class Stream:
    """One message's schedule: current interval, next due time, and for sensor messages the last sample."""

    spec: StreamSpec
    default_s: float
    override_s: float | None = None
    next_due_s: float = 0.0
    last_sample: object | None = None
    sample_period_s: float = 0.0

    @property
    def interval_s(self) -> float:
        return self.default_s if self.override_s is None else self.override_s

    def reset_due(self, t_s: float) -> None:
        """After an interval change: due now (periodic) or at the next sample; never when disabled."""
        self.next_due_s = math.inf if self.interval_s < 0 else t_s

    def advance(self, t_s: float) -> None:
        """A periodic message went out at t_s: due one interval after the previous due time, no bursts."""
        iv = self.interval_s
        if iv < 0:
            self.next_due_s = math.inf
            return
        nxt = self.next_due_s + iv
        self.next_due_s = nxt if nxt > t_s + EPS_S else t_s + iv

    def offer(self, sample_t_s: float, sample: object) -> bool:
        """A sensor sample arrived: remember it; True if it should go out now."""
        last = self.last_sample
        if last is not None:
            dt = sample_t_s - _sample_time(last)
            if dt > 0:
                self.sample_period_s = dt
        self.last_sample = sample
        iv = self.interval_s
        if iv < 0:
            return False
        if iv == EVERY_SAMPLE:
            return True
        if sample_t_s + EPS_S < self.next_due_s:
            return False
        nxt = self.next_due_s + iv
        self.next_due_s = nxt if nxt > sample_t_s + EPS_S else sample_t_s + iv
        return True

    def interval_us_reported(self) -> int:
        """MESSAGE_INTERVAL.interval_us: -1 disabled, the sensor's period for "every sample", 0 unknown."""
        iv = self.interval_s
        if iv < 0:
            return -1
        if iv == EVERY_SAMPLE:
            return round(self.sample_period_s * 1e6)
        return round(iv * 1e6)


def _sample_time(sample: object) -> float:
    t = getattr(sample, "t_s", 0.0)
    return float(t)
