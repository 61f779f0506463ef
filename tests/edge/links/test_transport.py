"""MAVLink transports by URL: udpin, udpout and tcpout for real on loopback, serial over a pty pair."""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import tty
from collections.abc import Awaitable, Callable
from typing import Any

import pytest

from edge.links.transport import (
    TRANSPORTS,
    SerialTransport,
    TcpOutTransport,
    Transport,
    TransportError,
    UdpInTransport,
    UdpOutTransport,
    create_transport,
    parse_url,
)

pytestmark = pytest.mark.realtime


def run(coro: Awaitable[Any]) -> Any:
    return asyncio.run(asyncio.wait_for(coro, 20.0))


def udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    return s


async def recv_in_thread(s: socket.socket) -> tuple[bytes, Any]:
    return await asyncio.to_thread(s.recvfrom, 65535)


async def maintained(t: Transport, body: Callable[[], Awaitable[None]]) -> None:
    """Run `body` with `t.maintain()` in a task group, as the daemon does; close `t` after."""
    async with asyncio.TaskGroup() as tg:
        tg.create_task(t.maintain())
        try:
            await body()
        finally:
            t.close()


# ----------------------------------------------------------------------------- URLs
@pytest.mark.parametrize(
    ("url", "scheme", "where"),
    [
        ("udpin://0.0.0.0:14540", "udpin", ("0.0.0.0", 14540)),
        ("udpout://127.0.0.1:14580", "udpout", ("127.0.0.1", 14580)),
        ("tcpout://localhost:5760", "tcpout", ("localhost", 5760)),
        ("udpin://[::1]:14540", "udpin", ("::1", 14540)),
        ("serial:///dev/ttyS1:921600", "serial", ("/dev/ttyS1", 921600)),
        (
            "serial:///dev/serial/by-id/usb-ArduPilot_fmuv3-if00:57600",
            "serial",
            ("/dev/serial/by-id/usb-ArduPilot_fmuv3-if00", 57600),
        ),
    ],
)
def test_link_urls_parse_like_mavsdk_connection_urls(url: str, scheme: str, where: tuple[str, int]) -> None:
    u = parse_url(url)
    assert u.scheme == scheme
    assert (u.device, u.baud) == where if scheme == "serial" else (u.host, u.port) == where
    assert type(create_transport(url)) is TRANSPORTS[scheme]


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("udp://0.0.0.0:14540", "unknown scheme 'udp' (did you mean 'udpin' or 'udpout'?)"),
        ("tcp://127.0.0.1:5760", "did you mean 'tcpout'?"),
        ("serail:///dev/ttyS1:57600", "did you mean 'serial'?"),
        ("0.0.0.0:14540", "no scheme"),
        ("udpin://:14540", "no host"),
        ("udpout://127.0.0.1", "no port"),
        ("udpout://127.0.0.1:0", "no port"),
        ("udpin://0.0.0.0:99999", "out of range"),
        ("udpin://0.0.0.0:abc", "expected udpin://HOST:PORT"),
        ("tcpout://127.0.0.1:5760/x", "unexpected '/x'"),
        ("serial:///dev/ttyS1", "expected serial:///dev/ttyS1:921600"),
        ("serial:///dev/ttyS1:fast", "baud rate 'fast' is not an integer"),
        ("serial:///dev/ttyS1:-5", "must be > 0"),
        ("serial://ttyS1:57600", "device path"),
    ],
)
def test_a_bad_link_url_is_a_clear_error_naming_it(url: str, message: str) -> None:
    with pytest.raises(TransportError) as exc:
        parse_url(url)
    assert message in str(exc.value)
    assert repr(url) in str(exc.value)


def test_the_registry_is_a_plain_dict_keyed_by_scheme() -> None:
    assert set(TRANSPORTS) == {"udpin", "udpout", "tcpout", "serial"}


# ----------------------------------------------------------------------------- UDP
def test_udpin_receives_from_any_peer_and_replies_to_the_last_one() -> None:
    async def body() -> None:
        t = create_transport("udpin://127.0.0.1:0")
        assert isinstance(t, UdpInTransport)
        await t.open()
        await t.open()  # idempotent
        a, b = udp_socket(), udp_socket()
        try:
            assert not t.send(b"nobody yet")
            assert t.counters.tx_dropped == 1
            a.sendto(b"from a", ("127.0.0.1", t.local_port))
            data, source = await t.recv(2.0)
            assert (data, source) == (b"from a", f"udp:127.0.0.1:{a.getsockname()[1]}")
            assert t.send(b"to a")
            assert (await recv_in_thread(a))[0] == b"to a"
            b.sendto(b"from b", ("127.0.0.1", t.local_port))
            assert (await t.recv(2.0))[1] == f"udp:127.0.0.1:{b.getsockname()[1]}"
            assert t.send(b"to b")
            assert (await recv_in_thread(b))[0] == b"to b"
        finally:
            a.close()
            b.close()
            t.close()

    run(body())


def test_udpin_pinned_to_the_autopilot_does_not_follow_an_impostor() -> None:
    async def body() -> None:
        t = create_transport("udpin://127.0.0.1:0")
        await t.open()
        assert isinstance(t, UdpInTransport)
        ap, impostor = udp_socket(), udp_socket()
        impostor.settimeout(0.3)
        try:
            ap.sendto(b"hb", ("127.0.0.1", t.local_port))
            _, source = await t.recv(2.0)
            t.pin_peer(source)
            impostor.sendto(b"hb too", ("127.0.0.1", t.local_port))
            await t.recv(2.0)
            t.send(b"reply")
            assert (await recv_in_thread(ap))[0] == b"reply"
            with pytest.raises(TimeoutError):
                await recv_in_thread(impostor)
            with pytest.raises(TransportError, match="never heard from it"):
                t.pin_peer("udp:127.0.0.1:1")
        finally:
            ap.close()
            impostor.close()
            t.close()

    run(body())


def test_recv_times_out_with_timeout_error() -> None:
    async def body() -> None:
        t = create_transport("udpin://127.0.0.1:0")
        await t.open()
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        with pytest.raises(TimeoutError):
            await t.recv(0.1)
        assert 0.08 < loop.time() - t0 < 1.0
        t.close()
        with pytest.raises(TransportError, match="closed"):
            await t.recv(0.1)

    run(body())


def test_udpin_on_a_port_in_use_is_a_transport_error_naming_the_url() -> None:
    async def body() -> None:
        s = udp_socket()
        url = f"udpin://127.0.0.1:{s.getsockname()[1]}"
        try:
            with pytest.raises(TransportError, match=f"{url}: cannot bind UDP"):
                await create_transport(url).open()
        finally:
            s.close()

    run(body())


def test_udpout_sends_to_its_peer_and_takes_its_replies() -> None:
    async def body() -> None:
        peer = udp_socket()
        port = peer.getsockname()[1]
        t = create_transport(f"udpout://127.0.0.1:{port}")
        assert isinstance(t, UdpOutTransport)
        try:
            await t.open()
            assert t.send(b"hello")
            data, addr = await recv_in_thread(peer)
            assert data == b"hello"
            peer.sendto(b"back", addr)
            assert await t.recv(2.0) == (b"back", f"udp:127.0.0.1:{port}")
        finally:
            peer.close()
            t.close()

    run(body())


def test_udpout_to_nobody_counts_errors_and_keeps_going() -> None:
    async def body() -> None:
        s = udp_socket()
        port = s.getsockname()[1]
        s.close()  # nobody listens there now: ICMP port unreachable
        t = create_transport(f"udpout://127.0.0.1:{port}")
        await t.open()
        for _ in range(5):
            t.send(b"x")
            await asyncio.sleep(0.01)
        assert t.counters.tx_errors >= 1
        t.close()

    run(body())


# ----------------------------------------------------------------------------- TCP
class _Server:
    """A TCP server on loopback that echoes with a prefix and can drop its clients."""

    def __init__(self) -> None:
        self.server: asyncio.Server | None = None
        self.writers: list[asyncio.StreamWriter] = []
        self.accepted = 0
        self.port = 0

    async def start(self, port: int = 0) -> None:
        self.server = await asyncio.start_server(self._client, "127.0.0.1", port)
        self.port = self.server.sockets[0].getsockname()[1]

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.accepted += 1
        self.writers.append(writer)
        with contextlib.suppress(ConnectionError):
            while data := await reader.read(100):
                writer.write(b"echo:" + data)
                await writer.drain()

    async def drop_clients_and_stop(self) -> None:
        assert self.server is not None
        self.server.close()
        for w in self.writers:
            w.close()
        self.writers.clear()
        await self.server.wait_closed()


def test_tcpout_connects_exchanges_bytes_and_reconnects_with_backoff_after_the_peer_goes_away() -> None:
    async def body() -> None:
        server = _Server()
        await server.start()
        t = create_transport(f"tcpout://127.0.0.1:{server.port}", reconnect_min_s=0.05, reconnect_max_s=0.2)
        assert isinstance(t, TcpOutTransport)
        await t.open()
        assert t.connected

        async def flow() -> None:
            assert t.send(b"ping")
            assert await t.recv(2.0) == (b"echo:ping", f"tcp:127.0.0.1:{server.port}")
            await server.drop_clients_and_stop()
            for _ in range(100):
                if not t.connected:
                    break
                await asyncio.sleep(0.01)
            assert not t.connected
            assert not t.send(b"lost")  # dropped and counted while the peer is away
            assert t.counters.tx_dropped == 1
            await asyncio.sleep(0.5)  # a few failed attempts with back-off
            await server.start(server.port)
            for _ in range(300):
                if t.connected:
                    break
                await asyncio.sleep(0.01)
            assert t.connected
            assert t.counters.connects == 2
            assert t.counters.disconnects == 1
            assert t.send(b"again")
            assert (await t.recv(2.0))[0] == b"echo:again"
            await server.drop_clients_and_stop()

        await maintained(t, flow)

    run(body())


def test_tcpout_with_no_server_yet_connects_once_it_appears() -> None:
    async def body() -> None:
        probe = socket.socket()
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
        probe.close()
        t = create_transport(f"tcpout://127.0.0.1:{port}", reconnect_min_s=0.05, reconnect_max_s=0.1)
        await t.open()  # refused: not an error, maintain() keeps trying
        assert not t.connected
        server = _Server()

        async def flow() -> None:
            await asyncio.sleep(0.2)
            await server.start(port)
            for _ in range(300):
                if t.connected:
                    break
                await asyncio.sleep(0.01)
            assert t.connected
            await server.drop_clients_and_stop()

        await maintained(t, flow)

    run(body())


# ----------------------------------------------------------------------------- serial
def test_serial_reads_and_writes_a_pty_without_blocking_and_notices_it_going_away() -> None:
    async def body() -> None:
        master, slave = os.openpty()
        tty.setraw(master)
        device = os.ttyname(slave)
        t = create_transport(f"serial://{device}:921600", reconnect_min_s=0.05, reconnect_max_s=0.1)
        assert isinstance(t, SerialTransport)
        await t.open()
        assert t.connected

        async def flow() -> None:
            os.write(master, b"\xfd\x09from-autopilot")
            data, source = await t.recv(2.0)
            assert source == f"serial:{device}"
            assert data == b"\xfd\x09from-autopilot"
            assert t.send(b"from-companion")
            got = b""
            for _ in range(100):
                with contextlib.suppress(BlockingIOError):
                    got += os.read(master, 100)
                if got == b"from-companion":
                    break
                await asyncio.sleep(0.01)
            assert got == b"from-companion"
            os.close(master)  # the device goes away: the slave side reads EIO
            for _ in range(200):
                if not t.connected:
                    break
                await asyncio.sleep(0.01)
            assert not t.connected
            assert t.counters.disconnects == 1

        os.set_blocking(master, False)
        try:
            await maintained(t, flow)
        finally:
            os.close(slave)

    run(body())


def test_a_serial_device_that_does_not_exist_is_retried_not_fatal() -> None:
    async def body() -> None:
        t = create_transport("serial:///dev/does-not-exist-edge:57600", reconnect_min_s=0.05)
        await t.open()
        assert not t.connected
        assert not t.send(b"x")
        t.close()

    run(body())
