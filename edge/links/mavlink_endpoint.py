"""The companion computer's end of a MAVLink 2 link: bytes in -> core inputs, core outputs -> bytes.

No sockets here: the asyncio daemon and the lockstep bench both feed it datagrams and send what it
builds, so the same encode/decode runs everywhere. pymavlink does the packing, CRC and signing.
MAVLink "unknown" sentinels (UINT16_MAX ranges and accuracies, INT16_MAX temperatures) become None.

Sample times. A sensor message says when its value was sampled on the autopilot's clock (GPS_RAW_INT's
and HIGHRES_IMU's and OBSTACLE_DISTANCE's time_usec, the time_boot_ms of DISTANCE_SENSOR, SCALED_PRESSURE,
SCALED_IMU, ATTITUDE and LOCAL_POSITION_NED); a GPS fix is tens of milliseconds old when it arrives. Once
a TIMESYNC answer has given the clock offset (`edge.links.autopilot_clock`; drivers send
`timesync_request` beside each HEARTBEAT), those inputs are stamped with their sample time on the
companion's clock, so the filters can compensate the delay. Before that, and for a stamp that cannot be
the sample time (0, a Unix-epoch time_usec, one after its arrival by more than the sync's error, or older
than `max_sample_age_s`), the input is stamped at its arrival and counted (`stamped_on_arrival`,
`implausible_stamps`). A stamp up to the round trip after its arrival is the offset's own error: it is
set to the arrival.

The firmware (ArduPilot or PX4) is taken from the config or from the autopilot's HEARTBEAT, and its table
(edge.links.firmware) maps modes and commands both ways, so the core stays firmware-free. A firmware this
daemon cannot fly, or one that disagrees with the config, is logged once and never commanded: every
command the core asks for is answered here, refused (DENIED), so the vehicle is never armed. A command or
mode the firmware does not have is refused the same way (UNSUPPORTED). Drivers hand `pending_inputs` to the
core after each tick's commands and send `outgoing_setpoint` (the core's, or PX4's launch stream).
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from edge.core.types import (
    AttitudeReading,
    AutopilotPosition,
    BaroReading,
    Command,
    CommandAck,
    CommandKind,
    CoreInput,
    GpsFix,
    ImuReading,
    LandedStateReading,
    ObstacleScan,
    RangeReading,
    Setpoint,
    StatusText,
    Vec3,
    VehicleMode,
    VehicleStatus,
)
from edge.links.autopilot_clock import AutopilotClock
from edge.links.firmware import (
    FIRMWARE_BY_AUTOPILOT,
    TABLES,
    Firmware,
    FirmwareTable,
    OffboardLaunch,
    autopilot_name,
)

log = logging.getLogger(__name__)

UINT16_MAX = 65535
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
_MIN_FRAME = 8  # pymavlink's expected_length when it waits for a new frame
# A time_usec at or above this (about 31.7 years) is a Unix time, not a time since boot.
_UNIX_EPOCH_USEC = 10**15
COMPANION_COMPID = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
MAV_CMD_FOR = {
    CommandKind.ARM: mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
    CommandKind.DISARM: mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
    CommandKind.SET_MODE: mavlink2.MAV_CMD_DO_SET_MODE,
    CommandKind.TAKEOFF: mavlink2.MAV_CMD_NAV_TAKEOFF,
    CommandKind.LAND: mavlink2.MAV_CMD_NAV_LAND,
}
# type_mask bits of SET_POSITION_TARGET_LOCAL_NED: 1 = ignore that field.
_IGNORE_POS = 0b0000_0000_0111
_IGNORE_VEL = 0b0000_0011_1000
_IGNORE_ACC = 0b0001_1100_0000
_IGNORE_YAW = 0b0100_0000_0000
_IGNORE_YAW_RATE = 0b1000_0000_0000

# Messages the core needs, with the rates it asks for (Hz).
WANTED_RATES_HZ = {
    mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT: 10.0,
    mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR: 20.0,
    mavlink2.MAVLINK_MSG_ID_SCALED_PRESSURE: 20.0,
    mavlink2.MAVLINK_MSG_ID_SCALED_IMU: 50.0,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    mavlink2.MAVLINK_MSG_ID_OBSTACLE_DISTANCE: 10.0,
}

Input = CoreInput


@dataclass(slots=True)
class EndpointCounters:
    messages: int = 0
    bad_data: int = 0
    other_system: int = 0
    duplicate_autopilot: int = 0
    truncated_frames: int = 0
    autopilot_moved: int = 0
    commands_refused_here: int = 0  # answered by the firmware table, never sent (see the module docstring)
    unknown_modes: int = 0  # HEARTBEATs whose custom_mode the firmware table does not know
    other_firmware: int = 0  # HEARTBEATs of the pinned sysid that name another firmware
    stamped_on_arrival: int = 0  # sensor inputs stamped at arrival: no clock offset yet, or no sample time
    implausible_stamps: int = 0  # sample times that cannot be (see the module docstring): arrival used


class MavlinkEndpoint:
    """One link to one autopilot (`target_sysid`, or the first autopilot heard when None)."""

    def __init__(
        self,
        *,
        sysid: int = 1,
        compid: int = COMPANION_COMPID,
        target_sysid: int | None = None,
        signing_key: bytes | None = None,
        link_id: int = 0,
        repin_after_s: float = 3.0,
        firmware: Firmware | None = None,
        max_sample_age_s: float = 1.0,
    ) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.link_id = link_id
            self.mav.signing.sign_outgoing = True
            self.mav.signing.allow_unsigned_callback = None
        self.target_sysid = target_sysid
        self.target_compid = 1
        self.counters = EndpointCounters()
        self._autopilot_source: str | None = None
        self._autopilot_heard_ns = 0
        self.repin_after_ns = int(repin_after_s * 1e9)
        self.clock = AutopilotClock()
        self.max_sample_age_ns = round(max_sample_age_s * 1e9)
        self.configured_firmware = firmware
        self.firmware: Firmware | None = None  # what the HEARTBEAT said, once it agreed with the config
        self.table: FirmwareTable | None = None
        self.unusable = ""  # why this autopilot is never commanded ("" when it can be)
        self.launch = OffboardLaunch()
        self._local: list[CommandAck] = []
        self._local_pos: Vec3 | None = None
        self._mode = VehicleMode.UNKNOWN
        self._unknown_said: set[int] = set()
        self._refusal_said: set[str] = set()

    # ------------------------------------------------------------------ receive
    def feed(self, data: bytes, t_ns: int, source: str = "", *, datagram: bool = False) -> list[Input]:
        """Parse a datagram or stream chunk; returns the inputs for the core, in arrival order.

        datagram=True for UDP and in-memory links: a frame never continues into the next datagram, so a
        frame cut short (or a stray start byte claiming a long one) must not swallow the next datagrams'
        packets. What pymavlink still holds after the datagram is re-parsed one byte on, until empty.
        """
        out = self._feed_once(data, t_ns, source)
        mav = self.mav
        while datagram and mav.buf_len() > 0:
            rest = bytes(mav.buf[mav.buf_index + 1 :])
            mav.buf, mav.buf_index, mav.expected_length = bytearray(), 0, _MIN_FRAME
            self.counters.truncated_frames += 1
            out += self._feed_once(rest, t_ns, source)
        return out

    def _feed_once(self, data: bytes, t_ns: int, source: str) -> list[Input]:
        out: list[Input] = []
        try:
            msgs = self.mav.parse_buffer(data) or []
        except mavlink2.MAVError as exc:
            self.counters.bad_data += 1
            log.warning("MAVLink from %s refused: %s", source or "link", exc)
            return out
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.counters.bad_data += 1
                continue
            self.counters.messages += 1
            x = self._decode(msg, t_ns, source)
            if x is not None:
                out.append(x)
        return out

    def _decode(self, msg: mavlink2.MAVLink_message, t_ns: int, source: str) -> Input | None:
        mtype = msg.get_type()
        src_sys = msg.get_srcSystem()
        if mtype == "HEARTBEAT":
            if msg.type in (mavlink2.MAV_TYPE_GCS, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER):
                return None
            if msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
                return None
            if self.target_sysid is None:
                self.target_sysid = src_sys
                self.target_compid = msg.get_srcComponent()
                log.info("autopilot found: sysid %d compid %d", src_sys, self.target_compid)
            if src_sys != self.target_sysid:
                self.counters.other_system += 1
                return None
            if source:
                silent = t_ns - self._autopilot_heard_ns > self.repin_after_ns
                if self._autopilot_source is not None and source != self._autopilot_source and silent:
                    # The autopilot rebooted or its link came back on another port: follow it, since
                    # the old address has been silent for longer than a link timeout.
                    log.warning(
                        "autopilot sysid %d moved from %s to %s", src_sys, self._autopilot_source, source
                    )
                    self.counters.autopilot_moved += 1
                    self._autopilot_source = None
                if self._autopilot_source is None:
                    self._autopilot_source = source
                elif source != self._autopilot_source:
                    self.counters.duplicate_autopilot += 1
                    log.error(
                        "a second autopilot with sysid %d at %s (first at %s): ignored",
                        src_sys,
                        source,
                        self._autopilot_source,
                    )
                    return None
            self._autopilot_heard_ns = t_ns
            if not self._check_firmware(int(msg.autopilot), src_sys):
                return None
            armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            mode, name = self._decode_mode(int(msg.custom_mode))
            self._mode = mode
            self.launch.note_mode(mode, armed)
            return VehicleStatus(t_ns, src_sys, int(mode), armed, int(msg.system_status), name)
        if self.target_sysid is None or src_sys != self.target_sysid:
            self.counters.other_system += 1
            return None
        if source and self._autopilot_source is not None and source != self._autopilot_source:
            self.counters.duplicate_autopilot += 1
            return None
        if mtype == "TIMESYNC":
            if msg.tc1 != 0:  # an answer; a request (tc1 0) is the autopilot syncing to us: not needed
                self.clock.on_reply(int(msg.tc1), int(msg.ts1), t_ns)
            return None
        if mtype == "GPS_RAW_INT":
            t_ns = self._sample_usec(int(msg.time_usec), t_ns)
            vel = None
            if UINT16_MAX not in (msg.vel, msg.cog):
                v = msg.vel / 100.0
                cog = math.radians(msg.cog / 100.0)
                vel = (v * math.cos(cog), v * math.sin(cog), 0.0)
            return GpsFix(
                t_ns,
                msg.lat / 1e7,
                msg.lon / 1e7,
                msg.alt / 1000.0,
                int(msg.fix_type),
                int(msg.satellites_visible),
                None if msg.eph == UINT16_MAX else msg.eph / 100.0,
                None if msg.epv == UINT16_MAX else msg.epv / 100.0,
                vel,
            )
        if mtype == "DISTANCE_SENSOR":
            if msg.orientation != mavlink2.MAV_SENSOR_ROTATION_PITCH_270:
                return None
            t_ns = self._sample_boot_ms(int(msg.time_boot_ms), t_ns)
            d = None if msg.current_distance == UINT16_MAX else msg.current_distance / 100.0
            return RangeReading(
                t_ns,
                d,
                msg.min_distance / 100.0,
                msg.max_distance / 100.0,
                "mavlink",
                int(msg.signal_quality),
            )
        if mtype == "SCALED_PRESSURE":
            return BaroReading(
                self._sample_boot_ms(int(msg.time_boot_ms), t_ns),
                msg.press_abs * 100.0,
                msg.temperature / 100.0,
            )
        if mtype == "SCALED_IMU":
            g = 9.80665 / 1000.0
            return ImuReading(
                self._sample_boot_ms(int(msg.time_boot_ms), t_ns),
                (msg.xacc * g, msg.yacc * g, msg.zacc * g),
                (msg.xgyro / 1000.0, msg.ygyro / 1000.0, msg.zgyro / 1000.0),
            )
        if mtype == "HIGHRES_IMU":
            return ImuReading(
                self._sample_usec(int(msg.time_usec), t_ns),
                (msg.xacc, msg.yacc, msg.zacc),
                (msg.xgyro, msg.ygyro, msg.zgyro),
            )
        if mtype == "ATTITUDE":
            return AttitudeReading(
                self._sample_boot_ms(int(msg.time_boot_ms), t_ns),
                (msg.roll, msg.pitch, msg.yaw),
                (msg.rollspeed, msg.pitchspeed, msg.yawspeed),
            )
        if mtype == "LOCAL_POSITION_NED":
            self._local_pos = (msg.x, msg.y, msg.z)
            t_ns = self._sample_boot_ms(int(msg.time_boot_ms), t_ns)
            return AutopilotPosition(t_ns, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
        if mtype == "EXTENDED_SYS_STATE":
            landed = int(msg.landed_state)
            if landed == mavlink2.MAV_LANDED_STATE_IN_AIR and self.launch.taking_off:
                landed = mavlink2.MAV_LANDED_STATE_TAKEOFF
            return LandedStateReading(t_ns, landed)
        if mtype == "COMMAND_ACK":
            if (
                msg.command == mavlink2.MAV_CMD_DO_SET_MODE
                and msg.result != MAV_RESULT_ACCEPTED
                and self.launch.active
                and self._mode != VehicleMode.GUIDED
            ):
                log.warning(
                    "PX4 refused OFFBOARD (MAV_RESULT %d) although setpoints were streaming: it also needs a "
                    "position estimate; the vehicle stays in %s",
                    msg.result,
                    self._mode.name,
                )
            return CommandAck(t_ns, int(msg.command), int(msg.result))
        if mtype == "STATUSTEXT":
            return StatusText(t_ns, int(msg.severity), str(msg.text))
        if mtype == "OBSTACLE_DISTANCE":
            return _decode_obstacles(msg, self._sample_usec(int(msg.time_usec), t_ns))
        return None

    # ------------------------------------------------------------------ sample times
    def _sample_usec(self, time_usec: int, arrival_ns: int) -> int:
        """A time_usec (since the autopilot's boot) on this clock; the arrival when it cannot be."""
        if time_usec <= 0 or time_usec >= _UNIX_EPOCH_USEC:
            # 0: not filled; that large: a Unix time (common.xml allows either), not on the boot clock.
            self.counters.stamped_on_arrival += 1
            return arrival_ns
        return self._sample_ns(time_usec * 1000, arrival_ns)

    def _sample_boot_ms(self, time_boot_ms: int, arrival_ns: int) -> int:
        return self._sample_ns(self.clock.boot_ms_to_ns(time_boot_ms), arrival_ns)

    def _sample_ns(self, remote_ns: int, arrival_ns: int) -> int:
        local = self.clock.to_local_ns(remote_ns)
        if local is None:
            self.counters.stamped_on_arrival += 1
            return arrival_ns
        if local > arrival_ns:
            # Sampled after it arrived: within the sync's round trip that is the offset's own error (and
            # time_boot_ms truncates), beyond it the stamp is wrong.
            if local - arrival_ns > (self.clock.rtt_ns or 0) + 1_000_000:
                self.counters.implausible_stamps += 1
            return arrival_ns
        if arrival_ns - local > self.max_sample_age_ns:
            self.counters.implausible_stamps += 1
            return arrival_ns
        return local

    # ------------------------------------------------------------------ firmware
    def _check_firmware(self, mav_autopilot: int, sysid: int) -> bool:
        """Detect the firmware from the first HEARTBEAT; False to drop a HEARTBEAT naming another one."""
        heard = FIRMWARE_BY_AUTOPILOT.get(mav_autopilot)
        if self.firmware is not None:
            if heard == self.firmware:
                return True
            self.counters.other_firmware += 1
            if self.counters.other_firmware == 1:
                log.error(
                    "autopilot sysid %d: a HEARTBEAT says %s after %s: ignored",
                    sysid,
                    autopilot_name(mav_autopilot),
                    self.firmware.value,
                )
            return False
        if self.unusable:
            return True
        want = self.configured_firmware
        if heard is None:
            self.unusable = (
                f"its HEARTBEAT says {autopilot_name(mav_autopilot)}, a firmware this daemon cannot fly "
                f"({', '.join(f.value for f in Firmware)})"
            )
        elif want is not None and heard != want:
            self.unusable = (
                f"link.firmware is {want.value!r} but its HEARTBEAT says {autopilot_name(mav_autopilot)} "
                f"({heard.value}); fix link.firmware or set it to 'auto'"
            )
        if self.unusable:
            log.error("autopilot sysid %d: %s: it will not be commanded (never armed)", sysid, self.unusable)
            return True
        if heard is None:
            return True
        self.firmware = heard
        self.table = TABLES[heard]
        how = "as configured" if want is not None else "from its HEARTBEAT"
        log.info("autopilot sysid %d: firmware %s (%s)", sysid, heard.value, how)
        return True

    def _decode_mode(self, custom_mode: int) -> tuple[VehicleMode, str]:
        table = self.table
        if table is None:
            return VehicleMode.UNKNOWN, f"custom_mode {custom_mode}"
        mode, name = table.decode(custom_mode)
        if mode == VehicleMode.UNKNOWN:
            self.counters.unknown_modes += 1
            if custom_mode not in self._unknown_said:
                self._unknown_said.add(custom_mode)
                log.warning(
                    "%s reports %s (custom_mode %d), a mode this daemon does not fly: treated as UNKNOWN "
                    "(a mission fails and stops its setpoints; the autopilot keeps the vehicle safe)",
                    table.firmware.value,
                    name,
                    custom_mode,
                )
        return mode, name

    def _refuse_here(self, cmd: Command, mav_cmd: int, result: int, why: str) -> bytes:
        self.counters.commands_refused_here += 1
        self._local.append(CommandAck(cmd.t_ns, mav_cmd, result))
        if why not in self._refusal_said:
            self._refusal_said.add(why)
            log.error("%s refused without sending it: %s", cmd.kind.value, why)
        return b""

    def pending_inputs(self, t_ns: int) -> list[CommandAck]:
        """ACKs this endpoint gave itself (refusals, PX4's OFFBOARD takeoff), stamped now, for the core."""
        out = [CommandAck(t_ns, a.mav_cmd, a.result) for a in self._local]
        self._local.clear()
        return out

    def outgoing_setpoint(self, t_ns: int, core_setpoint: Setpoint | None) -> Setpoint | None:
        """What to send this tick: the core's setpoint, or (PX4, launching) the launch stream's."""
        if core_setpoint is not None:
            if self.launch.active:
                self.launch.release("the core flies its own setpoints")
            return core_setpoint
        return self.launch.setpoint(t_ns, self._local_pos)

    # ------------------------------------------------------------------ send
    def _pack(self, msg: mavlink2.MAVLink_message) -> bytes:
        return bytes(msg.pack(self.mav))

    def timesync_request(self, t_ns: int) -> bytes:
        """A TIMESYNC request stamped now (the driver sends one beside each HEARTBEAT): its answer gives
        the clock offset that puts the autopilot's sample times on this clock."""
        return self._pack(self.mav.timesync_encode(0, self.clock.request(t_ns)))

    def heartbeat(self) -> bytes:
        return self._pack(
            self.mav.heartbeat_encode(
                mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink2.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink2.MAV_STATE_ACTIVE,
            )
        )

    def command(self, cmd: Command, confirmation: int) -> bytes:
        """The bytes for a core command (confirmation counts retransmissions, as the spec asks).

        Empty when the firmware table answers it here instead (`pending_inputs`): a refusal, or PX4's
        takeoff through OFFBOARD. For PX4's OFFBOARD a launch setpoint goes in the same datagram, ahead.
        """
        p = [0.0] * 7
        mav_cmd = MAV_CMD_FOR[cmd.kind]
        table = self.table
        if self.unusable or table is None:
            why = self.unusable or "no autopilot HEARTBEAT has said which firmware it runs"
            return self._refuse_here(cmd, mav_cmd, MAV_RESULT_DENIED, why)
        prefix = b""
        if cmd.kind == CommandKind.ARM:
            p[0] = 1.0
        elif cmd.kind == CommandKind.SET_MODE:
            try:
                mode = VehicleMode(int(cmd.value))
            except ValueError:
                mode = VehicleMode.UNKNOWN
            params = table.set_mode.get(mode)
            if params is None:
                why = f"{table.firmware.value} has no mode for {mode.name} (asked for {cmd.value:g})"
                return self._refuse_here(cmd, mav_cmd, MAV_RESULT_UNSUPPORTED, why)
            p[0], p[1], p[2] = params
            if mode == VehicleMode.GUIDED and table.offboard_stream:
                self.launch.want_guided(cmd.t_ns)
                sp = self.launch.setpoint(cmd.t_ns, self._local_pos)
                if sp is not None:
                    prefix = self.setpoint(sp, cmd.t_ns // 1_000_000)
            elif mode != VehicleMode.GUIDED:
                self.launch.release(f"the core asked for {mode.name}")
        elif cmd.kind == CommandKind.TAKEOFF:
            if not table.takeoff_by_command:
                return self._takeoff_through_offboard(cmd, mav_cmd)
            p[6] = cmd.value
        elif cmd.kind == CommandKind.LAND:
            self.launch.release("the core asked to land")
        return prefix + self._pack(
            self.mav.command_long_encode(
                self.target_sysid or 0, self.target_compid, mav_cmd, min(confirmation, 255), *p
            )
        )

    def _takeoff_through_offboard(self, cmd: Command, mav_cmd: int) -> bytes:
        launch, pos = self.launch, self._local_pos
        if launch.climbing:
            self._local.append(CommandAck(cmd.t_ns, mav_cmd, MAV_RESULT_ACCEPTED))
            return b""
        if not launch.active or self._mode != VehicleMode.GUIDED or pos is None:
            state = "no LOCAL_POSITION_NED yet" if pos is None else f"the vehicle is in {self._mode.name}"
            return self._refuse_here(
                cmd, mav_cmd, MAV_RESULT_TEMPORARILY_REJECTED, f"PX4 takes off in OFFBOARD only ({state})"
            )
        launch.climb(cmd.t_ns, pos, cmd.value)
        self._local.append(CommandAck(cmd.t_ns, mav_cmd, MAV_RESULT_ACCEPTED))
        return b""

    def setpoint(self, sp: Setpoint, time_boot_ms: int) -> bytes:
        mask = _IGNORE_ACC | _IGNORE_YAW_RATE
        pos = sp.pos_ned_m or (0.0, 0.0, 0.0)
        vel = sp.vel_ned_mps or (0.0, 0.0, 0.0)
        if sp.pos_ned_m is None:
            mask |= _IGNORE_POS
        if sp.vel_ned_mps is None:
            mask |= _IGNORE_VEL
        if sp.yaw_rad is None:
            mask |= _IGNORE_YAW
        return self._pack(
            self.mav.set_position_target_local_ned_encode(
                time_boot_ms & 0xFFFFFFFF,
                self.target_sysid or 0,
                self.target_compid,
                mavlink2.MAV_FRAME_LOCAL_NED,
                mask,
                *pos,
                *vel,
                0.0,
                0.0,
                0.0,
                sp.yaw_rad or 0.0,
                0.0,
            )
        )

    def request_rates(self) -> list[bytes]:
        """SET_MESSAGE_INTERVAL for every message the core needs (sent at connect, and after a reconnect)."""
        return [
            self._pack(
                self.mav.command_long_encode(
                    self.target_sysid or 0,
                    self.target_compid,
                    mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                    0,
                    float(msg_id),
                    1e6 / hz,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                )
            )
            for msg_id, hz in WANTED_RATES_HZ.items()
        ]


def _decode_obstacles(msg: mavlink2.MAVLink_message, t_ns: int) -> ObstacleScan | None:
    inc = msg.increment_f if msg.increment_f > 0.0 else float(msg.increment)
    if inc <= 0.0:
        return None
    angles: list[float] = []
    dists: list[float | None] = []
    max_m = msg.max_distance / 100.0
    for i, d in enumerate(msg.distances):
        if d == UINT16_MAX:
            continue  # "no sensor in this direction"
        angles.append(math.radians(msg.angle_offset + i * inc))
        # max_distance + 1 means "nothing in reach" per the spec; below min is invalid.
        if d > msg.max_distance:
            dists.append(max_m)
        elif d < msg.min_distance:
            dists.append(None)
        else:
            dists.append(d / 100.0)
    return ObstacleScan(t_ns, tuple(angles), tuple(dists), max_m)
