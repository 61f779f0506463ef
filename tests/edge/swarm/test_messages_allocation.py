"""The allocation's peer messages: claims (the auction) and target observations (the target map) round-trip,
travel the lockstep link signed and on the receiver's clock, and bad ones are refused or dropped, counted."""

from __future__ import annotations

import math
import struct
from importlib import resources
from typing import Any

import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from edge.core.allocation import Claim, ClaimSet, Refutation
from edge.core.types import Cov3, GeoObservation
from edge.swarm.kinds import KINDS
from edge.swarm.lockstep import WALL_EPOCH_NS
from edge.swarm.messages import BadValueError, TargetReports, decode, encode
from tests.edge.swarm.helpers import MS, S, bus_of, resigned, set_f32, signed

T0 = 2 * S
COV: Cov3 = ((0.25, 0.05, 0.0), (0.05, 0.36, 0.0), (0.0, 0.0, 0.01))


def obs(sender: int = 2, seq: int = 7, t_ns: int = 500, track_id: int = 0) -> GeoObservation:
    return GeoObservation(t_ns, sender, seq, (10.0, -4.5, 0.0), COV, 0.875, track_id)


def test_claims_round_trip_exactly_prices_in_float64() -> None:
    c = ClaimSet(4, 3, (Claim(2**40 + 1, 1234.56789012345, 3), Claim(5, 0.0, 65535)), (9, 2**33))
    data = bytes(encode("claims", 1, 900, 3, c))
    assert decode("claims", data) == c
    assert len(data) == 118
    eight = ClaimSet(1, 1, tuple(Claim(i, 1.0, 1) for i in range(8)))
    assert len(encode("claims", 1, 1, 1, eight)) == 206  # 8 targets: 1 kB/s at 5 rounds a second
    assert decode("claims", bytes(encode("claims", 1, 900, 3, ClaimSet(0, 0, ())))) == ClaimSet(0, 0, ())


def test_refutations_round_trip_in_the_claims_16_bytes_each() -> None:
    base = ClaimSet(4, 3, (Claim(5, 1.5, 3),), (9,))
    two = ClaimSet(4, 3, base.claims, base.serviced, (Refutation(2**40 + 1, 0.0), Refutation(7, 12.625)))
    data = bytes(encode("claims", 1, 900, 3, two))
    assert decode("claims", data) == two
    assert len(data) == len(encode("claims", 1, 900, 3, base)) + 4 + 2 * 16  # 4: alignment to 8


@pytest.mark.parametrize("bad", [math.nan, math.inf, -0.5])
def test_a_refutation_age_that_is_not_a_finite_non_negative_number_is_refused_both_ways(bad: float) -> None:
    with pytest.raises(BadValueError, match=r"claims\.refuted: track 7's age"):
        encode("claims", 1, 1, 1, ClaimSet(1, 1, (), (), (Refutation(7, bad),)))
    bus, links = bus_of((1, 2))
    good = signed(
        "claims", ClaimSet(1, 1, (), (), (Refutation(7, 0.25),)), sender=2, stamp_ns=T0, roster=(1, 2)
    )
    bad_wire = bytearray(good)
    struct.pack_into("<d", bad_wire, len(bad_wire) - 6 - 8, bad)  # the age: the last field before the tag
    bus.publish(None, "swarm/bench/2/claims", resigned(bad_wire), T0)
    assert [m.kind for m in links[1].poll(T0 + 10 * MS) if m.kind != "timesync"] == []
    assert links[1].stats.drops["bad_value"] == 1


def test_claims_with_a_refutation_replayed_or_cut_short_are_dropped_and_counted() -> None:
    bus, links = bus_of((1, 2))
    wire = signed(
        "claims", ClaimSet(1, 1, (), (), (Refutation(7, 0.25),)), sender=2, stamp_ns=T0, roster=(1, 2)
    )
    bus.publish(None, "swarm/bench/2/claims", wire, T0)
    bus.publish(None, "swarm/bench/2/claims", wire, T0 + MS)  # the same bytes again
    later = signed(
        "claims",
        ClaimSet(1, 1, (), (), (Refutation(7, 0.5),)),
        sender=2,
        stamp_ns=T0 + MS,
        roster=(1, 2),
        wall_ns=WALL_EPOCH_NS + MS,
    )
    short = resigned(bytes(later[:-14]) + bytes(later[-6:]))  # the age's 8 bytes cut out, signed again
    bus.publish(None, "swarm/bench/2/claims", short, T0 + 2 * MS)
    got = [m for m in links[1].poll(T0 + 10 * MS) if m.kind == "claims"]
    assert [m.payload for m in got] == [ClaimSet(1, 1, (), (), (Refutation(7, 0.25),))]
    drops = links[1].stats.drops
    assert (drops["replay"], drops["malformed"]) == (1, 1)


def test_target_observations_round_trip_with_the_sender_as_observer() -> None:
    r = TargetReports((obs(), obs(seq=8, track_id=(2 << 32) | 7)))
    got = decode("targets", bytes(encode("targets", 1, 900, 2, r)))
    assert isinstance(got, TargetReports) and len(got.observations) == 2
    o = got.observations[1]
    assert (o.observer_id, o.seq, o.track_id, o.t_ns, o.pos_ned_m) == (
        2,
        8,
        (2 << 32) | 7,
        500,
        (10.0, -4.5, 0.0),
    )
    assert o.cov_m2[1][1] == pytest.approx(0.36, rel=1e-3) and o.confidence == 0.875


@pytest.mark.parametrize("bad", [math.nan, math.inf, -1.0])
def test_a_claim_price_that_is_not_a_finite_non_negative_number_is_refused_when_sent(bad: float) -> None:
    with pytest.raises(BadValueError, match="prices_s"):
        encode("claims", 1, 1, 1, ClaimSet(1, 1, (Claim(1, bad, 1),)))


def test_an_observation_with_nan_or_of_another_observer_is_refused_when_sent() -> None:
    nan = GeoObservation(1, 2, 1, (math.nan, 0.0, 0.0), COV)
    with pytest.raises(BadValueError, match="not finite"):
        encode("targets", 1, 1, 2, TargetReports((nan,)))
    with pytest.raises(BadValueError, match="observation by 3 sent as 2"):
        encode("targets", 1, 1, 2, TargetReports((obs(sender=3),)))


def test_over_the_link_claims_arrive_as_sent_and_observation_times_on_the_receiver_clock() -> None:
    _, links = bus_of((1, 2))
    t0 = 5 * S
    links[2].send("claims", ClaimSet(1, 2, (Claim(3, 1.5, 2),)), t0)
    links[2].send("targets", TargetReports((obs(t_ns=t0 - 20 * MS),)), t0)
    got = {m.kind: m for m in links[1].poll(t0 + 10 * MS)}
    assert got["claims"].payload == ClaimSet(1, 2, (Claim(3, 1.5, 2),))
    rep = got["targets"].payload
    assert isinstance(rep, TargetReports)
    assert rep.observations[0].observer_id == 2
    assert rep.observations[0].t_ns == got["targets"].t_ns - 20 * MS  # the same offset as the stamp


def test_a_signed_observation_with_nan_is_dropped_as_a_bad_value() -> None:
    """A member who signs a NaN position: decoded, refused, counted; nothing reaches the core."""
    bus, links = bus_of((1, 2))
    wire = signed("targets", TargetReports((obs(t_ns=T0),)), sender=2, stamp_ns=T0, roster=(1, 2))
    bad = resigned(set_f32(wire, 48, math.nan))  # header 20, count 4, t_ns 8, seq 4 + 4 pad, track_id 8
    bus.publish(None, "swarm/bench/2/targets", bad, T0)
    assert [m.kind for m in links[1].poll(T0 + 10 * MS) if m.kind != "timesync"] == []
    assert links[1].stats.drops["bad_value"] == 1


def test_a_plain_ros2_typestore_decodes_claims_and_observations_from_the_published_definitions() -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    folder = resources.files("edge.service") / "msg"
    types = {}
    for entry in folder.iterdir():
        if entry.name.startswith("Peer") and entry.name.endswith(".msg"):
            types.update(
                get_types_from_msg(entry.read_text(), f"edge_msgs/msg/{entry.name.removesuffix('.msg')}")
            )
    store.register(types)
    claims = bytes(encode("claims", 5, 77, 3, ClaimSet(2, 1, (Claim(11, 2.5, 3),), (4,))))
    m: Any = store.deserialize_cdr(claims, KINDS["claims"].msgtype)
    assert (m.epoch, m.epoch_origin, m.target_ids.tolist(), m.prices_s.tolist(), m.winners.tolist()) == (
        2,
        1,
        [11],
        [2.5],
        [3],
    )
    data = bytes(encode("targets", 5, 900, 2, TargetReports((obs(),))))
    t: Any = store.deserialize_cdr(data, KINDS["targets"].msgtype)
    assert (t.observations[0].seq, t.observations[0].pos_ned_m.tolist()) == (7, [10.0, -4.5, 0.0])
