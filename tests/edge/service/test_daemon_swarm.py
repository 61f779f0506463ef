"""The live daemon with a [swarm] section: it opens its zenoh peer link, broadcasts its state, hands the
peers' states to the core, and the flight log holds them and the wire bytes both ways."""

from __future__ import annotations

import asyncio
import socket
import time
from pathlib import Path
from typing import Any

import pytest

from edge.core.allocation.auction import ClaimSet
from edge.core.missions.swarm_assigner import SwarmAssigner
from edge.core.missions.swarm_targets import SwarmTargets
from edge.core.pipeline import Core, TickOutput
from edge.core.types import CoreInput, GeoObservation, PeerState
from edge.service.config import EdgeConfig, parse_config
from edge.service.daemon import EXIT_FAILURE, EXIT_OK, EdgeDaemon
from edge.service.flightlog import open_flight_log
from edge.service.logsink import start_flight_log
from edge.swarm.config import RosterEntry, SwarmConfig
from edge.swarm.link import PeerMessage
from edge.swarm.messages import OwnState, TargetReports
from edge.swarm.zenoh_link import ZenohPeerLink
from tests.edge.service.fake_autopilot import FakeAutopilot
from tests.edge.service.test_daemon import config_text, fly

pytestmark = pytest.mark.realtime

KEY_HEX = "5a" * 32
YAW_RAD = 0.5
I3 = ((0.04, 0.0, 0.0), (0.0, 0.04, 0.0), (0.0, 0.0, 0.09))


def free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


class CountingCore:
    """The real core; remembers the peer states it was handed."""

    def __init__(self, config: EdgeConfig) -> None:
        self.core = Core(config.core_config(), config.mission.build())
        self.peer_states: list[PeerState] = []

    def handle(self, x: CoreInput) -> None:
        if isinstance(x, PeerState):
            self.peer_states.append(x)
        self.core.handle(x)

    def connected(self, t_ns: int) -> bool:
        return self.core.connected(t_ns)

    def tick(self, t_ns: int) -> TickOutput:
        return self.core.tick(t_ns)


def swarm_setup(tmp_path: Path) -> tuple[EdgeConfig, SwarmConfig]:
    (tmp_path / "swarm.key").write_text(KEY_HEX + "\n")
    p1, p2 = free_ports(2)
    e1, e2 = f"tcp/127.0.0.1:{p1}", f"tcp/127.0.0.1:{p2}"
    swarm = (
        "vehicle_id = 1\n"
        f'roster = [{{id = 1, endpoint = "{e1}"}}, {{id = 2, endpoint = "{e2}"}}]\n'
        f'key_file = "{tmp_path / "swarm.key"}"\n'
        'swarm_name = "daemon-test"\n'
    )
    config = parse_config(config_text(tmp_path / "flights", swarm=swarm), tmp_path / "edge.toml")
    assert config.swarm is not None
    peer = SwarmConfig(
        vehicle_id=2,
        roster=(RosterEntry(1, f"tcp/127.0.0.1:{p1}"), RosterEntry(2, f"tcp/127.0.0.1:{p2}")),
        key_file=tmp_path / "swarm.key",
        swarm_name="daemon-test",
    )
    return config, peer


def test_the_daemon_broadcasts_its_state_and_hands_peer_states_to_the_core_and_the_log(
    tmp_path: Path,
) -> None:
    config, peer_config = swarm_setup(tmp_path)
    core = CountingCore(config)
    heard: list[PeerMessage] = []

    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        with ZenohPeerLink(peer_config) as peer:
            end = time.monotonic() + 2.5
            k = 0
            while time.monotonic() < end:
                ap.heartbeat()
                ap.send(ap.mav.attitude_encode(k, 0.0, 0.0, YAW_RAD, 0.0, 0.0, 0.0))
                now = time.monotonic_ns()
                peer.send("state", OwnState((5.0, 6.0, -2.0), (0, 0, 0), I3, I3, 1.0, "hover", True), now)
                heard.extend(m for m in peer.poll(now) if m.kind == "state")
                k += 1
                await asyncio.sleep(0.05)

    code, d, _ = fly(config, scenario, core=core, flight_log=start_flight_log)
    assert code == EXIT_OK
    # The daemon's own state reached the peer, at about 10 Hz once the attitude was known.
    states = [m.payload for m in heard if isinstance(m.payload, PeerState)]
    assert len(states) >= 8 and {s.vehicle_id for s in states} == {1}
    assert all(abs(s.yaw_rad - YAW_RAD) < 1e-6 and s.phase for s in states)
    # The peer's states reached the core, decoded and on this daemon's clock.
    assert len(core.peer_states) >= 20
    assert all(s.vehicle_id == 2 and s.pos_ned_m == (5.0, 6.0, -2.0) for s in core.peer_states)
    assert all(s.t_ns <= s.received_t_ns for s in core.peer_states)
    assert d.stats.peer_states == len(core.peer_states) and d.stats.peer_states_sent >= 8
    # The flight log holds them as inputs, and the peer messages as their wire bytes, both ways.
    (bag,) = [p for p in (tmp_path / "flights").iterdir() if p.is_dir()]
    with open_flight_log(bag) as fl:
        topics = fl.topics
        for topic in (
            "/edge/swarm/tx/state",
            "/edge/swarm/rx/state",
            "/edge/swarm/tx/timesync",
            "/edge/swarm/stats",
        ):
            assert topic in topics, sorted(topics)
        logged = [r for r in fl.records() if isinstance(r, PeerState)]
        assert logged == core.peer_states
        tx: list[Any] = [m for _, _, m in fl.messages("/edge/swarm/tx/state")]
        assert len(tx) == d.stats.peer_states_sent and all(m.header.sender_id == 1 for m in tx)
        rx: list[Any] = [m for _, _, m in fl.messages("/edge/swarm/rx/state")]
        assert len(rx) == len(logged) and all(m.header.sender_id == 2 for m in rx)
        stats = [m for _, _, m in fl.messages("/edge/swarm/stats")]
        rx_sync = list(fl.messages("/edge/swarm/rx/timesync"))
        # The last counters are written at close: everything accepted and sent is in the log.
        assert len(stats) >= 2 and stats[-1].messages_received == len(logged) + len(rx_sync)
        assert stats[-1].messages_sent == len(
            [m for _, _, m in fl.messages("/edge/swarm/tx/timesync")]
        ) + len(tx)


def test_a_missing_swarm_key_at_start_fails_the_daemon_before_it_flies(tmp_path: Path) -> None:
    config, _ = swarm_setup(tmp_path)
    (tmp_path / "swarm.key").unlink()

    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await asyncio.sleep(0.2)

    code, _, _ = fly(config, scenario, stop=False)
    assert code == EXIT_FAILURE


TARGETS_MISSION = """kind = "swarm_targets"
area_n_min_m = 0.0
area_n_max_m = 40.0
area_e_min_m = 0.0
area_e_max_m = 40.0
vehicle_index = 0
vehicle_count = 2"""


def test_the_daemon_carries_the_target_missions_observations_and_claims(tmp_path: Path) -> None:
    """A peer's target observations and claims reach the target mission's map and auction in the core;
    the auction's own claims go out on the link; both kinds are in the flight log as wire bytes."""
    config, peer_config = swarm_setup(tmp_path)
    text = config.text.replace('kind = "fixed_point_landing"', TARGETS_MISSION)
    config = parse_config(text, tmp_path / "edge.toml")
    mission = config.build_mission()
    assert isinstance(mission, SwarmTargets) and isinstance(mission.assigner, SwarmAssigner)
    assigner = mission.assigner
    core = Core(config.core_config(), mission)
    heard: list[PeerMessage] = []

    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        with ZenohPeerLink(peer_config) as peer:
            end = time.monotonic() + 2.5
            k = 0
            while time.monotonic() < end:
                ap.heartbeat()
                now = time.monotonic_ns()
                seen = GeoObservation(now - 5_000_000, 2, k, (12.0, 7.0, -0.5), I3, 0.9)
                peer.send("targets", TargetReports((seen,)), now)
                peer.send("claims", ClaimSet(0, 0, (), serviced=(77,)), now)
                # The auction's round, as the mission runs it in flight: its claims go to the outbox.
                assigner.assignment(now, (0.0, 0.0))
                heard.extend(m for m in peer.poll(now) if m.kind == "claims")
                k += 1
                await asyncio.sleep(0.05)

    code, d, _ = fly(config, scenario, core=core, flight_log=start_flight_log)
    assert code == EXIT_OK
    (bag,) = [p for p in (tmp_path / "flights").iterdir() if p.is_dir()]
    with open_flight_log(bag) as fl:
        for topic in ("/edge/swarm/rx/targets", "/edge/swarm/rx/claims", "/edge/swarm/tx/claims"):
            assert topic in fl.topics, sorted(fl.topics)
        rx_targets = len(list(fl.messages("/edge/swarm/rx/targets")))
        rx_claims = len(list(fl.messages("/edge/swarm/rx/claims")))
        assert len(list(fl.messages("/edge/swarm/tx/claims"))) == d.stats.peer_mission_sent
    # Every observation that arrived went into the one track (however many the loaded machine sent).
    (track,) = assigner.map.tracks()
    assert track.observers == {2} and track.hits == rx_targets >= 5
    assert 77 in assigner.auction.serviced and not any(assigner.all_drops().values())
    assert d.stats.peer_mission_inputs == rx_targets + rx_claims
    assert d.stats.peer_mission_sent >= 5 and len(heard) >= 5
    assert all(m.sender_id == 1 and isinstance(m.payload, ClaimSet) for m in heard)
