"""Map diffs: a peer that fuses a vehicle's diffs reaches its labels; diffs travel the peer link signed and
capped; bad diffs are dropped and counted; the swarm's frontier split."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edge.mapping.builder import MapBuilder
from edge.mapping.diffs import (
    MAX_RUNS_PER_MESSAGE,
    DiffCounters,
    MapDiff,
    MapDiffer,
    apply_diff,
    batch_box,
    decode_runs,
    encode_runs,
    split,
)
from edge.mapping.frontiers import Frontier
from edge.mapping.occupancy import FREE, OCCUPIED, UNKNOWN, MapConfig, MissionBox
from edge.mapping.scans import DepthCamera, Pose, ScanCounters, depth_batch
from edge.mapping.sharing import FrontierSplit
from edge.swarm.kinds import MAPDIFF
from edge.swarm.messages import MAX_MESSAGE_BYTES, BadValueError, MalformedMessageError, decode, encode
from hil.sim.depth import DepthNoise, DepthRenderer
from hil.sim.world import Arena, Box, Cylinder, World
from tests.edge.swarm.helpers import MS, S, bus_of, resigned, signed

BOX = MissionBox((0.0, 0.0, -4.0), (12.0, 12.0, 0.0))
RES = 0.25


def _room() -> World:
    walls = (
        Box(-0.15, 6.0, 0.3, 12.6, 4.0),
        Box(12.15, 6.0, 0.3, 12.6, 4.0),
        Box(6.0, -0.15, 12.0, 0.3, 4.0),
        Box(6.0, 12.15, 12.0, 0.3, 4.0),
    )
    return World(
        "room", 44.7, -93.0, 285.0, Arena(0.0, 12.0, 0.0, 12.0, 4.0), (*walls, Cylinder(6.0, 6.0, 0.5, 4.0))
    )


def _vehicle() -> tuple[MapBuilder, MapDiffer]:
    return MapBuilder(MapConfig(box=BOX, resolution_m=RES, pool_bytes=4 << 20)), MapDiffer(BOX, RES)


def _scan(builder: MapBuilder, differ: MapDiffer, poses: list[Pose]) -> None:
    camera = DepthCamera(width_px=32, height_px=24)
    renderer = DepthRenderer(_room(), camera, DepthNoise(), seed=4)
    for k, pose in enumerate(poses):
        batch = depth_batch(renderer.render(k, pose), camera, pose, ScanCounters())
        assert batch is not None and builder.insert(batch)
        differ.touch(*batch_box(batch))


def _send(diff: MapDiff, to: tuple[MapBuilder, MapDiffer], counters: DiffCounters) -> int:
    """Through the wire codec, one message a part."""
    total = 0
    for k, part in enumerate(split(diff)):
        data = bytes(encode(MAPDIFF, k + 1, 0, 1, part))
        assert len(data) <= MAX_MESSAGE_BYTES
        got = decode(MAPDIFF, data)
        assert isinstance(got, MapDiff)
        total += apply_diff(got, to[0], to[1], counters)
    return total


POSES = [Pose((2.0, 2.0, -2.0), (0.0, 0.0, yaw)) for yaw in np.linspace(0.0, 1.6, 5)]


def _labels(builder: MapBuilder) -> np.ndarray:
    grid = MapDiffer(BOX, RES).grid
    return builder.map.labels(grid.centres_of(np.arange(grid.size)))


def test_a_peer_that_fuses_the_diffs_reaches_the_senders_labels() -> None:
    sender, receiver = _vehicle(), _vehicle()
    _scan(*sender, POSES[:3])
    first = sender[1].diff(sender[0].map)
    assert first is not None and first.cells > 1000
    counters = DiffCounters()
    assert _send(first, receiver, counters) == first.cells
    _scan(*sender, POSES[3:])
    second = sender[1].diff(sender[0].map)
    assert second is not None and 0 < second.cells < first.cells  # only what changed since
    _send(second, receiver, counters)
    assert sender[1].diff(sender[0].map) is None  # nothing new
    a, b = _labels(sender[0]), _labels(receiver[0])
    known = a != UNKNOWN
    assert np.mean(a[known] == b[known]) >= 0.99
    assert np.all(b[~known] == UNKNOWN)
    assert counters.applied == counters.received and not counters.dropped
    # what a peer told the receiver is not sent back round the swarm
    receiver[1].touch(np.array(BOX.min_ned_m), np.array(BOX.max_ned_m))
    echo = receiver[1].diff(receiver[0].map)
    assert echo is None or echo.cells < 0.02 * (first.cells + second.cells)
    # and the receiver's frontiers come from the fused cells
    assert receiver[0].view(0).known_fraction() == pytest.approx(sender[0].view(0).known_fraction(), abs=0.02)


def test_runs_round_trip_and_long_runs_are_cut() -> None:
    linear = np.array([3, 4, 5, 9, 10, *range(20, 20 + 70_000)], dtype=np.int64)
    values = np.array([0, 0, 1, 1, 1, *([0] * 70_000)], dtype=np.int8)
    starts, lengths, vals = encode_runs(linear, values)
    assert starts.tolist()[:3] == [3, 5, 9] and lengths.tolist() == [2, 1, 2, 65535, 70_000 - 65535]
    diff = MapDiff(1, RES, BOX.min_ned_m, (48, 48, 16), starts, lengths, vals)
    got_linear, got_values = decode_runs(diff)
    assert got_linear.tolist() == linear.tolist() and got_values.tolist() == values.tolist()


def _diff(**kw: object) -> MapDiff:
    grid = MapDiffer(BOX, RES).grid
    fields: dict[str, object] = {
        "diff_seq": 1,
        "resolution_m": RES,
        "grid_lo_ned_m": BOX.min_ned_m,
        "shape": grid.shape,
        "run_starts": np.array([100, 400], np.uint32),
        "run_lengths": np.array([5, 3], np.uint16),
        "run_values": np.array([FREE, OCCUPIED], np.int8),
    }
    fields.update(kw)
    return MapDiff(**fields)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("bad", "reason"),
    [
        ({"resolution_m": math.nan}, "not finite"),
        ({"grid_lo_ned_m": (0.0, math.inf, -4.0)}, "not finite"),
        ({"resolution_m": 0.2}, "grid mismatch"),
        ({"shape": (48, 48, 17)}, "grid mismatch"),
        ({"run_starts": np.array([100, 48 * 48 * 16 - 2], np.uint32)}, "out of the box"),
        ({"run_values": np.array([FREE], np.int8)}, "truncated"),
        ({"run_values": np.array([FREE, 7], np.int8)}, "bad label"),
        ({"run_values": np.array([FREE, UNKNOWN], np.int8)}, "bad label"),
        ({"run_lengths": np.array([5, 0], np.uint16)}, "empty run"),
    ],
)
def test_a_bad_diff_is_dropped_and_counted_and_the_map_is_untouched(
    bad: dict[str, object], reason: str
) -> None:
    builder, differ = _vehicle()
    counters = DiffCounters()
    assert apply_diff(_diff(**bad), builder, differ, counters) == 0
    assert counters.dropped == {reason: 1} and counters.applied == 0
    assert builder.map.stats.memory_bytes == _vehicle()[0].map.stats.memory_bytes
    assert apply_diff(_diff(), builder, differ, counters) == 8  # the good one goes in


def test_a_diff_message_is_capped_and_a_bad_one_is_refused_or_dropped() -> None:
    many = _diff(
        run_starts=np.arange(MAX_RUNS_PER_MESSAGE + 1, dtype=np.uint32) * 2,
        run_lengths=np.ones(MAX_RUNS_PER_MESSAGE + 1, np.uint16),
        run_values=np.zeros(MAX_RUNS_PER_MESSAGE + 1, np.int8),
    )
    with pytest.raises(BadValueError, match="at most 2048"):
        encode(MAPDIFF, 1, 1, 1, many)
    parts = split(many)
    assert [p.runs for p in parts] == [MAX_RUNS_PER_MESSAGE, 1]
    full = bytes(encode(MAPDIFF, 1, 1, 1, parts[0]))
    assert len(full) == 70 + 7 * MAX_RUNS_PER_MESSAGE <= MAX_MESSAGE_BYTES
    with pytest.raises(BadValueError, match="not finite"):
        encode(MAPDIFF, 1, 1, 1, _diff(resolution_m=math.nan))
    with pytest.raises(MalformedMessageError):
        decode(MAPDIFF, full[: len(full) // 2])  # truncated


def test_over_the_link_a_diff_arrives_signed_and_a_forged_nan_is_dropped() -> None:
    bus, links = bus_of((1, 2))
    t0 = 3 * S
    wire = bytearray(signed(MAPDIFF, _diff(), sender=2, stamp_ns=t0, roster=(1, 2)))
    wire[4 + 24 : 4 + 28] = np.float32(math.nan).tobytes()  # resolution_m after header 20 + diff_seq 4
    bus.publish(None, "swarm/bench/2/mapdiff", resigned(wire), t0)
    assert [m.kind for m in links[1].poll(t0 + 10 * MS) if m.kind == MAPDIFF] == []
    assert links[1].stats.drops["bad_value"] == 1, links[1].stats.drops
    links[2].send(MAPDIFF, _diff(), t0 + S)
    got = [m for m in links[1].poll(t0 + S + 10 * MS) if m.kind == MAPDIFF]
    assert len(got) == 1 and isinstance(got[0].payload, MapDiff)
    assert got[0].payload.run_starts.tolist() == [100, 400]


def _f(n: float, e: float) -> Frontier:
    return Frontier(10, (n, e, -2.0), (n, e, -2.0), 50)


def test_the_frontier_split_gives_each_frontier_to_the_nearest_vehicle() -> None:
    frontiers = [_f(1.0, 1.0), _f(9.0, 1.0), _f(1.0, 9.0), _f(5.0, 5.0)]
    splits = {i: FrontierSplit(i) for i in (1, 2)}
    where = {1: (0.0, 0.0), 2: (10.0, 0.0)}
    for s in splits.values():
        for pid, ne in where.items():
            s.update_peer(pid, ne, 0.0)
    mine = {i: splits[i](frontiers, where[i]) for i in (1, 2)}
    assert [f.viewpoint_ned_m[:2] for f in mine[1]] == [(1.0, 1.0), (1.0, 9.0), (5.0, 5.0)]  # a tie: id 1
    assert [f.viewpoint_ned_m[:2] for f in mine[2]] == [(9.0, 1.0)]
    assert splits[2]([_f(1.0, 1.0)], where[2]) == [_f(1.0, 1.0)] and splits[2].shared_out == 1  # none: all
    splits[1].now_s = 10.0  # the peer's state is stale: it is left out of the split
    assert splits[1](frontiers, where[1]) == frontiers
