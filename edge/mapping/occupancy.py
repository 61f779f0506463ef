"""The occupancy map: an OctoMap octree of the space the vehicle's range sensors have seen, in local NED.

One `OccupancyMap` holds one `octomap.OcTree` (octomap-python, the bindings with Linux aarch64 wheels)
and is the only code that touches it. Every update is one batched `insertPointCloud` call: the bindings
update the inner nodes (and prune) over the whole tree after each non-lazy insert, so a tick's rays and a
depth frame go in together (`ScanBatch`): the rays that returned, whole beams with their end points marked
occupied, and the rays that returned nothing, which clear free space to the sensor's reach (inserted as
end points at twice the reach with `max_range` = the reach, which OctoMap clears up to the reach and
marks nothing occupied). The two are two calls, the first lazy, so the inner nodes are updated once.

The memory pool (`MapConfig.pool_bytes`, the paper's "memory pool utilization") is a hard limit. When an
insert leaves the tree above `compress_at` of the pool, the map first compresses itself: it sets every
node to its maximum-likelihood value (`toMaxLikelihood`) and updates the inner nodes, so that siblings that
agree are pruned into one coarser leaf; what that loses is the occupancy probability's history, not the
classification. If the tree is still above the pool after that, the map refuses further inserts and says
so (`MapStats.refused_batches`, `pool_full`): queries keep answering from what is known. A pool that cannot
hold one layer of the mission box at the map's resolution is refused at construction.

Coordinates are local NED metres (z down: altitudes are negative z). OctoMap is frame-agnostic.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import octomap
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Bytes a node of octomap's OcTree takes, measured: 335 k nodes in 8.6 MB (40 x 40 x 6 m at 0.2 m), 2.27 M
#: nodes in 61.9 MB (random clouds); the map re-measures it whenever it measures its memory.
BYTES_PER_NODE = 27.3
#: Inner nodes add about a third to the leaves of a fully expanded layer (1 + 1/8 + 1/64 + ... in 3-D,
#: nearer 4/3 for a flat layer whose parents have four children).
_INNER_FACTOR = 4.0 / 3.0

UNKNOWN = -1
FREE = 0
OCCUPIED = 1


class MapError(ValueError):
    """A map parameter or a map file is wrong; the message names it and its value."""


@dataclass(frozen=True, slots=True)
class MissionBox:
    """The axis-aligned box the mission maps, in local NED metres (z down: z_min is the top)."""

    min_ned_m: tuple[float, float, float]
    max_ned_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        for axis, lo, hi in zip("NED", self.min_ned_m, self.max_ned_m, strict=True):
            if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
                raise MapError(f"mission box: {axis} [{lo}, {hi}] must be finite with max > min")

    @property
    def size_m(self) -> tuple[float, float, float]:
        lo, hi = self.min_ned_m, self.max_ned_m
        return (hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2])

    def contains(self, points: FloatArray) -> NDArray[np.bool_]:
        lo = np.asarray(self.min_ned_m)
        hi = np.asarray(self.max_ned_m)
        inside: NDArray[np.bool_] = np.all((points >= lo) & (points <= hi), axis=-1)
        return inside


@dataclass(frozen=True, slots=True)
class MapConfig:
    """What the map is built with. Probabilities are OctoMap's defaults (hit 0.7, miss 0.4)."""

    box: MissionBox
    resolution_m: float = 0.2
    pool_bytes: int = 32 * 1024 * 1024
    compress_at: float = 0.9  # fraction of the pool at which the map compresses itself
    prob_hit: float = 0.7
    prob_miss: float = 0.4

    def __post_init__(self) -> None:
        if not (0.02 <= self.resolution_m <= 5.0):
            raise MapError(f"resolution_m = {self.resolution_m}: must be in [0.02, 5.0] m")
        if not (0.0 < self.compress_at <= 1.0):
            raise MapError(f"compress_at = {self.compress_at}: must be in (0, 1]")
        if not (0.5 < self.prob_hit < 1.0) or not (0.0 < self.prob_miss < 0.5):
            raise MapError(
                f"prob_hit = {self.prob_hit}, prob_miss = {self.prob_miss}: "
                "need 0.5 < hit < 1 and 0 < miss < 0.5"
            )
        need = min_pool_bytes(self.box, self.resolution_m)
        if self.pool_bytes < need:
            raise MapError(
                f"pool_bytes = {self.pool_bytes}: too small for the mission box {self.box.size_m} m at "
                f"{self.resolution_m} m; one layer of it needs about {need} bytes"
            )


def with_face_neighbours(mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """A 3-D mask grown by its 6 face neighbours (inside the array): shifted ORs, about 8x faster here
    than scipy.ndimage.binary_dilation with the same cross (2.4 against 20.7 ms on 200 x 200 x 30)."""
    out = mask.copy()
    for axis in range(3):
        head = tuple(slice(1, None) if a == axis else slice(None) for a in range(3))
        tail = tuple(slice(None, -1) if a == axis else slice(None) for a in range(3))
        out[head] |= mask[tail]
        out[tail] |= mask[head]
    return out


def min_pool_bytes(box: MissionBox, resolution_m: float) -> int:
    """The memory of one fully known horizontal layer of the box: a pool below it cannot map the box."""
    n, e, _ = box.size_m
    cells = math.ceil(n / resolution_m) * math.ceil(e / resolution_m)
    return int(cells * _INNER_FACTOR * BYTES_PER_NODE)


@dataclass(frozen=True, slots=True)
class ScanBatch:
    """One update's measurements from one sensor origin, in local NED metres.

    `hits` are end points where a ray returned (marked occupied, the ray before them free); `misses` are
    unit directions of rays that returned nothing within `reach_m` (free up to the reach).
    """

    origin_ned_m: tuple[float, float, float]
    hits: FloatArray  # (K, 3)
    misses: FloatArray  # (L, 3) unit vectors
    reach_m: float

    def __post_init__(self) -> None:
        if self.hits.ndim != 2 or self.hits.shape[1] != 3:
            raise MapError(f"ScanBatch.hits: shape {self.hits.shape}, expected (K, 3)")
        if self.misses.ndim != 2 or self.misses.shape[1] != 3:
            raise MapError(f"ScanBatch.misses: shape {self.misses.shape}, expected (L, 3)")
        if not (math.isfinite(self.reach_m) and self.reach_m > 0.0):
            raise MapError(f"ScanBatch.reach_m = {self.reach_m}: must be a positive distance")

    @property
    def size(self) -> int:
        return int(self.hits.shape[0] + self.misses.shape[0])


@dataclass(slots=True)
class MapStats:
    """What the map holds and what it did; counts are cumulative over the flight."""

    memory_bytes: int = 0
    nodes: int = 0
    free_leaves: int = 0
    occupied_leaves: int = 0
    inserted_batches: int = 0
    inserted_rays: int = 0
    refused_batches: int = 0
    compressions: int = 0
    pool_full: bool = False
    known_volume_m3: float = 0.0
    events: list[str] = field(default_factory=list)


class OccupancyMap:
    """An OctoMap occupancy octree with a memory pool; see the module docstring."""

    def __init__(self, config: MapConfig, tree: octomap.OcTree | None = None) -> None:
        self.config = config
        self._tree = tree if tree is not None else octomap.OcTree(config.resolution_m)
        self._tree.setProbHit(config.prob_hit)
        self._tree.setProbMiss(config.prob_miss)
        self.stats = MapStats()
        self._bytes_per_node = BYTES_PER_NODE
        self._compress_above = config.compress_at * config.pool_bytes
        self._refresh_counts()

    # ------------------------------------------------------------------ updates
    def insert(self, batch: ScanBatch) -> bool:
        """Fuse one batch in one call; False when the pool is full and the batch was refused."""
        if self.stats.pool_full:
            self.stats.refused_batches += 1
            return False
        if batch.size == 0:
            return True
        origin = np.asarray(batch.origin_ned_m, dtype=np.float64)
        if batch.misses.shape[0]:
            # Free to the reach, nothing marked: end points beyond it, clipped there (lazy: the hits'
            # call below updates the inner nodes once for both).
            ends = np.ascontiguousarray(origin + batch.misses * (2.0 * batch.reach_m), dtype=np.float64)
            self._tree.insertPointCloud(ends, origin, batch.reach_m, bool(batch.hits.shape[0]))
        if batch.hits.shape[0]:
            self._tree.insertPointCloud(
                np.ascontiguousarray(batch.hits, dtype=np.float64), origin, -1.0, False
            )
        self.stats.inserted_batches += 1
        self.stats.inserted_rays += batch.size
        self._enforce_pool()
        return True

    def update_cells(self, points: FloatArray, occupied: NDArray[np.bool_]) -> bool:
        """Fuse one measurement at each (N, 3) point: a hit where `occupied`, else a miss (a peer's map
        diff, `edge.mapping.diffs`); one batched call each, the first lazy. False when the pool is full."""
        if self.stats.pool_full:
            self.stats.refused_batches += 1
            return False
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        occ = np.asarray(occupied, dtype=bool).reshape(-1)
        hits, misses = pts[occ], pts[~occ]
        if misses.shape[0]:
            self._tree.updateNodes(np.ascontiguousarray(misses), False, bool(hits.shape[0]))
        if hits.shape[0]:
            self._tree.updateNodes(np.ascontiguousarray(hits), True, False)
        self._enforce_pool()
        return True

    def _enforce_pool(self) -> None:
        """Keep the tree within the pool. `memoryUsage()` walks the whole tree (280 ms at 2.3 M nodes), so
        each insert estimates the memory from the node count (`size()`, constant time) at the bytes per
        node last measured, and measures only when the estimate nears the pool."""
        pool = self.config.pool_bytes
        used = int(self._tree.size() * self._bytes_per_node)
        if used > self._compress_above:
            used = self._measure_memory()
        if used > self._compress_above:
            before = used
            self._tree.toMaxLikelihood()
            self._tree.updateInnerOccupancy()
            used = self._measure_memory()
            # Not again until the map has grown by a twentieth of the pool: a compression that leaves it
            # above compress_at would otherwise run (a walk of the whole tree) after every insert.
            self._compress_above = max(self.config.compress_at * pool, used + 0.05 * pool)
            self.stats.compressions += 1
            self.stats.events.append(f"pool {before} -> {used} bytes by maximum-likelihood pruning")
            if used > pool:
                self.stats.pool_full = True
                self.stats.events.append(f"pool full: {used} of {pool} bytes; further updates refused")
        self.stats.memory_bytes = used

    def _measure_memory(self) -> int:
        used = int(self._tree.memoryUsage())
        nodes = int(self._tree.size())
        if nodes:
            self._bytes_per_node = used / nodes
        return used

    # ------------------------------------------------------------------ queries
    def labels(self, points: FloatArray) -> NDArray[np.int32]:
        """-1 unknown, 0 free, 1 occupied for each (N, 3) point."""
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if pts.shape[0] == 0:
            return np.zeros(0, dtype=np.int32)
        out: NDArray[np.int32] = np.asarray(self._tree.getLabels(pts), dtype=np.int32)
        return out

    def refresh_stats(self) -> MapStats:
        """Recount leaves and the known volume (walks every leaf: call it at the log rate, not per scan)."""
        self._refresh_counts()
        return self.stats

    def _refresh_counts(self) -> None:
        free = occupied = 0
        volume = 0.0
        tree = self._tree
        for leaf in tree.begin_leafs():
            size = leaf.getSize()
            volume += size * size * size
            if tree.isNodeOccupied(leaf):
                occupied += 1
            else:
                free += 1
        self.stats.free_leaves = free
        self.stats.occupied_leaves = occupied
        self.stats.known_volume_m3 = volume
        self.stats.nodes = int(tree.size())
        self.stats.memory_bytes = self._measure_memory()

    # ------------------------------------------------------------------ files
    def write(self, path: Path) -> None:
        """Write the tree as `.ot` (probabilities kept), atomically: a crash leaves the previous file."""
        tmp = path.with_name(path.name + ".tmp")
        if not self._tree.write(str(tmp).encode()):
            raise MapError(f"{path}: OctoMap could not write the map")
        tmp.replace(path)

    def to_bytes(self) -> bytes:
        """The tree as `.ot` bytes (a flight-log snapshot)."""
        tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"edge-map-{os.getpid()}-{id(self)}.ot"
        try:
            self.write(tmp)
            return tmp.read_bytes()
        finally:
            tmp.unlink(missing_ok=True)

    @classmethod
    def read(cls, path: Path, config: MapConfig) -> OccupancyMap:
        """Load a `.ot` file; a missing, truncated or corrupted file is a `MapError` naming it.

        OctoMap's reader accepts a truncated or overwritten body without complaint (it builds whatever
        the bytes spell), so the file is checked first: the header's `size` (nodes) must match the body,
        which holds 5 bytes a node (a float and a child mask), and the tree read back must have as many.
        """
        if not path.is_file():
            raise MapError(f"{path}: no such map file")
        data = path.read_bytes()
        nodes, body = _ot_layout(path, data)
        if body != 5 * nodes:
            raise MapError(
                f"{path}: truncated or corrupted map file ({body} bytes of data for {nodes} nodes)"
            )
        try:
            tree = octomap.OcTree.read(str(path).encode())
        except OSError as exc:
            raise MapError(f"{path}: corrupted map file ({exc})") from exc
        if tree is None or int(tree.size()) != nodes:
            raise MapError(f"{path}: corrupted map file (the tree read back does not have {nodes} nodes)")
        if not math.isclose(tree.getResolution(), config.resolution_m, rel_tol=1e-6):
            raise MapError(
                f"{path}: resolution {tree.getResolution()} m, the config says {config.resolution_m} m"
            )
        return cls(config, tree)


def _ot_layout(path: Path, data: bytes) -> tuple[int, int]:
    """(nodes the header declares, bytes of node data) of a `.ot` file, or a `MapError`."""
    if not data.startswith(b"# Octomap OcTree file"):
        raise MapError(f"{path}: not an OctoMap .ot file (header {data[:24]!r})")
    marker = data.find(b"\ndata\n")
    if marker < 0:
        raise MapError(f"{path}: the .ot header has no 'data' line")
    nodes = -1
    for line in data[:marker].decode("ascii", errors="replace").splitlines():
        key, _, value = line.partition(" ")
        if key == "size" and value.strip().isdigit():
            nodes = int(value)
    if nodes < 0:
        raise MapError(f"{path}: the .ot header has no node count ('size')")
    return nodes, len(data) - (marker + len(b"\ndata\n"))
