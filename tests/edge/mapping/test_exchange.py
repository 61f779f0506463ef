"""The diff exchange (edge.mapping.diffs.DiffExchange) as the map runners run it: its schedule, the map
thread taking a vehicle's diffs and fusing a peer's, the stepped map doing the same at once, the bounded
outbox; bad diffs handed to a runner are dropped and counted, never raised."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from edge.mapping.builder import MapBuilder, MapWorker
from edge.mapping.diffs import DiffExchange, MapDiff, split
from edge.mapping.feed import SteppedMap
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
