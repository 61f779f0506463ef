"""The greedy baseline of the swarm target mission: each vehicle for itself, on the targets it saw itself.

`LocalTargetMap` fuses one vehicle's own ground fixes (`edge.core.estimation.geolocation.GroundFix`) into
target tracks, each a constant-velocity Kalman filter (north, east and their rates; white acceleration):
a fix joins the track nearest it in Mahalanobis distance (the predicted position's covariance and the
fix's summed) when that is inside the gate, else it starts a track, so a walking target is followed and
a still one averaged. A track the camera looked at (`sees`) for `max_misses` frames without a fix is
dropped: a decoy seen on a few frames, or a walker the track lost. A track is confirmed after
`min_fixes` fixes; an unconfirmed one with no fix for `forget_s` is dropped (a false positive dies out).
`LocalGreedyAssigner` gives the vehicle the nearest confirmed target it has not serviced itself and keeps
it until it is serviced: nothing is shared, so two vehicles can service one target (the duplicates the
swarm's allocation exists to avoid).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass

import numpy as np

from edge.core.estimation.common import NS_PER_S, is_finite, validate_params
from edge.core.estimation.geolocation import GroundFix
from edge.core.missions.search import NE
from edge.core.missions.swarm_targets import Assignment


@dataclass(frozen=True, slots=True)
class LocalTargetMapParams:
    gate_sigma: float = 3.5
    """Mahalanobis gate (2 degrees of freedom: 3.5 sigma keeps 99.8 % of a target's own fixes)."""
    min_fixes: int = 3
    """Fixes before a track is confirmed (assignable)."""
    forget_s: float = 5.0
    """An unconfirmed track with no fix for this long is dropped."""
    accel_sigma_mps2: float = 0.5
    """White acceleration of the constant-velocity model (a walker turning at a path's corner)."""
    speed_sigma_mps: float = 1.5
    """Prior sigma of a new track's velocity per axis (the world's walkers go at up to 3 m/s)."""
    max_misses: int = 5
    """A track the camera looked at this many frames in a row (`sees`) without a fix is dropped, confirmed
    or not: a decoy, a target that walked off, one whose track lost it (half a second at 10 Hz)."""
    max_predict_s: float = 5.0
    """A track is predicted at most this far past its last fix, position and covariance: a target unseen
    for a minute is neither carried off by a velocity nor let swallow every fix within tens of metres."""

    def __post_init__(self) -> None:
        validate_params(self)


@dataclass(slots=True)
class LocalTrack:
    """A target of one vehicle's map: state (n, e, vn, ve) at last_t_ns and its 4x4 covariance."""

    target_id: int
    x: np.ndarray
    cov: np.ndarray
    fixes: int
    last_t_ns: int
    misses: int = 0

    @property
    def pos_ne_m(self) -> NE:
        return (float(self.x[0]), float(self.x[1]))


class LocalTargetMap:
    """One vehicle's own target tracks (see the module docstring); ids count up from 1 on this vehicle."""

    def __init__(self, params: LocalTargetMapParams | None = None) -> None:
        self.params = params or LocalTargetMapParams()
        self.tracks: dict[int, LocalTrack] = {}
        self.dropped_fixes = 0
        """Fixes refused (non-finite or with a covariance that is not positive definite)."""
        self._next_id = 1

    def predict(self, tr: LocalTrack, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """The track's state and covariance at t_ns (at most max_predict_s past its last fix)."""
        p = self.params
        dt = min(max(0.0, (t_ns - tr.last_t_ns) / NS_PER_S), p.max_predict_s)
        f = np.eye(4)
        f[0, 2] = f[1, 3] = dt
        q1 = p.accel_sigma_mps2**2 * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        q = np.zeros((4, 4))
        q[np.ix_([0, 2], [0, 2])] = q1
        q[np.ix_([1, 3], [1, 3])] = q1
        cov: np.ndarray = f @ tr.cov @ f.T + q
        x: np.ndarray = f @ tr.x
        return x, cov

    def position(self, tr: LocalTrack, t_ns: int) -> NE:
        x, _ = self.predict(tr, t_ns)
        return (float(x[0]), float(x[1]))

    def add(self, fix: GroundFix) -> int | None:
        """Fuse one fix; the id of the track it joined or started (None: refused and counted)."""
        r = np.asarray(fix.cov_ne_m2, dtype=float)
        if not is_finite(*fix.pos_ne_m, *r.ravel()) or r[0, 0] <= 0 or np.linalg.det(r) <= 0:
            self.dropped_fixes += 1
            return None
        z = np.asarray(fix.pos_ne_m, dtype=float)
        best: tuple[float, LocalTrack, np.ndarray, np.ndarray] | None = None
        for tr in self.tracks.values():
            x, cov = self.predict(tr, fix.t_ns)
            e = z - x[:2]
            d2 = float(e @ np.linalg.solve(cov[:2, :2] + r, e))
            if d2 <= self.params.gate_sigma**2 and (best is None or d2 < best[0]):
                best = (d2, tr, x, cov)
        if best is None:
            tid = self._next_id
            self._next_id += 1
            cov0 = np.zeros((4, 4))
            cov0[:2, :2] = r
            cov0[2, 2] = cov0[3, 3] = self.params.speed_sigma_mps**2
            self.tracks[tid] = LocalTrack(tid, np.array([z[0], z[1], 0.0, 0.0]), cov0, 1, fix.t_ns)
            return tid
        _, tr, x, cov = best
        h = np.hstack([np.eye(2), np.zeros((2, 2))])
        k = cov @ h.T @ np.linalg.inv(h @ cov @ h.T + r)
        tr.x = x + k @ (z - x[:2])
        tr.cov = (np.eye(4) - k @ h) @ cov
        tr.fixes += 1
        tr.last_t_ns = max(tr.last_t_ns, fix.t_ns)
        return tr.target_id

    def note_frame(
        self,
        t_ns: int,
        fixes: Sequence[GroundFix],
        sees: Callable[[NE], bool],
        keep: Collection[int] = (),
    ) -> None:
        """One frame captured at t_ns: fuse its fixes; a track it looked at but did not fix gets a miss
        (except the tracks in `keep`: serviced ones stay, so that seeing them again is not news)."""
        hit = {self.add(f) for f in fixes}
        for tid in list(self.tracks):
            tr = self.tracks[tid]
            if tid in hit:
                tr.misses = 0
            elif tid not in keep and sees(self.position(tr, t_ns)):
                tr.misses += 1
                if tr.misses >= self.params.max_misses:
                    del self.tracks[tid]
        self.prune(t_ns)

    def prune(self, t_ns: int) -> None:
        p = self.params
        for tid in [
            tid
            for tid, tr in self.tracks.items()
            if tr.fixes < p.min_fixes and t_ns - tr.last_t_ns > p.forget_s * NS_PER_S
        ]:
            del self.tracks[tid]

    def confirmed(self) -> list[LocalTrack]:
        return [tr for tr in self.tracks.values() if tr.fixes >= self.params.min_fixes]


class LocalGreedyAssigner:
    """Each vehicle for itself: the nearest confirmed target of its own map it has not serviced yet."""

    def __init__(self, params: LocalTargetMapParams | None = None) -> None:
        self.map = LocalTargetMap(params)
        self.done: set[int] = set()
        self._current: int | None = None

    def note_frame(
        self, t_ns: int, own_ne_m: NE, fixes: Sequence[GroundFix], sees: Callable[[NE], bool]
    ) -> None:
        self.map.note_frame(t_ns, fixes, sees, keep=self.done)

    def assignment(self, t_ns: int, own_ne_m: NE) -> Assignment | None:
        tracks = {tr.target_id: tr for tr in self.map.confirmed() if tr.target_id not in self.done}
        if self._current not in tracks:
            self._current = min(
                tracks, key=lambda tid: math.dist(own_ne_m, tracks[tid].pos_ne_m), default=None
            )
        if self._current is None:
            return None
        x, _ = self.map.predict(tracks[self._current], t_ns)
        return Assignment(self._current, (float(x[0]), float(x[1])), (float(x[2]), float(x[3])))

    def serviced(self, t_ns: int, target_id: int) -> None:
        self.done.add(target_id)
        if self._current == target_id:
            self._current = None
