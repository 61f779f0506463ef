"""Map diffs: what a vehicle tells its peers of its map, and how a peer fuses what it is told.

What travels. The cells of the mission box, at the map's resolution, whose label (free or occupied) on
the sender changed since its last diff, as runs: a run is consecutive cells of the box grid's linear
index (C order, down fastest) that all changed to the same label, sent as (first index uint32, length
uint16, label int8), 7 bytes a run. Why labels and runs, not the scans or the log-odds:

- The scans themselves (a 64 x 48 depth frame's end points and miss directions at 5 Hz) are 3072 rays a
  frame, 18 kB even at int16 per coordinate: about 90 kB/s a vehicle, whatever the map already knew.
- A changed cell with its log-odds quantised to int8 and its key is 5-7 bytes a cell, and the bindings
  give no vectorised read of a cell's log-odds (`getLabels` is the only batched query, 0.45 us a point),
  so the sender could not afford to read them every second.
- Labels change once for most cells (unknown -> free, unknown -> occupied), and what a vehicle clears
  in a second lies in runs along the down axis. Measured in the warehouse (`hil explore-swarm`, three
  vehicles, 3 seeds): 2.2-2.9 bytes a changed cell (runs of about 2.7 cells), 8.5-15 kB/s a vehicle.

How it is fused. A peer turns each received cell into one measurement at the cell's centre: a hit for
occupied, a miss for free (`OccupancyMap.update_cells`, OctoMap's `updateNodes`), so a cell the peer
never saw takes the sender's label, and a cell it saw is fused with its own evidence (its own hits
outweigh one peer miss: a peer cannot clear what this vehicle saw occupied by itself).

The sender's side (`MapDiffer`) keeps a dense int8 copy of the labels it (or a peer, for cells a peer
told it) last announced, and reads the map only where its own inserts touched it since the last diff:
the cells along a batch's rays (`ray_cells`) or the box of its rays (`batch_box`), whichever is fewer
cells, gathered in a mask over the grid and read in chunks of `LABEL_CHUNK`. Measured (40 x 40 x 6 m box
at 0.2 m, nine 20 m rays and the downward range turning for a second, on this loaded 2-core machine):
the box of the rays 547 k cells, 0.8-1.8 s of `getLabels` holding the interpreter lock; the cells along
them 0.06 s, the same changed cells. A depth frame's rays too (the frustum's cells, counted once however
many rays share them): with the rangers and a 64 x 48 camera at 5 Hz turning 0.6 rad/s, a diff read
63-64 k cells in 0.07-0.09 s (the box of the rays: 121-134 k, 0.18-0.38 s), the same changed cells,
for 12-13 ms more of the map thread a frame to find them: the map sharing's CPU 40-55 % less in all, and
no read holds the lock longer than 13 ms (the box's: up to 40 ms). A cell a peer told it is marked
announced (`MapDiffer.mark`), so diffs are not echoed round the swarm. A diff is split into messages of
at most `max_runs` runs (`split`: the peer-link message cap).

What is refused (`check_diff`, `DiffCounters` counts by reason, nothing raises on the receive path): a
grid that is not the receiver's (resolution, corner or shape: NaN included), runs out of the box, arrays
of different lengths (a truncated diff), a label that is neither free nor occupied, a zero-length run.

Lost diffs: the refresh. A diff goes out once, when a label changes, so on a lossy link (the lockstep
link twin's seeded loss; a radio) the cells of a lost diff stay unknown at that peer until it scans them
itself. With a budget (`refresh_bytes_per_s`, the daemon's `[mapping] diff_refresh_bytes_per_s`), every
`period_s`, after the diff, `DiffExchange.take` adds a refresh: the next slice of the labels this vehicle
announced itself (`MapDiffer.refresh`; not the cells peers told it), as the same runs, walking the grid's
linear index on from where the last refresh stopped and wrapping round, at most `refresh_runs` runs
(`MESSAGE_BYTES` a message and `RUN_BYTES` a run within the budget) and marked by `diff_seq`
`REFRESH_SEQ` (the wire format is the diff's). A peer fuses a refresh's cell only where it is news there
(`MapDiffer.news`): not a cell it announced itself and not the label a peer last told it (a cell it never
heard of, or one whose change it missed). So a refresh of what the receiver holds fuses nothing (its map's
bytes unchanged: nothing counted twice), and it never fuses against the receiver's own announced evidence
(a peer's refresh cannot clear what this vehicle saw occupied); a cell two peers label differently and
this vehicle never saw takes each one's label at most once a walk. A lost cell comes back within one walk
(the sender's own runs over `refresh_runs`, times `period_s`) unless that refresh is lost too: after k walks
it is missing with probability loss^(k + 1).

Why a rolling refresh and not sequence numbers with NACKs: a NACK needs a message kind and a return path of
its own, the sender a history of its diffs and every peer's gaps by sender, and at 30 % loss the NACK and
the resend are each lost as often as the diff; the refresh needs no state at the receiver beyond the
announced labels it keeps anyway, its bytes are bounded by configuration, and it repairs a peer that
joined late or restarted as well. Its cost is that it re-sends what the peers hold. The announced labels
walked in index order make long runs, 4-16 cells a run against the diffs' 2.7, and a refresh costs the
sender 0.5-0.7 ms (a 200 x 200 x 30 grid, half known).

Measured on the lockstep swarm bench (`hil bench run exploration_swarm`'s setup, 3 vehicles, 60 s of
exploring then return and land, seeds 1 and 2; runs/refresh/measure.py, hil/bench/README.md "Lost map
diffs"): of each vehicle's announced cells, the mean (worst pair) fraction its peers' maps held at the end
was 1.000 at 0 % loss with or without the refresh (the flights identical: the refresh was news for
0-605 cells a vehicle); at 30 % loss 0.891 (0.800) and 0.915 (0.782) without it, 0.947 (0.891) and
0.901 (0.861) at 2000 B/s, 0.958 (0.920) and 0.961 (0.931) at 5000 B/s, against diffs of 1.3-15.5 kB/s
a vehicle (each flight is its own: the maps steer the missions). At 2000 B/s a walk of a vehicle's cells
took 26-169 s by the end of the flight, at 5000 B/s 39-54 s: the default (`REFRESH_BYTES_PER_S`) is
5000 B/s, a lost cell back within a minute or so with probability 0.7, two walks 0.91.

`DiffExchange` is the whole of one vehicle's side, as every driver runs it where the map is written (the
daemon's map thread, `edge.mapping.builder.MapWorker`; the stepped map of the lockstep bench,
`edge.mapping.feed.SteppedMap`; the kinematic swarm bench's loop): `on_insert` after each of the vehicle's
own batches, `due` / `take` every `period_s` for the split diff to send, `fuse` for a peer's. A runner in
its own thread hands what `take` gave to the sending thread through `post` / `drain` (a bounded outbox: a
sender that does not drain loses the oldest, counted).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from numpy.typing import NDArray

from edge.mapping.builder import MapBuilder
from edge.mapping.occupancy import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    FloatArray,
    MapError,
    MissionBox,
    OccupancyMap,
    ScanBatch,
    with_face_neighbours,
)

#: Runs in one diff message: 7 bytes a run keeps a message near 14.4 kB, under the link's 16 kB cap.
MAX_RUNS_PER_MESSAGE = 2048
#: A diff message's bytes on the wire: `MESSAGE_BYTES` with no run (header, grid, signature tag), and
#: `RUN_BYTES` a run (measured with `edge.swarm.messages.encode`: 70 B empty, 79 B one run, 770 B 100).
MESSAGE_BYTES: Final = 72
RUN_BYTES: Final = 7
#: The `diff_seq` of a refresh (module docstring): the diffs number theirs from 1.
REFRESH_SEQ: Final = 0
#: The refresh's budget by default (`[mapping] diff_refresh_bytes_per_s`; module docstring, "Lost diffs").
REFRESH_BYTES_PER_S: Final = 5000.0
#: Cells a refresh looks at in one step of its walk over the box grid.
REFRESH_WINDOW: Final = 65536
#: Cells a `MapDiffer` reads from the map in one call (about 4-25 ms of the bindings' `getLabels`).
LABEL_CHUNK = 8192
_MAX_RUN = 65535


@dataclass(frozen=True, slots=True)
class MapDiff:
    """Cells whose label changed, as runs over the box grid's linear index (module docstring)."""

    diff_seq: int
    resolution_m: float
    grid_lo_ned_m: tuple[float, float, float]
    shape: tuple[int, int, int]
    run_starts: NDArray[np.uint32]
    run_lengths: NDArray[np.uint16]
    run_values: NDArray[np.int8]

    @property
    def runs(self) -> int:
        return int(self.run_starts.shape[0])

    @property
    def cells(self) -> int:
        return int(self.run_lengths.astype(np.int64).sum())


@dataclass(slots=True)
class DiffCounters:
    """Diffs a vehicle received, applied and dropped (by reason), and the cells they carried."""

    received: int = 0
    applied: int = 0
    cells_applied: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    refreshes: int = 0
    """Refresh messages among those applied (`REFRESH_SEQ`)."""
    refresh_cells_new: int = 0
    """Cells of those refreshes this vehicle had not heard of (fused, and in `cells_applied`)."""
    refresh_cells_known: int = 0
    """Cells of those refreshes it had heard of or announced itself (ignored)."""

    def drop(self, reason: str) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def add(self, other: DiffCounters) -> None:
        """Another set of counts into these."""
        self.received += other.received
        self.applied += other.applied
        self.cells_applied += other.cells_applied
        self.refreshes += other.refreshes
        self.refresh_cells_new += other.refresh_cells_new
        self.refresh_cells_known += other.refresh_cells_known
        for reason, n in other.dropped.items():
            self.dropped[reason] = self.dropped.get(reason, 0) + n


class DiffGrid:
    """The mission box at the map's resolution: cell indices, linear indices and centres."""

    def __init__(self, box: MissionBox, resolution_m: float) -> None:
        if not (math.isfinite(resolution_m) and resolution_m > 0.0):
            raise MapError(f"diff grid: resolution_m = {resolution_m}: must be a positive distance")
        self.resolution_m = resolution_m
        self.lo = np.asarray(box.min_ned_m, dtype=np.float64)
        self.shape: tuple[int, int, int] = (
            max(1, math.ceil(box.size_m[0] / resolution_m - 1e-9)),
            max(1, math.ceil(box.size_m[1] / resolution_m - 1e-9)),
            max(1, math.ceil(box.size_m[2] / resolution_m - 1e-9)),
        )
        self.size = int(np.prod(self.shape))

    def index_of(self, point: FloatArray) -> NDArray[np.int64]:
        idx = np.floor((np.asarray(point, dtype=np.float64) - self.lo) / self.resolution_m).astype(np.int64)
        clipped: NDArray[np.int64] = np.clip(idx, 0, np.asarray(self.shape) - 1)
        return clipped

    def centres_of(self, linear: NDArray[np.int64]) -> FloatArray:
        idx = np.stack(np.unravel_index(linear, self.shape), axis=-1).astype(np.float64)
        out: FloatArray = self.lo + (idx + 0.5) * self.resolution_m
        return out


def encode_runs(
    linear: NDArray[np.int64], values: NDArray[np.int8]
) -> tuple[NDArray[np.uint32], NDArray[np.uint16], NDArray[np.int8]]:
    """Sorted linear indices and their labels as runs of consecutive indices with the same label (a run
    longer than uint16 is cut)."""
    if linear.size == 0:
        return np.zeros(0, np.uint32), np.zeros(0, np.uint16), np.zeros(0, np.int8)
    brk = np.flatnonzero((np.diff(linear) != 1) | (np.diff(values) != 0)) + 1
    starts = np.concatenate([[0], brk])
    lengths = np.diff(np.concatenate([starts, [linear.size]]))
    if int(lengths.max()) > _MAX_RUN:  # cut: each run into ceil(length / _MAX_RUN) pieces
        pieces = (lengths + _MAX_RUN - 1) // _MAX_RUN
        first = np.repeat(np.cumsum(pieces) - pieces, pieces)
        k = np.arange(int(pieces.sum())) - first
        run_of = np.repeat(np.arange(starts.size), pieces)
        starts = starts[run_of] + k * _MAX_RUN
        lengths = np.minimum(lengths[run_of] - k * _MAX_RUN, _MAX_RUN)
    return (
        linear[starts].astype(np.uint32),
        lengths.astype(np.uint16),
        values[starts].astype(np.int8),
    )


def decode_runs(diff: MapDiff) -> tuple[NDArray[np.int64], NDArray[np.int8]]:
    """The linear indices and labels a diff's runs cover (the diff must have passed `check_diff`)."""
    lengths = diff.run_lengths.astype(np.int64)
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int8)
    offsets = np.repeat(np.cumsum(lengths) - lengths, lengths)
    linear = np.repeat(diff.run_starts.astype(np.int64), lengths) + (np.arange(total) - offsets)
    return linear, np.repeat(diff.run_values, lengths)


def split(diff: MapDiff, max_runs: int = MAX_RUNS_PER_MESSAGE) -> list[MapDiff]:
    """The diff as diffs of at most `max_runs` runs each (one per peer-link message)."""
    if max_runs < 1:
        raise MapError(f"split: max_runs = {max_runs}: must be at least 1")
    out = []
    for a in range(0, max(diff.runs, 1), max_runs):
        sl = slice(a, a + max_runs)
        out.append(
            MapDiff(
                diff.diff_seq,
                diff.resolution_m,
                diff.grid_lo_ned_m,
                diff.shape,
                diff.run_starts[sl],
                diff.run_lengths[sl],
                diff.run_values[sl],
            )
        )
    return out


def check_diff(diff: MapDiff, grid: DiffGrid) -> str:
    """ "" when the receiver can fuse the diff, else why not (a `DiffCounters` reason)."""
    n = diff.run_starts.shape[0]
    if diff.run_lengths.shape[0] != n or diff.run_values.shape[0] != n:
        return "truncated"
    geometry = (diff.resolution_m, *diff.grid_lo_ned_m)
    if not all(math.isfinite(v) for v in geometry):
        return "not finite"
    same = math.isclose(diff.resolution_m, grid.resolution_m, rel_tol=1e-5) and np.allclose(
        diff.grid_lo_ned_m, grid.lo, atol=1e-3
    )
    if not same or tuple(diff.shape) != grid.shape:
        return "grid mismatch"
    if n == 0:
        return ""
    lengths = diff.run_lengths.astype(np.int64)
    if int(lengths.min()) < 1:
        return "empty run"
    if int((diff.run_starts.astype(np.int64) + lengths).max()) > grid.size:
        return "out of the box"
    if not np.isin(diff.run_values, (FREE, OCCUPIED)).all():
        return "bad label"
    return ""


class MapDiffer:
    """A vehicle's side of the diffs: what changed in its own map since the last one (module docstring)."""

    def __init__(self, box: MissionBox, resolution_m: float) -> None:
        self.grid = DiffGrid(box, resolution_m)
        self._announced: NDArray[np.int8] = np.full(self.grid.shape, UNKNOWN, dtype=np.int8)
        # the cells whose `_announced` label is this vehicle's own announcement (what a refresh re-sends)
        self._own: NDArray[np.bool_] = np.zeros(self.grid.shape, dtype=np.bool_)
        self._cursor = 0  # where the next refresh goes on in its walk over the grid's linear index
        # the cells to read at the next diff: a mask over the grid (1 byte a cell, as `_announced`), so
        # the cells of many batches are one set without a sort, and a touched box adds only its own cells
        self._touched: NDArray[np.bool_] = np.zeros(self.grid.shape, dtype=np.bool_)
        self._any = False
        self._seq = 0
        self.cells_read = 0
        """Cells the diffs read from the map, cumulative (`LABEL_CHUNK` at most a call)."""

    def touch_cells(self, linear: NDArray[np.int64]) -> None:
        """Note that the vehicle's own inserts changed the map in these cells (linear indices)."""
        if linear.size:
            self._touched.reshape(-1)[linear] = True
            self._any = True

    def touch(self, lo_ned_m: FloatArray, hi_ned_m: FloatArray) -> None:
        """Note that the vehicle's own inserts changed the map inside [lo, hi] (NED metres)."""
        lo, hi = self.grid.index_of(lo_ned_m), self.grid.index_of(hi_ned_m) + 1
        self._touched[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = True
        self._any = True

    def diff(self, omap: OccupancyMap) -> MapDiff | None:
        """The cells whose label changed inside the touched box and cells since the last diff; None:
        none did. The map is read in chunks of `LABEL_CHUNK` cells: the bindings hold the interpreter
        lock for a whole call, and the daemon's control loop waits for no more than one chunk."""
        if not self._any:
            return None
        touched = self._touched.reshape(-1)
        linear = np.flatnonzero(touched)
        touched[linear] = False
        self._any = False
        self.cells_read += int(linear.size)
        labels = np.empty(linear.shape, dtype=np.int8)
        for a in range(0, linear.size, LABEL_CHUNK):
            labels[a : a + LABEL_CHUNK] = omap.labels(self.grid.centres_of(linear[a : a + LABEL_CHUNK]))
        flat = self._announced.reshape(-1)
        changed = (labels != flat[linear]) & (labels != UNKNOWN)
        if not changed.any():
            return None
        cells, values = linear[changed], labels[changed]
        flat[cells] = values
        self._own.reshape(-1)[cells] = True
        self._seq += 1
        starts, lengths, vals = encode_runs(cells, values)
        return MapDiff(
            self._seq,
            self.grid.resolution_m,
            (float(self.grid.lo[0]), float(self.grid.lo[1]), float(self.grid.lo[2])),
            self.grid.shape,
            starts,
            lengths,
            vals,
        )

    def mark(self, linear: NDArray[np.int64], values: NDArray[np.int8]) -> None:
        """Cells a peer announced: not announced again unless this vehicle's own label differs (a cell
        this vehicle announced with another label is no longer its own to refresh)."""
        flat = self._announced.reshape(-1)
        self._own.reshape(-1)[linear[flat[linear] != values]] = False
        flat[linear] = values

    def news(self, linear: NDArray[np.int64], values: NDArray[np.int8]) -> NDArray[np.bool_]:
        """Which of a refresh's cells are news here: not this vehicle's own announcement, and not the
        label a peer last told it (a cell it never heard of, or one whose change it missed)."""
        out: NDArray[np.bool_] = (self._announced.reshape(-1)[linear] != values) & ~self._own.reshape(-1)[
            linear
        ]
        return out

    def announced_cells(self) -> tuple[NDArray[np.int64], NDArray[np.int8]]:
        """The cells this vehicle announced itself (and no peer since told it otherwise), their labels."""
        linear = np.flatnonzero(self._own.reshape(-1))
        return linear, self._announced.reshape(-1)[linear]

    def refresh(self, max_runs: int) -> MapDiff | None:
        """The next slice of this vehicle's own announced labels (module docstring), at most `max_runs`
        runs: the walk over the grid's linear index goes on from where the last refresh stopped and wraps
        round; one call looks at the whole grid at most once. None: nothing announced yet."""
        if max_runs < 1:
            raise MapError(f"refresh: max_runs = {max_runs}: must be at least 1")
        own, labels, size = self._own.reshape(-1), self._announced.reshape(-1), self.grid.size
        parts: list[tuple[NDArray[np.uint32], NDArray[np.uint16], NDArray[np.int8]]] = []
        runs, looked, at = 0, 0, self._cursor
        while looked < size and runs < max_runs:
            end = min(at + REFRESH_WINDOW, size)
            linear = np.flatnonzero(own[at:end]) + at
            starts, lengths, vals = encode_runs(linear, labels[linear])
            take = min(starts.size, max_runs - runs)
            if take < starts.size:  # the budget ends inside this window: go on after the last run sent
                end = int(starts[take]) if take else at
                starts, lengths, vals = starts[:take], lengths[:take], vals[:take]
            parts.append((starts, lengths, vals))
            runs += take
            looked += end - at
            at = end % size
        self._cursor = at
        if runs == 0:
            return None
        return MapDiff(
            REFRESH_SEQ,
            self.grid.resolution_m,
            (float(self.grid.lo[0]), float(self.grid.lo[1]), float(self.grid.lo[2])),
            self.grid.shape,
            np.concatenate([p[0] for p in parts]),
            np.concatenate([p[1] for p in parts]),
            np.concatenate([p[2] for p in parts]),
        )


def apply_diff(diff: MapDiff, builder: MapBuilder, differ: MapDiffer, counters: DiffCounters) -> int:
    """Fuse a received diff into the builder's map (its grid refreshed there at the next view); the
    cells fused (0: dropped or empty). Never raises on a bad diff: it is dropped and counted by reason."""
    counters.received += 1
    why = check_diff(diff, differ.grid)
    if why:
        counters.drop(why)
        return 0
    linear, values = decode_runs(diff)
    refresh = diff.diff_seq == REFRESH_SEQ
    known = 0
    if refresh:  # only what is news here: a refresh re-stating what this vehicle holds fuses nothing
        new = differ.news(linear, values)
        known = int(linear.size - np.count_nonzero(new))
        linear, values = linear[new], values[new]
    if linear.size and not builder.insert_cells(differ.grid.centres_of(linear), values == OCCUPIED):
        counters.drop("pool full")
        return 0
    if refresh:
        counters.refreshes += 1
        counters.refresh_cells_known += known
        counters.refresh_cells_new += int(linear.size)
    elif linear.size == 0:
        return 0
    differ.mark(linear, values)
    counters.applied += 1
    counters.cells_applied += int(linear.size)
    return int(linear.size)


def batch_box(batch: ScanBatch) -> tuple[FloatArray, FloatArray]:
    """The NED box a batch can change: the box of its rays (its origin, its hits, its misses at their
    reach; a ray changes only the cells it passes through, all inside that box). The origin +- the reach
    is 14 times the cells for the daemon's horizontal rays and downward range: a diff read 140 k labels
    (0.24 s) where 10 k do."""
    origin = np.asarray(batch.origin_ned_m, dtype=np.float64)
    lo, hi = origin.copy(), origin.copy()
    for ends in (batch.hits, origin + np.asarray(batch.misses, dtype=np.float64) * batch.reach_m):
        if ends.shape[0]:
            lo = np.minimum(lo, ends.min(axis=0))
            hi = np.maximum(hi, ends.max(axis=0))
    return lo, hi


#: Messages waiting in a `DiffExchange`'s outbox for the sending thread; beyond it the oldest are lost.
OUTBOX_SIZE = 256


@dataclass(frozen=True, slots=True)
class ExchangeStats:
    """A `DiffExchange`'s counters at one moment (cumulative)."""

    diffs: int
    """Diffs taken (each one or more messages)."""
    parts: int
    """Messages they were split into."""
    cells_sent: int
    outbox_lost: int
    """Messages the outbox lost because the sender did not drain it."""
    received: int
    applied: int
    cells_applied: int
    dropped: tuple[tuple[str, int], ...]
    refreshes_sent: int = 0
    """Refresh messages taken (also in `parts`)."""
    refresh_cells_sent: int = 0
    """Cells they carried (not in `cells_sent`)."""
    refreshes: int = 0
    refresh_cells_new: int = 0
    refresh_cells_known: int = 0


class DiffExchange:
    """One vehicle's side of the swarm's map sharing (module docstring): its differ, the diff schedule,
    the fusing of peers' diffs, and the outbox to the sending thread. Everything but `drain` and `stats`
    runs in the thread that writes the map."""

    def __init__(
        self,
        box: MissionBox,
        resolution_m: float,
        period_s: float,
        *,
        first_due_ns: int | None = None,
        max_runs: int = MAX_RUNS_PER_MESSAGE,
        outbox_size: int = OUTBOX_SIZE,
        refresh_bytes_per_s: float = 0.0,
    ) -> None:
        """`first_due_ns`: when the first diff is due (None: `period_s` after the first `due` call).
        `refresh_bytes_per_s`: the refresh's budget (module docstring; 0: no refresh)."""
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise MapError(f"diff exchange: period_s = {period_s}: must be a positive time")
        if max_runs < 1:
            raise MapError(f"diff exchange: max_runs = {max_runs}: must be at least 1")
        self.refresh_runs = refresh_runs(refresh_bytes_per_s, period_s)
        self.differ = MapDiffer(box, resolution_m)
        self.counters = DiffCounters()
        self.period_ns = round(period_s * 1e9)
        self.max_runs = max_runs
        self._next_ns = first_due_ns
        self._outbox: deque[MapDiff] = deque()
        self._outbox_size = outbox_size
        self._lock = threading.Lock()
        self._diffs = self._parts = self._cells_sent = self._lost = 0
        self._refreshes = self._refresh_cells = 0

    def on_insert(self, batch: ScanBatch) -> None:
        """After the vehicle's own batch went into the map (refused batches change nothing): where it
        changed the map, as the box of its rays or the cells along them, whichever is fewer to read."""
        if not batch.size:
            return
        grid = self.differ.grid
        lo, hi = batch_box(batch)
        pad = grid.resolution_m  # the octree's cells need not line up with the box grid's
        box_cells = float(np.prod(np.ceil((hi - lo) / grid.resolution_m) + 3.0))
        cells = ray_cells(batch, grid, max_points=box_cells)
        if cells is None:
            self.differ.touch(lo - pad, hi + pad)
        else:
            self.differ.touch_cells(cells)

    def due(self, t_ns: int) -> bool:
        """Whether a diff is due at `t_ns` (and, if so, the next one `period_s` later; a clock that
        jumped back re-arms the schedule from now)."""
        nxt = self._next_ns
        if nxt is None:
            self._next_ns = t_ns + self.period_ns
            return False
        if t_ns >= nxt or nxt - t_ns > self.period_ns:
            self._next_ns = t_ns + self.period_ns
            return t_ns >= nxt
        return False

    def take(self, omap: OccupancyMap) -> list[MapDiff]:
        """What changed in the vehicle's map since the last diff, split into peer-link messages, and
        (with a refresh budget) the refresh's next slice after them."""
        diff = self.differ.diff(omap)
        parts = split(diff, self.max_runs) if diff is not None else []
        refresh = self.differ.refresh(self.refresh_runs) if self.refresh_runs else None
        extra = split(refresh, self.max_runs) if refresh is not None else []
        with self._lock:
            if diff is not None:
                self._diffs += 1
                self._cells_sent += diff.cells
            if refresh is not None:
                self._refreshes += len(extra)
                self._refresh_cells += refresh.cells
            self._parts += len(parts) + len(extra)
        return parts + extra

    def fuse(self, diff: MapDiff, builder: MapBuilder) -> int:
        """A peer's diff into the map (`apply_diff`: a bad one dropped and counted); the cells fused."""
        one = DiffCounters()  # the insert runs outside the lock: `stats` never waits for the octree
        cells = apply_diff(diff, builder, self.differ, one)
        with self._lock:
            self.counters.add(one)
        return cells

    def drop(self, reason: str) -> None:
        """A peer's diff lost before it reached `fuse` (received, then dropped for `reason`)."""
        with self._lock:
            self.counters.received += 1
            self.counters.drop(reason)

    def post(self, parts: list[MapDiff]) -> None:
        """`take`'s messages for the sending thread."""
        with self._lock:
            for part in parts:
                if len(self._outbox) >= self._outbox_size:
                    self._outbox.popleft()
                    self._lost += 1
                self._outbox.append(part)

    def drain(self) -> list[MapDiff]:
        """The messages posted since the last call, oldest first (the sending thread)."""
        with self._lock:
            out = list(self._outbox)
            self._outbox.clear()
        return out

    def stats(self) -> ExchangeStats:
        with self._lock:
            c = self.counters
            return ExchangeStats(
                self._diffs,
                self._parts,
                self._cells_sent,
                self._lost,
                c.received,
                c.applied,
                c.cells_applied,
                tuple(sorted(c.dropped.items())),
                self._refreshes,
                self._refresh_cells,
                c.refreshes,
                c.refresh_cells_new,
                c.refresh_cells_known,
            )


def refresh_runs(bytes_per_s: float, period_s: float) -> int:
    """The runs a refresh message may carry every `period_s` within `bytes_per_s` on the wire (0: no
    refresh). MapError when the budget is not a finite number >= 0, or buys no run in a period."""
    if not (math.isfinite(bytes_per_s) and bytes_per_s >= 0.0):
        raise MapError(f"refresh_bytes_per_s = {bytes_per_s}: must be 0 (no refresh) or a positive rate")
    if bytes_per_s == 0.0:
        return 0
    runs = math.floor((bytes_per_s * period_s - MESSAGE_BYTES) / RUN_BYTES)
    if runs < 1:
        raise MapError(
            f"refresh_bytes_per_s = {bytes_per_s}: {bytes_per_s * period_s:.0f} B a diff period of "
            f"{period_s} s buys no run (a message is {MESSAGE_BYTES} B and {RUN_BYTES} B a run): expected "
            f"0 or at least {(MESSAGE_BYTES + RUN_BYTES) / period_s:.0f}"
        )
    return min(runs, MAX_RUNS_PER_MESSAGE * 64)


#: `ray_cells` does not sample a batch whose samples would be more than this many times the cells of the
#: box of its rays (sampling them would cost more than reading the box).
SAMPLE_CAP: Final = 8


def ray_cells(batch: ScanBatch, grid: DiffGrid, *, max_points: float = math.inf) -> NDArray[np.int64] | None:
    """The grid cells along a batch's rays: each ray sampled every half cell (its end point included),
    with the 6 face neighbours of every sampled cell (OctoMap's ray walk also enters the cells a ray only
    clips at an edge or corner: on the daemon's rangers sweeping a turn, the samples alone left 10 % of
    the changed cells out, with the neighbours none). None when that is more than `max_points` cells to
    read (the box of the rays is then fewer).

    The count is of distinct cells: a depth frame's thousands of short rays share most of their cells
    near the camera (64 x 48 rays of 4-8 m, 40 % of them without a return: 32 k cells with their
    neighbours, against 126 k in the box of its rays; 7 ms). It gives up early (None) when the rays times
    the samples of the longest are more than `SAMPLE_CAP` times `max_points`."""
    origin = np.asarray(batch.origin_ned_m, dtype=np.float64)
    ends = np.vstack([batch.hits, origin + np.asarray(batch.misses, dtype=np.float64) * batch.reach_m])
    if ends.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    # in grid units (cells), float32: each ray's samples k = 0 .. m - 1 at its own step, the ones past its
    # end point clamped onto it (one (rays, m) array: no repeat of the rays, no sort of the samples)
    rays = (ends - origin) / grid.resolution_m
    counts = np.ceil(2.0 * np.linalg.norm(rays, axis=1)).astype(np.int64) + 1
    m = int(counts.max())
    if ends.shape[0] * m > SAMPLE_CAP * max_points:
        return None
    steps = (rays / np.maximum(counts - 1, 1)[:, None]).astype(np.float32)
    k = np.minimum(np.arange(m, dtype=np.float32)[None, :], (counts - 1).astype(np.float32)[:, None])
    start = ((origin - grid.lo) / grid.resolution_m).astype(np.float32)
    axes = []
    for axis in range(3):  # clipped into the box's cells first: truncation is then floor
        cells = start[axis] + steps[:, axis, None] * k
        axes.append(np.clip(cells, 0.0, float(grid.shape[axis] - 1), out=cells).astype(np.int32).reshape(-1))
    # the sampled cells and their face neighbours as a mask over the samples' box (a cell of margin)
    lo = [max(int(a.min()) - 1, 0) for a in axes]
    dims = [min(int(a.max()) + 2, n) - low for a, n, low in zip(axes, grid.shape, lo, strict=True)]
    sampled = np.zeros(dims[0] * dims[1] * dims[2], dtype=np.bool_)
    sampled[((axes[0] - lo[0]) * dims[1] + (axes[1] - lo[1])) * dims[2] + (axes[2] - lo[2])] = True
    i, j, kk = np.nonzero(with_face_neighbours(sampled.reshape(dims)))
    if i.size > max_points:
        return None
    out: NDArray[np.int64] = np.ravel_multi_index((i + lo[0], j + lo[1], kk + lo[2]), grid.shape)
    return out
