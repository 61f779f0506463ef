"""Bad bytes on a link are counted and skipped, and the command behind them still gets its ACK."""

from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.hil.mavlink.server_harness import Bench, Client

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def arm_bytes(client: Client) -> bytes:
    return client.encode(mavlink.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))


def heartbeat_bytes(client: Client) -> bytes:
    return client.encode(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))


def test_garbage_datagram_is_counted_and_a_later_command_is_acked() -> None:
    bench = Bench()
    gcs = bench.client()
    gcs.send_bytes(b"\x00\x11 not mavlink at all \xfd\x07\xff\xfe")
    c = bench.server.counters()
    assert c.garbage_bytes > 0
    assert c.rx_messages == 0
    gcs.send_bytes(arm_bytes(gcs))
    assert gcs.ack_for(ARM).result == mavlink.MAV_RESULT_ACCEPTED


def test_garbage_before_a_command_in_the_same_datagram_does_not_hide_it() -> None:
    bench = Bench()
    gcs = bench.client()
    gcs.send_bytes(b"\x01\x02\x03garbage" + arm_bytes(gcs))
    assert gcs.ack_for(ARM).result == mavlink.MAV_RESULT_ACCEPTED
    assert bench.server.counters().garbage_bytes == 10


def test_truncated_frame_is_counted_and_the_next_command_is_acked() -> None:
    bench = Bench()
    gcs = bench.client()
    gcs.send_bytes(arm_bytes(gcs)[:20])
    assert bench.server.counters().truncated_frames == 1
    gcs.send_bytes(arm_bytes(gcs))
    assert gcs.ack_for(ARM).result == mavlink.MAV_RESULT_ACCEPTED


def test_truncated_frame_on_a_stream_link_does_not_swallow_the_frame_after_it() -> None:
    bench = Bench()
    gcs = bench.client(datagrams=False)
    gcs.send_bytes(arm_bytes(gcs)[:25])
    assert gcs.ack_for(ARM) is None
    gcs.send_bytes(arm_bytes(gcs))
    assert gcs.ack_for(ARM).result == mavlink.MAV_RESULT_ACCEPTED
    c = bench.server.counters()
    assert c.truncated_frames == 1
    assert c.bad_crc == 0


def test_stream_link_reassembles_a_frame_split_across_reads() -> None:
    bench = Bench()
    gcs = bench.client(datagrams=False)
    data = arm_bytes(gcs)
    for i in range(0, len(data), 7):
        gcs.send_bytes(data[i : i + 7])
    assert gcs.ack_for(ARM).result == mavlink.MAV_RESULT_ACCEPTED
    assert bench.server.counters().garbage_bytes == 0


def test_wrong_crc_is_counted_and_a_valid_command_after_it_is_acked() -> None:
    bench = Bench()
    gcs = bench.client()
    bad = bytearray(arm_bytes(gcs))
    bad[-1] ^= 0x5A
    gcs.send_bytes(bytes(bad) + arm_bytes(gcs))
    acks = gcs.of_type("COMMAND_ACK")
    assert len(acks) == 1
    assert acks[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert bench.server.counters().bad_crc == 1


def test_corrupted_payload_byte_fails_the_crc_and_is_not_acted_on() -> None:
    bench = Bench()
    gcs = bench.client()
    bad = bytearray(arm_bytes(gcs))
    bad[15] ^= 0x01
    gcs.send_bytes(bytes(bad))
    assert gcs.ack_for(ARM) is None
    assert bench.ap.called("arm") == []
    assert bench.server.counters().bad_crc == 1


def test_unknown_message_id_is_counted_and_skipped() -> None:
    bench = Bench()
    gcs = bench.client()
    gcs.send_bytes(heartbeat_bytes(gcs))
    unknown = bytearray(heartbeat_bytes(gcs))
    unknown[7:10] = (0x39, 0x30, 0x00)  # message id 12345 is in no dialect
    gcs.send_bytes(bytes(unknown) + arm_bytes(gcs))
    assert bench.server.counters().unknown_msgid == 1
    assert gcs.ack_for(ARM).result == mavlink.MAV_RESULT_ACCEPTED


def test_mavlink1_frames_are_understood() -> None:
    bench = Bench()
    gcs = bench.client()
    data = mavlink.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(
        gcs.mav, force_mavlink1=True
    )
    assert data[0] == 0xFE
    gcs.send_bytes(data)
    assert gcs.ack_for(ARM).result == mavlink.MAV_RESULT_ACCEPTED


def test_several_frames_in_one_datagram_are_all_handled() -> None:
    bench = Bench()
    gcs = bench.client()
    gcs.send_bytes(heartbeat_bytes(gcs) + arm_bytes(gcs) + heartbeat_bytes(gcs))
    assert len(bench.ap.called("heartbeat_from")) == 2
    assert gcs.ack_for(ARM).result == mavlink.MAV_RESULT_ACCEPTED
    assert bench.server.counters().rx_messages == 3


def test_a_link_that_fails_to_send_does_not_stop_the_others() -> None:
    bench = Bench()

    def broken(_data: bytes) -> None:
        raise OSError("connection reset")

    bench.server.add_channel(broken)
    gcs = bench.client()
    gcs.send_bytes(arm_bytes(gcs))
    assert gcs.ack_for(ARM).result == mavlink.MAV_RESULT_ACCEPTED
    assert bench.server.counters().send_errors >= 1


def test_a_handler_error_is_contained_and_counted() -> None:
    bench = Bench()

    def explode(*_args: object) -> None:
        raise RuntimeError("autopilot bug")

    bench.ap.heartbeat_from = explode  # type: ignore[method-assign,assignment]
    gcs = bench.client()
    gcs.send_bytes(heartbeat_bytes(gcs) + arm_bytes(gcs))
    assert bench.server.counters().handler_errors == 1
    assert gcs.ack_for(ARM).result == mavlink.MAV_RESULT_ACCEPTED


@settings(max_examples=150, deadline=None)
@given(junk=st.binary(min_size=0, max_size=300), split=st.integers(min_value=0, max_value=400))
def test_any_junk_before_a_command_datagram_never_raises_and_the_command_gets_through(
    junk: bytes, split: int
) -> None:
    bench = Bench()
    gcs = bench.client()
    gcs.send_bytes(junk[:split])
    gcs.send_bytes(junk[split:])
    gcs.send_bytes(arm_bytes(gcs))
    assert gcs.ack_for(ARM) is not None


def test_a_long_run_of_random_noise_with_commands_loses_none_of_them_on_a_datagram_link() -> None:
    rng = random.Random(20261213)
    bench = Bench()
    gcs = bench.client()
    for _ in range(300):
        noise = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 80)))
        gcs.send_bytes(noise + arm_bytes(gcs))
    assert len(gcs.of_type("COMMAND_ACK")) == 300
    c = bench.server.counters()
    assert c.garbage_bytes > 0
    assert c.handler_errors == 0
