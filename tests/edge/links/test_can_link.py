"""The daemon reads the bench's DroneCAN rangefinder (and a GNSS) off a python-can bus into core inputs."""

from __future__ import annotations

import itertools
import time

import can
import dronecan
import pytest
from dronecan import transport

from edge.links.can_link import CanLinkError, DroneCanLink, open_bus
from edge.links.dronecan_driver import PythonCanDriver
from hil.sim.dronecan_range import DroneCanRangefinder
from hil.sim.samples import RangeSample

pytestmark = pytest.mark.realtime

_channels = itertools.count()


def sample(distance_m: float | None) -> RangeSample:
    return RangeSample(0.0, distance_m, 0.2, 7.65, 0.52, 100)


def read_until(link: DroneCanLink, n: int, timeout_s: float = 3.0) -> list:
    got: list = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        got += link.poll(0.02)
    return got


def test_range_measurements_from_the_bench_node_arrive_as_range_readings_in_metres():
    channel = f"edge-can-{next(_channels)}"
    tx = can.Bus(interface="virtual", channel=channel)
    link = DroneCanLink(can.Bus(interface="virtual", channel=channel), clock_ns=lambda: 123)
    node = DroneCanRangefinder(tx, node_id=42)
    try:
        for d in (1.234, 3.0, None):
            node.publish(sample(d))
        got = read_until(link, 3)
        assert [r.source for r in got] == ["dronecan"] * 3
        assert got[0].distance_m == pytest.approx(1.234, abs=1e-3)  # float16 on the wire
        assert got[1].distance_m == pytest.approx(3.0, abs=2e-3)
        assert got[2].distance_m is None  # no echo: not a valid range
        assert got[0].t_ns == 123 and got[0].min_m == 0.2 and got[0].max_m == 7.65
    finally:
        link.close()
        tx.shutdown()


def test_a_gnss_fix2_arrives_as_a_gps_fix():
    channel = f"edge-can-{next(_channels)}"
    tx = can.Bus(interface="virtual", channel=channel)
    link = DroneCanLink(can.Bus(interface="virtual", channel=channel), clock_ns=lambda: 7)
    try:
        fix = dronecan.uavcan.equipment.gnss.Fix2()
        fix.latitude_deg_1e8 = 4472580100
        fix.longitude_deg_1e8 = -9307586600
        fix.height_msl_mm = 285211
        fix.status = 3
        fix.sats_used = 14
        xfer = transport.Transfer(
            payload=fix, source_node_id=9, transfer_id=0, transfer_priority=20, service_not_message=False
        )
        driver = PythonCanDriver(tx)
        for frame in xfer.to_frames():
            driver.send(frame.message_id, frame.bytes, extended=True)
        got = read_until(link, 1)
        assert len(got) == 1
        f = got[0]
        assert f.lat_deg == pytest.approx(44.725801) and f.lon_deg == pytest.approx(-93.075866)
        assert f.alt_msl_m == pytest.approx(285.211) and f.fix_type == 3 and f.satellites == 14
    finally:
        link.close()
        tx.shutdown()


def test_an_unknown_can_interface_is_a_clear_error_with_a_suggestion():
    with pytest.raises(CanLinkError, match="did you mean 'socketcan'"):
        open_bus("socketcann", "can0")


def test_garbage_frames_on_the_bus_do_not_stop_the_link():
    channel = f"edge-can-{next(_channels)}"
    tx = can.Bus(interface="virtual", channel=channel)
    link = DroneCanLink(can.Bus(interface="virtual", channel=channel))
    node = DroneCanRangefinder(tx, node_id=5)
    try:
        for i in range(20):
            tx.send(can.Message(arbitration_id=0x1000 + i, is_extended_id=True, data=bytes([0xFF] * 8)))
        node.publish(sample(2.0))
        got = read_until(link, 1)
        assert got and got[-1].distance_m == pytest.approx(2.0, abs=2e-3)
    finally:
        link.close()
        tx.shutdown()


def test_two_udp_multicast_buses_on_one_port_do_not_hear_each_others_groups():
    a_tx, a_rx = open_bus("udp_multicast", "239.74.1.1"), open_bus("udp_multicast", "239.74.1.1")
    b_tx = open_bus("udp_multicast", "239.74.1.2")
    link = DroneCanLink(a_rx)
    try:
        DroneCanRangefinder(b_tx, node_id=7).publish(sample(2.5))
        DroneCanRangefinder(a_tx, node_id=8).publish(sample(1.0))
        got = read_until(link, 1)
        time.sleep(0.2)
        got += link.poll(0.1)
        assert [r.distance_m for r in got] == [pytest.approx(1.0, abs=2e-3)]
    finally:
        link.close()
        a_tx.shutdown()
        b_tx.shutdown()
