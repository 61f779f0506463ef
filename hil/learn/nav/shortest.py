"""The shortest way into the success circle of a map: the floor under the extra distance ratio.

Geometry only: no speed, turn or acceleration limit, so no flight can be shorter than the lower figure.
The obstacles are the cylinders grown by collision_margin_m (a flight may not come closer). Between
convex obstacles a shortest path runs along tangents and arcs, so each grown circle of radius r is
replaced by a regular polygon of `sides` vertices and the path is searched through the vertices
(Dijkstra on the visibility graph of start, vertices and goal; the last edge stops C short of the goal):

- lower: vertices on the circle, an edge blocked only by the polygon's inscribed circle (radius
  r cos(pi / sides)). The polygon lies inside the circle, so this path is no longer than the true one.
- upper: vertices at r / cos(pi / sides), an edge blocked by the circle itself: a path that never comes
  within r of a centre, so one a vehicle without dynamics limits could fly.

The true shortest path lies between the two, which differ by at most a factor 1 / cos(pi / sides)
(0.5 % at 32 sides). Walls are left out of the lower figure and respected by the upper (its vertices
stay within the arena less the margin; the arena is convex, so its edges do too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from hil.errors import ConfigError
from hil.learn.nav.maps import Episode
from hil.learn.nav.presets import NavPreset
from hil.sim.planar import segment_closest

F64 = npt.NDArray[np.float64]

SIDES = 32
"""Polygon vertices per obstacle: the bounds differ by at most 1 / cos(pi / 32) - 1 = 0.48 %."""
_TOL_M = 1e-6
"""An edge grazing a blocking circle within this distance is free (the polygon's own sides touch it)."""


@dataclass(frozen=True)
class ShortestPath:
    """Bounds on the shortest path into the success circle, and the straight reference |goal - start| - C."""

    lower_m: float
    upper_m: float
    straight_m: float

    @property
    def lower_extra_ratio(self) -> float:
        """The floor: no flight of this map has a smaller extra distance ratio."""
        return (self.lower_m - self.straight_m) / self.straight_m

    @property
    def upper_extra_ratio(self) -> float:
        return (self.upper_m - self.straight_m) / self.straight_m


def shortest_path(preset: NavPreset, episode: Episode, sides: int = SIDES) -> ShortestPath:
    """Lower and upper bounds on the shortest obstacle-free path of `episode` (module docstring)."""
    if sides < 3:
        raise ConfigError(f"sides {sides!r}: a polygon needs at least 3")
    straight = max(episode.straight_m - preset.success_radius_m, 1e-6)
    lower = _search(preset, episode, sides, outer=False)
    upper = _search(preset, episode, sides, outer=True)
    return ShortestPath(lower, upper, straight)


def _search(preset: NavPreset, ep: Episode, sides: int, *, outer: bool) -> float:
    """Dijkstra through the polygon vertices; only vertices and obstacles within an ellipse of foci start
    and goal can lie on a path of length <= budget, so the search starts with a small one and widens it."""
    s, g = ep.start_ne_m, ep.goal_ne_m
    budget = 1.5 * float(np.hypot(*(g - s)))
    while True:
        length = _search_within(preset, ep, sides, outer, budget)
        if length + preset.success_radius_m <= budget:  # every vertex of such a path was in the search
            return length
        if budget > 8.0 * preset.arena_half_m:
            raise ConfigError(f"episode seed {ep.seed}: no path from the start into the success circle")
        budget *= 2.0


def _search_within(preset: NavPreset, ep: Episode, sides: int, outer: bool, budget: float) -> float:
    s, g, c_m = ep.start_ne_m, ep.goal_ne_m, preset.success_radius_m
    grown = ep.radii_m + preset.collision_margin_m
    centers = ep.centers_ne_m[ep.present]
    radii = grown[ep.present]
    # Obstacles that can touch the ellipse |x - s| + |x - g| <= budget (a segment between two points in
    # it stays in it): centre within r of it, so |c - s| + |c - g| <= budget + 2 r.
    near = np.hypot(*(centers - s).T) + np.hypot(*(centers - g).T) <= budget + 2.0 * radii
    centers, radii = centers[near], radii[near]
    half = math.pi / sides
    vertex_r = radii / math.cos(half) if outer else radii
    block_r = radii if outer else radii * math.cos(half)
    ang = np.arange(sides) * (2.0 * half)
    ring = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    verts = (centers[:, None, :] + vertex_r[:, None, None] * ring[None, :, :]).reshape(-1, 2)
    keep = np.hypot(*(verts - s).T) + np.hypot(*(verts - g).T) <= budget
    if outer:
        keep &= np.max(np.abs(verts), axis=1) <= preset.arena_half_m - preset.collision_margin_m
    # A vertex inside another grown obstacle (overlapping circles) is never on a free path.
    inside = np.hypot(*(verts[:, None, :] - centers[None, :, :]).transpose(2, 0, 1)) < block_r - _TOL_M
    keep &= ~np.any(inside, axis=1)
    nodes = np.concatenate([s[None, :], verts[keep]], axis=0)  # node 0: the start
    n = len(nodes)
    # Edges node -> node, and node -> the success circle (straight at the goal, stopping C short).
    cost = np.full((n, n + 1), np.inf)
    for i in range(n):
        later = nodes[i + 1 :]  # an edge is the same both ways: test it once, fill both entries
        length = np.where(_free(nodes[i], later, centers, block_r), np.hypot(*(later - nodes[i]).T), np.inf)
        cost[i, i + 1 : n] = length
        cost[i + 1 : n, i] = length
        to_goal = float(np.hypot(*(g - nodes[i])))
        entry = g + (nodes[i] - g) * (c_m / to_goal) if to_goal > c_m else nodes[i]
        if _free(nodes[i], entry[None, :], centers, block_r)[0]:
            cost[i, n] = max(to_goal - c_m, 0.0)
    return _dijkstra(cost)


def _free(a: F64, bs: F64, centers: F64, block_r: F64) -> npt.NDArray[np.bool_]:
    """Whether each segment a -> bs[j] keeps clear of every blocking circle."""
    m = len(bs)
    dist, _ = segment_closest(np.broadcast_to(a, (m, 2)), bs, np.broadcast_to(centers, (m, *centers.shape)))
    return np.asarray(np.all(dist >= block_r[None, :] - _TOL_M, axis=1))


def _dijkstra(cost: F64) -> float:
    """Shortest distance from node 0 to the target column n of a dense [n, n + 1] cost matrix."""
    n = cost.shape[0]
    dist = np.full(n, np.inf)
    dist[0] = 0.0
    done = np.zeros(n, dtype=bool)
    best = math.inf
    for _ in range(n):
        u = int(np.argmin(np.where(done, np.inf, dist)))
        if done[u] or not math.isfinite(dist[u]) or dist[u] >= best:
            break
        done[u] = True
        best = min(best, dist[u] + cost[u, n])
        dist = np.minimum(dist, dist[u] + cost[u, :n])
    return best
