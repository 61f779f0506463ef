"""asyncio MAVLink transports named by URL, as MAVSDK names its connections, in a registry keyed by scheme.

    udpin://HOST:PORT             bind and listen; replies go to the last peer (or the pinned one)
    udpout://HOST:PORT            send to HOST:PORT; take replies from it
    tcpout://HOST:PORT            connect; reconnect with back-off after the peer goes away
    serial:///dev/ttyS1:921600    pyserial, non-blocking, read through loop.add_reader on its fd

Every transport has `await open()`, `await recv(timeout_s) -> (bytes, source)` (TimeoutError when
nothing came), `send(bytes)` (never blocks: a datagram that cannot go now is dropped and counted, as on
a radio link) and `close()`. Stream transports (tcpout, serial) keep themselves connected in
`await maintain()`, which the owner runs in its task group; for the datagram ones it just waits for
`close()`. `source` names where bytes came from ("udp:127.0.0.1:14580"): the MAVLink endpoint uses it
to tell a second autopilot with the same sysid from the first.
"""

from __future__ import annotations

import asyncio
import contextlib
import difflib
import logging
import os
import socket
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Final
from urllib.parse import urlsplit

log = logging.getLogger(__name__)

# Received chunks held for the reader; beyond this the oldest are dropped (the reader is far behind).
RX_QUEUE_LEN: Final = 4096
# Bytes a stream transport holds for a peer that does not read; beyond this new sends are dropped.
TX_BUFFER_MAX: Final = 256 * 1024
CONNECT_TIMEOUT_S: Final = 5.0
_READ_SIZE: Final = 65536


class TransportError(Exception):
    """A link URL is wrong, or a transport cannot be opened; the message names the URL."""


@dataclass(frozen=True, slots=True)
class LinkUrl:
    """A parsed link URL: `host`/`port` for the network schemes, `device`/`baud` for serial."""

    text: str
    scheme: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0


@dataclass(slots=True)
class TransportCounters:
    rx_chunks: int = 0
    rx_bytes: int = 0
    rx_dropped: int = 0
    tx_chunks: int = 0
    tx_dropped: int = 0
    tx_errors: int = 0
    connects: int = 0
    disconnects: int = 0


def _host_port(url: str, scheme: str, example: str, *, allow_port_0: bool) -> LinkUrl:
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as exc:
        raise TransportError(f"link URL {url!r}: {exc}; expected {example}") from None
    host = parts.hostname or ""
    if not host:
        raise TransportError(f"link URL {url!r}: no host; expected {example}")
    if port is None or (port == 0 and not allow_port_0):
        raise TransportError(f"link URL {url!r}: no port; expected {example}")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise TransportError(
            f"link URL {url!r}: unexpected {parts.path or parts.query!r}; expected {example}"
        )
    return LinkUrl(url, scheme, host=host, port=port)


def _parse_serial(url: str) -> LinkUrl:
    example = "serial:///dev/ttyS1:921600"
    rest = url[len("serial://") :]
    device, sep, baud_text = rest.rpartition(":")
    if not sep or not device.startswith("/"):
        raise TransportError(f"link URL {url!r}: expected {example} (device path, then :BAUD)")
    try:
        baud = int(baud_text)
    except ValueError:
        raise TransportError(f"link URL {url!r}: baud rate {baud_text!r} is not an integer") from None
    if baud <= 0:
        raise TransportError(f"link URL {url!r}: baud rate {baud} must be > 0")
    return LinkUrl(url, "serial", device=device, baud=baud)


def parse_url(url: str) -> LinkUrl:
    """Check a link URL and split it; TransportError names the URL and what was expected."""
    if not isinstance(url, str):
        raise TransportError(f"link URL {url!r}: expected a string like udpin://0.0.0.0:14540")
    scheme, sep, _ = url.partition("://")
    if not sep:
        raise TransportError(
            f"link URL {url!r}: no scheme; expected SCHEME://..., SCHEME one of {', '.join(TRANSPORTS)}"
        )
    if scheme not in TRANSPORTS:
        close = difflib.get_close_matches(scheme, list(TRANSPORTS), n=3, cutoff=0.5)
        hint = f" (did you mean {' or '.join(map(repr, close))}?)" if close else ""
        raise TransportError(
            f"link URL {url!r}: unknown scheme {scheme!r}{hint}; known: {', '.join(TRANSPORTS)}"
        )
    if scheme == "serial":
        return _parse_serial(url)
    return _host_port(url, scheme, f"{scheme}://HOST:PORT", allow_port_0=scheme == "udpin")


# ----------------------------------------------------------------------------- the interface
class Transport(ABC):
    """One MAVLink link. Not thread-safe: use it from the event loop that opened it."""

    # True when every received chunk is one whole datagram: a MAVLink frame never continues into the next.
    datagrams: bool = False

    def __init__(self, url: LinkUrl, *, reconnect_min_s: float = 0.25, reconnect_max_s: float = 5.0) -> None:
        self.url = url
        self.counters = TransportCounters()
        self.reconnect_min_s = reconnect_min_s
        self.reconnect_max_s = reconnect_max_s
        self._rx: asyncio.Queue[tuple[bytes, str]] = asyncio.Queue(RX_QUEUE_LEN)
        self._closed = asyncio.Event()

    @property
    def closed(self) -> bool:
        return self._closed.is_set()

    @property
    @abstractmethod
    def connected(self) -> bool:
        """True while bytes can be sent (bound, or connected to the peer)."""

    @abstractmethod
    async def open(self) -> None:
        """Bind or connect (idempotent). Errors a retry cannot mend (a port in use) raise TransportError."""

    async def maintain(self) -> None:
        """Keep the link up until `close()`; run it in the owner's task group."""
        while not self.closed:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._closed.wait(), 1.0)

    async def recv(self, timeout_s: float) -> tuple[bytes, str]:
        """The next chunk received and where it came from; TimeoutError after `timeout_s`."""
        if self.closed:
            raise TransportError(f"{self.url.text}: transport is closed")
        if not self._rx.empty():
            return self._rx.get_nowait()
        async with asyncio.timeout(max(0.0, timeout_s)):
            return await self._rx.get()

    @abstractmethod
    def send(self, data: bytes) -> bool:
        """Send now, or drop (counted) when not possible; True when it went to the OS."""

    def pin_peer(self, source: str) -> None:
        """Send replies to `source` only (udpin); a no-op where there is only one peer."""
        log.debug("%s: one peer only; pinning %s changes nothing", self.url.text, source)

    def close(self) -> None:
        """Idempotent."""
        self._closed.set()

    def _received(self, data: bytes, source: str) -> None:
        self.counters.rx_chunks += 1
        self.counters.rx_bytes += len(data)
        if self._rx.full():
            # The reader is far behind: the freshest data is worth more to a control loop.
            self._rx.get_nowait()
            self.counters.rx_dropped += 1
        self._rx.put_nowait((data, source))


def _addr_source(addr: tuple[str, int] | tuple[str, int, int, int]) -> str:
    return f"udp:{addr[0]}:{addr[1]}"


# ----------------------------------------------------------------------------- UDP
class _DatagramProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: _UdpTransport) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.owner._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable from an earlier send (no listener yet): UDP semantics, count and go on.
        self.owner.counters.tx_errors += 1
        log.debug("%s: %s", self.owner.url.text, exc)


class _UdpTransport(Transport):
    datagrams = True

    def __init__(self, url: LinkUrl, **kw: float) -> None:
        super().__init__(url, **kw)
        self._sock: asyncio.DatagramTransport | None = None

    @property
    def connected(self) -> bool:
        return self._sock is not None and not self.closed

    def _on_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        self._received(data, _addr_source(addr))

    def _sendto(self, data: bytes, addr: tuple[str, int] | None) -> bool:
        if self._sock is None or self.closed:
            self.counters.tx_dropped += 1
            return False
        try:
            self._sock.sendto(data, addr)
        except OSError as exc:
            self.counters.tx_errors += 1
            log.debug("%s: send failed: %s", self.url.text, exc)
            return False
        self.counters.tx_chunks += 1
        return True

    def close(self) -> None:
        super().close()
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class UdpInTransport(_UdpTransport):
    """Bound to HOST:PORT; sends to the peer that last sent to it, or to the pinned peer."""

    def __init__(self, url: LinkUrl, **kw: float) -> None:
        super().__init__(url, **kw)
        self.peer: tuple[str, int] | None = None
        self._pinned: tuple[str, int] | None = None
        self._peers: dict[str, tuple[str, int]] = {}

    @property
    def local_port(self) -> int:
        if self._sock is None:
            raise TransportError(f"{self.url.text}: not open")
        return int(self._sock.get_extra_info("sockname")[1])

    async def open(self) -> None:
        if self._sock is not None:
            return
        loop = asyncio.get_running_loop()
        try:
            self._sock, _ = await loop.create_datagram_endpoint(
                lambda: _DatagramProtocol(self), local_addr=(self.url.host, self.url.port)
            )
        except OSError as exc:
            raise TransportError(
                f"{self.url.text}: cannot bind UDP {self.url.host}:{self.url.port}: {exc}"
            ) from None
        log.info("%s: listening on UDP port %d", self.url.text, self.local_port)

    def _on_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        source = _addr_source(addr)
        if source not in self._peers:
            if len(self._peers) >= 64:
                self._peers.clear()  # bounded: a scan from many ports must not grow this for ever
            self._peers[source] = (addr[0], addr[1])
        self.peer = (addr[0], addr[1])
        self._received(data, source)

    def pin_peer(self, source: str) -> None:
        addr = self._peers.get(source)
        if addr is None:
            raise TransportError(f"{self.url.text}: cannot pin {source!r}: never heard from it")
        if addr != self._pinned:
            log.info("%s: replies go to %s only", self.url.text, source)
        self._pinned = addr

    def send(self, data: bytes) -> bool:
        dest = self._pinned or self.peer
        if dest is None:
            # Nobody has spoken yet: a udpin link does not know where to send.
            self.counters.tx_dropped += 1
            return False
        return self._sendto(data, dest)


class UdpOutTransport(_UdpTransport):
    """Sends to HOST:PORT from an ephemeral port; takes what comes back from it."""

    async def open(self) -> None:
        if self._sock is not None:
            return
        loop = asyncio.get_running_loop()
        try:
            self._sock, _ = await loop.create_datagram_endpoint(
                lambda: _DatagramProtocol(self), remote_addr=(self.url.host, self.url.port)
            )
        except OSError as exc:
            raise TransportError(
                f"{self.url.text}: cannot open UDP to {self.url.host}:{self.url.port}: {exc}"
            ) from None
        log.info("%s: sending to UDP %s:%d", self.url.text, self.url.host, self.url.port)

    def send(self, data: bytes) -> bool:
        return self._sendto(data, None)


# ----------------------------------------------------------------------------- streams
class _StreamTransport(Transport):
    """A byte stream that can go away: `maintain()` reconnects with exponential back-off."""

    def __init__(self, url: LinkUrl, **kw: float) -> None:
        super().__init__(url, **kw)
        self._lost = asyncio.Event()
        self._lost.set()  # not connected yet
        self._backoff_s = self.reconnect_min_s
        self._failures = 0

    @property
    def connected(self) -> bool:
        return not self._lost.is_set() and not self.closed

    @property
    def source(self) -> str:
        return f"{self.url.scheme.removesuffix('out')}:{self.url.host or self.url.device}" + (
            f":{self.url.port}" if self.url.port else ""
        )

    @abstractmethod
    async def _connect(self) -> None:
        """One connection attempt; raises OSError on failure."""

    @abstractmethod
    def _disconnect(self) -> None:
        """Drop the connection (idempotent)."""

    async def open(self) -> None:
        if not self.connected:
            await self._attempt()

    async def _attempt(self) -> bool:
        try:
            async with asyncio.timeout(CONNECT_TIMEOUT_S):
                await self._connect()
        except (OSError, TimeoutError) as exc:
            self._failures += 1
            # The first failure is worth a warning; a peer that stays away is not worth one per try.
            level = logging.WARNING if self._failures == 1 else logging.DEBUG
            log.log(
                level,
                "%s: cannot connect (%s); retrying every <= %.1f s",
                self.url.text,
                exc or "timeout",
                self.reconnect_max_s,
            )
            return False
        self._failures = 0
        self._backoff_s = self.reconnect_min_s
        self.counters.connects += 1
        self._lost.clear()
        log.info("%s: connected", self.url.text)
        return True

    def _connection_lost(self, why: str) -> None:
        if self._lost.is_set():
            return
        self._disconnect()
        self._lost.set()
        self.counters.disconnects += 1
        if not self.closed:
            log.warning("%s: connection lost (%s); reconnecting", self.url.text, why)

    async def maintain(self) -> None:
        while not self.closed:
            if not self._lost.is_set():
                # Connected: wake on loss or close, or every second to look at both again.
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._lost.wait(), 1.0)
                continue
            if await self._attempt():
                continue
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._closed.wait(), self._backoff_s)
            self._backoff_s = min(self._backoff_s * 2.0, self.reconnect_max_s)

    def close(self) -> None:
        super().close()
        self._disconnect()
        self._lost.set()


class _TcpProtocol(asyncio.Protocol):
    def __init__(self, owner: TcpOutTransport) -> None:
        self.owner = owner

    def data_received(self, data: bytes) -> None:
        self.owner._received(data, self.owner.source)

    def connection_lost(self, exc: Exception | None) -> None:
        # Only the current connection's end counts: an old one's can come after a reconnect.
        if self.owner._proto is self:
            self.owner._connection_lost(str(exc) if exc else "closed by the peer")


class TcpOutTransport(_StreamTransport):
    """A TCP client to HOST:PORT (ArduPilot SITL's 5760, a telemetry bridge, mavlink-router)."""

    def __init__(self, url: LinkUrl, **kw: float) -> None:
        super().__init__(url, **kw)
        self._tcp: asyncio.Transport | None = None
        self._proto: _TcpProtocol | None = None

    async def _connect(self) -> None:
        loop = asyncio.get_running_loop()
        tcp, proto = await loop.create_connection(lambda: _TcpProtocol(self), self.url.host, self.url.port)
        self._proto = proto
        sock = tcp.get_extra_info("socket")
        if sock is not None:
            # MAVLink packets are small and latency matters more than packing them.
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._tcp = tcp

    def _disconnect(self) -> None:
        tcp, self._tcp, self._proto = self._tcp, None, None
        if tcp is not None:
            tcp.close()

    def send(self, data: bytes) -> bool:
        tcp = self._tcp
        if tcp is None or not self.connected or tcp.is_closing():
            self.counters.tx_dropped += 1
            return False
        if tcp.get_write_buffer_size() > TX_BUFFER_MAX:
            self.counters.tx_dropped += 1
            return False
        tcp.write(data)
        self.counters.tx_chunks += 1
        return True


class SerialTransport(_StreamTransport):
    """A serial port (UART, USB CDC), opened with pyserial and read without blocking through the loop."""

    def __init__(self, url: LinkUrl, **kw: float) -> None:
        super().__init__(url, **kw)
        self._port: object | None = None  # serial.Serial
        self._fd: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._tx = bytearray()

    @property
    def source(self) -> str:
        return f"serial:{self.url.device}"

    async def _connect(self) -> None:
        import serial

        try:
            port = serial.Serial(self.url.device, self.url.baud, timeout=0, write_timeout=0, exclusive=True)
        except (serial.SerialException, ValueError) as exc:
            raise OSError(str(exc)) from None
        fd = port.fileno()
        os.set_blocking(fd, False)
        self._port, self._fd = port, fd
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(fd, self._on_readable)

    def _disconnect(self) -> None:
        fd, port = self._fd, self._port
        self._fd, self._port = None, None
        self._tx.clear()
        if fd is not None and self._loop is not None and not self._loop.is_closed():
            self._loop.remove_reader(fd)
            self._loop.remove_writer(fd)
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()  # type: ignore[attr-defined]

    def _on_readable(self) -> None:
        fd = self._fd
        if fd is None:
            return
        try:
            data = os.read(fd, _READ_SIZE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            # EIO: the device was unplugged (or the pty's other side closed).
            self._connection_lost(str(exc))
            return
        if not data:
            self._connection_lost("end of file")
            return
        self._received(data, self.source)

    def _on_writable(self) -> None:
        self._flush()

    def _flush(self) -> None:
        fd, loop = self._fd, self._loop
        if fd is None or loop is None:
            return
        try:
            n = os.write(fd, self._tx)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            self._connection_lost(str(exc))
            return
        del self._tx[:n]
        if self._tx:
            loop.add_writer(fd, self._on_writable)
        else:
            loop.remove_writer(fd)

    def send(self, data: bytes) -> bool:
        if self._fd is None or not self.connected:
            self.counters.tx_dropped += 1
            return False
        if len(self._tx) + len(data) > TX_BUFFER_MAX:
            self.counters.tx_dropped += 1
            return False
        pending = bool(self._tx)
        self._tx += data
        self.counters.tx_chunks += 1
        if not pending:
            self._flush()
        return True


# ----------------------------------------------------------------------------- the registry
TransportFactory = Callable[..., Transport]
TRANSPORTS: Final[Mapping[str, TransportFactory]] = {
    "udpin": UdpInTransport,
    "udpout": UdpOutTransport,
    "tcpout": TcpOutTransport,
    "serial": SerialTransport,
}


def create_transport(url: str, *, reconnect_min_s: float = 0.25, reconnect_max_s: float = 5.0) -> Transport:
    """The transport for a link URL (not opened yet: `await t.open()`); TransportError for a bad URL."""
    parsed = parse_url(url)
    return TRANSPORTS[parsed.scheme](parsed, reconnect_min_s=reconnect_min_s, reconnect_max_s=reconnect_max_s)
