"""The simulated downward sonar as a DroneCAN rangefinder node: range Measurement and NodeStatus on a CAN bus.

Everything is driven by sim time (publish() per sample, tick() per step), never by the wall clock, so a
lockstep run sends the same frames every time; dronecan's own Node would time NodeStatus by the wall clock.
"""

from __future__ import annotations

import math
from typing import Any, Final

import can
import dronecan
from dronecan import transport

from edge.links.dronecan_driver import PythonCanDriver
from hil.sim.samples import RangeSample

MEASUREMENT_DTID: Final = 1050  # uavcan.equipment.range_sensor.Measurement
NODE_STATUS_DTID: Final = 341  # uavcan.protocol.NodeStatus

# DroneCAN priorities, 0 highest .. 31 lowest; ArduPilot's "medium" for sensor data, "low" for NodeStatus.
PRIORITY_MEASUREMENT: Final = 16
PRIORITY_NODE_STATUS: Final = 24
NODE_STATUS_PERIOD_S: Final = 1.0

_Measurement = dronecan.uavcan.equipment.range_sensor.Measurement
_NodeStatus = dronecan.uavcan.protocol.NodeStatus

# Constants of the DSDL definitions (dronecan exposes them on instances only).
SENSOR_TYPE_SONAR: Final = 1
READING_TYPE_UNDEFINED: Final = 0
READING_TYPE_VALID_RANGE: Final = 1
READING_TYPE_TOO_CLOSE: Final = 2
READING_TYPE_TOO_FAR: Final = 3
HEALTH_OK: Final = 0
MODE_OPERATIONAL: Final = 0

# A pitch of -90 deg turns the sensor's x axis from forward to down: CoarseOrientation counts pi/12 steps.
_DOWN_COARSE_RPY: Final = (0, -6, 0)

# A reading within this of a limit is that limit (the sonar clamps to exactly min/max, cm-quantised).
_LIMIT_TOL_M: Final = 1e-6


def reading_type(sample: RangeSample) -> int:
    """Measurement.reading_type for a sample: undefined (no echo), too close, too far or valid."""
    if sample.distance_m is None or not math.isfinite(sample.distance_m):
        return READING_TYPE_UNDEFINED
    if sample.distance_m <= sample.min_m + _LIMIT_TOL_M:
        return READING_TYPE_TOO_CLOSE
    if sample.distance_m >= sample.max_m - _LIMIT_TOL_M:
        return READING_TYPE_TOO_FAR
    return READING_TYPE_VALID_RANGE


def encode_measurement(sample: RangeSample, sensor_id: int = 0) -> Any:
    """The dronecan Measurement for a sample; too close / too far carry min / max as the spec says."""
    kind = reading_type(sample)
    if kind == READING_TYPE_TOO_CLOSE:
        range_m = sample.min_m
    elif kind == READING_TYPE_TOO_FAR:
        range_m = sample.max_m
    elif kind == READING_TYPE_VALID_RANGE and sample.distance_m is not None:
        range_m = sample.distance_m
    else:
        range_m = 0.0
    msg = _Measurement()
    msg.timestamp.usec = max(round(sample.t_s * 1e6), 0)
    msg.sensor_id = sensor_id
    msg.beam_orientation_in_body_frame.fixed_axis_roll_pitch_yaw = list(_DOWN_COARSE_RPY)
    msg.beam_orientation_in_body_frame.orientation_defined = True
    msg.field_of_view = sample.fov_rad
    msg.sensor_type = SENSOR_TYPE_SONAR
    msg.reading_type = kind
    msg.range = range_m
    return msg


class DroneCanRangefinder:
    """A DroneCAN node (node_id 1..127) that publishes RangeSamples and a 1 Hz NodeStatus on a python-can bus.

    The bus stays the caller's: this class never shuts it down.
    """

    def __init__(self, bus: can.BusABC, node_id: int, *, sensor_id: int = 0, start_t_s: float = 0.0) -> None:
        if isinstance(node_id, bool) or not isinstance(node_id, int) or not 1 <= node_id <= 127:
            raise ValueError(f"DroneCanRangefinder: node_id must be an integer in 1..127, got {node_id!r}")
        if not 0 <= sensor_id <= 255:
            raise ValueError(f"DroneCanRangefinder: sensor_id must be in 0..255, got {sensor_id!r}")
        self.node_id = node_id
        self.sensor_id = sensor_id
        self.health = HEALTH_OK
        self.mode = MODE_OPERATIONAL
        self._driver = PythonCanDriver(bus)
        self._start_t_s = start_t_s
        self._next_status_t_s = start_t_s
        self._transfer_ids: dict[int, int] = {}

    def publish(self, sample: RangeSample) -> None:
        """Broadcast one Measurement for the sample."""
        self._broadcast(encode_measurement(sample, self.sensor_id), PRIORITY_MEASUREMENT)

    def tick(self, t_s: float) -> None:
        """Call every step: sends NodeStatus when one is due (at start, then every second of sim time)."""
        if t_s < self._next_status_t_s:
            return
        following = self._next_status_t_s + NODE_STATUS_PERIOD_S
        self._next_status_t_s = following if following > t_s else t_s + NODE_STATUS_PERIOD_S
        status = _NodeStatus()
        status.uptime_sec = max(int(t_s - self._start_t_s), 0)
        status.health = self.health
        status.mode = self.mode
        status.sub_mode = 0
        status.vendor_specific_status_code = 0
        self._broadcast(status, PRIORITY_NODE_STATUS)

    def _broadcast(self, payload: Any, priority: int) -> None:
        dtid = int(dronecan.get_dronecan_data_type(payload).default_dtid)
        transfer_id = self._transfer_ids.get(dtid, 0)
        # Transfer ids are 5 bits and count per data type, as receivers track them per (type, source).
        self._transfer_ids[dtid] = (transfer_id + 1) & 0x1F
        xfer = transport.Transfer(
            payload=payload,
            source_node_id=self.node_id,
            transfer_id=transfer_id,
            transfer_priority=priority,
            service_not_message=False,
        )
        for frame in xfer.to_frames():
            self._driver.send(frame.message_id, frame.bytes, extended=True)
