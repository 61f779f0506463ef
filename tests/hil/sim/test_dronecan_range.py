"""The sonar as a DroneCAN node: its Measurements and NodeStatus decode with dronecan across the bus."""

from __future__ import annotations

import dataclasses
import itertools
import math
import multiprocessing
import os
import queue
import time
from collections.abc import Iterator
from typing import Any

import can
import dronecan
import numpy as np
import pytest
from dronecan.node import Node

from edge.links.dronecan_driver import PythonCanDriver
from hil.sim.dronecan_range import (
    MEASUREMENT_DTID,
    NODE_STATUS_DTID,
    READING_TYPE_TOO_CLOSE,
    READING_TYPE_TOO_FAR,
    READING_TYPE_UNDEFINED,
    READING_TYPE_VALID_RANGE,
    SENSOR_TYPE_SONAR,
    DroneCanRangefinder,
    encode_measurement,
    reading_type,
)
from hil.sim.samples import RangeSample
from hil.sim.sensors import ULTRASONIC_PAPER, UltrasonicSensor
from hil.sim.state import VehicleTruth

pytestmark = pytest.mark.realtime

Measurement = dronecan.uavcan.equipment.range_sensor.Measurement
NodeStatus = dronecan.uavcan.protocol.NodeStatus
FOV = math.radians(30.0)
MCAST_GROUP = "239.74.163.2"
_channels = itertools.count()


def sample(t_s: float, distance_m: float | None) -> RangeSample:
    return RangeSample(t_s, distance_m, 0.20, 7.65, FOV, 100)


def within_float16(decoded: float, sent: float) -> bool:
    # float16 keeps 11 significant bits: one unit in the last place is at most |x| * 2^-10.
    return abs(decoded - sent) <= abs(sent) * 2.0**-10


VirtualPair = tuple[can.BusABC, Node, list[Any], list[Any]]


@pytest.fixture
def virtual_pair() -> Iterator[VirtualPair]:
    channel = f"dronecan-range-test-{os.getpid()}-{next(_channels)}"
    pub_bus = can.Bus(interface="virtual", channel=channel)
    node = Node(PythonCanDriver(can.Bus(interface="virtual", channel=channel)))
    measurements: list[Any] = []
    statuses: list[Any] = []
    node.add_handler(Measurement, measurements.append)
    node.add_handler(NodeStatus, statuses.append)
    yield pub_bus, node, measurements, statuses
    node.close()
    pub_bus.shutdown()


def spin_until(node: Node, done: Any, timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:
        node.spin(0.02)


def test_the_dsdl_constants_used_are_dronecans() -> None:
    m, s = Measurement(), NodeStatus()
    assert (m.SENSOR_TYPE_SONAR, m.READING_TYPE_UNDEFINED, m.READING_TYPE_VALID_RANGE) == (
        SENSOR_TYPE_SONAR,
        0,
        1,
    )
    assert (m.READING_TYPE_TOO_CLOSE, m.READING_TYPE_TOO_FAR) == (
        READING_TYPE_TOO_CLOSE,
        READING_TYPE_TOO_FAR,
    )
    assert (s.HEALTH_OK, s.MODE_OPERATIONAL) == (0, 0)
    assert dronecan.get_dronecan_data_type(m).default_dtid == MEASUREMENT_DTID == 1050
    assert dronecan.get_dronecan_data_type(s).default_dtid == NODE_STATUS_DTID


@pytest.mark.parametrize(
    ("distance_m", "kind", "range_m"),
    [
        (3.21, READING_TYPE_VALID_RANGE, 3.21),
        (0.20, READING_TYPE_TOO_CLOSE, 0.20),
        (7.65, READING_TYPE_TOO_FAR, 7.65),
        (None, READING_TYPE_UNDEFINED, 0.0),
        (math.nan, READING_TYPE_UNDEFINED, 0.0),
    ],
)
def test_each_kind_of_sonar_reading_maps_to_its_reading_type(
    distance_m: float | None, kind: int, range_m: float
) -> None:
    s = sample(1.0, distance_m)
    assert reading_type(s) == kind
    msg = encode_measurement(s)
    assert msg.reading_type == kind
    assert within_float16(msg.range, range_m)


def test_measurements_round_trip_over_a_virtual_bus(virtual_pair: VirtualPair) -> None:
    pub_bus, node, measurements, _ = virtual_pair
    node_pub = DroneCanRangefinder(pub_bus, node_id=42, sensor_id=2)
    sent = [sample(1.5, 3.21), sample(1.6, 0.20), sample(1.7, 7.65), sample(1.8, None), sample(1.9, 0.537)]
    for s in sent:
        node_pub.publish(s)
    spin_until(node, lambda: len(measurements) == len(sent))
    assert len(measurements) == len(sent)
    for event, s in zip(measurements, sent, strict=True):
        m = event.message
        assert event.transfer.source_node_id == 42
        assert m.sensor_id == 2
        assert m.sensor_type == SENSOR_TYPE_SONAR
        assert m.reading_type == reading_type(s)
        assert m.timestamp.usec == round(s.t_s * 1e6)
        assert within_float16(m.field_of_view, FOV)
        assert list(m.beam_orientation_in_body_frame.fixed_axis_roll_pitch_yaw) == [0, -6, 0]
        assert m.beam_orientation_in_body_frame.orientation_defined
        if s.distance_m is not None:
            assert within_float16(m.range, s.distance_m)


def test_node_status_goes_out_once_a_second_of_sim_time(virtual_pair: VirtualPair) -> None:
    pub_bus, node, _, statuses = virtual_pair
    node_pub = DroneCanRangefinder(pub_bus, node_id=42)
    for k in range(round(3.5 / 0.004) + 1):
        node_pub.tick(k * 0.004)
    spin_until(node, lambda: len(statuses) == 4)
    assert [e.message.uptime_sec for e in statuses] == [0, 1, 2, 3]
    assert {e.transfer.source_node_id for e in statuses} == {42}
    assert {(e.message.health, e.message.mode) for e in statuses} == {(0, 0)}


def test_the_same_sim_run_sends_the_same_frames() -> None:
    def frames() -> list[tuple[int, bytes]]:
        channel = f"dronecan-range-frames-{os.getpid()}-{next(_channels)}"
        pub_bus = can.Bus(interface="virtual", channel=channel)
        tap = can.Bus(interface="virtual", channel=channel)
        node_pub = DroneCanRangefinder(pub_bus, node_id=7)
        for k in range(500):
            node_pub.tick(k * 0.004)
            if k % 25 == 0:
                node_pub.publish(sample(k * 0.004, 1.0 + 0.01 * k))
        out = []
        while (m := tap.recv(0.05)) is not None:
            out.append((m.arbitration_id, bytes(m.data)))
        pub_bus.shutdown()
        tap.shutdown()
        return out

    first = frames()
    assert first
    assert first == frames()


def test_transfer_ids_count_per_data_type_and_wrap_at_32(virtual_pair: VirtualPair) -> None:
    pub_bus, node, measurements, statuses = virtual_pair
    node_pub = DroneCanRangefinder(pub_bus, node_id=9)
    node_pub.tick(0.0)
    for k in range(40):
        node_pub.publish(sample(k * 0.1, 2.0))
    spin_until(node, lambda: len(measurements) == 40 and len(statuses) == 1)
    assert [e.transfer.transfer_id for e in measurements] == [k % 32 for k in range(40)]
    assert statuses[0].transfer.transfer_id == 0


def test_the_simulated_sonar_reaches_a_dronecan_receiver_within_float16_precision(
    virtual_pair: VirtualPair,
) -> None:
    pub_bus, node, measurements, _ = virtual_pair
    sonar = UltrasonicSensor(
        dataclasses.replace(ULTRASONIC_PAPER, dropout_probability=0.0), np.random.default_rng(1)
    )
    node_pub = DroneCanRangefinder(pub_bus, node_id=42)
    sent = []
    for k in range(1000):
        t = k * 0.004
        truth = VehicleTruth(
            t,
            (0.0, 0.0, -(0.5 + t)),
            (0.0, 0.0, -1.0),
            (0.0, 0.0, -9.8),
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
            False,
            (0.5,) * 4,
        )
        s = sonar.sample(truth)
        if s is not None:
            node_pub.publish(s)
            sent.append(s)
    spin_until(node, lambda: len(measurements) == len(sent))
    assert len(sent) == 40
    for event, s in zip(measurements, sent, strict=True):
        assert s.distance_m is not None
        assert within_float16(event.message.range, s.distance_m)


def test_a_node_id_outside_1_to_127_is_refused() -> None:
    bus = can.Bus(interface="virtual", channel=f"dronecan-range-bad-{os.getpid()}")
    for bad in (0, 128, True):
        with pytest.raises(ValueError, match=r"node_id must be an integer in 1\.\.127"):
            DroneCanRangefinder(bus, node_id=bad)
    bus.shutdown()


# --- across processes --------------------------------------------------------------------------------------


def receive_in_child(port: int, expected: int, results: multiprocessing.Queue[Any]) -> None:
    """Child process: decode Measurements from udp_multicast with dronecan until `expected` distinct came."""
    bus = can.Bus(interface="udp_multicast", channel=MCAST_GROUP, port=port, fd=False)
    node = Node(PythonCanDriver(bus))
    got: dict[int, tuple[int, float, int]] = {}

    def on_measurement(event: Any) -> None:
        m = event.message
        got[m.timestamp.usec] = (event.transfer.source_node_id, float(m.range), int(m.reading_type))

    node.add_handler(Measurement, on_measurement)
    results.put("ready")
    deadline = time.monotonic() + 30.0
    while len(got) < expected and time.monotonic() < deadline:
        node.spin(0.05)
    results.put(got)
    node.close()


def test_measurements_cross_processes_over_udp_multicast() -> None:
    port = 40000 + (os.getpid() * 13 + next(_channels)) % 20000
    ctx = multiprocessing.get_context("spawn")
    results: multiprocessing.Queue[Any] = ctx.Queue()
    sent = [sample(2.0, 1.234), sample(2.1, 0.20), sample(2.2, 7.65), sample(2.3, 5.5)]
    child = ctx.Process(target=receive_in_child, args=(port, len(sent), results), daemon=True)
    child.start()
    try:
        assert results.get(timeout=60) == "ready"
        bus = can.Bus(interface="udp_multicast", channel=MCAST_GROUP, port=port, fd=False)
        node_pub = DroneCanRangefinder(bus, node_id=51)
        got: dict[int, tuple[int, float, int]] | None = None
        deadline = time.monotonic() + 30.0
        # udp_multicast drops frames nobody reads yet, so keep publishing until the child has them all.
        while got is None and time.monotonic() < deadline:
            for s in sent:
                node_pub.publish(s)
            try:
                got = results.get(timeout=0.1)
            except queue.Empty:
                continue
        bus.shutdown()
    finally:
        child.join(timeout=10)
        if child.is_alive():
            child.kill()
    assert got is not None
    assert len(got) == len(sent)
    for s in sent:
        source, range_m, kind = got[round(s.t_s * 1e6)]
        assert source == 51
        assert kind == reading_type(s)
        assert s.distance_m is not None
        assert within_float16(range_m, s.distance_m)
