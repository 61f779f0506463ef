"""Real ZenohPeerLink instances on loopback: explicit tcp endpoints, scouting off, real sockets."""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from edge.core.types import PeerState
from edge.swarm.config import RosterEntry, SwarmConfig
from edge.swarm.link import PeerMessage
from edge.swarm.messages import state_message_size
from edge.swarm.zenoh_link import PeerLinkError, ZenohPeerLink, zenoh_config
from tests.edge.swarm.helpers import KEY, OTHER_KEY, signed, state

pytestmark = pytest.mark.realtime


def free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def wait_for(cond: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def swarm_config(tmp_path: Path, vid: int, ports: dict[int, int], **kw: object) -> SwarmConfig:
    key_file = tmp_path / "swarm.key"
    key_file.write_text(KEY.hex() + "\n")
    roster = tuple(RosterEntry(i, f"tcp/127.0.0.1:{p}") for i, p in ports.items())
    return SwarmConfig(vehicle_id=vid, roster=roster, key_file=key_file, swarm_name="t", **kw)  # type: ignore[arg-type]


@pytest.fixture
def trio(tmp_path: Path) -> Iterator[dict[int, ZenohPeerLink]]:
    ports = dict(zip((1, 2, 3), free_ports(3), strict=True))
    links = {i: ZenohPeerLink(swarm_config(tmp_path, i, ports)) for i in ports}
    try:
        assert wait_for(lambda: all(link.connected_peers() == 2 for link in links.values()))
        yield links
    finally:
        for link in links.values():
            link.close()


def collect(
    links: dict[int, ZenohPeerLink], until: Callable[[dict[int, list[PeerMessage]]], bool]
) -> dict[int, list[PeerMessage]]:
    got: dict[int, list[PeerMessage]] = {i: [] for i in links}

    def step() -> bool:
        for i, link in links.items():
            got[i] += link.poll(time.monotonic_ns())
        return until(got)

    assert wait_for(step, 15.0), {i: len(v) for i, v in got.items()}
    return got


def warm_up(links: dict[int, ZenohPeerLink]) -> None:
    """Until every link has heard a state from every other: a connected session may not yet know its
    peers' subscriptions, and zenoh drops what it publishes before it does. Then drain, and forget what
    was sent."""
    heard: dict[int, set[int]] = {i: set() for i in links}

    def step() -> bool:
        for link in links.values():
            link.send("state", state(-1.0), time.monotonic_ns())
        for i, link in links.items():
            heard[i] |= {
                m.payload.vehicle_id
                for m in link.poll(time.monotonic_ns())
                if isinstance(m.payload, PeerState)
            }
        return all(len(h) == len(links) - 1 for h in heard.values())

    assert wait_for(step, 15.0), heard
    deadline = time.monotonic() + 0.5
    while time.monotonic() < deadline:
        for link in links.values():
            link.poll(time.monotonic_ns())
        time.sleep(0.02)
    for link in links.values():
        link.take_sent()


def test_three_daemons_exchange_their_states_over_zenoh(trio: dict[int, ZenohPeerLink]) -> None:
    warm_up(trio)
    for k in range(10):
        for i, link in trio.items():
            assert link.send("state", state(float(10 * i + k)), time.monotonic_ns()) is not None
        time.sleep(0.02)

    def states(ms: list[PeerMessage]) -> list[PeerState]:
        return [m.payload for m in ms if isinstance(m.payload, PeerState)]

    got = collect(trio, lambda g: all(len(states(v)) == 20 for v in g.values()))
    for i, ms in got.items():
        by_sender = {j: [s.pos_ned_m[0] for s in states(ms) if s.vehicle_id == j] for j in trio if j != i}
        assert by_sender == {j: [float(10 * j + k) for k in range(10)] for j in by_sender}
        for s in states(ms):
            assert s.t_ns <= s.received_t_ns and s.received_t_ns - s.t_ns < 500_000_000
        link = trio[i]
        assert link.stats.dropped == 0
        sent_states = [m for m in link.take_sent() if m.kind == "state"]
        assert len(sent_states) == 10 and all(
            len(m.wire) == state_message_size("navigate") for m in sent_states
        )


def plain_session(port: int) -> zenoh.Session:
    """A zenoh peer on zenoh's defaults (no link, no key) connecting to a link listening on `port`."""
    conf = zenoh.Config()
    for k, v in {
        "mode": "peer",
        "connect/endpoints": [f"tcp/127.0.0.1:{port}"],
        "listen/endpoints": [],
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
    }.items():
        conf.insert_json5(k, json.dumps(v))
    return zenoh.open(conf)


def test_forged_replayed_and_outsider_messages_from_a_real_socket_are_dropped_and_counted(
    tmp_path: Path,
) -> None:
    (p1,) = free_ports(1)
    link = ZenohPeerLink(swarm_config(tmp_path, 1, {1: p1, 2: free_ports(1)[0]}))
    intruder = plain_session(p1)
    try:
        assert wait_for(lambda: link.connected_peers() == 1)
        now = time.monotonic_ns()
        genuine = signed("state", state(), sender=2, stamp_ns=now, roster=(1, 2), wall_ns=time.time_ns())
        sends = [
            (
                "swarm/t/2/state",
                signed("state", state(), sender=2, stamp_ns=now, key=OTHER_KEY, roster=(1, 2)),
            ),
            ("swarm/t/9/state", signed("state", state(), sender=9, stamp_ns=now, wall_ns=time.time_ns())),
            ("swarm/t/2/state", genuine),
            ("swarm/t/2/state", genuine),  # replayed
            ("swarm/t/2/state", b"\x00" * 7),
        ]
        time.sleep(0.3)  # the intruder's declarations reach the link
        for key, data in sends:
            intruder.put(key, data)
        got: list[PeerMessage] = []

        def four_dropped() -> bool:
            got.extend(link.poll(time.monotonic_ns()))
            return link.stats.dropped >= 4

        assert wait_for(four_dropped, 5.0)
        assert [m.sender_id for m in got if m.kind == "state"] == [2]
        drops = {k: v for k, v in link.stats.drops.items() if v}
        assert drops == {"bad_tag": 1, "unknown_sender": 1, "replay": 1, "malformed": 1}
    finally:
        intruder.close()  # type: ignore[no-untyped-call]
        link.close()


def test_zenoh_connects_by_itself_to_a_peer_that_starts_later(tmp_path: Path) -> None:
    ports = dict(zip((1, 2), free_ports(2), strict=True))
    early = ZenohPeerLink(swarm_config(tmp_path, 1, ports))  # connects to 2, which is not up yet
    late: ZenohPeerLink | None = None
    try:
        time.sleep(1.0)
        late = ZenohPeerLink(swarm_config(tmp_path, 2, ports, connect=()), key=KEY)
        assert wait_for(lambda: early.connected_peers() == 1, 15.0)
    finally:
        early.close()
        if late is not None:
            late.close()


def test_the_session_is_peer_mode_with_scouting_off_and_a_lowered_message_limit(tmp_path: Path) -> None:
    conf = zenoh_config(swarm_config(tmp_path, 1, {1: 7001, 2: 7002}, connect=("tcp/10.0.0.5:7447",)))
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("scouting/gossip/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7001"]
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/10.0.0.5:7447", "tcp/127.0.0.1:7002"]
    assert json.loads(conf.get_json("transport/link/rx/max_message_size")) == 65536


def test_a_listen_endpoint_already_taken_is_a_clear_error(tmp_path: Path) -> None:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    try:
        with pytest.raises(PeerLinkError, match="cannot open the zenoh session"):
            ZenohPeerLink(swarm_config(tmp_path, 1, {1: s.getsockname()[1], 2: free_ports(1)[0]}))
    finally:
        s.close()


def test_the_session_asks_for_zenohs_low_latency_transport_with_qos_off(tmp_path: Path) -> None:
    conf = zenoh_config(swarm_config(tmp_path, 1, {1: 7001, 2: 7002}))
    assert json.loads(conf.get_json("transport/unicast/lowlatency")) is True
    assert json.loads(conf.get_json("transport/unicast/qos/enabled")) is False


def test_a_daemon_on_zenohs_default_transport_still_exchanges_with_the_link(tmp_path: Path) -> None:
    """An older daemon (zenoh's defaults: QoS on, no lowlatency) joins: zenoh negotiates the transport
    both ends support (the default one), and both directions work."""
    (p1,) = free_ports(1)
    link = ZenohPeerLink(swarm_config(tmp_path, 1, {1: p1, 2: free_ports(1)[0]}))
    older = plain_session(p1)
    heard: list[bytes] = []
    sub = older.declare_subscriber("swarm/t/1/state", lambda s: heard.append(s.payload.to_bytes()))
    try:
        assert wait_for(lambda: link.connected_peers() == 1)
        got: list[PeerMessage] = []

        def both_ways() -> bool:
            now = time.monotonic_ns()
            link.send("state", state(1.0), now)
            older.put(
                "swarm/t/2/state",
                signed("state", state(2.0), sender=2, stamp_ns=now, roster=(1, 2), wall_ns=time.time_ns()),
            )
            got.extend(m for m in link.poll(time.monotonic_ns()) if m.kind == "state")
            return bool(heard) and bool(got)

        assert wait_for(both_ways, 10.0)
        assert {m.sender_id for m in got} == {2} and link.stats.dropped == 0
        assert len(heard[0]) == state_message_size("navigate")
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]
        older.close()  # type: ignore[no-untyped-call]
        link.close()
