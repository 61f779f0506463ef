"""A scripted autopilot on a real UDP socket for the daemon's tests: heartbeats, ACKs, and what it heard."""

from __future__ import annotations

import asyncio
import contextlib
import os
import time
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from edge.links.signing import signing_timestamp

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_DENIED = 2


@dataclass
class Heard:
    t: float  # time.monotonic() at reception
    msg: Any
    addr: tuple[str, int]


@dataclass
class FakeAutopilot(asyncio.DatagramProtocol):
    """Talks to a daemon's udpin port as an ArduCopter would, from its own port."""

    daemon_port: int
    sysid: int = 1
    hb_hz: float = 10.0
    key: bytes | None = None
    mode: int = 0
    armed: bool = False
    beating: bool = True
    answering: bool = True
    refuse_modes: set[int] = field(default_factory=set)
    heard: list[Heard] = field(default_factory=list)
    bad_data: int = 0
    # Its own boot clock (ns): the monotonic clock less this, so it differs from the daemon's.
    boot_ns: int = field(default_factory=time.monotonic_ns)

    def __post_init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=1)
        self.mav.robust_parsing = True
        if self.key is not None:
            self.mav.signing.secret_key = self.key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = signing_timestamp(time.time())
        self.sock: asyncio.DatagramTransport | None = None

    @property
    def port(self) -> int:
        assert self.sock is not None
        return int(self.sock.get_extra_info("sockname")[1])

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self.sock, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=("127.0.0.1", 0))

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()

    # ------------------------------------------------------------------ sending
    def send(self, msg: Any) -> None:
        self.send_raw(bytes(msg.pack(self.mav)))

    def send_raw(self, data: bytes) -> None:
        if self.sock is not None:
            self.sock.sendto(data, ("127.0.0.1", self.daemon_port))

    def heartbeat(self) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
        )
        self.send(
            self.mav.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR,
                mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                base,
                self.mode,
                mavlink.MAV_STATE_ACTIVE,
            )
        )

    async def beat(self, seconds: float) -> None:
        """Send heartbeats (while `beating`) for `seconds`."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if self.beating:
                self.heartbeat()
            await asyncio.sleep(1.0 / self.hb_hz)

    # ------------------------------------------------------------------ receiving
    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            msgs = self.mav.parse_buffer(data) or []
        except mavlink.MAVError:
            self.bad_data += 1
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.bad_data += 1
                continue
            self.heard.append(Heard(time.monotonic(), msg, addr))
            if msg.get_type() == "COMMAND_LONG" and self.answering:
                self._command(msg)
            if msg.get_type() == "TIMESYNC" and msg.tc1 == 0 and self.answering:
                # As ArduPilot and PX4 answer a request: tc1 = its own time, ts1 echoed.
                self.send(self.mav.timesync_encode(self.boot_time_ns(), msg.ts1))

    def _command(self, msg: Any) -> None:
        result = MAV_RESULT_ACCEPTED
        if msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            mode = round(msg.param2)
            if mode in self.refuse_modes:
                result = MAV_RESULT_DENIED
            else:
                self.mode = mode
        elif msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 == 1.0
        self.send(
            self.mav.command_ack_encode(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )
        if msg.command == mavlink.MAV_CMD_DO_SET_MODE and result == MAV_RESULT_ACCEPTED:
            self.heartbeat()  # ArduPilot shows a new mode in the next heartbeat; at once here

    def boot_time_ns(self) -> int:
        """Now on its own clock (ns since it booted)."""
        return time.monotonic_ns() - self.boot_ns

    def of_type(self, mtype: str) -> list[Heard]:
        return [h for h in self.heard if h.msg.get_type() == mtype]

    def rate_requests(self) -> list[Heard]:
        return [
            h for h in self.of_type("COMMAND_LONG") if h.msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
        ]

    def mode_commands(self) -> list[int]:
        return [
            round(h.msg.param2)
            for h in self.of_type("COMMAND_LONG")
            if h.msg.command == mavlink.MAV_CMD_DO_SET_MODE
        ]


async def until(cond: Any, timeout_s: float = 5.0, what: str = "condition") -> None:
    """Wait for `cond()` to hold, polling; AssertionError after `timeout_s`."""
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.01)


@contextlib.asynccontextmanager
async def started(ap: FakeAutopilot) -> Any:
    await ap.start()
    try:
        yield ap
    finally:
        ap.close()
