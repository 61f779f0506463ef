"""MAVLink 2 signing: key files, signed traffic, and what is refused (unsigned, wrong key, replay)."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hil.mavlink.signing import (
    SIGNING_KEY_LEN,
    SigningGuard,
    SigningKeyError,
    apply_signing,
    load_signing_key,
    passphrase_to_key,
    signing_timestamp,
)

KEY = hashlib.sha256(b"bench secret").digest()
OTHER_KEY = hashlib.sha256(b"somebody else").digest()
T0 = signing_timestamp(1_800_000_000.0)


def heartbeat(mav: Any) -> bytes:
    packet: bytes = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav)
    return packet


def vehicle(require_signed: bool = True, **kwargs: Any) -> SigningGuard:
    """The vehicle's parser with signing on; the guard holds it as `.mav`."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    return apply_signing(mav, KEY, link_id=0, require_signed=require_signed, initial_timestamp=T0, **kwargs)


def ground_station(key: bytes | None = KEY, timestamp: int = T0 + 1000, link_id: int = 1) -> Any:
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        apply_signing(mav, key, link_id=link_id, require_signed=True, initial_timestamp=timestamp)
    return mav


# -- key files --------------------------------------------------------------------------------------------


def test_a_raw_32_byte_key_file_is_the_key(tmp_path: Path) -> None:
    raw = bytes(range(200, 232))
    (tmp_path / "k").write_bytes(raw)
    assert load_signing_key(tmp_path / "k") == raw


def test_a_hex_key_file_is_decoded(tmp_path: Path) -> None:
    (tmp_path / "k").write_text(KEY.hex().upper() + "\n")
    assert load_signing_key(tmp_path / "k") == KEY


def test_a_passphrase_file_is_hashed_like_mavproxy_signing_setup(tmp_path: Path) -> None:
    (tmp_path / "k").write_text("  bench-secret\n")
    # MAVProxy's passphrase_to_key: hashlib.sha256(passphrase).digest()
    assert load_signing_key(tmp_path / "k") == hashlib.sha256(b"bench-secret").digest()
    assert passphrase_to_key("bench-secret") == hashlib.sha256(b"bench-secret").digest()


def test_thirty_two_printable_characters_are_a_passphrase_not_a_raw_key(tmp_path: Path) -> None:
    (tmp_path / "k").write_bytes(b"q" * SIGNING_KEY_LEN)
    assert load_signing_key(tmp_path / "k") == passphrase_to_key("q" * SIGNING_KEY_LEN)


def test_a_missing_key_file_is_reported_with_its_path(tmp_path: Path) -> None:
    with pytest.raises(SigningKeyError, match=r"absent\.key: signing key file not found"):
        load_signing_key(tmp_path / "absent.key")


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (b"\xff" * 31, "31 bytes of binary data; a raw key must be exactly 32 bytes"),
        (b"\xff" * 33, "33 bytes of binary data"),
        (b"", "empty signing key file"),
        (b"\n  \n", "empty signing key file"),
        (b"one\ntwo\n", "2 lines"),
        (b"ab" * 31 + b"\n", "hex key has 62 digits, expected 64"),
    ],
)
def test_a_bad_key_file_says_what_is_wrong(tmp_path: Path, content: bytes, problem: str) -> None:
    path = tmp_path / "bad.key"
    path.write_bytes(content)
    with pytest.raises(SigningKeyError) as err:
        load_signing_key(path)
    assert str(err.value).startswith(f"{path}: ")
    assert problem in str(err.value)


def test_apply_signing_refuses_a_key_of_the_wrong_length() -> None:
    with pytest.raises(SigningKeyError, match="31 bytes, expected 32"):
        apply_signing(mavlink.MAVLink(None, 1, 1), KEY[:31], link_id=0, require_signed=True)


@pytest.mark.parametrize("link_id", [-1, 256])
def test_apply_signing_refuses_a_link_id_outside_a_byte(link_id: int) -> None:
    with pytest.raises(ValueError, match=str(link_id)):
        apply_signing(mavlink.MAVLink(None, 1, 1), KEY, link_id=link_id, require_signed=True)


def test_signing_timestamps_count_10_us_since_2015() -> None:
    assert signing_timestamp(1420070400.0) == 0
    assert signing_timestamp(1420070401.5) == 150_000
    assert signing_timestamp(0.0) == 0


# -- signed traffic ---------------------------------------------------------------------------------------


def test_signed_traffic_from_the_ground_station_is_accepted() -> None:
    guard = vehicle()
    gcs = ground_station()
    msgs = guard.parse(heartbeat(gcs) + heartbeat(gcs))
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "HEARTBEAT"]
    assert all(m._signed for m in msgs)
    assert guard.good_signatures == 2
    assert guard.refused == 0


def test_the_vehicle_signs_what_it_sends_with_its_link_id_and_timestamp() -> None:
    packet = heartbeat(vehicle().mav)
    assert packet[2] & mavlink.MAVLINK_IFLAG_SIGNED
    assert packet[-13] == 0  # link_id
    assert int.from_bytes(packet[-12:-6], "little") == T0
    gcs = ground_station()
    msg = gcs.parse_char(packet)
    assert msg is not None and msg._signed


def test_unsigned_traffic_is_refused_when_signing_is_required() -> None:
    guard = vehicle(require_signed=True)
    assert guard.parse(heartbeat(ground_station(key=None))) == []
    assert guard.refused_unsigned == 1
    assert guard.refused_by_msgid[mavlink.MAVLINK_MSG_ID_HEARTBEAT] == 1


def test_unsigned_traffic_is_accepted_when_signing_is_not_required() -> None:
    guard = vehicle(require_signed=False)
    [msg] = guard.parse(heartbeat(ground_station(key=None)))
    assert msg.get_type() == "HEARTBEAT" and not msg._signed
    assert guard.accepted_unsigned == 1
    assert guard.refused == 0


def test_listed_message_ids_pass_unsigned_like_ardupilot_radio_status() -> None:
    guard = vehicle(accept_unsigned_ids={mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
    gcs = ground_station(key=None)
    radio = mavlink.MAVLink_radio_status_message(200, 190, 100, 40, 30, 0, 0).pack(gcs)
    msgs = guard.parse(radio + heartbeat(gcs))
    assert [m.get_type() for m in msgs] == ["RADIO_STATUS"]
    assert guard.refused_unsigned == 1


@pytest.mark.parametrize("require_signed", [True, False])
def test_a_wrong_key_is_refused_whether_or_not_signing_is_required(require_signed: bool) -> None:
    guard = vehicle(require_signed=require_signed)
    assert guard.parse(heartbeat(ground_station(key=OTHER_KEY))) == []
    assert guard.refused_bad_signature == 1
    assert guard.accepted_unsigned == 0


def test_a_replayed_packet_is_refused() -> None:
    guard = vehicle()
    packet = heartbeat(ground_station())
    assert len(guard.parse(packet)) == 1
    assert guard.parse(packet) == []
    assert guard.refused_bad_signature == 1


def test_a_new_stream_more_than_a_minute_behind_is_refused() -> None:
    guard = vehicle()
    stale = ground_station(timestamp=T0 - 61 * 100_000)
    assert guard.parse(heartbeat(stale)) == []
    assert guard.refused_bad_signature == 1


def test_messages_around_a_refused_packet_are_kept() -> None:
    guard = vehicle()
    good = ground_station()
    stream = heartbeat(good) + heartbeat(ground_station(key=None)) + heartbeat(good)
    assert [m.get_type() for m in guard.parse(stream)] == ["HEARTBEAT", "HEARTBEAT"]
    assert guard.refused == 1


def test_a_forged_far_future_packet_does_not_lock_out_the_genuine_stream() -> None:
    guard = vehicle()
    # Same link id, sysid and compid as the genuine ground station, wrong key, timestamp years ahead.
    forger = ground_station(key=OTHER_KEY, timestamp=T0 + 10**12)
    genuine = ground_station()
    assert guard.parse(heartbeat(forger)) == []
    assert len(guard.parse(heartbeat(genuine))) == 1


def test_a_corrupt_packet_still_raises_and_parsing_goes_on_after_it() -> None:
    guard = vehicle()
    good = ground_station()
    corrupt = bytearray(heartbeat(good))
    corrupt[12] ^= 0xFF  # a payload byte: the CRC no longer matches
    with pytest.raises(mavlink.MAVError, match="CRC"):
        guard.parse(bytes(corrupt) + heartbeat(good))
    assert [m.get_type() for m in guard.parse(b"")] == ["HEARTBEAT"]


# -- the pymavlink behaviour the server has to handle (guards against a pymavlink upgrade changing it) -----


def test_a_bare_parser_raises_mav_error_for_a_refused_packet() -> None:
    guard = vehicle()
    with pytest.raises(mavlink.MAVError, match="Invalid signature"):
        guard.mav.parse_char(heartbeat(ground_station(key=None)))
    assert guard.refused_unsigned == 1


def test_a_bare_parser_with_no_callback_refuses_unsigned_without_counting() -> None:
    mav = mavlink.MAVLink(None, 1, 1)
    mav.signing.secret_key = KEY
    with pytest.raises(mavlink.MAVError, match="Invalid signature"):
        mav.parse_char(heartbeat(ground_station(key=None)))
    assert (mav.signing.reject_count, mav.signing.unsigned_count, mav.signing.badsig_count) == (0, 0, 0)


def test_parse_buffer_raises_at_a_refused_packet_and_drops_what_it_had_decoded() -> None:
    veh = vehicle().mav
    good = ground_station()
    stream = heartbeat(good) + heartbeat(ground_station(key=None)) + heartbeat(good)
    with pytest.raises(mavlink.MAVError):
        veh.parse_buffer(stream)
    # The first heartbeat is gone with the exception; the third is still buffered.
    msg = veh.parse_char(b"")
    assert msg is not None and msg.get_type() == "HEARTBEAT"
    assert veh.parse_char(b"") is None


def test_robust_parsing_turns_a_refused_packet_into_bad_data() -> None:
    veh = vehicle().mav
    veh.robust_parsing = True
    [msg] = veh.parse_buffer(heartbeat(ground_station(key=None)))
    assert msg.get_type() == "BAD_DATA"
    assert msg.reason == "Invalid signature"
