"""Flight recorder: every record type round-trips; a flight killed mid-air reads back to its last flush."""

from __future__ import annotations

import itertools
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from rosbags.highlevel import AnyReader
from rosbags.interfaces import MessageDefinitionFormat

from edge.core.types import (
    AltitudeEstimate,
    AttitudeReading,
    AutopilotPosition,
    BaroReading,
    Command,
    CommandKind,
    Detection,
    GpsFix,
    HorizontalEstimate,
    ImuReading,
    ObstacleScan,
    RangeReading,
    Setpoint,
    TargetObservation,
    VisionFrame,
)
from edge.service.bagcodec import (
    TOPIC_TYPES,
    CommandAck,
    FirmwareChange,
    MissionStateChange,
    ModeChange,
    TruthSample,
    config_sha256,
    edge_typestore,
)
from edge.service.flightlog import FlightLogError, open_flight_log, recover_flight_log
from edge.service.recorder import FlightRecorder, RecorderError

pytestmark = pytest.mark.realtime

CONFIG = "[vehicle]\nsysid = 1\n[recorder]\nflush_interval_s = 1.0\n"
T0 = 1_234_000_000_000  # a CLOCK_MONOTONIC-like stamp: 1234 s since boot


def every_record(t0: int = T0) -> list[Any]:
    """One of each record kind, with awkward values (None, NaN-free floats that float32 cannot hold)."""
    cmd = Command(t0 + 90, CommandKind.TAKEOFF, 3.0)
    return [
        GpsFix(t0 + 10, 44.725801, -93.075866, 285.2111, 6, 17, 0.41, None, (0.1, -0.2, 0.03)),
        GpsFix(t0 + 11, 44.7258, -93.0758, 285.3, 1, 3, None, None),
        RangeReading(t0 + 20, 1.23, 0.2, 7.65, "mavlink", 87),
        RangeReading(t0 + 21, None, 0.2, 7.65, "dronecan"),
        BaroReading(t0 + 30, 97_123.4567, 21.37),
        ImuReading(t0 + 40, (0.011, -0.022, -9.80665), (0.001, 0.002, -0.003)),
        AttitudeReading(t0 + 50, (0.01, -0.02, 1.5707963267948966), (0.1, 0.2, 0.3)),
        AutopilotPosition(t0 + 60, (8.1, 7.9, -3.05), (0.5, -0.25, 0.125)),
        ObstacleScan(
            t0 + 70, tuple(i * 0.125 * math.pi for i in range(-4, 5)), (1.1, None, 3.3, *[None] * 6), 12.0
        ),
        VisionFrame(
            t0 + 75,
            t0 + 74,
            True,
            "ok",
            "",
            (
                Detection(t0 + 74, "landing_pad", 0.8125, (101.25, 88.5, 163.0, 120.75)),
                Detection(t0 + 74, "uav", 0.3, (0.0, 10.1, 12.7, 30.3)),
            ),
            (
                TargetObservation(t0 + 74, "landing_pad", 0.8125, -0.4636476090008061, -0.3, 6.7, 1.7),
                TargetObservation(t0 + 74, "uav", 0.3, 0.61, 0.05, None, None),  # cut by the edge
            ),
        ),
        VisionFrame(t0 + 76, t0 + 74, False, "camera_stalled", "no frame for 1.2 s"),
        AltitudeEstimate(
            t0 + 80,
            3.01,
            -0.12,
            0.33,
            ((0.04, 0.001, 0.0), (0.001, 0.09, 0.002), (0.0, 0.002, 0.25)),
            True,
            True,
        ),
        HorizontalEstimate(
            t0 + 81, (8.01, 7.99), (0.51, -0.24), tuple(0.01 * (i + 1) for i in range(16)), False
        ),
        cmd,
        CommandAck(t0 + 95, cmd, 0, "MAV_RESULT_ACCEPTED"),
        CommandAck(t0 + 96, Command(t0 + 92, CommandKind.SET_MODE, 4.0), 4, "MAV_RESULT_FAILED"),
        Setpoint(t0 + 100, (1.0, -0.5, 0.0)),
        Setpoint(t0 + 101, None, (8.0, 8.0, -3.0), 0.7853981633974483),
        MissionStateChange(t0 + 110, "navigate", "goal (8, 8, -3)"),
        ModeChange(t0 + 120, "GUIDED", True),
        FirmwareChange(t0 + 121, "px4", "heartbeat"),
        TruthSample(t0 + 130, (8.002, 7.998, -3.001)),
    ]


def record(rec: FlightRecorder, x: Any) -> None:
    match x:
        case AltitudeEstimate():
            rec.record_altitude(x)
        case HorizontalEstimate():
            rec.record_horizontal(x)
        case Setpoint():
            rec.record_setpoint(x)
        case Command():
            rec.record_command(x)
        case CommandAck():
            rec.record_ack(x.t_ns, x.command, x.result)
        case MissionStateChange():
            rec.record_mission_state(x.t_ns, x.phase, x.detail)
        case ModeChange():
            rec.record_mode(x.t_ns, x.mode_name, x.armed)
        case FirmwareChange():
            rec.record_firmware(x.t_ns, x.firmware, x.source)
        case TruthSample():
            rec.record_truth(x.t_ns, x.pos_ned_m)
        case _:
            rec.record_input(x)


def write_log(path: Path, records: list[Any]) -> None:
    with FlightRecorder.open(path, CONFIG, flush_interval_s=3600) as rec:
        for x in records:
            record(rec, x)


def raw_messages(path: Path) -> dict[str, list[tuple[int, Any]]]:
    """Every message decoded by AnyReader alone: (log time, message) per topic."""
    out: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([path]) as reader:
        for conn, t_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t_ns, reader.deserialize(raw, conn.msgtype)))
    return out


# The swarm's topics and types have their own round trips: tests/edge/service/test_recorder_swarm.py,
# test_recorder_peers.py and test_daemon_uwb.py; the map's in test_recorder_map.py.
SWARM_PREFIXES = (
    "/edge/swarm/",
    "/edge/input/peer_",
    "/edge/uwb/",
    "/edge/peers/",
    "/edge/safety/sep",
    "/edge/map/",
)
SINGLE_VEHICLE_TYPES = {t: m for t, m in TOPIC_TYPES.items() if not t.startswith(SWARM_PREFIXES)}


def stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


# ----------------------------------------------------------------------------- round trip
def test_every_record_type_reads_back_exactly_as_recorded(tmp_path: Path) -> None:
    records = every_record()
    write_log(tmp_path / "flight", records)
    with open_flight_log(tmp_path / "flight") as log:
        assert not log.recovered
        assert list(log.records()) == records


def test_standard_topics_carry_standard_types_with_the_core_stamp(tmp_path: Path) -> None:
    write_log(tmp_path / "flight", every_record())
    msgs = raw_messages(tmp_path / "flight")
    assert {topic for topic in msgs} == set(SINGLE_VEHICLE_TYPES)
    for topic, items in msgs.items():
        for t_ns, msg in items:
            assert msg.__msgtype__ == TOPIC_TYPES[topic]
            if hasattr(msg, "header"):
                assert stamp_ns(msg) == t_ns, topic

    fix = msgs["/edge/input/gps"][0][1]
    assert (fix.latitude, fix.longitude, fix.altitude) == (44.725801, -93.075866, 285.2111)
    assert fix.status.status == 2  # RTK fixed -> GBAS fix
    rng = msgs["/edge/input/range"][0][1]
    assert rng.range == pytest.approx(1.23, abs=1e-6)
    assert (rng.min_range, rng.max_range) == pytest.approx((0.2, 7.65), abs=1e-6)
    assert math.isnan(msgs["/edge/input/range"][1][1].range)  # REP 117: NaN is "no valid reading"
    assert msgs["/edge/input/baro/pressure"][0][1].fluid_pressure == 97_123.4567
    assert msgs["/edge/input/baro/temperature"][0][1].temperature == 21.37
    imu = msgs["/edge/input/imu"][0][1]
    assert imu.orientation_covariance[0] == -1.0  # orientation not provided
    assert imu.linear_acceleration.z == -9.80665
    odom = msgs["/edge/input/local_position"][0][1]
    assert (odom.header.frame_id, odom.child_frame_id) == ("local_ned", "local_ned")
    assert odom.twist.twist.linear.y == -0.25
    pose = msgs["/edge/estimate/horizontal"][0][1]
    assert (pose.pose.pose.position.x, pose.pose.pose.position.y) == (8.01, 7.99)
    assert list(pose.pose.covariance[[0, 1, 6, 7]]) == [0.01, 0.02, 0.05, 0.06]
    twist = msgs["/edge/output/setpoint"][1][1]
    assert math.isnan(twist.twist.linear.x)  # a position setpoint: velocity masked out
    truth = msgs["/bench/truth"][0][1]
    assert (truth.point.x, truth.point.y, truth.point.z) == (8.002, 7.998, -3.001)
    ack = msgs["/edge/output/command"][1][1]
    assert (ack.event, ack.kind, ack.result, ack.result_name) == (1, "takeoff", 0, "MAV_RESULT_ACCEPTED")


def test_custom_types_decode_from_the_definitions_stored_in_the_bag(tmp_path: Path) -> None:
    write_log(tmp_path / "flight", every_record())
    store = edge_typestore()
    # No default typestore: AnyReader can only use what the bag holds.
    with AnyReader([tmp_path / "flight"]) as reader:
        custom = [c for c in reader.connections if c.msgtype.startswith("edge_msgs/")]
        assert {c.msgtype for c in custom} == {
            t for t in SINGLE_VEHICLE_TYPES.values() if t.startswith("edge_msgs/")
        }
        for conn in custom:
            assert conn.msgdef.format == MessageDefinitionFormat.MSG
            assert conn.msgdef.data == store.generate_msgdef(conn.msgtype, ros_version=2)[0]
            assert conn.digest == store.hash_rihs01(conn.msgtype)
        altitude = next(c for c in custom if c.topic == "/edge/estimate/altitude")
        _, _, raw = next(reader.messages(connections=[altitude]))
        msg: Any = reader.deserialize(raw, altitude.msgtype)
        assert list(msg.covariance) == [0.04, 0.001, 0.0, 0.001, 0.09, 0.002, 0.0, 0.002, 0.25]


def test_the_config_text_and_its_sha256_are_in_the_bag(tmp_path: Path) -> None:
    write_log(tmp_path / "flight", every_record())
    metadata = (tmp_path / "flight" / "metadata.yaml").read_text()
    assert config_sha256(CONFIG) in metadata
    config = raw_messages(tmp_path / "flight")["/edge/config"]
    assert len(config) == 1
    t_ns, msg = config[0]
    assert (msg.text, msg.sha256) == (CONFIG, config_sha256(CONFIG))
    assert t_ns == T0 + 10  # stamped with the first record, so the timeline starts at the flight
    with open_flight_log(tmp_path / "flight") as log:
        assert (log.config_text, log.config_sha256) == (CONFIG, config_sha256(CONFIG))


def test_a_topic_appears_only_once_it_has_data(tmp_path: Path) -> None:
    write_log(tmp_path / "flight", [ImuReading(T0, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0))])
    assert set(raw_messages(tmp_path / "flight")) == {"/edge/config", "/edge/input/imu"}


def test_a_recorder_closed_without_records_still_holds_the_config(tmp_path: Path) -> None:
    FlightRecorder.open(tmp_path / "flight", CONFIG).close()
    with open_flight_log(tmp_path / "flight") as log:
        assert log.config_text == CONFIG
        assert list(log.records()) == []


# ----------------------------------------------------------------------------- errors
def test_bad_records_are_refused_with_the_value_and_where_it_came_from(tmp_path: Path) -> None:
    with FlightRecorder.open(tmp_path / "flight", CONFIG) as rec:
        with pytest.raises(TypeError, match="record_input: not a core input type: str"):
            rec.record_input("altitude 3 m")  # type: ignore[arg-type]
        with pytest.raises(ValueError, match=r"record_mode: t_ns must be an int .* got -5"):
            rec.record_mode(-5, "GUIDED", True)
        with pytest.raises(ValueError, match=r"record_horizontal.covariance: expected 16 values, got 4"):
            rec.record_horizontal(HorizontalEstimate(T0, (0.0, 0.0), (0.0, 0.0), (1.0, 0.0, 0.0, 1.0), True))
        with pytest.raises(ValueError, match=r"record_input\(ObstacleScan\): 2 angles but 1 distances"):
            rec.record_input(ObstacleScan(T0, (0.0, 1.0), (2.0,), 10.0))
        with pytest.raises(ValueError, match=r"record_input\(VisionFrame\): 1 detections but 0 observations"):
            det = Detection(T0, "uav", 0.5, (1.0, 2.0, 3.0, 4.0))
            rec.record_input(VisionFrame(T0, T0, True, "ok", "", (det,), ()))
        with pytest.raises(ValueError, match=r"record_input\(VisionFrame\).frame_t_ns: t_ns must be an int"):
            rec.record_input(VisionFrame(T0, -1, False, "starting", ""))
        with pytest.raises(ValueError, match=r"record_ack: result must be a MAV_RESULT int, got 'ok'"):
            rec.record_ack(T0, Command(T0, CommandKind.ARM), "ok")  # type: ignore[arg-type]
    with pytest.raises(RecorderError, match="is closed; cannot record_mode"):
        rec.record_mode(T0, "LAND", True)


def test_a_stalled_disk_never_blocks_recording_and_overflow_is_counted_not_hidden(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("edge.service.recorder.MAX_QUEUED", 3)
    imu = [ImuReading(T0 + i, (float(i), 0.0, -9.8), (0.0, 0.0, 0.0)) for i in range(5)]
    rec = FlightRecorder.open(tmp_path / "flight", CONFIG, flush_interval_s=3600)
    # The writer thread holds this lock while it writes: holding it here is a disk that does not answer.
    with rec._write_lock:
        start = time.monotonic()
        for x in imu:
            rec.record_input(x)
        assert time.monotonic() - start < 1.0
        assert rec.dropped_records == 2
    rec.close()
    assert "edge.dropped_records: '2'" in (tmp_path / "flight" / "metadata.yaml").read_text()
    with open_flight_log(tmp_path / "flight") as log:
        assert list(log.records()) == imu[:3]


def test_an_existing_flight_log_is_never_overwritten(tmp_path: Path) -> None:
    write_log(tmp_path / "flight", every_record())
    with pytest.raises(RecorderError, match=f"cannot create flight log {tmp_path / 'flight'}"):
        FlightRecorder.open(tmp_path / "flight", CONFIG)


def test_a_zero_flush_interval_is_refused() -> None:
    with pytest.raises(ValueError, match="flush_interval_s must be > 0, got 0"):
        FlightRecorder.open("/nonexistent/never-created", CONFIG, flush_interval_s=0)


# ----------------------------------------------------------------------------- crash safety
def mcap_file(path: Path) -> Path:
    return path / f"{path.name}.mcap"


def test_the_background_thread_flushes_without_being_asked(tmp_path: Path) -> None:
    with FlightRecorder.open(tmp_path / "flight", CONFIG, flush_interval_s=0.05) as rec:
        size_before = mcap_file(tmp_path / "flight").stat().st_size
        rec.record_input(ImuReading(T0, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0)))
        deadline = time.monotonic() + 10.0
        while mcap_file(tmp_path / "flight").stat().st_size == size_before:
            assert time.monotonic() < deadline, "no flush within 10 s at a 0.05 s interval"
            time.sleep(0.01)


def flat(batches: list[list[Any]]) -> list[Any]:
    return [x for batch in batches for x in batch]


def cut_copy(source: Path, tmp_path: Path, name: str, size: int) -> Path:
    """A bag directory holding the first `size` bytes of `source`: what a kill at that byte leaves."""
    target = tmp_path / name
    target.mkdir()
    with source.open("rb") as f:
        mcap_file(target).write_bytes(f.read(size))
    return target


def test_an_unfinished_bag_recovers_every_complete_flush_whatever_byte_the_kill_came_at(
    tmp_path: Path,
) -> None:
    batches = [every_record(T0 + k * 1_000_000_000) for k in range(3)]
    flushed_sizes = []
    rec = FlightRecorder.open(tmp_path / "flight", CONFIG, flush_interval_s=3600)
    try:
        header_size = mcap_file(tmp_path / "flight").stat().st_size
        for batch in batches:
            for x in batch:
                record(rec, x)
            rec.flush()
            flushed_sizes.append(mcap_file(tmp_path / "flight").stat().st_size)
        source = mcap_file(tmp_path / "flight")
        stride = max(1, (flushed_sizes[2] - header_size) // 24)
        cuts = sorted(
            {
                0,
                5,
                header_size,
                *[s + d for s in flushed_sizes for d in (-1, 0, 1)],
                *range(header_size, flushed_sizes[2], stride),
            }
        )
        for i, cut in enumerate(c for c in cuts if c <= flushed_sizes[2]):
            bag = cut_copy(source, tmp_path, f"cut{i}", cut)
            complete = sum(1 for s in flushed_sizes if s <= cut)
            report = recover_flight_log(bag)
            assert not report.already_complete
            with open_flight_log(bag) as log:
                assert log.recovered
                got = list(log.records())
                # The last chunk may be whole with only its message indexes torn off: it counts too.
                allowed = [flat(batches[:j]) for j in (complete, complete + 1) if j <= len(batches)]
                assert got in allowed, f"cut at byte {cut}: {len(got)} records"
                if cut in flushed_sizes:
                    assert got == flat(batches[:complete])
                if complete:
                    assert (log.config_text, log.config_sha256) == (CONFIG, config_sha256(CONFIG))
    finally:
        rec.close()


def test_a_bag_killed_between_its_footer_and_metadata_yaml_recovers_whole(tmp_path: Path) -> None:
    records = every_record()
    write_log(tmp_path / "flight", records)
    (tmp_path / "flight" / "metadata.yaml").unlink()
    report = recover_flight_log(tmp_path / "flight")
    assert report.dropped_bytes == 0
    with open_flight_log(tmp_path / "flight") as log:
        assert list(log.records()) == records


def test_recovery_refuses_a_bag_that_is_still_being_recorded(tmp_path: Path) -> None:
    with FlightRecorder.open(tmp_path / "flight", CONFIG, flush_interval_s=3600) as rec:
        record(rec, every_record()[0])
        rec.flush()
        with pytest.raises(FlightLogError, match="is still being recorded by a running process"):
            recover_flight_log(tmp_path / "flight")
    assert recover_flight_log(tmp_path / "flight").already_complete


def test_recovery_is_idempotent_and_survives_its_own_interruption(tmp_path: Path) -> None:
    records = every_record()
    write_log(tmp_path / "flight", records)
    (tmp_path / "flight" / "metadata.yaml").unlink()
    # What a recovery killed half-way leaves: its work folder, no metadata.yaml.
    (tmp_path / "flight" / "flight.recovered").mkdir()
    (tmp_path / "flight" / "flight.recovered" / "junk").write_bytes(b"half")
    assert not recover_flight_log(tmp_path / "flight").already_complete
    assert recover_flight_log(tmp_path / "flight").already_complete
    assert sorted(p.name for p in (tmp_path / "flight").iterdir()) == [
        "flight.mcap",
        "flight.recovered.mcap",
        "metadata.yaml",
    ]
    with open_flight_log(tmp_path / "flight") as log:
        assert list(log.records()) == records


def test_opening_an_unfinished_bag_without_recovery_names_the_recover_command(tmp_path: Path) -> None:
    bag = tmp_path / "flight"
    write_log(bag, every_record())
    (bag / "metadata.yaml").unlink()
    with pytest.raises(FlightLogError, match=f"run `edge log recover {bag}`"):
        open_flight_log(bag, recover=False)


CHILD = r"""
import sys, time
from edge.core.types import AltitudeEstimate, ImuReading
from edge.service.recorder import FlightRecorder

rec = FlightRecorder.open(sys.argv[1], "kill test config", flush_interval_s=1.0)
print("recording", flush=True)
i, next_tick = 0, time.monotonic()
while True:  # a 50 Hz control loop that records until it is killed
    t = time.monotonic_ns()
    rec.record_input(ImuReading(t, (float(i), 0.5 * i, -9.80665), (0.001 * i, 0.0, 0.0)))
    cov = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, float(i)))
    rec.record_altitude(AltitudeEstimate(t, 0.01 * i, 0.1, 0.0, cov, True, i % 2 == 0))
    i += 1
    next_tick += 0.02
    time.sleep(max(0.0, next_tick - time.monotonic()))
"""


@pytest.mark.slow
def test_a_flight_killed_with_sigkill_reads_back_up_to_its_last_flush(tmp_path: Path) -> None:
    bag = tmp_path / "flight"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(bag)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "recording"
        time.sleep(2.5)
        kill_t_ns = time.monotonic_ns()  # CLOCK_MONOTONIC: the child's t_ns are on the same clock
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait()
    assert child.returncode == -signal.SIGKILL
    assert not (bag / "metadata.yaml").exists()

    with open_flight_log(bag) as log:
        assert log.recovered
        assert log.config_text == "kill test config"
        records = list(log.records())
    imu = [r for r in records if isinstance(r, ImuReading)]
    alt = [r for r in records if isinstance(r, AltitudeEstimate)]
    assert len(imu) == len(alt) > 0
    for i, (a, b) in enumerate(zip(imu, alt, strict=True)):
        # Nothing read back is corrupt: every tick, in order, with exactly the values written.
        assert a == ImuReading(a.t_ns, (float(i), 0.5 * i, -9.80665), (0.001 * i, 0.0, 0.0))
        assert b == AltitudeEstimate(
            a.t_ns,
            0.01 * i,
            0.1,
            0.0,
            ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, float(i))),
            True,
            i % 2 == 0,
        )
    assert all(x.t_ns < y.t_ns for x, y in itertools.pairwise(imu))
    assert imu[-1].t_ns >= kill_t_ns - 1_000_000_000, (
        f"last record read back is {(kill_t_ns - imu[-1].t_ns) / 1e9:.3f} s older than the kill"
    )
