"""The CAN path: DroneCAN rangefinder (and GNSS, if one is on the bus) read into the core's input types.

python-can opens the bus (socketcan and slcan on real boards; virtual and udp_multicast on the bench and
in tests), `PythonCanDriver` carries dronecan over it, and a passive (anonymous) dronecan node listens for
`uavcan.equipment.range_sensor.Measurement` and `uavcan.equipment.gnss.Fix2`. Readings are stamped with
the injected clock at reception, like MAVLink inputs.
"""

from __future__ import annotations

import logging
import math
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can
import dronecan
from dronecan.node import Node

from edge.core.types import GpsFix, RangeReading
from edge.links.dronecan_driver import PythonCanDriver

log = logging.getLogger(__name__)

Measurement = dronecan.uavcan.equipment.range_sensor.Measurement
Fix2 = dronecan.uavcan.equipment.gnss.Fix2
READING_VALID = Measurement().READING_TYPE_VALID_RANGE
# Fix2.status: 0 no fix, 1 time only, 2 2D, 3 3D. GPS_FIX_TYPE is one more for the same meaning.
_FIX2_TO_GPS_FIX_TYPE = {0: 1, 1: 1, 2: 2, 3: 3}

INTERFACES = ("socketcan", "slcan", "virtual", "udp_multicast")


class CanLinkError(ValueError):
    """A CAN configuration that cannot work (unknown interface, bus that does not open)."""


@dataclass(frozen=True, slots=True)
class RangefinderLimits:
    """DroneCAN's Measurement carries no range limits: they come from the sensor's configuration."""

    min_m: float = 0.20
    max_m: float = 7.65


def open_bus(interface: str, channel: str, bitrate: int | None = None) -> can.BusABC:
    """Open a python-can bus, with errors that say what was asked for."""
    if interface not in INTERFACES:
        import difflib

        hint = difflib.get_close_matches(interface, INTERFACES, n=1)
        more = f" (did you mean {hint[0]!r}?)" if hint else ""
        raise CanLinkError(
            f"CAN interface {interface!r} is not supported{more}; expected one of {INTERFACES}"
        )
    kwargs: dict[str, Any] = {"interface": interface, "channel": channel}
    if bitrate is not None and interface in ("socketcan", "slcan"):
        kwargs["bitrate"] = bitrate
    try:
        bus = can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError) as exc:
        raise CanLinkError(f"CAN bus {interface}:{channel} did not open: {exc}") from exc
    if interface == "udp_multicast":
        _only_own_group(bus)
    return bus


# Linux's IP_MULTICAST_ALL (linux/in.h); Python's socket module does not name it.
_IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)


def _only_own_group(bus: can.BusABC) -> None:
    """python-can binds udp_multicast to ("", port): Linux then delivers every group joined on that port
    to it, so two benches on one machine would hear each other's CAN. Keep to the bus's own group."""
    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if sock is not None and sys.platform.startswith("linux") and sock.family == socket.AF_INET:
        sock.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)


class DroneCanLink:
    """Listens on a bus; `poll` returns the RangeReadings and GpsFixes that arrived."""

    def __init__(
        self,
        bus: can.BusABC,
        *,
        limits: RangefinderLimits | None = None,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.limits = limits or RangefinderLimits()
        self._clock_ns = clock_ns
        self._node = Node(PythonCanDriver(bus))
        self._node.add_handler(Measurement, self._on_range)
        self._node.add_handler(Fix2, self._on_fix)
        self._out: list[RangeReading | GpsFix] = []
        self.errors = 0

    def poll(self, timeout_s: float = 0.0) -> list[RangeReading | GpsFix]:
        """Process what the bus has (waiting up to timeout_s); never raises on bad frames."""
        try:
            self._node.spin(timeout_s)
        except Exception as exc:  # dronecan raises plain exceptions for malformed transfers
            self.errors += 1
            log.warning("DroneCAN receive error: %s", exc)
        out, self._out = self._out, []
        return out

    def close(self) -> None:
        self._node.close()

    def _on_range(self, event: Any) -> None:
        m = event.message
        t = self._clock_ns()
        raw = float(m.range)
        valid = m.reading_type == READING_VALID and math.isfinite(raw) and raw >= 0.0
        distance = raw if valid else None
        self._out.append(
            RangeReading(
                t, distance, self.limits.min_m, self.limits.max_m, "dronecan", 100 if distance else 0
            )
        )

    def _on_fix(self, event: Any) -> None:
        m = event.message
        t = self._clock_ns()
        cov = list(m.covariance)
        # Fix2 covariance is the 6x6 (position, velocity) upper triangle or its diagonal; take the first ones.
        eph = math.sqrt(max(cov[0], 0.0)) if cov else None
        epv = math.sqrt(max(cov[2], 0.0)) if len(cov) > 2 else None
        self._out.append(
            GpsFix(
                t,
                m.latitude_deg_1e8 / 1e8,
                m.longitude_deg_1e8 / 1e8,
                m.height_msl_mm / 1000.0,
                _FIX2_TO_GPS_FIX_TYPE.get(int(m.status), 0),
                int(m.sats_used),
                eph,
                epv,
                (float(m.ned_velocity[0]), float(m.ned_velocity[1]), float(m.ned_velocity[2])),
            )
        )
