"""The flight bag's topics and message types, and the conversion of core records to ROS 2 messages and back.

Standard ROS 2 (Jazzy) types are used where they hold the values exactly; `edge_msgs` types, defined in
`edge/service/msg/*.msg` and stored in every bag, hold the rest. Where a standard type loses something
(float32 ranges, no fix type, no velocity or cross covariance, no field mask) the standard message is
kept for viewers such as Foxglove and an `.../ext` message with the same stamp carries what is missing,
so decoding gives back bit-identical records, which replay needs. "Unknown" sensor values (None) are
stored as NaN, as REP 117 does for ranges; setpoint fields carry explicit valid flags instead, so that
a NaN setpoint (a bug) stays visible as one.

Frames: positions and velocities in the local NED frame (`local_ned`), body quantities forward-right-down
(`base_link_frd`). Header stamps are the records' `t_ns`.

Swarm: the peer link's messages are recorded as the very bytes that travelled (they are ROS 2 CDR
messages already, `edge.swarm.messages`) on `/edge/swarm/tx/<kind>` and `/edge/swarm/rx/<kind>`, logged
at the send and arrival times; they are not records (`FlightLog.messages` reads them). What the core got
of them, `PeerState`, is an input record on `/edge/input/peer_state`, with its header stamp at the peer's
measurement time but logged at its arrival (`log_time`), so replay feeds it in the order it came.
The UWB radio's `PeerRange`s are input records on `/edge/input/peer_range`, the ranging driver's
counters on `/edge/uwb/stats`. What the core made of it all: the peer tracks (`TickOutput.peers`) on
`/edge/peers/tracks` (exact) and `/edge/peers/poses` (a PoseArray for Foxglove's 3D panel), and what the
separation filter did (`TickOutput.separation`) on `/edge/safety/separation`.
"""

from __future__ import annotations

import functools
import hashlib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib import resources
from typing import Any, Final, cast

import numpy as np
from pymavlink.dialects.v20 import common as mavlink_common
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from edge.core.estimation.peers import PeerTrack
from edge.core.separation import SeparationReport
from edge.core.types import (
    AltitudeEstimate,
    AttitudeReading,
    AutopilotPosition,
    BaroReading,
    Command,
    CommandKind,
    Detection,
    GpsFix,
    HorizontalEstimate,
    ImuReading,
    ObstacleScan,
    PeerRange,
    PeerState,
    RangeReading,
    Setpoint,
    TargetObservation,
    Vec3,
    VisionFrame,
)
from edge.swarm.kinds import KINDS

EDGE_MSGS_PACKAGE: Final = "edge_msgs"
ROS_STORE: Final = Stores.ROS2_JAZZY

TOPIC_GPS: Final = "/edge/input/gps"
TOPIC_GPS_EXT: Final = "/edge/input/gps/ext"
TOPIC_RANGE: Final = "/edge/input/range"
TOPIC_RANGE_EXT: Final = "/edge/input/range/ext"
TOPIC_BARO_PRESSURE: Final = "/edge/input/baro/pressure"
TOPIC_BARO_TEMPERATURE: Final = "/edge/input/baro/temperature"
TOPIC_IMU: Final = "/edge/input/imu"
TOPIC_ATTITUDE: Final = "/edge/input/attitude"
TOPIC_LOCAL_POSITION: Final = "/edge/input/local_position"
TOPIC_OBSTACLES: Final = "/edge/input/obstacles"
TOPIC_VISION: Final = "/edge/input/vision"
TOPIC_ALTITUDE: Final = "/edge/estimate/altitude"
TOPIC_HORIZONTAL: Final = "/edge/estimate/horizontal"
TOPIC_HORIZONTAL_EXT: Final = "/edge/estimate/horizontal/ext"
TOPIC_SETPOINT: Final = "/edge/output/setpoint"
TOPIC_SETPOINT_EXT: Final = "/edge/output/setpoint/ext"
TOPIC_COMMAND: Final = "/edge/output/command"
TOPIC_MISSION_STATE: Final = "/edge/mission/state"
TOPIC_MODE: Final = "/edge/vehicle/mode"
TOPIC_FIRMWARE: Final = "/edge/vehicle/firmware"
TOPIC_CONFIG: Final = "/edge/config"
TOPIC_TRUTH: Final = "/bench/truth"
TOPIC_PEER_STATE: Final = "/edge/input/peer_state"
TOPIC_PEER_RANGE: Final = "/edge/input/peer_range"
TOPIC_SWARM_STATS: Final = "/edge/swarm/stats"
TOPIC_UWB_STATS: Final = "/edge/uwb/stats"
TOPIC_PEER_TRACKS: Final = "/edge/peers/tracks"
TOPIC_PEER_POSES: Final = "/edge/peers/poses"
TOPIC_SEPARATION: Final = "/edge/safety/separation"
TOPIC_MAP: Final = "/edge/map/octomap"
TOPIC_MAP_DIFFS: Final = "/edge/map/diffs"
PEER_DIRECTIONS: Final = ("tx", "rx")


def peer_wire_topic(direction: str, kind: str) -> str:
    """Where the bytes of a peer message sent (tx) or received (rx) are recorded."""
    return f"/edge/swarm/{direction}/{kind}"


TOPIC_TYPES: Final[Mapping[str, str]] = {
    TOPIC_GPS: "sensor_msgs/msg/NavSatFix",
    TOPIC_GPS_EXT: "edge_msgs/msg/GpsFixExt",
    TOPIC_RANGE: "sensor_msgs/msg/Range",
    TOPIC_RANGE_EXT: "edge_msgs/msg/RangeExt",
    TOPIC_BARO_PRESSURE: "sensor_msgs/msg/FluidPressure",
    TOPIC_BARO_TEMPERATURE: "sensor_msgs/msg/Temperature",
    TOPIC_IMU: "sensor_msgs/msg/Imu",
    TOPIC_ATTITUDE: "edge_msgs/msg/Attitude",
    # Odometry with child_frame_id local_ned: the velocity is in the local NED frame, not the body.
    TOPIC_LOCAL_POSITION: "nav_msgs/msg/Odometry",
    TOPIC_OBSTACLES: "edge_msgs/msg/ObstacleScan",
    # Detections with their bearings and ranges, and the detector's health (edge.perception).
    TOPIC_VISION: "edge_msgs/msg/VisionFrame",
    TOPIC_ALTITUDE: "edge_msgs/msg/AltitudeEstimate",
    TOPIC_HORIZONTAL: "geometry_msgs/msg/PoseWithCovarianceStamped",
    TOPIC_HORIZONTAL_EXT: "edge_msgs/msg/HorizontalEstimateExt",
    TOPIC_SETPOINT: "geometry_msgs/msg/TwistStamped",
    TOPIC_SETPOINT_EXT: "edge_msgs/msg/SetpointExt",
    TOPIC_COMMAND: "edge_msgs/msg/CommandEvent",
    TOPIC_MISSION_STATE: "edge_msgs/msg/MissionState",
    TOPIC_MODE: "edge_msgs/msg/ModeChange",
    TOPIC_FIRMWARE: "edge_msgs/msg/VehicleFirmware",
    TOPIC_CONFIG: "edge_msgs/msg/FlightConfig",
    TOPIC_TRUTH: "geometry_msgs/msg/PointStamped",
    TOPIC_PEER_STATE: "edge_msgs/msg/PeerState",
    TOPIC_PEER_RANGE: "edge_msgs/msg/PeerRange",
    TOPIC_SWARM_STATS: "edge_msgs/msg/PeerLinkStats",
    TOPIC_UWB_STATS: "edge_msgs/msg/UwbStats",
    TOPIC_PEER_TRACKS: "edge_msgs/msg/PeerTracks",
    # The same tracks for viewers: one pose per peer (peer id order), orientation unknown (identity).
    TOPIC_PEER_POSES: "geometry_msgs/msg/PoseArray",
    TOPIC_SEPARATION: "edge_msgs/msg/Separation",
    # The occupancy map as .ot bytes with its statistics (edge.mapping), every snapshot_period_s.
    TOPIC_MAP: "edge_msgs/msg/MapSnapshot",
    # The map sharing's counters and bytes/s (edge.mapping.diffs), once a second with a swarm.
    TOPIC_MAP_DIFFS: "edge_msgs/msg/MapDiffStats",
    **{peer_wire_topic(d, k): spec.msgtype for d in PEER_DIRECTIONS for k, spec in KINDS.items()},
}

FRAME_LOCAL_NED: Final = "local_ned"
FRAME_BODY: Final = "base_link_frd"
FRAME_CAMERA: Final = "camera"

COMMAND_SENT: Final = 0
COMMAND_ACK: Final = 1

_NAN3: Final = (math.nan, math.nan, math.nan)
MAX_T_NS: Final = (2**31 - 1) * 1_000_000_000  # builtin_interfaces/Time.sec is int32

# NavSatStatus for each MAVLink GPS_FIX_TYPE; the exact fix type is in the ext message.
_NAVSAT_STATUS: Final[Mapping[int, int]] = {0: -1, 1: -1, 2: 0, 3: 0, 4: 1, 5: 2, 6: 2, 7: 0, 8: 0}
_NAVSAT_SERVICE_GPS: Final = 1
_NAVSAT_COVARIANCE_UNKNOWN: Final = 0
_NAVSAT_COVARIANCE_APPROXIMATED: Final = 1
_RANGE_ULTRASOUND: Final = 0  # the downward altimeter is ultrasonic (MB1242-like)


# ----------------------------------------------------------------------------- records beyond the core types
@dataclass(frozen=True, slots=True)
class CommandAck:
    """The flight controller's COMMAND_ACK for `command`; `result` is a MAV_RESULT."""

    t_ns: int
    command: Command
    result: int
    result_name: str


@dataclass(frozen=True, slots=True)
class MissionStateChange:
    t_ns: int
    phase: str
    detail: str


@dataclass(frozen=True, slots=True)
class ModeChange:
    t_ns: int
    mode_name: str  # the firmware's own name ("GUIDED", "OFFBOARD", "AUTO.LOITER")
    armed: bool


@dataclass(frozen=True, slots=True)
class FirmwareChange:
    """The firmware the daemon flies, once it knows it (`source`: "heartbeat" or "config")."""

    t_ns: int
    firmware: str
    source: str


@dataclass(frozen=True, slots=True)
class TruthSample:
    """Bench ground truth (`/bench/truth`), kept apart from every estimate."""

    t_ns: int
    pos_ned_m: Vec3


@dataclass(frozen=True, slots=True)
class PeerWireMessage:
    """The bytes of one peer message as they travelled: `direction` "tx" (sent) or "rx" (accepted)."""

    t_ns: int  # send time, or arrival time, on this daemon's clock
    direction: str
    kind: str
    data: bytes


@dataclass(frozen=True, slots=True)
class PeerLinkStatsSample:
    """The peer link's counters at `t_ns` (edge.swarm.link.LinkStats)."""

    t_ns: int
    messages_sent: int
    bytes_sent: int
    messages_received: int
    bytes_received: int
    drops: tuple[tuple[str, int], ...]


#: The counters of `UwbStatsSample`, in the order of its fields and of UwbStats.msg.
UWB_COUNTERS: Final = (
    "frames",
    "ranges",
    "garbage_bytes",
    "bad_length",
    "bad_crc",
    "impossible_range",
    "unknown_radio",
    "queue_dropped",
)


@dataclass(frozen=True, slots=True)
class UwbStatsSample:
    """The UWB ranging driver's counters at `t_ns` (edge.links.uwb.UwbCounters, and the daemon's own
    queue drops)."""

    t_ns: int
    frames: int
    ranges: int
    garbage_bytes: int
    bad_length: int
    bad_crc: int
    impossible_range: int
    unknown_radio: int
    queue_dropped: int


#: The counters of `MapSnapshotSample` after `ot` and `final`, in the order of MapSnapshot.msg.
MAP_FIELDS: Final = (
    "memory_bytes",
    "pool_bytes",
    "nodes",
    "free_leaves",
    "occupied_leaves",
    "known_volume_m3",
    "inserted_batches",
    "inserted_rays",
    "refused_batches",
    "compressions",
    "pool_full",
    "cpu_s",
    "batches_dropped",
    "rays_invalid",
    "depth_frames",
    "depth_frames_dropped",
    "depth_pixels_invalid",
)
_MAP_FLOATS: Final = ("known_volume_m3", "cpu_s")


@dataclass(frozen=True, slots=True)
class MapSnapshotSample:
    """The occupancy map at `t_ns` as `.ot` bytes, with its statistics (MapSnapshot.msg says each)."""

    t_ns: int
    ot: bytes
    final: bool
    memory_bytes: int
    pool_bytes: int
    nodes: int
    free_leaves: int
    occupied_leaves: int
    known_volume_m3: float
    inserted_batches: int
    inserted_rays: int
    refused_batches: int
    compressions: int
    pool_full: bool
    cpu_s: float
    batches_dropped: int
    rays_invalid: int
    depth_frames: int
    depth_frames_dropped: int
    depth_pixels_invalid: int


#: The counters of `MapDiffStatsSample`, in the order of its fields and of MapDiffStats.msg.
MAP_DIFF_COUNTERS: Final = (
    "diffs",
    "messages_sent",
    "bytes_sent",
    "cells_sent",
    "messages_unsent",
    "received",
    "applied",
    "cells_applied",
)


@dataclass(frozen=True, slots=True)
class MapDiffStatsSample:
    """The map sharing's counters at `t_ns` (MapDiffStats.msg says each)."""

    t_ns: int
    diffs: int
    messages_sent: int
    bytes_sent: int
    cells_sent: int
    messages_unsent: int
    received: int
    applied: int
    cells_applied: int
    bytes_per_s: float
    drops: tuple[tuple[str, int], ...]


@dataclass(frozen=True, slots=True)
class PeerTracksSample:
    """The peer tracks of the tick at `t_ns` (`TickOutput.peers`; each track's own `t_ns` is the
    tracker's state time, the same for all)."""

    t_ns: int
    tracks: tuple[PeerTrack, ...]


_TRACK_TIMES: Final = ("last_update_t_ns", "last_broadcast_t_ns", "last_range_t_ns", "last_vision_t_ns")


InputReading = (
    GpsFix
    | RangeReading
    | BaroReading
    | ImuReading
    | AttitudeReading
    | AutopilotPosition
    | ObstacleScan
    | VisionFrame
    | PeerState
    | PeerRange
)
Record = (
    InputReading
    | AltitudeEstimate
    | HorizontalEstimate
    | Setpoint
    | Command
    | CommandAck
    | MissionStateChange
    | ModeChange
    | FirmwareChange
    | TruthSample
    | PeerWireMessage
    | PeerLinkStatsSample
    | UwbStatsSample
    | PeerTracksSample
    | SeparationReport
    | MapSnapshotSample
    | MapDiffStatsSample
)
INPUT_TYPES: Final = (
    GpsFix,
    RangeReading,
    BaroReading,
    ImuReading,
    AttitudeReading,
    AutopilotPosition,
    ObstacleScan,
    VisionFrame,
    PeerState,
    PeerRange,
)


def log_time(x: Record) -> int:
    """The bag log time of a record: when it reached the core (a peer state's arrival), else its t_ns."""
    return x.received_t_ns if isinstance(x, PeerState) else x.t_ns


# ----------------------------------------------------------------------------- types
@functools.cache
def _msg_definitions() -> Mapping[str, str]:
    """The edge_msgs definitions shipped as package data: type name -> .msg text."""
    folder = resources.files("edge.service") / "msg"
    return {
        f"{EDGE_MSGS_PACKAGE}/msg/{entry.name.removesuffix('.msg')}": entry.read_text(encoding="utf-8")
        for entry in folder.iterdir()
        if entry.name.endswith(".msg")
    }


@functools.cache
def edge_typestore() -> Typestore:
    """ROS 2 Jazzy types plus edge_msgs (shared; read-only once made)."""
    store = get_typestore(ROS_STORE)
    types: dict[str, Any] = {}
    for name, text in _msg_definitions().items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    missing = sorted(t for t in TOPIC_TYPES.values() if t not in store.types)
    if missing:
        raise LookupError(f"message types {missing} are neither in {ROS_STORE.name} nor in edge/service/msg")
    return store


@dataclass(frozen=True, slots=True)
class TypeInfo:
    msgtype: str
    msgdef: str
    rihs01: str


@functools.cache
def type_info(msgtype: str) -> TypeInfo:
    # Made once per type: the definition and its hash cost far more than writing a message.
    store = edge_typestore()
    msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
    return TypeInfo(msgtype, msgdef, store.hash_rihs01(msgtype))


def config_sha256(config_text: str) -> str:
    return hashlib.sha256(config_text.encode("utf-8")).hexdigest()


def mav_result_name(result: int) -> str:
    entry = mavlink_common.enums["MAV_RESULT"].get(result)
    return str(entry.name) if entry is not None else f"MAV_RESULT_UNKNOWN_{result}"


# ----------------------------------------------------------------------------- validation
def _t_ns(t_ns: object, where: str) -> None:
    if isinstance(t_ns, bool) or not isinstance(t_ns, int) or not 0 <= t_ns <= MAX_T_NS:
        raise ValueError(f"{where}: t_ns must be an int in [0, {MAX_T_NS}], got {t_ns!r}")


def _n(values: tuple[Any, ...] | None, n: int, where: str) -> None:
    if values is not None and len(values) != n:
        raise ValueError(f"{where}: expected {n} values, got {len(values)}: {values!r}")


def _uint(value: object, bits: int, where: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**bits:
        raise ValueError(f"{where}: must be an int in [0, {2**bits - 1}], got {value!r}")


def _int64(value: object, where: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not -(2**63) <= value < 2**63:
        raise ValueError(f"{where}: must be an int64, got {value!r}")


def _cov3(value: Any, where: str) -> None:
    if len(value) != 3 or any(len(row) != 3 for row in value):
        raise ValueError(f"{where}: must be 3x3, got {value!r}")


def _str(value: object, where: str) -> None:
    if not isinstance(value, str):
        raise TypeError(f"{where}: must be str, got {type(value).__name__} {value!r}")


def validate(x: Record, where: str) -> None:
    """Raise ValueError/TypeError, naming `where` and the bad value, for what the bag cannot hold.

    Run by the recorder in the caller's thread, so the caller learns of a bad record at once and the
    writer thread can always encode what it is given.
    """
    _t_ns(getattr(x, "t_ns", None), where)
    match x:
        case GpsFix():
            _uint(x.fix_type, 8, f"{where}.fix_type")
            if (
                isinstance(x.satellites, bool)
                or not isinstance(x.satellites, int)
                or abs(x.satellites) >= 2**31
            ):
                raise ValueError(f"{where}.satellites: must be an int32, got {x.satellites!r}")
            _n(x.vel_ned_mps, 3, f"{where}.vel_ned_mps")
        case RangeReading():
            _str(x.source, f"{where}.source")
            _uint(x.signal_quality, 8, f"{where}.signal_quality")
        case ImuReading():
            _n(x.accel_body_mps2, 3, f"{where}.accel_body_mps2")
            _n(x.gyro_rps, 3, f"{where}.gyro_rps")
        case AttitudeReading():
            _n(x.euler_rad, 3, f"{where}.euler_rad")
            _n(x.rates_body_rps, 3, f"{where}.rates_body_rps")
        case AutopilotPosition():
            _n(x.pos_ned_m, 3, f"{where}.pos_ned_m")
            _n(x.vel_ned_mps, 3, f"{where}.vel_ned_mps")
        case ObstacleScan():
            if len(x.angles_rad) != len(x.distances_m):
                raise ValueError(f"{where}: {len(x.angles_rad)} angles but {len(x.distances_m)} distances")
        case VisionFrame():
            _t_ns(x.frame_t_ns, f"{where}.frame_t_ns")
            _str(x.status, f"{where}.status")
            _str(x.detail, f"{where}.detail")
            if len(x.detections) != len(x.observations):
                raise ValueError(
                    f"{where}: {len(x.detections)} detections but {len(x.observations)} observations"
                )
            for k, (d, o) in enumerate(zip(x.detections, x.observations, strict=True)):
                if not isinstance(d, Detection) or not isinstance(o, TargetObservation):
                    raise TypeError(
                        f"{where}.detections[{k}]: expected a Detection and a TargetObservation, "
                        f"got {type(d).__name__} and {type(o).__name__}"
                    )
                _t_ns(d.t_ns, f"{where}.detections[{k}].t_ns")
                _t_ns(o.t_ns, f"{where}.observations[{k}].t_ns")
                _str(d.class_name, f"{where}.detections[{k}].class_name")
                _str(o.class_name, f"{where}.observations[{k}].class_name")
                _n(d.box_xyxy_px, 4, f"{where}.detections[{k}].box_xyxy_px")
        case AltitudeEstimate():
            if len(x.covariance) != 3 or any(len(row) != 3 for row in x.covariance):
                raise ValueError(f"{where}.covariance: must be 3x3, got {x.covariance!r}")
        case HorizontalEstimate():
            _n(x.pos_ne_m, 2, f"{where}.pos_ne_m")
            _n(x.vel_ne_mps, 2, f"{where}.vel_ne_mps")
            _n(x.covariance, 16, f"{where}.covariance")
        case Setpoint():
            _n(x.vel_ned_mps, 3, f"{where}.vel_ned_mps")
            _n(x.pos_ned_m, 3, f"{where}.pos_ned_m")
        case Command():
            if not isinstance(x.kind, CommandKind):
                raise TypeError(f"{where}.kind: must be a CommandKind, got {x.kind!r}")
        case CommandAck():
            validate(x.command, f"{where}.command")
            if isinstance(x.result, bool) or not isinstance(x.result, int) or abs(x.result) >= 2**31:
                raise ValueError(f"{where}: result must be a MAV_RESULT int, got {x.result!r}")
        case MissionStateChange():
            _str(x.phase, f"{where}.phase")
            _str(x.detail, f"{where}.detail")
        case ModeChange():
            _str(x.mode_name, f"{where}.mode_name")
        case FirmwareChange():
            _str(x.firmware, f"{where}.firmware")
            _str(x.source, f"{where}.source")
        case TruthSample():
            _n(x.pos_ned_m, 3, f"{where}.pos_ned_m")
        case PeerState():
            _t_ns(x.received_t_ns, f"{where}.received_t_ns")
            _int64(x.sent_t_ns, f"{where}.sent_t_ns")
            _uint(x.vehicle_id, 16, f"{where}.vehicle_id")
            _n(x.pos_ned_m, 3, f"{where}.pos_ned_m")
            _n(x.vel_ned_mps, 3, f"{where}.vel_ned_mps")
            _cov3(x.pos_cov_m2, f"{where}.pos_cov_m2")
            _cov3(x.vel_cov_m2s2, f"{where}.vel_cov_m2s2")
            _str(x.phase, f"{where}.phase")
        case PeerRange():
            _uint(x.peer_id, 16, f"{where}.peer_id")
            _uint(x.quality, 8, f"{where}.quality")
        case PeerWireMessage():
            if x.direction not in PEER_DIRECTIONS or x.kind not in KINDS:
                raise ValueError(f"{where}: direction {x.direction!r} / kind {x.kind!r} not recorded")
            if not isinstance(x.data, bytes):
                raise TypeError(f"{where}.data: must be bytes, got {type(x.data).__name__}")
        case PeerLinkStatsSample():
            for name in ("messages_sent", "bytes_sent", "messages_received", "bytes_received"):
                _uint(getattr(x, name), 64, f"{where}.{name}")
            for reason, count in x.drops:
                _str(reason, f"{where}.drops")
                _uint(count, 64, f"{where}.drops[{reason}]")
        case UwbStatsSample():
            for name in UWB_COUNTERS:
                _uint(getattr(x, name), 64, f"{where}.{name}")
        case MapDiffStatsSample():
            for name in MAP_DIFF_COUNTERS:
                _uint(getattr(x, name), 64, f"{where}.{name}")
            if not (isinstance(x.bytes_per_s, float) and math.isfinite(x.bytes_per_s) and x.bytes_per_s >= 0):
                raise ValueError(f"{where}.bytes_per_s: must be a finite float >= 0, got {x.bytes_per_s!r}")
            for reason, count in x.drops:
                _str(reason, f"{where}.drops")
                _uint(count, 64, f"{where}.drops[{reason}]")
        case MapSnapshotSample():
            if not isinstance(x.ot, bytes):
                raise TypeError(f"{where}.ot: must be bytes, got {type(x.ot).__name__}")
            for name in MAP_FIELDS:
                value = getattr(x, name)
                if name in _MAP_FLOATS:
                    if not (isinstance(value, float) and math.isfinite(value)):
                        raise ValueError(f"{where}.{name}: must be a finite float, got {value!r}")
                elif name == "pool_full":
                    if not isinstance(value, bool):
                        raise TypeError(f"{where}.pool_full: must be a bool, got {value!r}")
                else:
                    _uint(value, 64, f"{where}.{name}")
        case PeerTracksSample():
            for k, tr in enumerate(x.tracks):
                at = f"{where}.tracks[{k}]"
                if not isinstance(tr, PeerTrack):
                    raise TypeError(f"{at}: expected a PeerTrack, got {type(tr).__name__}")
                _t_ns(tr.t_ns, f"{at}.t_ns")
                if tr.t_ns != x.tracks[0].t_ns:
                    raise ValueError(f"{at}.t_ns: {tr.t_ns}, not the first track's {x.tracks[0].t_ns}")
                _uint(tr.peer_id, 16, f"{at}.peer_id")
                _n(tr.pos_ned_m, 3, f"{at}.pos_ned_m")
                _n(tr.vel_ned_mps, 3, f"{at}.vel_ned_mps")
                _cov3(tr.pos_cov_m2, f"{at}.pos_cov_m2")
                _cov3(tr.vel_cov_m2s2, f"{at}.vel_cov_m2s2")
                for name in _TRACK_TIMES:
                    value = getattr(tr, name)
                    if value is not None:
                        _int64(value, f"{at}.{name}")
        case SeparationReport():
            _n(x.desired_ned_mps, 3, f"{where}.desired_ned_mps")
            _n(x.filtered_ned_mps, 3, f"{where}.filtered_ned_mps")
            for name in ("binding_peer", "closest_peer"):
                if getattr(x, name) is not None:
                    _uint(getattr(x, name), 16, f"{where}.{name}")
            _uint(x.peers, 32, f"{where}.peers")
            for k, pid in enumerate(x.lost_peers):
                _uint(pid, 16, f"{where}.lost_peers[{k}]")
        case BaroReading():
            pass
        case _:
            raise TypeError(f"{where}: not a flight record type: {type(x).__name__} ({x!r})")


# ----------------------------------------------------------------------------- encoding
def _f64(values: tuple[float | None, ...]) -> Any:
    return np.array([math.nan if v is None else v for v in values], dtype=np.float64)


def _nan_if_none(value: float | None) -> float:
    return math.nan if value is None else float(value)


class Encoder:
    """Builds the ROS 2 messages of a validated record: `encode(x)` -> [(topic, message), ...]."""

    def __init__(self, store: Typestore) -> None:
        def t(name: str) -> Callable[..., Any]:
            return cast("Callable[..., Any]", store.types[name])

        self._time = t("builtin_interfaces/msg/Time")
        self._header = t("std_msgs/msg/Header")
        self._vector3 = t("geometry_msgs/msg/Vector3")
        self._point = t("geometry_msgs/msg/Point")
        self._quaternion = t("geometry_msgs/msg/Quaternion")
        self._pose = t("geometry_msgs/msg/Pose")
        self._pose_cov = t("geometry_msgs/msg/PoseWithCovariance")
        self._twist = t("geometry_msgs/msg/Twist")
        self._twist_cov = t("geometry_msgs/msg/TwistWithCovariance")
        self._navsat_status = t("sensor_msgs/msg/NavSatStatus")
        self._detection = t("edge_msgs/msg/VisionDetection")
        self._observation = t("edge_msgs/msg/TargetObservation")
        self._peer_track = t("edge_msgs/msg/PeerTrack")
        self._msg = {topic: t(msgtype) for topic, msgtype in TOPIC_TYPES.items()}

    def _stamp(self, t_ns: int, frame_id: str = "") -> Any:
        return self._header(self._time(t_ns // 1_000_000_000, t_ns % 1_000_000_000), frame_id)

    def _v3(self, v: tuple[float, ...]) -> Any:
        return self._vector3(float(v[0]), float(v[1]), float(v[2]))

    def _identity(self) -> Any:
        return self._quaternion(0.0, 0.0, 0.0, 1.0)

    def encode_cdr(self, x: Record, store: Typestore) -> list[tuple[str, bytes]]:
        """The serialized messages of a record; a peer message's bytes go in as they travelled."""
        if isinstance(x, PeerWireMessage):
            return [(peer_wire_topic(x.direction, x.kind), x.data)]
        return [(topic, bytes(store.serialize_cdr(msg, TOPIC_TYPES[topic]))) for topic, msg in self.encode(x)]

    def config(self, t_ns: int, text: str) -> tuple[str, Any]:
        return TOPIC_CONFIG, self._msg[TOPIC_CONFIG](self._stamp(t_ns), text, config_sha256(text))

    def encode(self, x: Record) -> list[tuple[str, Any]]:
        m, s = self._msg, self._stamp
        match x:
            case GpsFix():
                known = x.eph_m is not None and x.epv_m is not None
                eph, epv = _nan_if_none(x.eph_m), _nan_if_none(x.epv_m)
                cov = [eph * eph, 0.0, 0.0, 0.0, eph * eph, 0.0, 0.0, 0.0, epv * epv] if known else [0.0] * 9
                return [
                    (
                        TOPIC_GPS,
                        m[TOPIC_GPS](
                            s(x.t_ns, "gps"),
                            self._navsat_status(_NAVSAT_STATUS.get(x.fix_type, 0), _NAVSAT_SERVICE_GPS),
                            float(x.lat_deg),
                            float(x.lon_deg),
                            float(x.alt_msl_m),
                            np.array(cov, dtype=np.float64),
                            _NAVSAT_COVARIANCE_APPROXIMATED if known else _NAVSAT_COVARIANCE_UNKNOWN,
                        ),
                    ),
                    (
                        TOPIC_GPS_EXT,
                        m[TOPIC_GPS_EXT](
                            s(x.t_ns, "gps"),
                            x.fix_type,
                            x.satellites,
                            eph,
                            epv,
                            x.vel_ned_mps is not None,
                            _f64(x.vel_ned_mps or _NAN3),
                        ),
                    ),
                ]
            case RangeReading():
                d = _nan_if_none(x.distance_m)
                return [
                    (
                        TOPIC_RANGE,
                        m[TOPIC_RANGE](
                            s(x.t_ns, "rangefinder"), _RANGE_ULTRASOUND, 0.0, x.min_m, x.max_m, d, 0.0
                        ),
                    ),
                    (
                        TOPIC_RANGE_EXT,
                        m[TOPIC_RANGE_EXT](
                            s(x.t_ns, "rangefinder"),
                            d,
                            float(x.min_m),
                            float(x.max_m),
                            x.source,
                            x.signal_quality,
                        ),
                    ),
                ]
            case BaroReading():
                return [
                    (
                        TOPIC_BARO_PRESSURE,
                        m[TOPIC_BARO_PRESSURE](s(x.t_ns, "baro"), float(x.pressure_pa), 0.0),
                    ),
                    (
                        TOPIC_BARO_TEMPERATURE,
                        m[TOPIC_BARO_TEMPERATURE](s(x.t_ns, "baro"), float(x.temperature_c), 0.0),
                    ),
                ]
            case ImuReading():
                no_orientation = np.zeros(9, dtype=np.float64)
                no_orientation[0] = -1.0  # sensor_msgs/Imu: "orientation not provided"
                unknown = np.zeros(9, dtype=np.float64)
                return [
                    (
                        TOPIC_IMU,
                        m[TOPIC_IMU](
                            s(x.t_ns, FRAME_BODY),
                            self._identity(),
                            no_orientation,
                            self._v3(x.gyro_rps),
                            unknown,
                            self._v3(x.accel_body_mps2),
                            unknown,
                        ),
                    )
                ]
            case AttitudeReading():
                return [
                    (
                        TOPIC_ATTITUDE,
                        m[TOPIC_ATTITUDE](s(x.t_ns, FRAME_BODY), _f64(x.euler_rad), _f64(x.rates_body_rps)),
                    )
                ]
            case AutopilotPosition():
                p = x.pos_ned_m
                pose = self._pose(self._point(float(p[0]), float(p[1]), float(p[2])), self._identity())
                twist = self._twist(self._v3(x.vel_ned_mps), self._vector3(0.0, 0.0, 0.0))
                return [
                    (
                        TOPIC_LOCAL_POSITION,
                        m[TOPIC_LOCAL_POSITION](
                            s(x.t_ns, FRAME_LOCAL_NED),
                            FRAME_LOCAL_NED,
                            self._pose_cov(pose, np.zeros(36, dtype=np.float64)),
                            self._twist_cov(twist, np.zeros(36, dtype=np.float64)),
                        ),
                    )
                ]
            case ObstacleScan():
                return [
                    (
                        TOPIC_OBSTACLES,
                        m[TOPIC_OBSTACLES](
                            s(x.t_ns, FRAME_BODY), _f64(x.angles_rad), _f64(x.distances_m), float(x.max_m)
                        ),
                    )
                ]
            case VisionFrame():
                return [
                    (
                        TOPIC_VISION,
                        m[TOPIC_VISION](
                            s(x.t_ns, FRAME_CAMERA),
                            x.frame_t_ns,
                            bool(x.healthy),
                            x.status,
                            x.detail,
                            [
                                self._detection(
                                    d.t_ns, d.class_name, float(d.confidence), _f64(d.box_xyxy_px)
                                )
                                for d in x.detections
                            ],
                            [
                                self._observation(
                                    o.t_ns,
                                    o.class_name,
                                    float(o.confidence),
                                    float(o.bearing_rad),
                                    float(o.elevation_rad),
                                    _nan_if_none(o.range_m),
                                    _nan_if_none(o.range_sigma_m),
                                )
                                for o in x.observations
                            ],
                        ),
                    )
                ]
            case AltitudeEstimate():
                return [
                    (
                        TOPIC_ALTITUDE,
                        m[TOPIC_ALTITUDE](
                            s(x.t_ns, FRAME_LOCAL_NED),
                            float(x.height_m),
                            float(x.climb_mps),
                            float(x.gps_bias_m),
                            np.array(x.covariance, dtype=np.float64).reshape(9),
                            bool(x.healthy),
                            bool(x.range_used),
                        ),
                    )
                ]
            case HorizontalEstimate():
                p16 = _f64(x.covariance)
                pose_cov = np.zeros(36, dtype=np.float64)
                # The (n, e) block of the 4x4 goes where PoseWithCovariance keeps (x, y); z, rotation unknown.
                pose_cov[[0, 1, 6, 7]] = p16[[0, 1, 4, 5]]
                point = self._point(float(x.pos_ne_m[0]), float(x.pos_ne_m[1]), 0.0)
                return [
                    (
                        TOPIC_HORIZONTAL,
                        m[TOPIC_HORIZONTAL](
                            s(x.t_ns, FRAME_LOCAL_NED),
                            self._pose_cov(self._pose(point, self._identity()), pose_cov),
                        ),
                    ),
                    (
                        TOPIC_HORIZONTAL_EXT,
                        m[TOPIC_HORIZONTAL_EXT](
                            s(x.t_ns, FRAME_LOCAL_NED), _f64(x.vel_ne_mps), p16, bool(x.healthy)
                        ),
                    ),
                ]
            case Setpoint():
                twist = self._twist(self._v3(x.vel_ned_mps or _NAN3), self._vector3(0.0, 0.0, 0.0))
                return [
                    (TOPIC_SETPOINT, m[TOPIC_SETPOINT](s(x.t_ns, FRAME_LOCAL_NED), twist)),
                    (
                        TOPIC_SETPOINT_EXT,
                        m[TOPIC_SETPOINT_EXT](
                            s(x.t_ns, FRAME_LOCAL_NED),
                            x.vel_ned_mps is not None,
                            x.pos_ned_m is not None,
                            _f64(x.pos_ned_m or _NAN3),
                            x.yaw_rad is not None,
                            _nan_if_none(x.yaw_rad),
                        ),
                    ),
                ]
            case Command():
                return [
                    (
                        TOPIC_COMMAND,
                        m[TOPIC_COMMAND](
                            s(x.t_ns), COMMAND_SENT, x.kind.value, float(x.value), x.t_ns, -1, ""
                        ),
                    )
                ]
            case CommandAck():
                c = x.command
                return [
                    (
                        TOPIC_COMMAND,
                        m[TOPIC_COMMAND](
                            s(x.t_ns),
                            COMMAND_ACK,
                            c.kind.value,
                            float(c.value),
                            c.t_ns,
                            x.result,
                            x.result_name,
                        ),
                    )
                ]
            case MissionStateChange():
                return [(TOPIC_MISSION_STATE, m[TOPIC_MISSION_STATE](s(x.t_ns), x.phase, x.detail))]
            case ModeChange():
                return [(TOPIC_MODE, m[TOPIC_MODE](s(x.t_ns), x.mode_name, bool(x.armed)))]
            case FirmwareChange():
                return [(TOPIC_FIRMWARE, m[TOPIC_FIRMWARE](s(x.t_ns), x.firmware, x.source))]
            case TruthSample():
                p = x.pos_ned_m
                point = self._point(float(p[0]), float(p[1]), float(p[2]))
                return [(TOPIC_TRUTH, m[TOPIC_TRUTH](s(x.t_ns, FRAME_LOCAL_NED), point))]
            case PeerState():
                return [
                    (
                        TOPIC_PEER_STATE,
                        m[TOPIC_PEER_STATE](
                            s(x.t_ns, FRAME_LOCAL_NED),
                            x.received_t_ns,
                            x.sent_t_ns,
                            x.vehicle_id,
                            _f64(x.pos_ned_m),
                            _f64(x.vel_ned_mps),
                            np.array(x.pos_cov_m2, dtype=np.float64).reshape(9),
                            np.array(x.vel_cov_m2s2, dtype=np.float64).reshape(9),
                            float(x.yaw_rad),
                            x.phase,
                            bool(x.healthy),
                        ),
                    )
                ]
            case PeerRange():
                msg = m[TOPIC_PEER_RANGE](s(x.t_ns), x.peer_id, float(x.range_m), x.quality)
                return [(TOPIC_PEER_RANGE, msg)]
            case PeerLinkStatsSample():
                return [
                    (
                        TOPIC_SWARM_STATS,
                        m[TOPIC_SWARM_STATS](
                            s(x.t_ns),
                            x.messages_sent,
                            x.bytes_sent,
                            x.messages_received,
                            x.bytes_received,
                            [r for r, _ in x.drops],
                            np.array([c for _, c in x.drops], dtype=np.uint64),
                        ),
                    )
                ]
            case UwbStatsSample():
                counts = (getattr(x, name) for name in UWB_COUNTERS)
                return [(TOPIC_UWB_STATS, m[TOPIC_UWB_STATS](s(x.t_ns), *counts))]
            case MapDiffStatsSample():
                counts = (getattr(x, name) for name in MAP_DIFF_COUNTERS)
                msg = m[TOPIC_MAP_DIFFS](
                    s(x.t_ns),
                    *counts,
                    float(x.bytes_per_s),
                    [r for r, _ in x.drops],
                    np.array([c for _, c in x.drops], dtype=np.uint64),
                )
                return [(TOPIC_MAP_DIFFS, msg)]
            case MapSnapshotSample():
                values = (getattr(x, name) for name in MAP_FIELDS)
                ot = np.frombuffer(x.ot, dtype=np.uint8)
                return [(TOPIC_MAP, m[TOPIC_MAP](s(x.t_ns, FRAME_LOCAL_NED), ot, x.final, *values))]
            case PeerTracksSample():
                # Stamped at the tracker's state time, logged (log_time) at the tick's.
                stamp = s(x.tracks[0].t_ns if x.tracks else x.t_ns, FRAME_LOCAL_NED)
                tracks = [self._track(tr) for tr in x.tracks]
                poses = [
                    self._pose(self._point(*(float(c) for c in tr.pos_ned_m)), self._identity())
                    for tr in x.tracks
                ]
                return [
                    (TOPIC_PEER_TRACKS, m[TOPIC_PEER_TRACKS](stamp, tracks)),
                    (TOPIC_PEER_POSES, m[TOPIC_PEER_POSES](stamp, poses)),
                ]
            case SeparationReport():
                return [
                    (
                        TOPIC_SEPARATION,
                        m[TOPIC_SEPARATION](
                            s(x.t_ns, FRAME_LOCAL_NED),
                            _f64(x.desired_ned_mps),
                            _f64(x.filtered_ned_mps),
                            bool(x.changed),
                            x.binding_peer is not None,
                            x.binding_peer or 0,
                            x.closest_peer is not None,
                            x.closest_peer or 0,
                            float(x.closest_margin_m),
                            bool(x.feasible),
                            x.peers,
                            np.array(x.lost_peers, dtype=np.uint16),
                        ),
                    )
                ]
        raise TypeError(f"Encoder.encode: not a flight record type: {type(x).__name__}")

    def _track(self, tr: PeerTrack) -> Any:
        def stamp(t_ns: int | None) -> tuple[bool, int]:
            return (t_ns is not None, t_ns or 0)

        return self._peer_track(
            tr.peer_id,
            _f64(tr.pos_ned_m),
            _f64(tr.vel_ned_mps),
            np.array(tr.pos_cov_m2, dtype=np.float64).reshape(9),
            np.array(tr.vel_cov_m2s2, dtype=np.float64).reshape(9),
            tr.last_update_t_ns,
            *stamp(tr.last_broadcast_t_ns),
            *stamp(tr.last_range_t_ns),
            *stamp(tr.last_vision_t_ns),
            float(tr.range_bias_m),
            float(tr.age_s),
            float(tr.pos_sigma_m),
        )


# ----------------------------------------------------------------------------- decoding
def _vec3(a: Any) -> Vec3:
    return float(a[0]), float(a[1]), float(a[2])


def _xyz(v: Any) -> Vec3:
    return float(v.x), float(v.y), float(v.z)


def _none_if_nan(x: float) -> float | None:
    return None if math.isnan(x) else float(x)


# Topics written in pairs (first, second) with one stamp; the record is built from both.
PAIRS: Final[Mapping[str, str]] = {
    TOPIC_GPS: TOPIC_GPS_EXT,
    TOPIC_BARO_PRESSURE: TOPIC_BARO_TEMPERATURE,
    TOPIC_HORIZONTAL: TOPIC_HORIZONTAL_EXT,
    TOPIC_SETPOINT: TOPIC_SETPOINT_EXT,
}


def decode_pair(first: str, t_ns: int, a: Any, b: Any) -> Record:
    """The record of a pair: `a` from topic `first`, `b` from `PAIRS[first]`."""
    if first == TOPIC_GPS:
        return GpsFix(
            t_ns=t_ns,
            lat_deg=float(a.latitude),
            lon_deg=float(a.longitude),
            alt_msl_m=float(a.altitude),
            fix_type=int(b.fix_type),
            satellites=int(b.satellites),
            eph_m=_none_if_nan(b.eph_m),
            epv_m=_none_if_nan(b.epv_m),
            vel_ned_mps=_vec3(b.vel_ned_mps) if b.has_velocity else None,
        )
    if first == TOPIC_BARO_PRESSURE:
        return BaroReading(t_ns=t_ns, pressure_pa=float(a.fluid_pressure), temperature_c=float(b.temperature))
    if first == TOPIC_HORIZONTAL:
        p = a.pose.pose.position
        return HorizontalEstimate(
            t_ns=t_ns,
            pos_ne_m=(float(p.x), float(p.y)),
            vel_ne_mps=(float(b.vel_ne_mps[0]), float(b.vel_ne_mps[1])),
            covariance=tuple(float(v) for v in b.covariance),
            healthy=bool(b.healthy),
        )
    if first == TOPIC_SETPOINT:
        return Setpoint(
            t_ns=t_ns,
            vel_ned_mps=_xyz(a.twist.linear) if b.velocity_valid else None,
            pos_ned_m=_vec3(b.pos_ned_m) if b.position_valid else None,
            yaw_rad=float(b.yaw_rad) if b.yaw_valid else None,
        )
    raise KeyError(f"decode_pair: {first!r} is not the first topic of a pair ({sorted(PAIRS)})")


def _range(t_ns: int, m: Any) -> RangeReading:
    return RangeReading(
        t_ns=t_ns,
        distance_m=_none_if_nan(m.distance_m),
        min_m=float(m.min_m),
        max_m=float(m.max_m),
        source=str(m.source),
        signal_quality=int(m.signal_quality),
    )


def _obstacles(t_ns: int, m: Any) -> ObstacleScan:
    return ObstacleScan(
        t_ns=t_ns,
        angles_rad=tuple(float(a) for a in m.angles_rad),
        distances_m=tuple(_none_if_nan(d) for d in m.distances_m),
        max_m=float(m.max_m),
    )


def _vision(t_ns: int, m: Any) -> VisionFrame:
    return VisionFrame(
        t_ns=t_ns,
        frame_t_ns=int(m.frame_t_ns),
        healthy=bool(m.healthy),
        status=str(m.status),
        detail=str(m.detail),
        detections=tuple(
            Detection(
                int(d.t_ns),
                str(d.class_name),
                float(d.confidence),
                (
                    float(d.box_xyxy_px[0]),
                    float(d.box_xyxy_px[1]),
                    float(d.box_xyxy_px[2]),
                    float(d.box_xyxy_px[3]),
                ),
            )
            for d in m.detections
        ),
        observations=tuple(
            TargetObservation(
                int(o.t_ns),
                str(o.class_name),
                float(o.confidence),
                float(o.bearing_rad),
                float(o.elevation_rad),
                _none_if_nan(o.range_m),
                _none_if_nan(o.range_sigma_m),
            )
            for o in m.observations
        ),
    )


def _altitude(t_ns: int, m: Any) -> AltitudeEstimate:
    c = [float(x) for x in m.covariance]
    return AltitudeEstimate(
        t_ns=t_ns,
        height_m=float(m.height_m),
        climb_mps=float(m.climb_mps),
        gps_bias_m=float(m.gps_bias_m),
        covariance=((c[0], c[1], c[2]), (c[3], c[4], c[5]), (c[6], c[7], c[8])),
        healthy=bool(m.healthy),
        range_used=bool(m.range_used),
    )


def _command(t_ns: int, m: Any) -> Command | CommandAck:
    if m.event == COMMAND_SENT:
        return Command(t_ns=t_ns, kind=CommandKind(m.kind), value=float(m.value))
    if m.event != COMMAND_ACK:
        raise ValueError(f"{TOPIC_COMMAND} at {t_ns} ns: unknown command event {m.event!r}")
    command = Command(t_ns=int(m.command_t_ns), kind=CommandKind(m.kind), value=float(m.value))
    return CommandAck(t_ns=t_ns, command=command, result=int(m.result), result_name=str(m.result_name))


def _cov9(a: Any) -> tuple[Vec3, Vec3, Vec3]:
    c = [float(v) for v in a]
    return (c[0], c[1], c[2]), (c[3], c[4], c[5]), (c[6], c[7], c[8])


def _peer_state(t_ns: int, m: Any) -> PeerState:
    st = m.header.stamp
    return PeerState(
        t_ns=int(st.sec) * 1_000_000_000 + int(st.nanosec),
        received_t_ns=int(m.received_t_ns),
        sent_t_ns=int(m.sent_t_ns),
        vehicle_id=int(m.vehicle_id),
        pos_ned_m=_vec3(m.pos_ned_m),
        vel_ned_mps=_vec3(m.vel_ned_mps),
        pos_cov_m2=_cov9(m.pos_cov_m2),
        vel_cov_m2s2=_cov9(m.vel_cov_m2s2),
        yaw_rad=float(m.yaw_rad),
        phase=str(m.phase),
        healthy=bool(m.healthy),
    )


def _link_stats(t_ns: int, m: Any) -> PeerLinkStatsSample:
    return PeerLinkStatsSample(
        t_ns,
        int(m.messages_sent),
        int(m.bytes_sent),
        int(m.messages_received),
        int(m.bytes_received),
        tuple((str(r), int(c)) for r, c in zip(m.drop_reasons, m.drop_counts, strict=True)),
    )


def _peer_tracks(t_ns: int, m: Any) -> PeerTracksSample:
    st = m.header.stamp
    t_track = int(st.sec) * 1_000_000_000 + int(st.nanosec)
    return PeerTracksSample(
        t_ns,
        tuple(
            PeerTrack(
                peer_id=int(tr.peer_id),
                t_ns=t_track,
                pos_ned_m=_vec3(tr.pos_ned_m),
                vel_ned_mps=_vec3(tr.vel_ned_mps),
                pos_cov_m2=_cov9(tr.pos_cov_m2),
                vel_cov_m2s2=_cov9(tr.vel_cov_m2s2),
                last_update_t_ns=int(tr.last_update_t_ns),
                last_broadcast_t_ns=int(tr.last_broadcast_t_ns) if tr.has_broadcast else None,
                last_range_t_ns=int(tr.last_range_t_ns) if tr.has_range else None,
                last_vision_t_ns=int(tr.last_vision_t_ns) if tr.has_vision else None,
                range_bias_m=float(tr.range_bias_m),
            )
            for tr in m.tracks
        ),
    )


def _separation(t_ns: int, m: Any) -> SeparationReport:
    return SeparationReport(
        t_ns=t_ns,
        desired_ned_mps=_vec3(m.desired_ned_mps),
        filtered_ned_mps=_vec3(m.filtered_ned_mps),
        binding_peer=int(m.binding_peer) if m.has_binding_peer else None,
        closest_peer=int(m.closest_peer) if m.has_closest_peer else None,
        closest_margin_m=float(m.closest_margin_m),
        feasible=bool(m.feasible),
        peers=int(m.peers),
        lost_peers=tuple(int(v) for v in m.lost_peers),
    )


def _map_snapshot(t_ns: int, m: Any) -> MapSnapshotSample:
    def value(name: str) -> Any:
        v = getattr(m, name)
        return float(v) if name in _MAP_FLOATS else bool(v) if name == "pool_full" else int(v)

    return MapSnapshotSample(
        t_ns, np.asarray(m.ot, dtype=np.uint8).tobytes(), bool(m.final), *(value(n) for n in MAP_FIELDS)
    )


def _map_diff_stats(t_ns: int, m: Any) -> MapDiffStatsSample:
    counts: dict[str, Any] = {n: int(getattr(m, n)) for n in MAP_DIFF_COUNTERS}
    return MapDiffStatsSample(
        t_ns=t_ns,
        bytes_per_s=float(m.bytes_per_s),
        drops=tuple((str(r), int(c)) for r, c in zip(m.drop_reasons, m.drop_counts, strict=True)),
        **counts,
    )


# Topics that hold a record on their own. /edge/input/range is float32, for viewers: its /ext is exact.
SINGLES: Final[Mapping[str, Callable[[int, Any], Record]]] = {
    TOPIC_RANGE_EXT: _range,
    TOPIC_IMU: lambda t, m: ImuReading(t, _xyz(m.linear_acceleration), _xyz(m.angular_velocity)),
    TOPIC_ATTITUDE: lambda t, m: AttitudeReading(t, _vec3(m.euler_rad), _vec3(m.rates_body_rps)),
    TOPIC_LOCAL_POSITION: lambda t, m: AutopilotPosition(
        t, _xyz(m.pose.pose.position), _xyz(m.twist.twist.linear)
    ),
    TOPIC_OBSTACLES: _obstacles,
    TOPIC_VISION: _vision,
    TOPIC_ALTITUDE: _altitude,
    TOPIC_COMMAND: _command,
    TOPIC_MISSION_STATE: lambda t, m: MissionStateChange(t, str(m.phase), str(m.detail)),
    TOPIC_MODE: lambda t, m: ModeChange(t, str(m.mode_name), bool(m.armed)),
    TOPIC_FIRMWARE: lambda t, m: FirmwareChange(t, str(m.firmware), str(m.source)),
    TOPIC_TRUTH: lambda t, m: TruthSample(t, _xyz(m.point)),
    TOPIC_PEER_STATE: _peer_state,
    TOPIC_PEER_RANGE: lambda t, m: PeerRange(t, int(m.peer_id), float(m.range_m), int(m.quality)),
    TOPIC_SWARM_STATS: _link_stats,
    TOPIC_UWB_STATS: lambda t, m: UwbStatsSample(t, *(int(getattr(m, n)) for n in UWB_COUNTERS)),
    TOPIC_PEER_TRACKS: _peer_tracks,
    TOPIC_SEPARATION: _separation,
    TOPIC_MAP: _map_snapshot,
    TOPIC_MAP_DIFFS: _map_diff_stats,
}
