"""The flight recorder's swarm records: PeerState and PeerRange inputs round-trip exactly, a peer state is
logged when it arrived, and the peer messages' wire bytes and the link counters are in the bag."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from edge.core.types import PeerRange, PeerState
from edge.service.bagcodec import PeerLinkStatsSample, peer_wire_topic
from edge.service.flightlog import open_flight_log
from edge.service.recorder import FlightRecorder
from edge.swarm.messages import OwnState, encode

T0 = 1_234_000_000_000
COV = ((0.04, 0.001, 0.0), (0.001, 0.09, 0.0), (0.0, 0.0, 0.25))


def peer_state(t_ns: int, received_t_ns: int) -> PeerState:
    return PeerState(
        t_ns=t_ns,
        received_t_ns=received_t_ns,
        sent_t_ns=-7_000_000_123,  # the sender's clock can be anything
        vehicle_id=3,
        pos_ned_m=(1.0 / 3.0, -2.5, -3.25),
        vel_ned_mps=(0.1, 0.2, -0.3),
        pos_cov_m2=COV,
        vel_cov_m2s2=COV,
        yaw_rad=-1.25,
        phase="navigate",
        healthy=False,
    )


def test_peer_states_ranges_wire_bytes_and_link_counters_round_trip(tmp_path: Path) -> None:
    state = peer_state(T0 + 100, T0 + 130)
    rng = PeerRange(T0 + 110, 4, 12.375, 87)
    wire = bytes(encode("state", 77, -5, 2, OwnState((1, 2, 3), (0, 0, 0), COV, COV, 0.0, "x", True)))
    stats = PeerLinkStatsSample(T0 + 200, 10, 960, 9, 1000, (("bad_tag", 2), ("replay", 0)))
    with FlightRecorder.open(tmp_path / "bag", "[swarm]\n") as rec:
        rec.record_input(state)
        rec.record_input(rng)
        rec.record_peer_message(T0 + 120, "rx", "state", wire)
        rec.record_peer_message(T0 + 121, "tx", "state", wire)
        rec.record_peer_stats(stats)
    with open_flight_log(tmp_path / "bag") as fl:
        assert list(fl.records()) == [rng, state, stats]  # the state is logged at its arrival
        for direction, t in (("rx", T0 + 120), ("tx", T0 + 121)):
            ((_, t_log, m),) = list(fl.messages(peer_wire_topic(direction, "state")))
            assert t_log == t and (m.header.seq, m.header.sender_id, m.phase) == (77, 2, "x")
        raw = [
            (c.topic, bytes(data))
            for c, _, data in fl.reader.messages(
                [c for c in fl.reader.connections if c.topic == peer_wire_topic("rx", "state")]
            )
        ]
        assert raw == [("/edge/swarm/rx/state", wire)]  # the very bytes


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda r: r.record_peer_message(T0, "sideways", "state", b""), "direction"),
        (lambda r: r.record_peer_message(T0, "tx", "no_such_kind", b""), "kind"),
        (lambda r: r.record_input(PeerRange(T0, 70_000, 1.0)), "peer_id"),
    ],
)
def test_bad_swarm_records_are_refused_naming_the_field(tmp_path: Path, call: Any, match: str) -> None:
    with FlightRecorder.open(tmp_path / "bag", "") as rec, pytest.raises(ValueError, match=match):
        call(rec)
