"""Test harness for MavlinkServer: a recording AutopilotApi double and pymavlink clients on server channels.

`RecordingAutopilot` is only for protocol mechanics (what the server decodes and how it answers); the
conformance tests in test_server_vehicle.py run the real autopilot.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hil.mavlink.geodesy import LocalOrigin
from hil.mavlink.params import ParameterStore
from hil.mavlink.server import MavlinkServer
from hil.sim.autopilot_api import (
    ACCEPTED,
    AutopilotStatus,
    Battery,
    FlightMode,
    GuidedTarget,
    Home,
    LandedState,
    MavResult,
    MissionCommand,
    MissionItem,
    NavEstimate,
    Outcome,
    Source,
)

ORIGIN = LocalOrigin(44.725801, -93.075866, 285.2111)
DT_S = 0.004
# A ground station and a companion computer as they identify themselves (MAV_COMPONENT in common.xml).
GCS = (255, mavlink.MAV_COMP_ID_MISSIONPLANNER)
COMPANION = (1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)


@dataclass
class RecordingAutopilot:
    """AutopilotApi double: records every call, answers ACCEPTED unless `outcomes[method]` says otherwise."""

    sysid: int = 1
    mode: FlightMode = FlightMode.STABILIZE
    armed: bool = False
    landed_state: LandedState = LandedState.ON_GROUND
    nav: NavEstimate = field(
        default_factory=lambda: NavEstimate((0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3)
    )
    home: Home | None = None
    crashed: bool = False
    health: dict[str, bool] = field(default_factory=lambda: {"gps": True, "nav": True})
    t_s: float = 0.0
    mission_items: list[MissionItem] = field(default_factory=list)
    mission_seq: int = 0
    outcomes: dict[str, Outcome] = field(default_factory=dict)
    calls: list[tuple[str, tuple[Any, ...]]] = field(default_factory=list)
    texts: list[tuple[int, str]] = field(default_factory=list)
    reached: list[int] = field(default_factory=list)

    def _answer(self, name: str, *args: Any) -> Outcome:
        self.calls.append((name, args))
        return self.outcomes.get(name, ACCEPTED)

    def called(self, name: str) -> list[tuple[Any, ...]]:
        return [args for n, args in self.calls if n == name]

    def status(self) -> AutopilotStatus:
        return AutopilotStatus(
            t_s=self.t_s,
            mode=self.mode,
            armed=self.armed,
            landed_state=self.landed_state,
            nav=self.nav,
            home=self.home,
            battery=Battery(16.2, 12.5, 87, 640.0),
            mission_current_seq=self.mission_seq,
            crashed=self.crashed,
            health=dict(self.health),
        )

    def arm(self, src: Source, t_s: float, force: bool = False) -> Outcome:
        out = self._answer("arm", src, t_s, force)
        if out.accepted:
            self.armed = True
        return out

    def disarm(self, src: Source, t_s: float, force: bool = False) -> Outcome:
        out = self._answer("disarm", src, t_s, force)
        if out.accepted:
            self.armed = False
        return out

    def set_mode(self, src: Source, t_s: float, mode: int) -> Outcome:
        out = self._answer("set_mode", src, t_s, mode)
        if out.accepted:
            self.mode = FlightMode(mode)
        return out

    def takeoff(self, src: Source, t_s: float, alt_m: float) -> Outcome:
        return self._answer("takeoff", src, t_s, alt_m)

    def land(self, src: Source, t_s: float) -> Outcome:
        return self._answer("land", src, t_s)

    def return_to_launch(self, src: Source, t_s: float) -> Outcome:
        return self._answer("return_to_launch", src, t_s)

    def set_guided_target(self, src: Source, t_s: float, target: GuidedTarget) -> Outcome:
        return self._answer("set_guided_target", src, t_s, target)

    def heartbeat_from(self, src: Source, t_s: float, mav_type: int) -> None:
        self.calls.append(("heartbeat_from", (src, t_s, mav_type)))

    def set_mission(self, items: list[MissionItem]) -> Outcome:
        out = self._answer("set_mission", list(items))
        if out.accepted:
            self.mission_items = list(items)
            self.mission_seq = 0
        return out

    def mission(self) -> list[MissionItem]:
        return list(self.mission_items)

    def set_mission_current(self, seq: int) -> Outcome:
        out = self._answer("set_mission_current", seq)
        if out.accepted:
            self.mission_seq = seq
        return out

    def drain_statustext(self) -> list[tuple[int, str]]:
        out, self.texts = self.texts, []
        return out

    def drain_mission_reached(self) -> list[int]:
        out, self.reached = self.reached, []
        return out


_TYPEMASK_GROUPS = {"pos": ("x", "y", "z"), "vel": ("vx", "vy", "vz"), "acc": ("ax", "ay", "az")}


def type_mask(*ignored: str, force: bool = False) -> int:
    """A SET_POSITION_TARGET_* type_mask ignoring the named fields ("x" .. "az", "yaw", "yaw_rate", or the
    groups "pos", "vel", "acc"), from pymavlink's POSITION_TARGET_TYPEMASK bits (common.xml); `force`
    sets FORCE_SET (the acceleration fields are a force)."""
    mask = mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET if force else 0
    for name in ignored:
        for f in _TYPEMASK_GROUPS.get(name, (name,)):
            mask |= getattr(mavlink, f"POSITION_TARGET_TYPEMASK_{f.upper()}_IGNORE")
    return mask


def small_params(**values: float) -> ParameterStore:
    """A parameter store without SRn_ parameters (so the built-in stream defaults apply)."""
    base = {"SYSID_THISMAV": 1.0, "GUID_TIMEOUT": 3.0}
    base.update(values)
    return ParameterStore(base)


class Client:
    """A pymavlink peer on one server channel: what it sends goes to `receive`, what comes back is parsed."""

    def __init__(
        self,
        bench: Bench,
        ids: tuple[int, int] = GCS,
        *,
        datagrams: bool = True,
        signing_key: bytes | None = None,
        signing_timestamp: int = 0,
    ) -> None:
        self.bench = bench
        self.mav = mavlink.MAVLink(None, ids[0], ids[1])
        self.rx = mavlink.MAVLink(None, ids[0], ids[1])
        self.rx.robust_parsing = True
        if signing_key is not None:
            for m in (self.mav, self.rx):
                m.signing.secret_key = signing_key
                m.signing.link_id = 7
                m.signing.timestamp = signing_timestamp
                m.signing.allow_unsigned_callback = lambda _mav, _msgid: True
            self.mav.signing.sign_outgoing = True
        self.inbox: list[bytes] = []
        self.channel = bench.server.add_channel(self.inbox.append, datagrams=datagrams)
        self.received: list[Any] = []

    @property
    def src(self) -> Source:
        return Source(self.mav.srcSystem, self.mav.srcComponent)

    def encode(self, msg: Any) -> bytes:
        data: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return data

    def send(self, msg: Any) -> None:
        self.send_bytes(self.encode(msg))

    def send_bytes(self, data: bytes) -> None:
        self.bench.server.receive(self.channel, data, self.bench.t_s)

    def poll(self) -> list[Any]:
        """Parse whatever arrived since the last poll; also kept in `received`."""
        new: list[Any] = []
        for datagram in self.inbox:
            for msg in self.rx.parse_buffer(datagram) or []:
                if msg.get_type() != "BAD_DATA":
                    new.append(msg)
        self.inbox.clear()
        self.received.extend(new)
        return new

    def of_type(self, name: str) -> list[Any]:
        self.poll()
        return [m for m in self.received if m.get_type() == name]

    def last(self, name: str) -> Any:
        msgs = self.of_type(name)
        assert msgs, f"no {name} received (got {sorted({m.get_type() for m in self.received})})"
        return msgs[-1]

    def clear(self) -> None:
        self.poll()
        self.received.clear()

    def command_long(
        self, command: int, *params: float, target: tuple[int, int] = (1, 1), confirmation: int = 0
    ) -> Any:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(target[0], target[1], command, confirmation, *p))
        return self.ack_for(command)

    def command_int(
        self,
        command: int,
        frame: int,
        p: Iterable[float],
        x: int,
        y: int,
        z: float,
        target: tuple[int, int] = (1, 1),
    ) -> Any:
        p1, p2, p3, p4 = list(p) + [0.0] * (4 - len(list(p)))
        self.send(
            mavlink.MAVLink_command_int_message(
                target[0], target[1], frame, command, 0, 0, p1, p2, p3, p4, x, y, z
            )
        )
        return self.ack_for(command)

    def ack_for(self, command: int) -> Any:
        acks = [m for m in self.of_type("COMMAND_ACK") if m.command == command]
        return acks[-1] if acks else None

    def texts(self) -> list[str]:
        """STATUSTEXTs received, chunked ones joined again (common.xml STATUSTEXT.id / chunk_seq)."""
        out: list[str] = []
        open_id = 0
        for m in self.of_type("STATUSTEXT"):
            if m.id != 0 and m.id == open_id and m.chunk_seq > 0:
                out[-1] += m.text
            else:
                out.append(m.text)
            open_id = m.id
        return out


class Bench:
    """A server on a RecordingAutopilot, ticked on a sim clock of DT_S steps."""

    def __init__(self, autopilot: RecordingAutopilot | None = None, **server_kwargs: Any) -> None:
        self.ap = autopilot or RecordingAutopilot()
        self.params = server_kwargs.pop("params", None) or small_params()
        server_kwargs.setdefault("origin", ORIGIN)
        self.server = MavlinkServer(self.ap, self.params, sysid=self.ap.sysid, **server_kwargs)
        self.t_s = 0.0
        self.steps = 0

    def client(self, ids: tuple[int, int] = GCS, **kwargs: Any) -> Client:
        return Client(self, ids, **kwargs)

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / DT_S)):
            self.steps += 1
            self.t_s = self.steps * DT_S
            self.ap.t_s = self.t_s
            self.server.tick(self.t_s)


def waypoint(
    seq: int, lat: float, lon: float, alt: float, command: int = MissionCommand.NAV_WAYPOINT
) -> MissionItem:
    return MissionItem(
        seq=seq,
        frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        command=command,
        current=0,
        autocontinue=1,
        param1=0.0,
        param2=0.0,
        param3=0.0,
        param4=float("nan"),
        x=round(lat * 1e7),
        y=round(lon * 1e7),
        z=alt,
    )


def item_message(it: MissionItem, target: tuple[int, int] = (1, 1)) -> Any:
    return mavlink.MAVLink_mission_item_int_message(
        target[0],
        target[1],
        it.seq,
        it.frame,
        it.command,
        it.current,
        it.autocontinue,
        it.param1,
        it.param2,
        it.param3,
        it.param4,
        it.x,
        it.y,
        it.z,
        it.mission_type,
    )


def with_seq(it: MissionItem, seq: int) -> MissionItem:
    return replace(it, seq=seq)


__all__ = [
    "COMPANION",
    "DT_S",
    "GCS",
    "ORIGIN",
    "Bench",
    "Client",
    "MavResult",
    "RecordingAutopilot",
    "item_message",
    "small_params",
    "type_mask",
    "waypoint",
    "with_seq",
]
