"""MAVLink 2 signing: signed traffic is served and answered signed; unsigned, forged, replayed are refused."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hil.errors import ConfigError
from hil.mavlink.signing import passphrase_to_key, signing_timestamp
from tests.hil.mavlink.server_harness import Bench, Client

KEY = passphrase_to_key("bench secret")
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
CLIENT_TS = signing_timestamp(1_765_600_000.0)  # a peer signing with a wall clock in Dec 2025


def arm(client: Client) -> bytes:
    return client.encode(mavlink.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))


def strict_parser(timestamp: int) -> mavlink.MAVLink:
    """A peer that accepts only correctly signed packets, with its own clock at `timestamp`."""
    mav = mavlink.MAVLink(None, 255, 190)
    mav.signing.secret_key = KEY
    mav.signing.timestamp = timestamp
    return mav


def test_signed_command_is_acked_with_a_signed_ack() -> None:
    bench = Bench(signing_key=KEY, require_signing=True)
    gcs = bench.client(signing_key=KEY, signing_timestamp=CLIENT_TS)
    gcs.send_bytes(arm(gcs))
    ack = gcs.ack_for(ARM)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert ack.get_signed()


def test_unsigned_command_is_refused_and_counted_when_signing_is_required() -> None:
    bench = Bench(signing_key=KEY, require_signing=True)
    plain = bench.client()
    plain.send_bytes(arm(plain))
    assert bench.ap.called("arm") == []
    assert bench.server.counters().refused_unsigned == 1
    signed = bench.client(signing_key=KEY, signing_timestamp=CLIENT_TS)
    signed.send_bytes(arm(signed))
    assert signed.ack_for(ARM).result == mavlink.MAV_RESULT_ACCEPTED


def test_a_packet_signed_with_another_key_is_refused() -> None:
    bench = Bench(signing_key=KEY, require_signing=True)
    intruder = bench.client(signing_key=passphrase_to_key("guess"), signing_timestamp=CLIENT_TS)
    intruder.send_bytes(arm(intruder))
    assert bench.ap.called("arm") == []
    assert bench.server.counters().bad_signature == 1


def test_a_replayed_packet_is_refused() -> None:
    bench = Bench(signing_key=KEY, require_signing=True)
    gcs = bench.client(signing_key=KEY, signing_timestamp=CLIENT_TS)
    data = arm(gcs)
    gcs.send_bytes(data)
    gcs.send_bytes(data)
    assert len(bench.ap.called("arm")) == 1
    assert bench.server.counters().bad_signature == 1


def test_a_forged_far_future_timestamp_does_not_lock_out_the_genuine_sender() -> None:
    bench = Bench(signing_key=KEY, require_signing=True)
    gcs = bench.client(signing_key=KEY, signing_timestamp=CLIENT_TS)
    gcs.send_bytes(arm(gcs))
    forged = bytearray(arm(gcs))
    # Same link, sysid and compid, timestamp pushed far ahead, signature garbage.
    forged[-12:-6] = (2**47).to_bytes(6, "little")
    forged[-6:] = b"\x00" * 6
    gcs.send_bytes(bytes(forged))
    gcs.send_bytes(arm(gcs))
    assert len(bench.ap.called("arm")) == 2
    assert bench.server.counters().bad_signature == 1


def test_unsigned_packets_are_taken_when_a_key_is_set_but_not_required_and_replies_are_signed() -> None:
    bench = Bench(signing_key=KEY, require_signing=False)
    plain = bench.client()
    plain.send_bytes(arm(plain))
    ack = plain.ack_for(ARM)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert ack.get_header().incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED


def test_outgoing_timestamps_follow_a_wall_clock_peer_so_a_strict_peer_accepts_them() -> None:
    bench = Bench(signing_key=KEY, require_signing=True)
    gcs = bench.client(signing_key=KEY, signing_timestamp=CLIENT_TS)
    gcs.send_bytes(arm(gcs))
    gcs.inbox.clear()
    bench.run(1.0)
    peer = strict_parser(CLIENT_TS)
    decoded = [m for d in gcs.inbox for m in (peer.parse_buffer(d) or [])]
    assert any(m.get_type() == "HEARTBEAT" for m in decoded)
    assert all(m.get_signed() for m in decoded)


def test_require_signing_without_a_key_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="require_signing needs a signing key"):
        Bench(require_signing=True)
