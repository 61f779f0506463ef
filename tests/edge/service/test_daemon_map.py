"""The daemon with a [mapping] section: its core feeds the map thread from what the autopilot sends
(OBSTACLE_DISTANCE, the downward DISTANCE_SENSOR, the fused position and ATTITUDE), the map's snapshots go
into the flight log, the map file is written at the end, and systemd's status names the map's health."""

from __future__ import annotations

import asyncio
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from edge.core.estimation.altitude import isa_pressure_pa
from edge.mapping.occupancy import FREE, OCCUPIED, OccupancyMap
from edge.mapping.scans import DepthFrame
from edge.service.bagcodec import MapSnapshotSample
from edge.service.config import parse_config
from edge.service.daemon import EXIT_OK, DaemonError, EdgeDaemon
from edge.service.flightlog import open_flight_log
from edge.service.logsink import start_flight_log
from hil.bench.depth_stream import DepthStreamServer
from tests.edge.service.fake_autopilot import FakeAutopilot
from tests.edge.service.test_daemon import config_text, fly

MAPPING = """box_min_ned_m = [-10.0, -10.0, -4.2]
box_max_ned_m = [10.0, 10.0, 0.2]
pool_mb = 4
view_period_s = 0.2
snapshot_period_s = 0.5
map_file = "map.ot"
"""
LAT, LON, ALT = 44.725801, -93.075866, 285.2111


def _sensors(ap: FakeAutopilot, k: int) -> None:
    """A vehicle hovering 2 m over the origin, facing north, 5 m from a wall (18 x 5 deg sectors)."""
    mav = ap.mav
    boot_ms = 50 * k
    lat, lon, alt_mm = round(LAT * 1e7), round(LON * 1e7), round((ALT + 2) * 1000)
    ap.send(mav.gps_raw_int_encode(boot_ms * 1000, 5, lat, lon, alt_mm, 12, 20, 0, 0, 16))
    ap.send(mav.scaled_pressure_encode(boot_ms, isa_pressure_pa(ALT + 2.0) / 100.0, 0.0, 2000))
    ap.send(mav.local_position_ned_encode(boot_ms, 0.0, 0.0, -2.0, 0.0, 0.0, 0.0))
    ap.send(mav.attitude_encode(boot_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    down = mavlink2.MAV_SENSOR_ROTATION_PITCH_270
    ap.send(mav.distance_sensor_encode(boot_ms, 20, 400, 200, 1, 0, down, 255))
    dists = [65535] * 72
    for i in range(9):  # -40 .. +40 deg in 10 deg steps: the wall at north 5 m
        a = math.radians(-40 + 10 * i)
        dists[i] = min(801, round(500 / math.cos(a)))
    ap.send(mav.obstacle_distance_encode(boot_ms * 1000, 0, dists, 10, 20, 800, 10.0, -40.0, 12))


def test_the_daemon_maps_what_the_autopilot_sends_and_logs_it(tmp_path: Path) -> None:
    config = parse_config(config_text(tmp_path / "flights", mapping=MAPPING), tmp_path / "edge.toml")

    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        assert d.map is not None
        for k in range(50):
            ap.heartbeat()
            _sensors(ap, k)
            await asyncio.sleep(0.05)
        assert "; map ok" in d._status_line()

    code, d, _ = fly(config, scenario, flight_log=start_flight_log)
    assert code == EXIT_OK
    assert d.map is not None
    feed = d.map.feed
    assert feed.counters.batches >= 20 and feed.health() == ""
    (bag,) = [p for p in (tmp_path / "flights").iterdir() if p.is_dir()]
    with open_flight_log(bag) as fl:
        snaps = [r for r in fl.records() if isinstance(r, MapSnapshotSample)]
    assert len(snaps) >= 2 and snaps[-1].final and snaps[-1].inserted_batches == feed.counters.batches
    assert snaps[-1].cpu_s > 0.0
    # The map file holds the wall 5 m ahead (where the estimate put the vehicle: within a few dm) and
    # the ground 2 m below.
    omap = OccupancyMap.read(tmp_path / "map.ot", feed.runner.builder.map.config)
    grid = np.stack(
        np.meshgrid(np.arange(4.5, 5.7, 0.1), [-0.15, -0.05, 0.05, 0.15], np.arange(-3.0, -1.0, 0.1)), -1
    )
    wall = omap.labels(grid.reshape(-1, 3))
    ahead = omap.labels(np.array([[2.5, y, z] for y in (-0.1, 0.1) for z in (-2.1, -1.9)]))
    assert np.any(wall == OCCUPIED)
    assert np.any(ahead == FREE) and not np.any(ahead == OCCUPIED)
    ground = np.stack(np.meshgrid(*([np.arange(-0.3, 0.31, 0.1)] * 2), [-0.3, -0.1, 0.1]), -1)
    assert np.any(omap.labels(ground.reshape(-1, 3)) == OCCUPIED)


def test_a_prior_map_that_changed_after_the_check_stops_the_start_naming_it(tmp_path: Path) -> None:
    config = parse_config(config_text(tmp_path / "flights", mapping=MAPPING), tmp_path / "edge.toml")
    bad = tmp_path / "prior.ot"
    bad.write_bytes(b"# Octomap OcTree file\nid OcTree\nsize 9\nres 0.2\ndata\n\x00\x01")
    assert config.mapping is not None
    config = replace(config, mapping=replace(config.mapping, prior_map_file=bad))
    with pytest.raises(DaemonError, match=r"mapping\.prior_map_file: .*truncated or corrupted map file"):
        EdgeDaemon(config)


def test_the_daemon_reads_the_depth_stream_into_the_map(tmp_path: Path) -> None:
    with DepthStreamServer() as server:
        depth = f'[mapping.depth]\nwidth_px = 8\nheight_px = 6\nurl = "{server.url}"\n'
        config = parse_config(
            config_text(tmp_path / "flights", mapping=MAPPING + depth), tmp_path / "edge.toml"
        )
        frame = DepthFrame(0, 8, 6, np.full(48, 3.0, np.float32))  # a wall 3 m ahead

        async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
            for k in range(40):
                ap.heartbeat()
                _sensors(ap, k)
                server.publish(frame)
                await asyncio.sleep(0.05)

        code, d, _ = fly(config, scenario, flight_log=start_flight_log)
    assert code == EXIT_OK and d.map is not None
    c = d.map.feed.counters.scan
    assert c.depth_frames >= 5 and c.depth_frames_dropped == 0
    (bag,) = [p for p in (tmp_path / "flights").iterdir() if p.is_dir()]
    with open_flight_log(bag) as fl:
        snaps = [r for r in fl.records() if isinstance(r, MapSnapshotSample)]
    assert snaps[-1].depth_frames == c.depth_frames
