"""The dronecan driver over python-can: it works on the buses dronecan's own python-can driver breaks on."""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Iterator
from typing import Any

import can
import dronecan
import pytest
from dronecan.driver.common import CANFrame, DriverError
from dronecan.node import Node

from edge.links.dronecan_driver import PythonCanDriver

pytestmark = pytest.mark.realtime

_channels = itertools.count()
MCAST_GROUP = "239.74.163.2"


@pytest.fixture
def channel() -> str:
    # A fresh virtual channel per test: virtual buses with the same name share frames within the process.
    return f"dronecan-driver-test-{os.getpid()}-{next(_channels)}"


Pair = tuple[PythonCanDriver, PythonCanDriver]


@pytest.fixture
def pair(channel: str) -> Iterator[Pair]:
    a = PythonCanDriver(can.Bus(interface="virtual", channel=channel))
    b = PythonCanDriver(can.Bus(interface="virtual", channel=channel))
    yield a, b
    a.close()
    b.close()


def mcast_port() -> int:
    # Per process and per call, so parallel runs on one machine do not hear each other.
    return 40000 + (os.getpid() * 7 + next(_channels)) % 20000


def test_a_bus_without_a_bitrate_carries_frames(pair: Pair) -> None:
    a, b = pair
    a.send(0x1234567, b"\x01\x02\xc0", extended=True)
    frame = b.receive(1.0)
    assert frame is not None
    assert (frame.id, bytes(frame.data), frame.extended, frame.canfd) == (
        0x1234567,
        b"\x01\x02\xc0",
        True,
        False,
    )


def test_sending_on_a_virtual_bus_never_calls_flush_tx_buffer(channel: str) -> None:
    bus = can.Bus(interface="virtual", channel=channel)
    peer = can.Bus(interface="virtual", channel=channel)
    with pytest.raises(NotImplementedError):
        bus.flush_tx_buffer()  # what dronecan's own driver calls after every send
    driver = PythonCanDriver(bus)
    for i in range(50):
        driver.send(0x100 + i, bytes([i]), extended=True)
    received = [peer.recv(1.0) for _ in range(50)]
    assert [m.arbitration_id if m else None for m in received] == [0x100 + i for i in range(50)]
    driver.close()
    peer.shutdown()


def test_the_receive_timeout_is_in_seconds(pair: Pair) -> None:
    _, b = pair
    start = time.monotonic()
    assert b.receive(0.05) is None
    elapsed = time.monotonic() - start
    assert 0.04 <= elapsed < 1.0


def test_a_zero_timeout_polls(pair: Pair) -> None:
    a, b = pair
    start = time.monotonic()
    assert b.receive(0) is None
    assert time.monotonic() - start < 0.05
    a.send(0x42, b"\x00", extended=True)
    deadline = time.monotonic() + 1.0
    frame = None
    while frame is None and time.monotonic() < deadline:
        frame = b.receive(0)
    assert frame is not None and frame.id == 0x42


def test_error_and_remote_frames_are_skipped_and_standard_ids_keep_their_flag(channel: str) -> None:
    raw = can.Bus(interface="virtual", channel=channel)
    driver = PythonCanDriver(can.Bus(interface="virtual", channel=channel))
    raw.send(can.Message(is_error_frame=True, arbitration_id=0, is_extended_id=False))
    raw.send(can.Message(is_remote_frame=True, arbitration_id=5, is_extended_id=False))
    raw.send(can.Message(arbitration_id=0x7F, data=b"\x11", is_extended_id=False))
    frame = driver.receive(1.0)
    assert frame is not None
    assert (frame.id, frame.extended, bytes(frame.data)) == (0x7F, False, b"\x11")
    assert driver.receive(0.01) is None
    raw.shutdown()
    driver.close()


def test_io_hooks_see_frames_both_ways(pair: Pair) -> None:
    a, b = pair
    seen: list[tuple[str, int]] = []
    a.add_io_hook(lambda direction, frame: seen.append((direction, frame.id)))
    b.add_io_hook(lambda direction, frame: seen.append((direction, frame.id)))
    a.send(0x55, b"\x01", extended=True)
    assert b.receive(1.0) is not None
    assert seen == [("tx", 0x55), ("rx", 0x55)]


def test_a_send_on_a_closed_bus_raises_a_driver_error_naming_the_frame(channel: str) -> None:
    driver = PythonCanDriver(can.Bus(interface="virtual", channel=channel))
    driver.close()
    driver.close()  # idempotent
    with pytest.raises(
        DriverError,
        match=r"CAN send of frame 0x00000123 on Virtual bus channel dronecan-driver-test-.* failed: .*closed",
    ):
        driver.send_frame(CANFrame(0x123, b"\x00", True))


def test_two_dronecan_nodes_talk_through_the_driver(pair: Pair) -> None:
    a, b = pair
    sender = Node(a, node_id=10)
    receiver = Node(b)
    got: list[Any] = []
    receiver.add_handler(dronecan.uavcan.equipment.range_sensor.Measurement, got.append)
    msg = dronecan.uavcan.equipment.range_sensor.Measurement(sensor_id=3, range=4.5, reading_type=1)
    sender.broadcast(msg)
    deadline = time.monotonic() + 2.0
    while not got and time.monotonic() < deadline:
        receiver.spin(0.05)
    assert got
    assert got[0].transfer.source_node_id == 10
    assert got[0].message.sensor_id == 3
    assert got[0].message.range == 4.5


def test_udp_multicast_echoes_a_senders_own_frames_unless_asked_to_drop_them() -> None:
    port = mcast_port()
    plain = PythonCanDriver(can.Bus(interface="udp_multicast", channel=MCAST_GROUP, port=port, fd=False))
    dropping = PythonCanDriver(
        can.Bus(interface="udp_multicast", channel=MCAST_GROUP, port=port, fd=False), drop_own_echo=True
    )
    try:
        plain.send(0x1000, b"\x01", extended=True)
        dropping.send(0x2000, b"\x02", extended=True)
        plain_got = [f.id for f in iter(lambda: plain.receive(0.3), None)]
        dropping_got = [f.id for f in iter(lambda: dropping.receive(0.3), None)]
    finally:
        plain.close()
        dropping.close()
    # The plain driver hears its own frame too; the dropping one hears only the other's.
    assert sorted(plain_got) == [0x1000, 0x2000]
    assert dropping_got == [0x1000]


def test_dropping_echoes_forgets_frames_whose_echo_never_came(channel: str) -> None:
    # A virtual bus does not echo: remembered frames must not pile up, nor hide a peer's identical frame.
    driver = PythonCanDriver(can.Bus(interface="virtual", channel=channel), drop_own_echo=True)
    peer = can.Bus(interface="virtual", channel=channel)
    for i in range(3000):
        driver.send(0x300, bytes([i % 256]), extended=True)
    assert len(driver._sent_order) == 1024
    assert sum(driver._sent_count.values()) == 1024
    peer.send(can.Message(arbitration_id=0x301, data=b"\x00", is_extended_id=True))
    frame = driver.receive(1.0)
    assert frame is not None and frame.id == 0x301
    driver.close()
    peer.shutdown()


def test_a_non_positive_send_timeout_is_refused(channel: str) -> None:
    bus = can.Bus(interface="virtual", channel=channel)
    with pytest.raises(ValueError, match="send_timeout_s must be positive, got 0"):
        PythonCanDriver(bus, send_timeout_s=0)
    bus.shutdown()
