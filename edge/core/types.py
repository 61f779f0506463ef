"""Domain types of the daemon's pure core: time-stamped inputs, estimates, and the outputs it produces.

Units and frames are in the names. Times are integer nanoseconds on the core's injected clock (`t_ns`):
the live driver uses CLOCK_MONOTONIC at reception, the bench uses sim time, replay uses the recorded
times. Positions are in the local NED frame whose origin is the home/arena origin, metres.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from edge.core.allocation.auction import ClaimSet

Vec3 = tuple[float, float, float]
Cov3 = tuple[Vec3, Vec3, Vec3]


# ----------------------------------------------------------------------------- inputs
@dataclass(frozen=True, slots=True)
class GpsFix:
    """A positioning fix (GPS_RAW_INT or DroneCAN Fix2). `pos_ned_m` is filled by the core's origin."""

    t_ns: int
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    fix_type: int  # GPS_FIX_TYPE; < 3 is not a usable fix
    satellites: int
    eph_m: float | None  # None when the sender said "unknown"
    epv_m: float | None
    vel_ned_mps: Vec3 | None = None


@dataclass(frozen=True, slots=True)
class RangeReading:
    """A downward rangefinder reading (DISTANCE_SENSOR or DroneCAN range_sensor.Measurement).

    distance_m is None when the sensor reported no valid reading (out of range, "unknown" sentinel).
    """

    t_ns: int
    distance_m: float | None
    min_m: float
    max_m: float
    source: str  # "mavlink" or "dronecan"
    signal_quality: int = 0  # 0 unknown, 1..100


@dataclass(frozen=True, slots=True)
class BaroReading:
    t_ns: int
    pressure_pa: float
    temperature_c: float


@dataclass(frozen=True, slots=True)
class ImuReading:
    """Body frame (forward, right, down): specific force and angular rate.

    `accel_body_mps2` is the mean specific force over `integration_s` (a snapshot when None).
    """

    t_ns: int
    accel_body_mps2: Vec3
    gyro_rps: Vec3
    # The span the sample averages (a delta-velocity's integration time), None when it is a snapshot or
    # the source does not say (MAVLink SCALED_IMU). A PX4 log's sensor_combined carries it.
    integration_s: float | None = None


@dataclass(frozen=True, slots=True)
class AttitudeReading:
    t_ns: int
    euler_rad: Vec3  # roll, pitch, yaw
    rates_body_rps: Vec3


@dataclass(frozen=True, slots=True)
class AutopilotPosition:
    """The flight controller's own estimate (LOCAL_POSITION_NED): velocity is what the core fuses."""

    t_ns: int
    pos_ned_m: Vec3
    vel_ned_mps: Vec3


@dataclass(frozen=True, slots=True)
class ObstacleScan:
    """Horizontal ranges (OBSTACLE_DISTANCE): angles in the body frame, clockwise from forward."""

    t_ns: int
    angles_rad: tuple[float, ...]
    distances_m: tuple[float | None, ...]
    max_m: float


@dataclass(frozen=True, slots=True)
class Detection:
    """One detected object in one frame: box (x1, y1, x2, y2) in the frame's pixels."""

    t_ns: int  # capture time of the frame, on the daemon's clock
    class_name: str
    confidence: float
    box_xyxy_px: tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class TargetObservation:
    """Where a detection lies from the vehicle, in the body frame (forward-right-down).

    bearing_rad: clockwise from forward (right positive); elevation_rad: above the body's horizontal plane.
    range_m is estimated from the box size and the class's known size; None when the box is cut by the
    image edge or the class has no known size. range_sigma_m is its one-sigma uncertainty, ready for a
    fusion with inter-UAV ranges.
    """

    t_ns: int
    class_name: str
    confidence: float
    bearing_rad: float
    elevation_rad: float
    range_m: float | None
    range_sigma_m: float | None


@dataclass(frozen=True, slots=True)
class VisionFrame:
    """The detector's result as the driver handed it to the core: the newest frame's detections and health.

    `t_ns` is when the driver took it (its tick clock), `frame_t_ns` the capture time of the frame the
    detections come from (0 before the first frame). The driver hands one over when a new frame was
    processed or the health changed. An unhealthy frame carries no detections: the camera or the
    detector is not working (`status` and `detail` say why, e.g. "camera_stalled") and what it last saw
    is stale; control goes on without vision.
    """

    t_ns: int
    frame_t_ns: int
    healthy: bool
    status: str  # edge.perception.types.HealthStatus value: ok, starting, camera_disconnected, ...
    detail: str
    detections: tuple[Detection, ...] = ()
    observations: tuple[TargetObservation, ...] = ()  # one per detection, in the same order


# ----------------------------------------------------------------------------- swarm inputs
@dataclass(frozen=True, slots=True)
class PeerState:
    """A peer's broadcast of its own state, as the peer link delivered it (authenticated and decoded).

    Positions are in the swarm's shared local NED frame (every vehicle's `[origin]` is the arena's
    localisation point 1). `t_ns` is when the peer measured the state, already put on this daemon's clock
    by the link's clock-offset estimate; `sent_t_ns` is that stamp on the sender's own clock and
    `received_t_ns` when the message arrived here (this daemon's clock). `pos_cov_m2` and `vel_cov_m2s2`
    are the 3x3 covariances of the peer's own fused position and velocity.
    """

    t_ns: int
    received_t_ns: int
    sent_t_ns: int
    vehicle_id: int
    pos_ned_m: Vec3
    vel_ned_mps: Vec3
    pos_cov_m2: Cov3
    vel_cov_m2s2: Cov3
    yaw_rad: float
    phase: str  # the peer's mission phase name
    healthy: bool  # the peer's own estimator and link health


@dataclass(frozen=True, slots=True)
class PeerRange:
    """One inter-UAV two-way range between this vehicle's radio and a peer's (UWB), as the driver read it.

    `t_ns` is the measurement time on this daemon's clock. `quality` is the radio's own figure of merit
    (0 unknown, 1..100); a non-line-of-sight range reads long, and the fusion gates it.
    """

    t_ns: int
    peer_id: int
    range_m: float
    quality: int = 0


@dataclass(frozen=True, slots=True)
class GeoObservation:
    """A detected target geolocated by one vehicle: where it is, how sure, when and by whom.

    `pos_ned_m` in the swarm's shared NED frame with its 3x3 covariance `cov_m2` (from the pose and the
    pixel uncertainty); `t_ns` the capture time on this daemon's clock (the peer link converts a peer's);
    `observer_id` the vehicle that saw it and `seq` that vehicle's own count of such observations, so
    (observer_id, seq) names the observation swarm-wide. `track_id` is the observer's target-map track it
    went to (0: none yet), which lets every daemon agree on one id for the target
    (edge.core.estimation.targets).
    """

    t_ns: int
    observer_id: int
    seq: int
    pos_ned_m: Vec3
    cov_m2: Cov3
    confidence: float = 1.0
    track_id: int = 0


# ----------------------------------------------------------------------------- estimates
@dataclass(frozen=True, slots=True)
class AltitudeEstimate:
    """Height above the home ground (up positive), vertical speed (up positive), GPS altitude bias."""

    t_ns: int
    height_m: float
    climb_mps: float
    gps_bias_m: float
    covariance: Cov3
    healthy: bool
    range_used: bool  # the last update included an accepted rangefinder reading


@dataclass(frozen=True, slots=True)
class HorizontalEstimate:
    """North/east position and velocity in the local frame."""

    t_ns: int
    pos_ne_m: tuple[float, float]
    vel_ne_mps: tuple[float, float]
    # 4x4 covariance of (n, e, vn, ve), row-major.
    covariance: tuple[float, ...]
    healthy: bool


# ----------------------------------------------------------------------------- outputs
class CommandKind(enum.Enum):
    ARM = "arm"
    DISARM = "disarm"
    SET_MODE = "set_mode"
    TAKEOFF = "takeoff"
    LAND = "land"


@dataclass(frozen=True, slots=True)
class Command:
    """A command the core wants sent (COMMAND_LONG with ACK, retry and timeout in the driver)."""

    t_ns: int
    kind: CommandKind
    value: float = 0.0  # takeoff altitude (m) or mode number


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A GUIDED setpoint for SET_POSITION_TARGET_LOCAL_NED; None fields are masked out."""

    t_ns: int
    vel_ned_mps: Vec3 | None
    pos_ned_m: Vec3 | None = None
    yaw_rad: float | None = None


class VehicleMode(enum.IntEnum):
    """What the flight controller is doing, in the core's firmware-free words.

    The link boundary (edge.links.firmware) maps each firmware's modes onto these and back; the core never
    sees a firmware's own numbers. The values are ArduPilot Copter's mode numbers where Copter has the mode,
    so flights recorded before the firmware tables replay unchanged.
    """

    UNKNOWN = -1  # a mode the firmware table does not know, or a firmware the daemon cannot fly
    MANUAL = 0  # a pilot's stick mode (STABILIZE, ALT_HOLD, POSCTL, ...)
    MISSION = 3  # the autopilot's own mission (AUTO, AUTO.MISSION)
    GUIDED = 4  # flying the companion's setpoints (GUIDED, OFFBOARD)
    HOLD = 5  # holding position (LOITER, BRAKE, AUTO.LOITER)
    RTL = 6  # returning to launch
    LAND = 9  # landing where it is
    TAKEOFF = 100  # the autopilot's own takeoff mode (PX4's AUTO.TAKEOFF)


@dataclass(frozen=True, slots=True)
class VehicleStatus:
    """The autopilot's HEARTBEAT (and EXTENDED_SYS_STATE's landed state when known)."""

    t_ns: int
    sysid: int
    mode: int  # a VehicleMode: decoded from the firmware's custom_mode at the link boundary
    armed: bool
    system_status: int
    # The firmware's own name of the mode ("GUIDED", "OFFBOARD", "AUTO.LOITER"), for logs only.
    autopilot_mode: str = ""


@dataclass(frozen=True, slots=True)
class LandedStateReading:
    t_ns: int
    landed_state: int  # MAV_LANDED_STATE: 1 on ground, 2 in air, 3 takeoff, 4 landing


@dataclass(frozen=True, slots=True)
class CommandAck:
    t_ns: int
    mav_cmd: int
    result: int


@dataclass(frozen=True, slots=True)
class StatusText:
    t_ns: int
    severity: int
    text: str


@dataclass(frozen=True, slots=True)
class PeerTargets:
    """Geolocated target observations on the peer link (kind "targets"), one message's worth.

    In: a peer's, as the link delivered them (authenticated; `sender_id` from the header, every
    observation's `observer_id` the sender's and its `t_ns` on this daemon's clock), `t_ns` when the message
    arrived here. Out (`TickOutput.peer_sends`): this vehicle's own, `sender_id` its own id."""

    t_ns: int
    sender_id: int
    observations: tuple[GeoObservation, ...]


@dataclass(frozen=True, slots=True)
class PeerClaims:
    """An allocation auction's state on the peer link (kind "claims"): a peer's `ClaimSet` as delivered
    (`t_ns` its arrival here), or this vehicle's own to send (`TickOutput.peer_sends`)."""

    t_ns: int
    sender_id: int
    claims: ClaimSet


# Everything a driver may hand to the core's `handle`.
CoreInput = (
    GpsFix
    | RangeReading
    | BaroReading
    | ImuReading
    | AttitudeReading
    | AutopilotPosition
    | ObstacleScan
    | VisionFrame
    | VehicleStatus
    | LandedStateReading
    | CommandAck
    | StatusText
    | PeerState
    | PeerRange
    | PeerTargets
    | PeerClaims
)
