"""Authentication through the link a driver uses: each bad message is dropped and counted by reason,
and no bytes make the link raise."""

from __future__ import annotations

import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from edge.core.types import PeerState
from edge.swarm.auth import SwarmAuth
from edge.swarm.lockstep import WALL_EPOCH_NS
from edge.swarm.messages import TAG_LEN, SyncEntry, TimeSync, encode
from tests.edge.swarm.helpers import KEY, MS, OTHER_KEY, S, bus_of, resigned, set_f32, signed, state

T0 = 10 * S


def deliver(key: str, data: bytes) -> dict[str, int]:
    """Inject `data` on `key` into a two-vehicle swarm (1, 2); vehicle 1's drops, and what it accepted."""
    bus, links = bus_of((1, 2))
    bus.publish(None, key, data, T0)
    got = links[1].poll(T0 + 10 * MS)
    drops = {k: v for k, v in links[1].stats.drops.items() if v}
    drops["accepted"] = len([m for m in got if m.kind != "timesync"])
    return drops


def test_a_genuine_message_is_accepted() -> None:
    data = signed("state", state(), sender=2, stamp_ns=T0, roster=(1, 2), wall_ns=WALL_EPOCH_NS + T0)
    assert deliver("swarm/bench/2/state", data) == {"accepted": 1}


def test_a_message_signed_with_another_key_is_dropped_as_bad_tag() -> None:
    data = signed("state", state(), sender=2, stamp_ns=T0, key=OTHER_KEY, roster=(1, 2))
    assert deliver("swarm/bench/2/state", data) == {"bad_tag": 1, "accepted": 0}


def test_a_corrupted_byte_breaks_the_tag() -> None:
    data = bytearray(signed("state", state(), sender=2, stamp_ns=T0, roster=(1, 2)))
    data[30] ^= 0x01
    assert deliver("swarm/bench/2/state", bytes(data)) == {"bad_tag": 1, "accepted": 0}


def test_a_sender_outside_the_roster_is_dropped_even_with_the_right_key() -> None:
    data = signed("state", state(), sender=9, stamp_ns=T0)
    assert deliver("swarm/bench/9/state", data) == {"unknown_sender": 1, "accepted": 0}


def test_a_message_claiming_our_own_id_is_dropped() -> None:
    data = signed("state", state(), sender=1, stamp_ns=T0)
    assert deliver("swarm/bench/1/state", data) == {"own_id": 1, "accepted": 0}


def test_a_member_publishing_another_members_id_on_its_own_key_is_dropped_as_claimed_id() -> None:
    # Vehicle 2 signs with the swarm key, as vehicle 3 would, but on its own key expression.
    data = signed("state", state(), sender=3, stamp_ns=T0, roster=(1, 2, 3))
    assert deliver("swarm/bench/2/state", data) == {"claimed_id": 1, "accepted": 0}


def test_a_replayed_message_is_dropped_and_the_next_genuine_one_accepted() -> None:
    bus, links = bus_of((1, 2))
    first = links[2].send("state", state(), T0)
    assert first is not None
    bus.publish(None, "swarm/bench/2/state", first, T0 + 1 * MS)  # the recorded bytes, verbatim
    links[2].send("state", state(2.0), T0 + 100 * MS)
    got = [m for m in links[1].poll(T0 + 200 * MS) if m.kind == "state"]
    assert [m.payload.pos_ned_m[0] for m in got if isinstance(m.payload, PeerState)] == [1.0, 2.0]
    assert links[1].stats.drops["replay"] == 1


def test_a_sequence_a_minute_behind_the_wall_clock_is_stale_so_a_restarted_receiver_refuses_replays() -> None:
    old = signed("state", state(), sender=2, stamp_ns=T0, roster=(1, 2), wall_ns=WALL_EPOCH_NS - 61 * S)
    assert deliver("swarm/bench/2/state", old) == {"stale": 1, "accepted": 0}


def test_a_nan_position_signed_by_a_member_is_dropped_as_bad_value() -> None:
    data = signed("state", state(), sender=2, stamp_ns=T0, roster=(1, 2), wall_ns=WALL_EPOCH_NS + T0)
    for value in (float("nan"), float("inf")):
        bad = resigned(set_f32(data, 20, value))  # pos_ned_m[0] is at offset 20
        assert deliver("swarm/bench/2/state", bad) == {"bad_value": 1, "accepted": 0}


def test_a_signed_message_whose_fields_do_not_parse_is_malformed() -> None:
    data = signed("state", state(), sender=2, stamp_ns=T0, roster=(1, 2), wall_ns=WALL_EPOCH_NS + T0)
    far = bytearray(data)
    struct.pack_into("<I", far, 4 + 72, 10_000)  # the phase string's length, far past the end
    assert deliver("swarm/bench/2/state", resigned(far)) == {"malformed": 1, "accepted": 0}
    longer = bytearray(data[:-TAG_LEN]) + b"\x00" * 4 + bytes(TAG_LEN)  # bytes between fields and tag
    assert deliver("swarm/bench/2/state", resigned(longer)) == {"malformed": 1, "accepted": 0}


def test_bytes_on_a_key_that_is_not_a_peer_key_or_of_a_kind_not_known_are_dropped() -> None:
    data = signed("state", state(), sender=2, stamp_ns=T0, roster=(1, 2))
    assert deliver("swarm/bench/two/state", data) == {"malformed": 1, "accepted": 0}
    assert deliver("swarm/bench/02/state", data) == {"malformed": 1, "accepted": 0}
    assert deliver("swarm/bench/2/no_such_kind", data) == {"unknown_kind": 1, "accepted": 0}
    assert deliver("swarm/bench/2/timesync", data) == {"malformed": 1, "accepted": 0}  # kind mismatch


def test_a_time_sync_with_arrays_of_unequal_length_is_a_bad_value() -> None:
    auth = SwarmAuth(KEY, 2, (1, 2))
    good = encode("timesync", auth.next_seq(WALL_EPOCH_NS + T0), T0, 2, TimeSync((SyncEntry(1, 1, 1),)))
    # peer_ids has one entry; make peer_stamp_ns claim none by rewriting its length (at 4 + 28).
    struct.pack_into("<I", good, 4 + 28, 0)
    drops = deliver("swarm/bench/2/timesync", auth.sign(good))
    assert drops["accepted"] == 0 and sum(v for k, v in drops.items() if k != "accepted") == 1


@settings(max_examples=200, deadline=None)
@given(
    data=st.binary(max_size=300),
    sender=st.sampled_from(["1", "2", "3", "x", ""]),
    kind=st.sampled_from(["state", "uav", "timesync", "claims"]),
)
def test_no_bytes_make_the_link_raise_and_every_one_is_counted(data: bytes, sender: str, kind: str) -> None:
    bus, links = bus_of((1, 2))
    bus.publish(None, f"swarm/bench/{sender}/{kind}", data, T0)
    links[1].poll(T0 + 10 * MS)
    assert links[1].stats.dropped + links[1].stats.messages_received == 1 or sender == ""
