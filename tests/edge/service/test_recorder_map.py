"""The flight log keeps the occupancy map: snapshots every snapshot_period_s on /edge/map/octomap as .ot
bytes with the map's statistics, the last one marked final, and the map file written at the end; a
snapshot decodes back to the same map; replay reads a log with the map topic."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from edge.core.pipeline import Core
from edge.core.types import RangeReading
from edge.mapping.feed import start_map_feed
from edge.mapping.occupancy import MapError, OccupancyMap
from edge.service.bagcodec import TOPIC_MAP, TOPIC_MAP_DIFFS, MapDiffStatsSample, MapSnapshotSample
from edge.service.config import parse_config
from edge.service.flightlog import open_flight_log
from edge.service.logsink import start_flight_log
from edge.service.mapservice import MapService
from edge.service.recorder import FlightRecorder
from hil.replay.flight import read_bag
from tests.edge.mapping.test_feed import Watching, _own, _wall_scan
from tests.edge.service.configs import LINK_ORIGIN

MS = 1_000_000
MAPPING = """
[mapping]
box_min_ned_m = [-10.0, -10.0, -4.2]
box_max_ned_m = [10.0, 10.0, 0.2]
pool_mb = 4
snapshot_period_s = 1.0
view_period_s = 0.5
map_file = "map.ot"
"""


def _flight(tmp_path: Path) -> tuple[Path, Path, OccupancyMap]:
    """Four seconds of hovering and turning before a wall, recorded with the map; (bag, map file, map)."""
    text = LINK_ORIGIN + '\n[mission]\nkind = "fixed_point_landing"\n[log]\ndirectory = "flights"\n' + MAPPING
    cfg = parse_config(text, tmp_path / "edge.toml")
    assert cfg.mapping is not None
    feed = start_map_feed(cfg.mapping, threaded=False)  # stepped on the core's clock: reproducible
    service = MapService(feed)
    core = Core(cfg.core_config(), Watching(), feed)
    sink = start_flight_log(cfg)

    for k in range(40):
        t = k * 100 * MS
        yaw = 0.05 * k
        _own(core, cfg.core_config(), t, (0.0, 0.0, -2.0), yaw)
        core.handle(RangeReading(t, 2.0, 0.2, 4.0, "mavlink"))
        core.handle(_wall_scan(t, 5.0, yaw))
        core.tick(t)
        service.poll(t, sink)
    service.close(sink)
    sink.close()
    assert sink.path is not None
    return sink.path, tmp_path / "map.ot", feed.runner.builder.map


def test_snapshots_are_logged_and_decode_back_to_the_map(tmp_path: Path) -> None:
    bag, map_file, omap = _flight(tmp_path)
    with open_flight_log(bag) as flight:
        assert flight.topics[TOPIC_MAP] == "edge_msgs/msg/MapSnapshot"
        snaps = [r for r in flight.records() if isinstance(r, MapSnapshotSample)]
    assert len(snaps) >= 3
    assert [s.final for s in snaps] == [False] * (len(snaps) - 1) + [True]
    assert [s.t_ns for s in snaps] == sorted(s.t_ns for s in snaps)
    last = snaps[-1]
    assert last.pool_bytes == 4 * 1024 * 1024 and 0 < last.memory_bytes < last.pool_bytes
    assert last.inserted_batches == 40 and last.occupied_leaves > 0 and last.free_leaves > 0
    assert math.isclose(last.known_volume_m3, omap.refresh_stats().known_volume_m3)
    assert last.cpu_s > 0.0 and not last.pool_full
    # The final snapshot is the map: written to a file it reads back with every label the same.
    ot = tmp_path / "snapshot.ot"
    ot.write_bytes(last.ot)
    back = OccupancyMap.read(ot, omap.config)
    pts = np.stack(np.meshgrid(np.arange(-6, 6, 0.2), np.arange(-6, 6, 0.2), [-2.1, -1.9]), -1).reshape(-1, 3)
    assert np.array_equal(back.labels(pts), omap.labels(pts))
    # An earlier snapshot is an earlier map: fewer leaves.
    first = tmp_path / "first.ot"
    first.write_bytes(snaps[0].ot)
    assert OccupancyMap.read(first, omap.config).refresh_stats().free_leaves == snaps[0].free_leaves
    assert snaps[0].free_leaves < last.free_leaves
    # The map file written at the end is the same map.
    assert np.array_equal(OccupancyMap.read(map_file, omap.config).labels(pts), omap.labels(pts))
    assert not map_file.with_name("map.ot.tmp").exists()


def test_replay_reads_a_log_with_the_map(tmp_path: Path) -> None:
    bag, _, _ = _flight(tmp_path)
    rec = read_bag(bag)
    assert "[mapping]" in rec.config_text


def test_a_snapshot_with_a_bad_value_is_refused_naming_it(tmp_path: Path) -> None:
    good = MapSnapshotSample(1, b"x", False, 1, 2, 3, 4, 5, 1.0, 6, 7, 8, 9, False, 0.5, 0, 0, 0, 0, 0)
    with FlightRecorder.open(tmp_path / "bag", "") as rec:
        rec.record_map(good)
        with pytest.raises(ValueError, match=r"record_map\.cpu_s: must be a finite float"):
            rec.record_map(dataclasses.replace(good, cpu_s=math.nan))
        with pytest.raises(TypeError, match=r"record_map\.ot: must be bytes"):
            rec.record_map(dataclasses.replace(good, ot="x"))  # type: ignore[arg-type]
        with pytest.raises(ValueError, match=r"record_map\.free_leaves"):
            rec.record_map(dataclasses.replace(good, free_leaves=-1))


def test_a_corrupted_map_snapshot_is_a_clear_error(tmp_path: Path) -> None:
    bag, _, omap = _flight(tmp_path)
    with open_flight_log(bag) as flight:
        last = [r for r in flight.records() if isinstance(r, MapSnapshotSample)][-1]
    bad = tmp_path / "bad.ot"
    bad.write_bytes(last.ot[: len(last.ot) // 2])
    with pytest.raises(MapError, match="truncated or corrupted map file"):
        OccupancyMap.read(bad, omap.config)


def test_the_map_sharings_counters_round_trip_and_bad_ones_are_refused_naming_them(tmp_path: Path) -> None:
    good = MapDiffStatsSample(
        t_ns=5, diffs=2, messages_sent=3, bytes_sent=4000, cells_sent=900, messages_unsent=1, received=4,
        applied=3, cells_applied=700, bytes_per_s=1234.5, drops=(("grid mismatch", 1),),
    )  # fmt: skip
    with FlightRecorder.open(tmp_path / "bag", "") as rec:
        rec.record_map_diffs(good)
        with pytest.raises(ValueError, match=r"record_map_diffs\.bytes_per_s: must be a finite float >= 0"):
            rec.record_map_diffs(dataclasses.replace(good, bytes_per_s=math.nan))
        with pytest.raises(ValueError, match=r"record_map_diffs\.bytes_sent"):
            rec.record_map_diffs(dataclasses.replace(good, bytes_sent=-1))
        with pytest.raises(ValueError, match=r"record_map_diffs\.drops\[x\]"):
            rec.record_map_diffs(dataclasses.replace(good, drops=(("x", -2),)))
    with open_flight_log(tmp_path / "bag") as flight:
        assert [r for r in flight.records() if isinstance(r, MapDiffStatsSample)] == [good]
        assert TOPIC_MAP_DIFFS in flight.topics
