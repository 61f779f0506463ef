"""The swarm's target map in every daemon: its own and its peers' geolocated target observations fused
into target tracks, with the same track ids on every daemon.

State. A track is a Kalman filter on the target's 3-D position and horizontal velocity (x = [n, e, d,
vn, ve]: constant velocity on the horizontal, white acceleration `accel_sigma_mps2` per axis, for
targets that walk; the down coordinate still: targets stand on the ground or on posts). Each
observation is a 3-D point with its full 3x3 covariance: a fix of unknown height
(edge.core.estimation.geolocation) is long along its ray, so the fusion of views from several places
(two vehicles, or one vehicle that moved) is the rays' triangulation, height included, and a track seen
from one place only keeps the ray's long axis (its covariance says so). Each track is kept at its own
last update time.

Association, per frame (the observations of one observer at one capture time): every track is
predicted to the frame's time; the squared Mahalanobis distance y' S^-1 y of every observation to every
track (3-D; S = H P H' + R), pairs beyond `gate_chi2` forbidden, then the assignment of least
total distance (scipy's `linear_sum_assignment`: two observations of one frame never go to one track).
An observation no track takes starts a tentative track. An observation older than its track is fused at
the track's time with its covariance inflated by the track's velocity uncertainty over the gap.

Life. A tentative track is confirmed after `confirm_hits` observations (any observers) spanning at
least `confirm_min_span_s`; a tentative track not observed for `tentative_timeout_s` is deleted (false
positives die out). A confirmed track lives until serviced (`mark_serviced`), or, when
`confirmed_timeout_s` is set, until nobody saw it for that long. A serviced track stays in the map and
keeps absorbing observations of its target, so the target is never taken again.

Ids. An observation is named swarm-wide by `observation_id(observer_id, seq)` (observer in the upper
32 bits). A track's id is the smallest id among the observations it took and the track ids the
observers reported with them (`GeoObservation.track_id`): the rule is deterministic and does not depend
on arrival order, so daemons that took the same observations give the same id, and an observer's id
travels with its later observations to daemons that missed its first ones. Two tracks of one daemon
that come within `merge_chi2` of each other are one target: they merge into the smaller id (so do two
tracks when an observer's id names the other one and they are close).

Bad input is dropped and counted (`drops`), never raised: a NaN or infinite position or covariance, a
covariance that is not positive definite, a confidence outside [0, 1], an observer outside the roster.
An observation is fused at most once (`duplicate`: its `observation_id` was fused before, the last
100,000 kept), so a peer may send its observations again (edge.core.missions.swarm_assigner re-sends its
own after a partition heals) without the receiver counting hits twice or shrinking a covariance twice.
Units: metres, seconds, nanoseconds for times.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

from edge.core.types import GeoObservation, Vec3

FloatArray = npt.NDArray[np.float64]
NS: Final = 1_000_000_000
_FORBIDDEN: Final = 1e9
_SEEN_KEPT: Final = 100_000


def observation_id(observer_id: int, seq: int) -> int:
    """The swarm-wide name of an observation: observer id in the upper 32 bits, its sequence below."""
    return (int(observer_id) << 32) | (int(seq) & 0xFFFFFFFF)


@dataclass(frozen=True, slots=True)
class TargetMapParams:
    gate_chi2: float = 14.2  # chi-square, 3 degrees of freedom, 99.7 %
    merge_chi2: float = 11.3  # two tracks closer than this (their summed 3-D covariance, 99 %) are one target
    confirm_hits: int = 3
    confirm_min_span_s: float = 0.0
    tentative_timeout_s: float = 3.0
    confirmed_timeout_s: float | None = None
    accel_sigma_mps2: float = 0.6
    """White acceleration (per axis) of the constant-velocity model: a walker that turns back at the end of
    its path changes its velocity by 2.4 m/s within a second. At 0.3 the track lagged the turn, fell out of
    its own gate and a second track was born for the walker, confirmed and serviced again. With max_coast_s
    below: 13 duplicate services in 6 kinematic runs of 3 vehicles beside 37 (tests.edge.core.
    swarm_mission_sim, seeds 0-5); a straight walker's velocity is noisier (median error 0.16 m/s beside
    0.09 at 0.3, 5 Hz fixes with 0.3 m noise)."""
    serviced_merge_m: float = 1.5
    """A track within this horizontal distance of a serviced one is that target (merged into it, so it is
    never serviced again; 0: off). The geolocation's bias turns with the view: on the JSBSim bench two
    views of one target, from two sides, were tracked 0.5 m apart, each track's sigma a few centimetres,
    so the chi-square merge kept them apart and the second was serviced again (hil.bench.swarm_mission)."""
    serviced_walk_s: float = 5.0
    """A moving track (both speeds at least walk_min_speed_mps) within serviced_merge_m + speed x t of a
    serviced moving one, t the time from the serviced track's last fix to the other's (at most this; 0:
    off), is that walker (merged into it). A serviced walker's track stops coasting after max_coast_s while
    the walker walks on, and after a turn it coasts the wrong way: on the JSBSim bench's decoy flight (seed
    2) the serviced walker's track, lost 1.4 s, stood 2.0 m from the walker's next fixes with a 0.39 m
    sigma, they started a new track and the walker was serviced again under its id. The speed is the
    larger of the two tracks' (at most max_speed_mps)."""
    walk_min_speed_mps: float = 0.5
    """A track this fast is moving (for serviced_walk_s): still targets' tracks show 0.02-0.1 m/s of noise
    on the bench, its walker's 1.0 m/s."""
    max_speed_mps: float = 3.0  # the velocity's variance is bounded by this squared
    init_speed_sigma_mps: float = 1.0
    min_pos_var_m2: float = 1e-4
    max_coast_s: float = 1.5
    """A track unseen for longer stops moving and stops growing (its prediction uses at most this gap):
    otherwise a target that might walk at max_speed_mps gates in anything within max_speed_mps x gap,
    and a serviced track 25 s old swallowed a new target 42 m away. At 5 s the white acceleration alone
    grew a still track's sigma to 4 m: two targets 10 m apart merged (an observer's track id naming the
    other), the merge gave the survivor a velocity of metres a second, it drifted onto a third target and
    that one was serviced again. At 1.5 s the sigma stays under a metre. (Capping only the covariance at
    1.5 s and the position at 5 s brought the duplicates back: 33 in 6 runs beside 13.)"""

    def __post_init__(self) -> None:
        for name in (
            "gate_chi2",
            "merge_chi2",
            "tentative_timeout_s",
            "accel_sigma_mps2",
            "max_speed_mps",
            "max_coast_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"TargetMapParams.{name} must be a finite number > 0, got {v!r}")
        if self.confirm_hits < 1:
            raise ValueError(f"TargetMapParams.confirm_hits must be >= 1, got {self.confirm_hits!r}")
        for name in ("serviced_merge_m", "serviced_walk_s", "walk_min_speed_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"TargetMapParams.{name} must be a finite number >= 0, got {v!r}")


@dataclass(frozen=True, slots=True)
class TargetTrack:
    """One target as this daemon's map has it, at `t_ns`."""

    track_id: int
    t_ns: int
    pos_ned_m: Vec3
    vel_ne_mps: tuple[float, float]
    pos_cov_ne_m2: tuple[tuple[float, float], tuple[float, float]]
    hits: int
    observers: frozenset[int]
    confirmed: bool
    serviced: bool
    down_sigma_m: float = 0.0
    """One sigma of the down coordinate (the target's height): long while it was seen from one place."""


@dataclass(slots=True)
class _Track:
    track_id: int
    x: FloatArray  # n, e, d, vn, ve
    P: FloatArray
    t_ns: int
    first_ns: int
    last_hit_ns: int
    hits: int = 1
    observers: set[int] = field(default_factory=set)
    confirmed: bool = False
    serviced: bool = False
    # (n, e, d, vn, ve, P_nn + P_ee + P_dd, P_nvn + P_eve, P_vnvn + P_veve) as floats, for the cheap gate
    summary: tuple[float, ...] = ()

    def refresh(self) -> None:
        x, P = self.x.tolist(), self.P
        self.summary = (
            *x,
            float(P[0, 0] + P[1, 1] + P[2, 2]),
            float(P[0, 3] + P[1, 4]),
            float(P[3, 3] + P[4, 4]),
        )


_H: Final = np.hstack([np.eye(3), np.zeros((3, 2))])
_I3: Final = np.eye(3)
_I5: Final = np.eye(5)
_ROW: Final = 9  # a summary row: the 8 summary values and t_ns


class TargetMap:
    """The fused target tracks of one daemon (see the module docstring)."""

    def __init__(self, params: TargetMapParams, own_id: int, roster: Iterable[int]) -> None:
        self.params = params
        self.own_id = own_id
        self.roster = frozenset(roster) | {own_id}
        self._tracks: dict[int, _Track] = {}
        self._serviced_ids: set[int] = set()
        self.drops: dict[str, int] = {"bad_value": 0, "unknown_observer": 0, "duplicate": 0}
        self.merges = 0
        self._renamed: dict[int, int] = {}  # an old track id -> the id it merged or moved into
        self._seen: dict[int, None] = {}  # observation ids already fused (insertion-ordered, bounded)
        self._touched: set[int] = set()  # tracks this update changed, checked for merging
        self._cache: tuple[list[int], FloatArray, dict[int, int]] | None = None  # see _summaries

    # ------------------------------------------------------------------ inputs
    def update(self, observations: Sequence[GeoObservation]) -> list[int | None]:
        """Fuse observations (own or peers'); the track id each went to (None: dropped, counted)."""
        out: list[int | None] = [None] * len(observations)
        frames: dict[tuple[int, int], list[int]] = {}
        for k, o in enumerate(observations):
            why = self._invalid(o)
            if why is None and observation_id(o.observer_id, o.seq) in self._seen:
                why = "duplicate"  # the same observation delivered twice
            if why is not None:
                self.drops[why] += 1
                continue
            self._seen[observation_id(o.observer_id, o.seq)] = None
            if len(self._seen) > _SEEN_KEPT:
                del self._seen[next(iter(self._seen))]
            frames.setdefault((o.observer_id, o.t_ns), []).append(k)
        for (_, t_ns), idx in sorted(frames.items(), key=lambda kv: (kv[0][1], kv[0][0])):
            got = self._frame(t_ns, [observations[k] for k in idx])
            for k, tid in zip(idx, got, strict=True):
                out[k] = tid
        self._merge_close()
        # Ids may have moved in a merge: report where each observation is now.
        return [self._current_id(t) if t is not None else None for t in out]

    def prune(self, t_ns: int) -> None:
        """Drop tentative tracks not observed for tentative_timeout_s (and confirmed ones after
        confirmed_timeout_s when set)."""
        p = self.params
        for tid, tr in list(self._tracks.items()):
            age_s = (t_ns - tr.last_hit_ns) / NS
            if tr.serviced:
                continue
            if (not tr.confirmed and age_s > p.tentative_timeout_s) or (
                tr.confirmed and p.confirmed_timeout_s is not None and age_s > p.confirmed_timeout_s
            ):
                del self._tracks[tid]
                self._cache = None

    def mark_serviced(self, track_id: int) -> bool:
        """The target was serviced (by this vehicle or, from the claims, a peer); False if unknown here. An id
        this map has merged or renamed since is its track's now: a peer cut off by a partition serviced a
        target under the id this map had renamed, and the renamed track was serviced again after the heal
        (hil.bench.swarm_mission's partition flight)."""
        self._serviced_ids.add(track_id)
        tr = self._tracks.get(self._current_id(track_id))
        if tr is None:
            return False
        tr.serviced = True
        self._touched.add(track_id)  # a track already beside it is the same target (serviced_merge_m)
        self._merge_close()
        return True

    # ------------------------------------------------------------------ readout
    def tracks(self) -> tuple[TargetTrack, ...]:
        return tuple(self._view(tr) for _, tr in sorted(self._tracks.items()))

    def confirmed(self) -> tuple[TargetTrack, ...]:
        """The confirmed, unserviced targets: what the allocation works on."""
        return tuple(t for t in self.tracks() if t.confirmed and not t.serviced)

    def track(self, track_id: int) -> TargetTrack | None:
        tr = self._tracks.get(track_id)
        return self._view(tr) if tr is not None else None

    def current_id(self, track_id: int) -> int | None:
        """The id the track once named `track_id` has now (after merges and renames); None: not in the map."""
        tid = self._current_id(track_id)
        return tid if tid in self._tracks else None

    # ------------------------------------------------------------------ internals
    def _invalid(self, o: GeoObservation) -> str | None:
        if o.observer_id not in self.roster:
            return "unknown_observer"
        values = (*o.pos_ned_m, *(v for row in o.cov_m2 for v in row), o.confidence)
        if not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
            return "bad_value"
        if not 0.0 <= o.confidence <= 1.0 or o.seq < 0 or o.track_id < 0:
            return "bad_value"
        (a, b, _), (c, d, _) = o.cov_m2[0], o.cov_m2[1]
        if not (a > 0 and d > 0 and abs(b - c) <= 1e-9 * (a + d) and a * d - b * c > 0):
            return "bad_value"  # the horizontal block must be symmetric positive definite
        if not o.cov_m2[2][2] >= 0:
            return "bad_value"
        R = np.asarray(o.cov_m2, dtype=np.float64)
        if not np.allclose(R, R.T, rtol=1e-9, atol=1e-12):
            return "bad_value"
        try:
            np.linalg.cholesky(R + self.params.min_pos_var_m2 * _I3)
        except np.linalg.LinAlgError:
            return "bad_value"  # the 3-D covariance must be positive (semi)definite
        return None

    def _predict(self, tr: _Track, t_ns: int) -> tuple[FloatArray, FloatArray]:
        dt = min(max(0.0, (t_ns - tr.t_ns) / NS), self.params.max_coast_s)
        F = np.eye(5)
        F[0, 3] = F[1, 4] = dt
        q = self.params.accel_sigma_mps2**2
        G = np.array([[dt * dt / 2, 0], [0, dt * dt / 2], [0, 0], [dt, 0], [0, dt]])
        P = F @ tr.P @ F.T + q * (G @ G.T)
        vmax = self.params.max_speed_mps**2
        for i in (3, 4):
            if P[i, i] > vmax:
                scale = math.sqrt(vmax / P[i, i])
                P[i, :] *= scale
                P[:, i] *= scale
        return F @ tr.x, P

    def _measurement_cov(self, tr: _Track, o: GeoObservation) -> FloatArray:
        R = np.asarray(o.cov_m2, dtype=np.float64) + self.params.min_pos_var_m2 * _I3
        if o.t_ns < tr.t_ns:  # older than the track: the target may have moved since
            gap = (tr.t_ns - o.t_ns) / NS
            R[:2, :2] += gap * gap * tr.P[3:, 3:]
        return R

    def _summaries(self) -> tuple[list[int], FloatArray]:
        """The tracks' ids (sorted) and their `summary` rows with t_ns (T, 9), rebuilt only after a
        track was added, removed or renamed; a fused track rewrites its own row (`_changed`)."""
        if self._cache is None:
            tids = sorted(self._tracks)
            rows = [(*self._tracks[t].summary, float(self._tracks[t].t_ns)) for t in tids]
            self._cache = (
                tids,
                np.array(rows, dtype=np.float64).reshape(-1, _ROW),
                {t: k for k, t in enumerate(tids)},
            )
        return self._cache[0], self._cache[1]

    def _changed(self, tr: _Track) -> None:
        tr.refresh()
        if self._cache is not None:
            k = self._cache[2].get(tr.track_id)
            if k is None:
                self._cache = None
            else:
                self._cache[1][k] = (*tr.summary, float(tr.t_ns))

    def _coarse(self, t_ns: int) -> tuple[list[int], FloatArray, FloatArray]:
        """Every track's id, 3-D position predicted to t_ns (T, 3) and the trace of its covariance (T,)
        (inflated by the velocity's over the gap when t_ns is older than the track): a cheap bound for
        the gate, since y' S^-1 y >= |y|^2 / trace(S). Vectorised over the tracks."""
        tids, a = self._summaries()
        q = self.params.accel_sigma_mps2**2
        age = (t_ns - a[:, 8]) / NS
        dt = np.minimum(np.maximum(age, 0.0), self.params.max_coast_s)
        var = (
            a[:, 5]
            + 2 * dt * a[:, 6]
            + dt * dt * a[:, 7]
            + q * dt**4 / 2
            + np.minimum(age, 0.0) ** 2 * a[:, 7]
        )
        pos = a[:, :3].copy()
        pos[:, :2] += dt[:, None] * a[:, 3:5]
        return tids, pos, var

    def _d2(self, tr: _Track, o: GeoObservation, t_ns: int) -> float:
        x, P = self._predict(tr, t_ns)
        S = _H @ P @ _H.T + self._measurement_cov(tr, o)
        y = np.asarray(o.pos_ned_m) - x[:3]
        return float(y @ np.linalg.solve(S, y))

    def _frame(self, t_ns: int, obs: list[GeoObservation]) -> list[int]:
        tids, pos, var = self._coarse(t_ns)
        cost = np.full((len(obs), len(tids)), _FORBIDDEN)
        gate = self.params.gate_chi2
        if tids:
            for a, o in enumerate(obs):
                r = o.cov_m2[0][0] + o.cov_m2[1][1] + o.cov_m2[2][2] + 3 * self.params.min_pos_var_m2
                y2 = np.sum((np.asarray(o.pos_ned_m) - pos) ** 2, axis=1)
                for b in np.nonzero(y2 <= gate * (var + r))[0].tolist():
                    d2 = self._d2(self._tracks[tids[b]], o, t_ns)
                    if d2 <= gate:
                        cost[a, b] = d2
        taken: dict[int, int] = {}
        if len(obs) == 1 and tids and cost.min() < _FORBIDDEN:
            taken = {0: int(np.argmin(cost[0]))}
        elif tids and (cost < _FORBIDDEN).any():
            rows, cols = linear_sum_assignment(cost)
            taken = {int(r): int(c) for r, c in zip(rows, cols, strict=True) if cost[r, c] < _FORBIDDEN}
        out: list[int] = []
        for a, o in enumerate(obs):
            if a in taken:
                tid = tids[taken[a]]
                tr = self._tracks[tid]
                self._fuse(tr, self._predict(tr, t_ns), o)
                out.append(self._adopt_id(tid, o))
            else:
                out.append(self._start(o))
            self._touched.add(out[-1])
        return out

    def _fuse(self, tr: _Track, pred: tuple[FloatArray, FloatArray], o: GeoObservation) -> None:
        x, P = pred
        R = self._measurement_cov(tr, o)
        S = _H @ P @ _H.T + R
        K = P @ _H.T @ np.linalg.inv(S)
        tr.x = x + K @ (np.asarray(o.pos_ned_m) - x[:3])
        IKH = _I5 - K @ _H
        tr.P = IKH @ P @ IKH.T + K @ R @ K.T
        tr.P = 0.5 * (tr.P + tr.P.T)
        tr.t_ns = max(tr.t_ns, o.t_ns)
        self._changed(tr)
        tr.hits += 1
        tr.observers.add(o.observer_id)
        tr.last_hit_ns = max(tr.last_hit_ns, o.t_ns)
        tr.first_ns = min(tr.first_ns, o.t_ns)
        p = self.params
        if tr.hits >= p.confirm_hits and (tr.last_hit_ns - tr.first_ns) / NS >= p.confirm_min_span_s:
            tr.confirmed = True

    def _start(self, o: GeoObservation) -> int:
        tid = observation_id(o.observer_id, o.seq)
        if o.track_id and o.track_id < tid:
            tid = o.track_id if o.track_id not in self._tracks else tid
        P = np.zeros((5, 5))
        P[:3, :3] = np.asarray(o.cov_m2, dtype=np.float64) + self.params.min_pos_var_m2 * _I3
        P[3, 3] = P[4, 4] = self.params.init_speed_sigma_mps**2
        tr = _Track(
            tid,
            np.array([o.pos_ned_m[0], o.pos_ned_m[1], o.pos_ned_m[2], 0.0, 0.0]),
            P,
            o.t_ns,
            o.t_ns,
            o.t_ns,
            observers={o.observer_id},
            confirmed=self.params.confirm_hits <= 1,
            serviced=tid in self._serviced_ids,
        )
        tr.refresh()
        self._tracks[tid] = tr
        self._cache = None
        return tid

    def _adopt_id(self, tid: int, o: GeoObservation) -> int:
        """The track takes the smaller of its id, the observation's and the observer's track id."""
        tr = self._tracks[tid]
        for cand in (observation_id(o.observer_id, o.seq), o.track_id):
            if not cand or cand >= tr.track_id:
                continue
            other = self._tracks.get(cand)
            if other is None:
                self._rename(tr, cand)
            elif self._close(other, tr, self.params.gate_chi2):
                self._merge(other, tr)
        return self._current_id(tid)

    def _rename(self, tr: _Track, new_id: int) -> None:
        del self._tracks[tr.track_id]
        self._cache = None
        self._renamed[tr.track_id] = new_id
        tr.serviced = tr.serviced or new_id in self._serviced_ids
        tr.track_id = new_id
        self._tracks[new_id] = tr

    def _current_id(self, tid: int) -> int:
        seen = set()
        while tid not in self._tracks and tid in self._renamed and tid not in seen:
            seen.add(tid)
            tid = self._renamed[tid]
        return tid

    def _close(self, a: _Track, b: _Track, chi2: float) -> bool:
        t = max(a.t_ns, b.t_ns)
        xa, Pa = self._predict(a, t)
        xb, Pb = self._predict(b, t)
        y = xa[:3] - xb[:3]
        S = Pa[:3, :3] + Pb[:3, :3]
        return float(y @ np.linalg.solve(S, y)) <= chi2

    def _merge(self, keep: _Track, gone: _Track) -> None:
        """Fuse `gone` into `keep` (the smaller id): product of the two Gaussians, counts summed."""
        if gone.track_id < keep.track_id:
            keep, gone = gone, keep
        t = max(keep.t_ns, gone.t_ns)
        xa, Pa = self._predict(keep, t)
        xb, Pb = self._predict(gone, t)
        Ia, Ib = np.linalg.inv(Pa), np.linalg.inv(Pb)
        P = np.linalg.inv(Ia + Ib)
        keep.x, keep.P, keep.t_ns = P @ (Ia @ xa + Ib @ xb), 0.5 * (P + P.T), t
        self._changed(keep)
        keep.hits += gone.hits
        keep.observers |= gone.observers
        keep.first_ns = min(keep.first_ns, gone.first_ns)
        keep.last_hit_ns = max(keep.last_hit_ns, gone.last_hit_ns)
        keep.confirmed = keep.confirmed or gone.confirmed
        keep.serviced = keep.serviced or gone.serviced
        del self._tracks[gone.track_id]
        self._cache = None
        self._renamed[gone.track_id] = keep.track_id
        self.merges += 1

    def _merge_close(self) -> None:
        """Merge every track touched by this update with any other within merge_chi2 (vectorised)."""
        while self._touched:
            tid = self._current_id(self._touched.pop())
            me = self._tracks.get(tid)
            if me is None or len(self._tracks) < 2:
                continue
            tids, pos, var = self._coarse(me.t_ns)
            chi2 = self.params.merge_chi2
            y2 = np.sum((me.x[:3] - pos) ** 2, axis=1)
            hits = np.nonzero(y2 <= chi2 * (var + me.P[0, 0] + me.P[1, 1] + me.P[2, 2]))[0].tolist()
            near = [tids[b] for b in hits if tids[b] != tid]
            close = [t for t in near if self._close(me, self._tracks[t], chi2)]
            p = self.params
            reach = p.serviced_merge_m + p.max_speed_mps * p.serviced_walk_s  # at most, for any pair
            if reach > 0:
                h2 = np.sum((me.x[:2] - pos[:, :2]) ** 2, axis=1)  # horizontal
                for b in np.nonzero(h2 <= reach * reach)[0].tolist():
                    other_id = tids[b]
                    if (
                        other_id != tid
                        and other_id not in close
                        and self._serviced_pair(me, self._tracks[other_id], math.sqrt(float(h2[b])))
                    ):
                        close.append(other_id)
            if close:
                other = self._tracks[min(close)]
                self._merge(me, other)
                self._touched.add(min(tid, other.track_id))

    def _serviced_pair(self, a: _Track, b: _Track, dist_m: float) -> bool:
        """One of the two is serviced and the other is that target: within serviced_merge_m, or both
        moving and within the walk the serviced one's target could have made since its last fix."""
        if not (a.serviced or b.serviced):
            return False
        p = self.params
        if dist_m <= p.serviced_merge_m:
            return True
        speeds = [math.hypot(float(t.x[3]), float(t.x[4])) for t in (a, b)]
        if p.serviced_walk_s <= 0 or min(speeds) < p.walk_min_speed_mps:
            return False
        done, other = (a, b) if a.serviced else (b, a)
        unseen_s = min(max(0.0, (other.t_ns - done.last_hit_ns) / NS), p.serviced_walk_s)
        return dist_m <= p.serviced_merge_m + min(max(speeds), p.max_speed_mps) * unseen_s

    def _view(self, tr: _Track) -> TargetTrack:
        P = tr.P
        return TargetTrack(
            tr.track_id,
            tr.t_ns,
            (float(tr.x[0]), float(tr.x[1]), float(tr.x[2])),
            (float(tr.x[3]), float(tr.x[4])),
            ((float(P[0, 0]), float(P[0, 1])), (float(P[1, 0]), float(P[1, 1]))),
            tr.hits,
            frozenset(tr.observers),
            tr.confirmed,
            tr.serviced,
            math.sqrt(max(float(P[2, 2]), 0.0)),
        )
