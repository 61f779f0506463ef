"""The diff exchange (edge.mapping.diffs.DiffExchange) as the map runners run it: its schedule, the map
thread taking a vehicle's diffs and fusing a peer's, the stepped map doing the same at once, the bounded
outbox; bad diffs handed to a runner are dropped and counted, never raised."""

from __future__ import annotations

import math
import threading
from dataclasses import replace

import numpy as np
import pytest

from edge.mapping.builder import DIFF_INBOX, MapBuilder, MapWorker
from edge.mapping.diffs import SAMPLE_CAP, DiffExchange, MapDiff, batch_box, decode_runs, ray_cells, split
from edge.mapping.feed import SteppedMap
from edge.mapping.frontiers import LabelGrid
from edge.mapping.occupancy import OCCUPIED, UNKNOWN, MapConfig, MapError, MissionBox, ScanBatch

BOX = MissionBox((-6.0, -6.0, -4.0), (6.0, 6.0, 0.0))
RES = 0.2
S = 1_000_000_000


def _builder() -> MapBuilder:
    return MapBuilder(MapConfig(box=BOX, resolution_m=RES, pool_bytes=4 << 20))


def _wall_batch() -> ScanBatch:
    """Rays from 2 m up at the origin to a wall 4 m north (a column of hits across it)."""
    hits = np.array([[4.0, e, z] for e in np.arange(-1.0, 1.01, 0.2) for z in (-2.2, -2.0, -1.8)])
    return ScanBatch((0.0, 0.0, -2.0), hits, np.zeros((0, 3)), 8.0)


def _wall(builder: MapBuilder) -> np.ndarray:
    return builder.map.labels(_wall_batch().hits)


def test_the_schedule_is_every_period_and_rearms_on_a_clock_that_jumped_back() -> None:
    ex = DiffExchange(BOX, RES, 0.5)
    assert not ex.due(10 * S)  # the first call arms it
    assert not ex.due(10 * S + S // 4)
    assert ex.due(10 * S + S // 2)
    assert not ex.due(10 * S + S // 2 + 1)
    assert not ex.due(2 * S)  # jumped back: re-armed from now, not waited out
    assert ex.due(2 * S + S // 2)
    first = DiffExchange(BOX, RES, 1.0, first_due_ns=S)
    assert not first.due(0) and first.due(S)
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(MapError, match="period_s"):
            DiffExchange(BOX, RES, bad)


def test_the_map_thread_takes_the_vehicles_diffs_and_fuses_a_peers() -> None:
    a = MapWorker(_builder(), view_period_s=0.05, exchange=DiffExchange(BOX, RES, 0.5))
    a.submit(0, _wall_batch())
    a.submit(S, _wall_batch())  # the batches' clock says a diff is due
    a.close()
    parts = a.take_diffs(S)
    assert parts and a.take_diffs(S) == []  # handed over once
    b_ex = DiffExchange(BOX, RES, 0.5)
    b = MapWorker(_builder(), view_period_s=0.05, exchange=b_ex)
    assert np.all(_wall(b.builder) == UNKNOWN)
    for part in parts:
        b.submit_diff(S, part)
    b.close()
    assert np.all(_wall(b.builder) == OCCUPIED)
    # the core's view of B's map has the wall: its grid re-read where the peer's cells fell
    fresh = LabelGrid(BOX, b.builder.grid.grid_m)
    fresh.refresh(b.builder.map)
    assert np.array_equal(b.builder.grid.labels, fresh.labels) and np.any(fresh.labels == OCCUPIED)
    st = b_ex.stats()
    assert st.received == len(parts) and st.applied == len(parts) and st.cells_applied > 0
    assert not st.dropped
    # what B was told is not B's to tell again
    assert b_ex.take(b.builder.map) == []


def _bad(diff: MapDiff) -> list[MapDiff]:
    """NaN in the grid, a run out of the box, run arrays of different lengths, another grid."""
    starts = diff.run_starts.copy()
    starts[0] = 10**9
    return [
        replace(diff, resolution_m=math.nan),
        replace(diff, run_starts=starts),
        replace(diff, run_values=diff.run_values[:-1]),
        replace(diff, resolution_m=0.25),
    ]


def test_bad_diffs_handed_to_either_runner_are_dropped_by_reason_and_the_map_goes_on() -> None:
    own = DiffExchange(BOX, RES, 0.5)
    builder = _builder()
    builder.insert(_wall_batch())
    own.on_insert(_wall_batch())
    (good,) = own.take(builder.map)
    for runner_kind in ("thread", "stepped"):
        ex = DiffExchange(BOX, RES, 0.5)
        runner: MapWorker | SteppedMap
        if runner_kind == "thread":
            runner = MapWorker(_builder(), view_period_s=0.05, exchange=ex)
        else:
            runner = SteppedMap(_builder(), exchange=ex)
        for diff in [*_bad(good), good]:
            runner.submit_diff(0, diff)
        runner.close()
        assert runner.error is None, runner_kind
        st = ex.stats()
        assert dict(st.dropped) == {
            "not finite": 1,
            "out of the box": 1,
            "truncated": 1,
            "grid mismatch": 1,
        }, runner_kind
        assert st.received == 5 and st.applied == 1, runner_kind
        assert np.all(_wall(runner.builder) == OCCUPIED), runner_kind


def test_the_stepped_map_takes_a_diff_when_one_is_due_and_only_with_an_exchange() -> None:
    ex = DiffExchange(BOX, RES, 1.0, first_due_ns=S)
    stepped = SteppedMap(_builder(), exchange=ex)
    stepped.submit(0, _wall_batch())
    assert stepped.take_diffs(S // 2) == []
    parts = stepped.take_diffs(S)
    assert sum(p.cells for p in parts) == ex.stats().cells_sent > 0
    plain = SteppedMap(_builder())
    plain.submit_diff(0, parts[0])  # no exchange: nothing shared, nothing fused
    assert plain.take_diffs(S) == [] and np.all(_wall(plain.builder) == UNKNOWN)


def test_the_outbox_keeps_the_newest_and_counts_what_it_lost() -> None:
    ex = DiffExchange(BOX, RES, 1.0, outbox_size=3)
    builder = _builder()
    builder.insert(_wall_batch())
    ex.on_insert(_wall_batch())
    (diff,) = ex.take(builder.map)
    parts = split(diff, max_runs=1)
    assert len(parts) >= 5
    ex.post(parts)
    assert ex.drain() == parts[-3:] and ex.drain() == []
    assert ex.stats().outbox_lost == len(parts) - 3


class _Held(MapBuilder):
    """A builder whose inserts wait for `go` (a map thread behind its batches)."""

    def __init__(self) -> None:
        super().__init__(MapConfig(box=BOX, resolution_m=RES, pool_bytes=4 << 20))
        self.go = threading.Event()
        self.held = threading.Event()

    def insert(self, batch: ScanBatch) -> bool:
        self.held.set()
        self.go.wait(5.0)
        return super().insert(batch)


def test_a_map_thread_behind_its_batches_drops_batches_never_a_peers_diff_until_its_inbox_is_full() -> None:
    own = DiffExchange(BOX, RES, 0.5)
    ref = _builder()
    ref.insert(_wall_batch())
    own.on_insert(_wall_batch())
    parts = split(own.take(ref.map)[0], max_runs=1)
    builder = _Held()
    ex = DiffExchange(BOX, RES, 60.0)
    worker = MapWorker(builder, view_period_s=0.05, queue_size=2, exchange=ex)
    for k in range(6):  # the first is held in the insert, two wait, three are dropped (oldest first)
        worker.submit(k, _wall_batch())
    assert builder.held.wait(5.0)  # the thread is in its first insert: it reads no diff until it returns
    sent = [parts[k % len(parts)] for k in range(DIFF_INBOX + 3)]
    for diff in sent:
        worker.submit_diff(9, diff)
    builder.go.set()
    worker.close()
    st = ex.stats()
    assert worker.dropped >= 2 and worker.error is None
    assert dict(st.dropped) == {"inbox full": 3} and st.received == len(sent)
    assert st.applied == DIFF_INBOX and np.all(_wall(builder) == OCCUPIED)


def test_the_cells_along_the_rays_hold_every_cell_the_box_of_the_rays_finds_changed() -> None:
    """The daemon's rangers sweeping a turn (9 rays of 10 m, the downward range): the exchange reads the
    cells along the rays, a fraction of their box, and finds every changed cell the box finds."""
    box = MissionBox((0.0, 0.0, -4.0), (20.0, 20.0, 0.0))
    builder = MapBuilder(MapConfig(box=box, resolution_m=RES, pool_bytes=8 << 20))
    along, whole = DiffExchange(box, RES, 1.0), DiffExchange(box, RES, 1.0)
    origin = np.array([6.0, 10.0, -2.0])
    for k in range(10):
        yaw = 0.3 * k
        angles = yaw + np.radians(np.arange(-40, 41, 10))
        dirs = np.stack([np.cos(angles), np.sin(angles), np.zeros(9)], axis=-1)
        hits = np.vstack([origin + 6.0 * dirs[:1], [[origin[0], origin[1], 0.0]]])  # a wall, the ground
        batch = ScanBatch((float(origin[0]), float(origin[1]), -2.0), hits, dirs[1:], 10.0)
        assert builder.insert(batch)
        along.on_insert(batch)
        whole.differ.touch(*(v + d for v, d in zip(batch_box(batch), (-RES, RES), strict=True)))
        origin = origin + np.array([0.2, 0.0, 0.0])
    cells = ray_cells(batch, along.differ.grid)
    assert cells is not None and cells.size < 0.2 * float(np.prod(along.differ.grid.shape))
    a = np.concatenate([decode_runs(p)[0] for p in along.take(builder.map)])
    b = np.concatenate([decode_runs(p)[0] for p in whole.take(builder.map)])
    assert a.size > 1000 and np.array_equal(a, b)
    # a depth frame's thousands of rays are counted by the cells they share (here all one ray's), and
    # more cells than the box's: None (the box is read); rays whose samples alone are: not sampled
    grid = along.differ.grid
    frame = ScanBatch((6.0, 10.0, -2.0), np.zeros((0, 3)), np.tile([[1.0, 0.0, 0.0]], (3072, 1)), 8.0)
    one = ray_cells(replace(frame, misses=frame.misses[:1]), grid)
    cells = ray_cells(frame, grid, max_points=5e4)
    assert one is not None and cells is not None and np.array_equal(cells, one) and 100 < one.size < 400
    assert ray_cells(frame, grid, max_points=one.size - 1) is None
    assert ray_cells(frame, grid, max_points=3072 * 81 / SAMPLE_CAP - 1) is None
