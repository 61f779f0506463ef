"""The daemon's map shared with its peers over the real zenoh link: with [mapping] and [swarm] its map
thread's diffs go out as signed mapdiff messages and a roster peer's diffs are fused into its map (a wall
vehicle A scans is in B's map, and the reverse); the bytes/s and counters are in the flight log; bad diffs
(NaN, cells out of the box, another grid, an unknown sender, truncated) are dropped and counted, never
raised."""

from __future__ import annotations

import asyncio
import functools
import json
import math
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from edge.core.types import AttitudeReading, ObstacleScan
from edge.mapping.diffs import DiffGrid, MapDiff, encode_runs
from edge.mapping.feed import start_map_feed
from edge.mapping.occupancy import FREE, OCCUPIED, OccupancyMap
from edge.service.bagcodec import MapDiffStatsSample, PeerLinkStatsSample
from edge.service.config import EdgeConfig, parse_config
from edge.service.daemon import EXIT_OK, EdgeDaemon
from edge.service.flightlog import open_flight_log
from edge.service.logsink import start_flight_log
from edge.service.mapservice import MapService
from edge.swarm.config import RosterEntry, SwarmConfig
from edge.swarm.kinds import MAPDIFF
from edge.swarm.link import PeerLink
from edge.swarm.messages import OwnState
from edge.swarm.zenoh_link import ZenohPeerLink
from tests.edge.service.fake_autopilot import FakeAutopilot
from tests.edge.service.test_daemon import config_text, fly
from tests.edge.service.test_daemon_map import MAPPING, _sensors
from tests.edge.service.test_daemon_swarm import free_ports
from tests.edge.swarm.helpers import resigned, set_f32, signed

pytestmark = pytest.mark.realtime

KEY = bytes.fromhex("5a" * 32)
I3 = ((0.04, 0.0, 0.0), (0.0, 0.04, 0.0), (0.0, 0.0, 0.09))
RAYS = tuple(math.radians(-40 + 10 * i) for i in range(9))
SWARM = "map-test"


def _configs(tmp_path: Path, mapping: str = MAPPING) -> tuple[EdgeConfig, SwarmConfig, int]:
    """Daemon A (vehicle 1, [mapping] and [swarm]) and B's swarm settings (vehicle 2); A's listen port."""
    (tmp_path / "swarm.key").write_text(KEY.hex() + "\n")
    p1, p2 = free_ports(2)
    roster = (RosterEntry(1, f"tcp/127.0.0.1:{p1}"), RosterEntry(2, f"tcp/127.0.0.1:{p2}"))
    swarm = (
        "vehicle_id = 1\n"
        f'roster = [{{id = 1, endpoint = "{roster[0].endpoint}"}}, '
        f'{{id = 2, endpoint = "{roster[1].endpoint}"}}]\n'
        f'key_file = "{tmp_path / "swarm.key"}"\n'
        f'swarm_name = "{SWARM}"\n'
    )
    text = config_text(tmp_path / "flights", mapping=mapping + "diff_period_s = 0.25\n", swarm=swarm)
    config = parse_config(text, tmp_path / "edge.toml")
    peer = SwarmConfig(vehicle_id=2, roster=roster, key_file=tmp_path / "swarm.key", swarm_name=SWARM)
    return config, peer, p1


async def _heard_each_other(d: EdgeDaemon, ap: FakeAutopilot, peer: PeerLink) -> None:
    """Until A and B have each heard the other's state (zenoh drops what a session publishes before it
    knows its peer's subscription). A gets no sensor but its attitude, so its map is still empty."""
    heard = False
    for k in range(200):
        ap.heartbeat()
        ap.send(ap.mav.attitude_encode(k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        now = time.monotonic_ns()
        peer.send("state", OwnState((0.0, 0.0, -2.0), (0, 0, 0), I3, I3, math.pi, "hover", True), now)
        heard = heard or any(m.kind == "state" for m in peer.poll(now))
        if heard and d.peers_heard(d.clock()) == 1:
            return
        await asyncio.sleep(0.05)
    raise AssertionError("A and B never heard each other")


def _wall_cells(omap: OccupancyMap, north_m: tuple[float, float]) -> np.ndarray:
    """The labels of a slab of cells across a wall at north in [lo, hi], 2 m up, in front of the origin."""
    grid = np.stack(
        np.meshgrid(np.arange(*north_m, 0.1), [-0.15, -0.05, 0.05, 0.15], np.arange(-2.6, -1.4, 0.1)), -1
    )
    return omap.labels(grid.reshape(-1, 3))


def test_two_vehicles_share_their_maps_over_zenoh_and_log_the_bytes(tmp_path: Path) -> None:
    config, peer_config, _ = _configs(tmp_path)
    assert config.mapping is not None
    # B: the map part of a second daemon (its map thread with a diff exchange), fed by hand
    b = MapService(start_map_feed(replace(config.mapping, map_file=None), threaded=True, share=True))
    south = ObstacleScan(0, RAYS, tuple(4.0 / math.cos(a) for a in RAYS), 8.0)  # B faces a wall 4 m south

    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        assert d.map is not None and d.map.sharing
        with ZenohPeerLink(peer_config) as peer:
            await _heard_each_other(d, ap, peer)
            for k in range(40):
                ap.heartbeat()
                _sensors(ap, k)  # A hovers 2 m up facing a wall 5 m north
                now = time.monotonic_ns()
                b.feed.on_scan(replace(south, t_ns=now))
                b.feed.step(now, (0.0, 0.0, -2.0), AttitudeReading(now, (0.0, 0.0, math.pi), (0.0, 0.0, 0.0)))
                b.poll(now, None)
                b.share(now, functools.partial(peer.send, MAPDIFF, now_ns=now))
                for m in peer.poll(now):
                    if isinstance(m.payload, MapDiff):
                        b.on_peer_diff(now, m.payload)
                await asyncio.sleep(0.05)
            await asyncio.sleep(0.3)  # A's last diffs reach B, B's reach A
            for m in peer.poll(time.monotonic_ns()):
                if isinstance(m.payload, MapDiff):
                    b.on_peer_diff(time.monotonic_ns(), m.payload)
        b.close(None)

    code, d, _ = fly(config, scenario, flight_log=start_flight_log)
    assert code == EXIT_OK and d.map is not None
    # B's map learnt A's wall 5 m north (where A's estimate put it: within a few dm), which B never saw
    b_map = b.feed.runner.builder.map
    assert np.any(_wall_cells(b_map, (4.5, 5.7)) == OCCUPIED)
    # and A's map (its map file) learnt B's wall 4 m south, which A never saw; free space before it
    a_map = OccupancyMap.read(tmp_path / "map.ot", b_map.config)
    assert np.any(_wall_cells(a_map, (-4.3, -3.7)) == OCCUPIED)
    assert np.any(_wall_cells(a_map, (-3.0, -2.6)) == FREE)
    ex_a, ex_b = d.map.feed.runner.exchange, b.feed.runner.exchange
    assert ex_a is not None and ex_b is not None
    sa, sb = ex_a.stats(), ex_b.stats()
    assert sa.applied >= 1 and sb.applied >= 1 and not sa.dropped and not sb.dropped
    assert d.stats.peer_map_diffs == sa.received and d.stats.map_diffs_sent == d.map.diff_messages_sent
    # The flight log: every mapdiff message sent as its wire bytes, and the counters with the bytes/s
    (bag,) = [p for p in (tmp_path / "flights").iterdir() if p.is_dir()]
    with open_flight_log(bag) as fl:
        stats = [r for r in fl.records() if isinstance(r, MapDiffStatsSample)]
        tx: list[Any] = [m for _, _, m in fl.messages("/edge/swarm/tx/mapdiff")]
        rx: list[Any] = [m for _, _, m in fl.messages("/edge/swarm/rx/mapdiff")]
    assert len(stats) >= 2
    last = stats[-1]
    assert last.messages_sent == len(tx) == d.stats.map_diffs_sent >= 1 and last.messages_unsent == 0
    assert last.bytes_sent == d.map.diff_bytes_sent > 0 and last.cells_sent > 0
    assert last.received == len(rx) and last.applied == sa.applied
    assert max(s.bytes_per_s for s in stats) > 0.0


def _diff(grid: DiffGrid, cells: np.ndarray, label: int, **kw: Any) -> MapDiff:
    """A diff of `cells` (linear indices of `grid`) all turned to `label`."""
    starts, lengths, values = encode_runs(np.sort(cells), np.full(cells.shape, label, np.int8))
    fields: dict[str, Any] = {
        "diff_seq": 1,
        "resolution_m": grid.resolution_m,
        "grid_lo_ned_m": (float(grid.lo[0]), float(grid.lo[1]), float(grid.lo[2])),
        "shape": grid.shape,
        "run_starts": starts,
        "run_lengths": lengths,
        "run_values": values,
    }
    fields.update(kw)
    return MapDiff(**fields)


def _intruder(port: int) -> zenoh.Session:
    """A raw zenoh session connected to A: it publishes whatever bytes it is given."""
    conf = zenoh.Config()
    settings: dict[str, object] = {
        "mode": "peer",
        "connect/endpoints": [f"tcp/127.0.0.1:{port}"],
        "listen/endpoints": [],
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
    }
    for k, v in settings.items():
        conf.insert_json5(k, json.dumps(v))
    return zenoh.open(conf)


def test_bad_diffs_from_the_peer_link_are_dropped_and_counted_and_a_good_one_is_fused(
    tmp_path: Path,
) -> None:
    config, _, port = _configs(tmp_path, MAPPING.replace('map_file = "map.ot"\n', ""))
    assert config.mapping is not None
    grid = DiffGrid(config.mapping.box, config.mapping.resolution_m)
    wall = np.unique(
        np.ravel_multi_index(
            grid.index_of(np.array([[7.0, e, -2.0] for e in np.arange(-1.0, 1.0, 0.1)])).T, grid.shape
        )
    )
    key = f"swarm/{SWARM}/2/mapdiff"
    as_2: Callable[[MapDiff], bytes] = lambda diff: signed(  # noqa: E731
        MAPDIFF, diff, sender=2, stamp_ns=time.monotonic_ns(), key=KEY, roster=(1, 2), wall_ns=time.time_ns()
    )
    good = _diff(grid, wall, OCCUPIED)
    sends: list[tuple[str, Callable[[], bytes]]] = [
        # NaN in the grid (a sender with the key, a body the codec would not write): bad_value at the link
        (key, lambda: resigned(set_f32(as_2(good), 24, math.nan), KEY)),
        # cells out of the box: the link passes it, the map thread drops it
        (key, lambda: as_2(_diff(grid, np.array([grid.size + 5]), OCCUPIED))),
        # another vehicle's grid (another resolution): dropped by the map thread
        (key, lambda: as_2(_diff(grid, wall, OCCUPIED, resolution_m=0.25))),
        # a sender outside the roster: unknown_sender at the link
        (
            f"swarm/{SWARM}/9/mapdiff",
            lambda: signed(MAPDIFF, good, sender=9, stamp_ns=0, key=KEY, wall_ns=time.time_ns()),
        ),
        # truncated in transit (the tag no longer matches), and truncated then signed (not a diff)
        (key, lambda: as_2(good)[:60]),
        (key, lambda: resigned(as_2(good)[:60], KEY)),
        (key, lambda: as_2(good)),
    ]

    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        assert d.map is not None
        intruder = _intruder(port)
        try:
            for _ in range(40):  # the intruder's declarations reach A
                ap.heartbeat()
                await asyncio.sleep(0.02)
            for k, make in sends:
                intruder.put(k, make())
                await asyncio.sleep(0.02)
            ex = d.map.feed.runner.exchange
            assert ex is not None
            for _ in range(100):
                ap.heartbeat()
                if ex.stats().applied:
                    break
                await asyncio.sleep(0.05)
        finally:
            intruder.close()  # type: ignore[no-untyped-call]

    code, d, _ = fly(config, scenario, flight_log=start_flight_log)
    assert code == EXIT_OK and d.map is not None and d.stats.peer_link_failures == 0
    ex = d.map.feed.runner.exchange
    assert ex is not None
    st = ex.stats()
    assert dict(st.dropped) == {"out of the box": 1, "grid mismatch": 1}
    assert st.received == 3 and st.applied == 1 and st.cells_applied == wall.size
    assert d.map.feed.health() == ""
    (bag,) = [p for p in (tmp_path / "flights").iterdir() if p.is_dir()]
    with open_flight_log(bag) as fl:
        records = list(fl.records())
    diff_stats = [r for r in records if isinstance(r, MapDiffStatsSample)]
    link_stats = [r for r in records if isinstance(r, PeerLinkStatsSample)]
    assert dict(diff_stats[-1].drops) == {"out of the box": 1, "grid mismatch": 1}
    assert diff_stats[-1].applied == 1 and diff_stats[-1].messages_sent == 0
    drops = {k: v for k, v in link_stats[-1].drops if v}
    assert drops == {"bad_value": 1, "unknown_sender": 1, "bad_tag": 1, "malformed": 1}
