"""Flight times around the known obstacles: a visibility graph over the obstacles' footprints, inflated.

Why a visibility graph. The obstacles of a world are few convex footprints (vertical cylinders and boxes
standing on the ground), so the shortest horizontal path between two points is a polyline through the
corners of the inflated footprints; a visibility graph finds it exactly (for the polygons) with one
Dijkstra (scipy.sparse.csgraph) per target, where a grid would quantise it. An obstacle whose top is
at least `margin_m` below the flying height is flown over and left out.

Geometry. Every footprint is an 8-sided convex polygon containing the obstacle inflated by `margin_m`: a
cylinder of radius r becomes the regular octagon circumscribing the circle of radius r + margin; a box
its inflated rectangle (corners and edge midpoints, so all polygons have 8 vertices and one array holds
them). The graph's nodes are the vertices pushed out by `NODE_CLEARANCE_M` more, so a path along a
polygon's edge does not touch it; a node inside another polygon is dropped. A segment is blocked when it
overlaps a polygon's interior (separating-axis test, vectorised over segments and polygons). A segment
that starts or ends inside a polygon (a vehicle or target within the margin of an obstacle) ignores that
polygon: it is how one leaves or reaches a point there.

Units: metres, NED (north, east); the vertical is not planned (the cruise height is the caller's).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_array
from scipy.sparse.csgraph import dijkstra

FloatArray = npt.NDArray[np.float64]

NODE_CLEARANCE_M: Final = 0.05
_SIDES: Final = 8
_EPS: Final = 1e-9


class AllocationError(ValueError):
    """A world or cost input the allocation cannot use (a target inside an obstacle, a bad parameter)."""


@dataclass(frozen=True, slots=True)
class CylinderObstacle:
    """A vertical cylinder on the ground (down = 0) up to `height_m`; as `hil.sim.world.Cylinder`."""

    center_n_m: float
    center_e_m: float
    radius_m: float
    height_m: float


@dataclass(frozen=True, slots=True)
class BoxObstacle:
    """A box on the ground up to `height_m`, its `size_n_m` side turned `yaw_rad` from north to east."""

    center_n_m: float
    center_e_m: float
    size_n_m: float
    size_e_m: float
    height_m: float
    yaw_rad: float = 0.0


ObstacleShape = CylinderObstacle | BoxObstacle


def _footprint(o: ObstacleShape, grow_m: float) -> FloatArray:
    """The obstacle's 8-vertex convex footprint (counter-clockwise in (n, e)), grown by `grow_m`."""
    c = np.array([o.center_n_m, o.center_e_m])
    if isinstance(o, CylinderObstacle):
        r = (o.radius_m + grow_m) / math.cos(math.pi / _SIDES)
        a = np.arange(_SIDES) * (2 * math.pi / _SIDES) + math.pi / _SIDES
        return np.asarray(c + r * np.stack([np.cos(a), np.sin(a)], axis=1), dtype=np.float64)
    hn, he = o.size_n_m / 2 + grow_m, o.size_e_m / 2 + grow_m
    local = np.array([[hn, he], [0, he], [-hn, he], [-hn, 0], [-hn, -he], [0, -he], [hn, -he], [hn, 0]])
    cy, sy = math.cos(o.yaw_rad), math.sin(o.yaw_rad)
    rot = np.array([[cy, -sy], [sy, cy]])
    return np.asarray(c + local @ rot.T, dtype=np.float64)


def _inside(polys: FloatArray, pts: FloatArray, tol: float = _EPS) -> npt.NDArray[np.bool_]:
    """(P, Q) True where point q lies strictly inside convex polygon p (either winding)."""
    if polys.shape[0] == 0 or pts.shape[0] == 0:
        return np.zeros((polys.shape[0], pts.shape[0]), dtype=bool)
    a = polys  # (P, K, 2)
    b = np.roll(polys, -1, axis=1)
    e = b - a
    d = pts[None, None, :, :] - a[:, :, None, :]  # (P, K, Q, 2)
    cross = e[:, :, None, 0] * d[..., 1] - e[:, :, None, 1] * d[..., 0]
    return np.asarray(np.all(cross > tol, axis=1) | np.all(cross < -tol, axis=1))


class _Polygons:
    """Convex polygons (P, K, 2) with what the segment test needs precomputed: edge normals and the
    polygons' extents along them."""

    def __init__(self, polys: FloatArray) -> None:
        self.polys = polys
        P, K = polys.shape[0], polys.shape[1] if polys.ndim == 3 else 0
        edges = np.roll(polys, -1, axis=1) - polys
        self.normals = np.stack([-edges[..., 1], edges[..., 0]], axis=-1).reshape(P * K, 2)
        proj = np.einsum("pkd,pjd->pkj", self.normals.reshape(P, K, 2), polys)  # (P, K axes, K verts)
        self.pmin = proj.min(axis=2)
        self.pmax = proj.max(axis=2)
        self.tol = np.linalg.norm(self.normals, axis=1).reshape(P, K) * 1e-7 + _EPS

    def blocked(self, p0: FloatArray, p1: FloatArray) -> npt.NDArray[np.bool_]:
        """(S,) True where segment p0[s] -> p1[s] overlaps the interior of any polygon (separating axes).

        A polygon containing either end of the segment is not counted for it (see the module docstring).
        """
        S, P = p0.shape[0], self.polys.shape[0]
        if P == 0 or S == 0:
            return np.zeros(S, dtype=bool)
        K = self.polys.shape[1]
        s0 = (p0 @ self.normals.T).reshape(S, P, K)
        s1 = (p1 @ self.normals.T).reshape(S, P, K)
        sep = np.any(
            (np.maximum(s0, s1) <= self.pmin + self.tol) | (np.minimum(s0, s1) >= self.pmax - self.tol),
            axis=2,
        )  # (S, P): an edge normal separates
        seg = p1 - p0
        seg_n = np.stack([-seg[:, 1], seg[:, 0]], axis=-1)  # (S, 2)
        pv = (seg_n @ self.polys.reshape(P * K, 2).T).reshape(S, P, K)
        ps = np.einsum("sd,sd->s", seg_n, p0)[:, None]
        tol = np.linalg.norm(seg_n, axis=1)[:, None] * 1e-7 + _EPS
        sep |= (pv.min(axis=2) >= ps - tol) | (pv.max(axis=2) <= ps + tol)
        cand = ~sep
        out = np.zeros(S, dtype=bool)
        rows = np.nonzero(cand.any(axis=1))[0]
        if rows.size:
            ends_in = _inside(self.polys, p0[rows]).T | _inside(self.polys, p1[rows]).T  # (R, P)
            out[rows] = np.any(cand[rows] & ~ends_in, axis=1)
        return out


class PathPlanner:
    """Shortest horizontal path lengths around a fixed set of obstacles (see the module docstring).

    `obstacles` are the world's; `margin_m` the clearance a path keeps from them (the vehicle's radius plus
    the navigation stack's buffer); `altitude_m` the flying height above ground: obstacles lower than
    `altitude_m - margin_m` are flown over (None: every obstacle blocks).
    """

    def __init__(
        self, obstacles: Sequence[ObstacleShape], margin_m: float = 1.5, altitude_m: float | None = None
    ) -> None:
        if not (math.isfinite(margin_m) and margin_m >= 0):
            raise AllocationError(f"PathPlanner.margin_m must be a finite number >= 0, got {margin_m!r}")
        self.obstacles = tuple(obstacles)
        self.margin_m = margin_m
        blocking = [o for o in self.obstacles if altitude_m is None or o.height_m > altitude_m - margin_m]
        self._raw = np.array([_footprint(o, 0.0) for o in self.obstacles]).reshape(-1, _SIDES, 2)
        polys = np.array([_footprint(o, margin_m) for o in blocking]).reshape(-1, _SIDES, 2)
        self._polys = _Polygons(polys)
        nodes = np.array([_footprint(o, margin_m + NODE_CLEARANCE_M) for o in blocking]).reshape(-1, 2)
        if nodes.shape[0]:
            nodes = nodes[~_inside(polys, nodes).any(axis=0)]
        self._nodes = nodes
        n = nodes.shape[0]
        ii, jj = np.triu_indices(n, k=1)
        free = ~self._polys.blocked(nodes[ii], nodes[jj])
        w = np.linalg.norm(nodes[ii] - nodes[jj], axis=1)
        ii, jj, w = ii[free], jj[free], w[free]
        self._graph = csr_array(
            (np.concatenate([w, w]), (np.concatenate([ii, jj]), np.concatenate([jj, ii]))), shape=(n, n)
        )
        # Node-to-node shortest lengths, once: the obstacles do not move.
        self._between = np.asarray(dijkstra(self._graph, directed=False)).reshape(n, n)

    @property
    def node_count(self) -> int:
        return int(self._nodes.shape[0])

    def check_targets(self, targets_ne_m: npt.ArrayLike, names: Sequence[str] | None = None) -> None:
        """Raise AllocationError naming the first target whose position lies inside an obstacle's footprint
        (any obstacle, flown over or not; a world error: it can never be reached; the obstacle is named
        by its index in `obstacles`). Targets within the margin but outside are allowed."""
        t = np.asarray(targets_ne_m, dtype=np.float64).reshape(-1, 2)
        bad = _inside(self._raw, t, tol=0.0)
        for q in range(t.shape[0]):
            if bad[:, q].any():
                p = int(np.argmax(bad[:, q]))
                name = names[q] if names is not None else f"target {q}"
                raise AllocationError(
                    f"{name} at (n {t[q, 0]:g}, e {t[q, 1]:g}) m lies inside obstacle {p} "
                    f"(its footprint, below {self.obstacles[p].height_m:g} m): it cannot be reached"
                )

    def lengths(self, starts_ne_m: npt.ArrayLike, goals_ne_m: npt.ArrayLike) -> FloatArray:
        """(S, G) shortest path lengths in metres from every start to every goal (inf: no path)."""
        a = np.asarray(starts_ne_m, dtype=np.float64).reshape(-1, 2)
        b = np.asarray(goals_ne_m, dtype=np.float64).reshape(-1, 2)
        S, G, n = a.shape[0], b.shape[0], self.node_count
        out: FloatArray = np.asarray(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2), np.float64)
        if S == 0 or G == 0 or self._polys.polys.shape[0] == 0:
            return out
        si, gi = np.meshgrid(np.arange(S), np.arange(G), indexing="ij")
        direct_blocked = self._polys.blocked(a[si.ravel()], b[gi.ravel()]).reshape(S, G)
        if not direct_blocked.any() or n == 0:
            out[direct_blocked] = math.inf
            return out
        # Start -> node and node -> goal legs, then node -> node by Dijkstra from every goal's nodes.
        start_leg = self._legs(a)  # (S, n)
        goal_leg = self._legs(b)  # (G, n)
        # via[g, k] = min over m of between[k, m] + goal_leg[g, m]
        via = np.min(self._between[None, :, :] + goal_leg[:, None, :], axis=2)  # (G, n)
        around = np.min(start_leg[:, None, :] + via[None, :, :], axis=2)  # (S, G)
        return np.asarray(np.where(direct_blocked, around, out), dtype=np.float64)

    def _legs(self, pts: FloatArray) -> FloatArray:
        """(Q, n) straight lengths from each point to each node, inf where the segment is blocked."""
        n, Q = self.node_count, pts.shape[0]
        qi, ni = np.meshgrid(np.arange(Q), np.arange(n), indexing="ij")
        p0, p1 = pts[qi.ravel()], self._nodes[ni.ravel()]
        d = np.linalg.norm(p0 - p1, axis=1)
        d[self._polys.blocked(p0, p1)] = math.inf
        return np.asarray(d.reshape(Q, n), dtype=np.float64)
