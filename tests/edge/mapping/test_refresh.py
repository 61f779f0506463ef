"""The map refresh (`edge.mapping.diffs`, "Lost diffs"): over the lockstep link twin with 30 % seeded loss two
maps reach the same labels with it and not without; a refresh of what the receiver knows changes nothing,
cannot clear what it saw occupied itself, and a bad one is dropped and counted; the budget holds on the
wire and the walk covers every announced cell; a bad budget is an error naming it."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from edge.mapping.builder import MapBuilder
from edge.mapping.diffs import (
    MESSAGE_BYTES,
    REFRESH_SEQ,
    RUN_BYTES,
    DiffExchange,
    MapDiff,
    decode_runs,
    encode_runs,
    refresh_runs,
    split,
)
from edge.mapping.feed import SteppedMap
from edge.mapping.occupancy import FREE, OCCUPIED, UNKNOWN, MapConfig, MapError, ScanBatch
from edge.mapping.scans import DepthCamera, Pose, ScanCounters, depth_batch
from edge.swarm.kinds import MAPDIFF
from edge.swarm.lockstep import LockstepBus, LockstepLinkParams
from edge.swarm.messages import decode, encode
from hil.sim.depth import DepthNoise, DepthRenderer
from tests.edge.mapping.test_diffs import BOX, RES, _room
from tests.edge.swarm.helpers import KEY, MS, S

PERIOD_S = 0.5
BUDGET = 5000.0  # B/s: 346 runs a refresh message every half second
POSES = [
    Pose((n, e, -2.0), (0.0, 0.0, yaw))
    for n, e in ((2.0, 2.0), (6.0, 3.0), (9.0, 9.0))
    for yaw in np.linspace(0.0, 2.0 * math.pi, 6, endpoint=False)
]


def _map(refresh: float) -> SteppedMap:
    builder = MapBuilder(MapConfig(box=BOX, resolution_m=RES, pool_bytes=4 << 20))
    ex = DiffExchange(BOX, RES, PERIOD_S, first_due_ns=round(PERIOD_S * S), refresh_bytes_per_s=refresh)
    return SteppedMap(builder, exchange=ex)


def _batches() -> list[ScanBatch]:
    camera = DepthCamera(width_px=32, height_px=24)
    renderer = DepthRenderer(_room(), camera, DepthNoise(), seed=4)
    out = []
    for k, pose in enumerate(POSES):
        batch = depth_batch(renderer.render(k, pose), camera, pose, ScanCounters())
        assert batch is not None
        out.append(batch)
    return out


def _fly(refresh: float, seconds: float, loss: float = 0.3) -> tuple[SteppedMap, SteppedMap, int]:
    """Vehicle 1 scans the room (a frame every half second), then hovers; vehicle 2 scans nothing and
    only fuses what reaches it on the lockstep link twin (seeded loss). Returns both maps and the bytes
    vehicle 1 sent."""
    bus = LockstepBus(LockstepLinkParams(latency_s=0.005, loss=loss), seed=7)
    a, b = bus.attach(1, (1, 2), KEY), bus.attach(2, (1, 2), KEY)
    sender, receiver = _map(refresh), _map(refresh)
    batches = _batches()
    sent = 0
    for k in range(round(seconds / 0.05)):
        t = k * 50 * MS
        if k % 10 == 0 and k // 10 < len(batches):
            sender.submit(t, batches[k // 10])
        for part in sender.take_diffs(t):
            wire = a.send(MAPDIFF, part, t)
            assert wire is not None
            sent += len(wire)
        for m in b.poll(t):
            if isinstance(m.payload, MapDiff):
                receiver.submit_diff(t, m.payload)
        a.poll(t)
    return sender, receiver, sent


def _held(sender: SteppedMap, receiver: SteppedMap) -> tuple[float, float, bool]:
    """Of the sender's announced cells, the fraction the receiver knows and the fraction it holds with the
    same label; and whether the receiver knows nothing the sender did not announce."""
    assert sender.exchange is not None
    differ = sender.exchange.differ
    linear, labels = differ.announced_cells()
    got = receiver.builder.map.labels(differ.grid.centres_of(linear))
    rest = np.setdiff1d(np.arange(differ.grid.size), linear)
    nothing_else = bool(np.all(receiver.builder.map.labels(differ.grid.centres_of(rest)) == UNKNOWN))
    return float(np.mean(got != UNKNOWN)), float(np.mean(got == labels)), nothing_else


def test_over_a_lossy_link_the_refresh_brings_the_peer_to_the_senders_labels() -> None:
    flight_s = len(POSES) * 0.5 + 30.0
    # the ceiling: over a lossless link the peer knows every announced cell, with the sender's label but
    # where that changed on the sender (one fused hit after a fused miss is not the sender's evidence)
    sender, receiver, plain = _fly(0.0, flight_s, loss=0.0)
    known, lossless_same, nothing_else = _held(sender, receiver)
    assert known == 1.0 and lossless_same > 0.99 and nothing_else
    # without the refresh the cells of the lost diffs are never sent again: the peer misses them for good
    sender, receiver, _ = _fly(0.0, flight_s)
    known, same, nothing_else = _held(sender, receiver)
    assert known < 0.9 and same < 0.9 and nothing_else
    # with it: the walk's bound is the sender's runs over the budget's runs a period; after 6 walks a run
    # is missing only if its diff and 6 refreshes were all lost (0.3 ** 7: none on this seed)
    sender, receiver, sent = _fly(BUDGET, flight_s)
    assert sender.exchange is not None and receiver.exchange is not None
    linear, labels = sender.exchange.differ.announced_cells()
    walk_s = math.ceil(encode_runs(linear, labels)[0].size / refresh_runs(BUDGET, PERIOD_S)) * PERIOD_S
    assert 6 * walk_s < 30.0
    known, same, nothing_else = _held(sender, receiver)
    assert known == 1.0 and same >= lossless_same - 0.001 and nothing_else
    st = receiver.exchange.stats()
    assert st.refreshes > 0 and st.refresh_cells_new > 0 and st.refresh_cells_known > st.refresh_cells_new
    assert not st.dropped
    # the refresh kept to its budget on the wire, on top of the diffs
    out = sender.exchange.stats()
    assert 0 < out.refreshes_sent <= flight_s / PERIOD_S
    assert sent - plain <= BUDGET * flight_s


def test_a_refresh_of_cells_the_receiver_knows_changes_nothing_and_cannot_clear_its_own_hits() -> None:
    sender, receiver, _ = _fly(BUDGET, len(POSES) * 0.5 + 5.0, loss=0.0)
    assert sender.exchange is not None and receiver.exchange is not None
    counted = receiver.exchange.stats()
    assert counted.refreshes > 0 and counted.refresh_cells_new == 0  # lossless: no refresh was news
    before = receiver.builder.map.to_bytes()
    # a whole walk of refreshes of cells it already holds: nothing fused, nothing counted twice
    for _ in range(40):
        refresh = sender.exchange.differ.refresh(refresh_runs(BUDGET, PERIOD_S))
        assert refresh is not None and refresh.diff_seq == REFRESH_SEQ
        assert receiver.exchange.fuse(refresh, receiver.builder) == 0
    assert receiver.builder.map.to_bytes() == before
    st = receiver.exchange.stats()
    assert st.cells_applied == counted.cells_applied and st.refresh_cells_new == counted.refresh_cells_new
    assert st.refreshes == counted.refreshes + 40 and not st.dropped
    # the receiver's own hits: a peer's refresh calling them free, forty times, leaves them occupied
    own = _map(BUDGET)
    for batch in _batches()[:6]:
        own.submit(0, batch)
    assert own.exchange is not None
    own.take_diffs(S)  # announced: its own
    linear, labels = own.exchange.differ.announced_cells()
    occupied = linear[labels == OCCUPIED]
    assert occupied.size > 100
    starts, lengths, values = encode_runs(occupied, np.full(occupied.size, FREE, np.int8))
    lie = MapDiff(REFRESH_SEQ, RES, BOX.min_ned_m, own.exchange.differ.grid.shape, starts, lengths, values)
    before = own.builder.map.to_bytes()
    for _ in range(40):
        for part in split(lie):
            assert own.exchange.fuse(part, own.builder) == 0
    assert own.builder.map.to_bytes() == before
    centres = own.exchange.differ.grid.centres_of(occupied)
    assert np.all(own.builder.map.labels(centres) == OCCUPIED)
    # a cell it never heard of is fused from one refresh, then never again
    fresh = _map(BUDGET)
    assert fresh.exchange is not None
    for part in split(lie):
        fresh.submit_diff(0, part)
    assert np.all(fresh.builder.map.labels(centres) == FREE)
    again = fresh.builder.map.to_bytes()
    for part in split(lie):
        fresh.submit_diff(0, part)
    assert fresh.builder.map.to_bytes() == again
    assert fresh.exchange.stats().refresh_cells_new == occupied.size


def _bad(diff: MapDiff) -> list[MapDiff]:
    starts, lengths, values = diff.run_starts.copy(), diff.run_lengths.copy(), diff.run_values.copy()
    starts[0] = 10**9
    lengths[0] = 0
    values[0] = 7
    return [
        replace(diff, resolution_m=math.nan),
        replace(diff, run_starts=starts),
        replace(diff, run_values=diff.run_values[:-1]),
        replace(diff, resolution_m=0.25 * 1.5),
        replace(diff, run_lengths=lengths),
        replace(diff, run_values=values),
    ]


def test_a_bad_refresh_is_dropped_and_counted_by_reason_and_fuses_nothing() -> None:
    sender, _, _ = _fly(BUDGET, 3.0, loss=0.0)
    assert sender.exchange is not None
    refresh = sender.exchange.differ.refresh(50)
    assert refresh is not None and refresh.runs == 50
    receiver = _map(BUDGET)
    assert receiver.exchange is not None
    for diff in _bad(refresh):
        receiver.submit_diff(0, diff)
    assert receiver.error is None
    st = receiver.exchange.stats()
    assert dict(st.dropped) == {
        "not finite": 1,
        "out of the box": 1,
        "truncated": 1,
        "grid mismatch": 1,
        "empty run": 1,
        "bad label": 1,
    }
    assert st.received == 6 and st.applied == 0 and st.cells_applied == 0 and st.refreshes == 0
    grid = receiver.exchange.differ.grid
    assert np.all(receiver.builder.map.labels(grid.centres_of(np.arange(grid.size))) == UNKNOWN)
    # a forged NaN grid in a refresh is refused by the codec before it is sent
    with pytest.raises(ValueError, match=r"mapdiff\.grid"):
        encode(MAPDIFF, 1, 0, 1, replace(refresh, resolution_m=math.nan))


def test_the_refresh_keeps_to_its_budget_and_its_walk_covers_every_announced_cell() -> None:
    sender = _map(1000.0)
    assert sender.exchange is not None
    assert sender.take_diffs(S) == []  # nothing announced: nothing to refresh, nothing sent
    for k, batch in enumerate(_batches()):
        sender.submit(k, batch)
    parts = sender.take_diffs(2 * S)
    assert [p.diff_seq for p in parts][-1] == REFRESH_SEQ and parts[0].diff_seq == 1
    linear, labels = sender.exchange.differ.announced_cells()
    runs = refresh_runs(1000.0, PERIOD_S)
    assert runs == (500 - MESSAGE_BYTES) // RUN_BYTES == 61
    seen = [decode_runs(parts[-1])[0]]
    for _ in range(2000):
        refresh = sender.exchange.differ.refresh(runs)
        assert refresh is not None and refresh.runs <= runs
        wire = encode(MAPDIFF, 1, 0, 1, refresh)
        assert len(wire) <= 1000.0 * PERIOD_S  # the budget a period, on the wire
        got = decode(MAPDIFF, bytes(wire))
        assert isinstance(got, MapDiff)
        cells, values = decode_runs(got)
        assert np.array_equal(values, labels[np.searchsorted(linear, cells)])  # its announced labels
        wrapped = np.flatnonzero(cells == linear[0])
        if wrapped.size:  # the walk wrapped round to the first cell (within this message)
            seen.append(cells[: wrapped[0]])
            break
        seen.append(cells)
    else:
        pytest.fail("the walk never wrapped round")
    walked = np.concatenate(seen)
    assert np.array_equal(np.unique(walked), linear)  # every announced cell, in one walk
    assert walked.size - linear.size < len(seen) * 2  # each once (a run cut at a window end: one more)
    # a peer's other label for a cell makes it the peer's, not refreshed as this vehicle's
    other = np.where(labels[:10] == FREE, OCCUPIED, FREE).astype(np.int8)
    sender.exchange.differ.mark(linear[:10], other)
    assert np.array_equal(sender.exchange.differ.announced_cells()[0], linear[10:])


def test_the_message_sizes_the_budget_counts_with_are_the_codecs() -> None:
    for n in (0, 1, 10, 100, 2048):
        diff = MapDiff(
            REFRESH_SEQ,
            RES,
            BOX.min_ned_m,
            (48, 48, 16),
            np.arange(n, dtype=np.uint32) * 2,
            np.ones(n, np.uint16),
            np.zeros(n, np.int8),
        )
        size = len(encode(MAPDIFF, 1, 0, 1, diff))
        assert MESSAGE_BYTES + RUN_BYTES * n - 4 <= size <= MESSAGE_BYTES + RUN_BYTES * n


@pytest.mark.parametrize(
    ("budget", "period", "message"),
    [
        (-1.0, 1.0, "refresh_bytes_per_s = -1.0: must be 0 (no refresh) or a positive rate"),
        (math.nan, 1.0, "refresh_bytes_per_s = nan: must be 0"),
        (math.inf, 1.0, "refresh_bytes_per_s = inf: must be 0"),
        (50.0, 1.0, "refresh_bytes_per_s = 50.0: 50 B a diff period of 1.0 s buys no run"),
        (1000.0, 0.05, "expected 0 or at least 1580"),
    ],
)
def test_a_bad_refresh_budget_is_an_error_naming_it(budget: float, period: float, message: str) -> None:
    with pytest.raises(MapError) as exc:
        refresh_runs(budget, period)
    assert message in str(exc.value)
    with pytest.raises(MapError, match="refresh_bytes_per_s"):
        DiffExchange(BOX, RES, period, refresh_bytes_per_s=budget)
    assert refresh_runs(0.0, period) == 0
