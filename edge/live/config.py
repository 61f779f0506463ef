"""The live view's settings: the daemon's `[live]` section (parsed by `edge.service.config`) and the
bench's `--live` options.

    [live]
    port = 8765          # the Foxglove WebSocket server's TCP port (0: any free port, logged)
    host = "127.0.0.1"   # the address it binds: loopback unless a person on the network must watch
    rate_hz = 10.0       # poses and tracks per second of the publisher's clock
    name = ""            # the server's name in Foxglove ("" : edge uav<vehicle id>)

The server speaks the Foxglove WebSocket protocol (subprotocol `foxglove.sdk.v1`, what foxglove-sdk
0.30 serves and the Foxglove app opens as "Foxglove WebSocket", ws://HOST:PORT).
"""

from __future__ import annotations

import ipaddress
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Final

DEFAULT_PORT: Final = 8765
DEFAULT_HOST: Final = "127.0.0.1"


@dataclass(frozen=True, slots=True)
class LiveConfig:
    port: int = DEFAULT_PORT
    """TCP port of the WebSocket server; 0 takes any free one (the log says which)."""
    host: str = DEFAULT_HOST
    """The address the server binds (an IPv4 or IPv6 address; 0.0.0.0 for every interface)."""
    rate_hz: float = 10.0
    """Poses and tracks published per second (the separation filter's changes go out every tick)."""
    name: str = ""
    """The server's name in Foxglove; empty: "edge uav<vehicle id>"."""


def _port(v: int) -> str | None:
    return None if 0 <= v <= 65535 else "a TCP port, an integer in [0, 65535]"


def _host(v: str) -> str | None:
    try:
        ipaddress.ip_address(v)
    except ValueError:
        return "an IP address to bind, e.g. 127.0.0.1 (loopback), 0.0.0.0 (every interface) or ::1"
    return None


def _rate(v: float) -> str | None:
    return None if 0.1 <= v <= 100.0 else "a rate in [0.1, 100] Hz"


#: Value checks of `LiveConfig`'s fields beyond their types (field -> what is expected, or None).
LIVE_RULES: Final[Mapping[str, Callable[[Any], str | None]]] = {
    "port": _port,
    "host": _host,
    "rate_hz": _rate,
}
