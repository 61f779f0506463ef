"""Peer localization measured: each core's peer tracks against the truth, beside two comparison trackers
fed the same inputs in the same run.

With `[uwb] compare_trackers = true`, every vehicle's core runs with a `ShadowTrackers` beside it: two more
`edge.core.estimation.peers.PeerTracker`s with the core's own parameters, stepped in the core's tick with
exactly the inputs its own tracker takes there (the same broadcasts, ranges and detections, the same own
pose, in the same order):

- "fused": the core's own tracker (broadcasts + UWB ranges + `uav` detections);
- "broadcast": broadcasts alone (delay-compensated, the broadcast offset modelled as the core does: that is
  the better broadcast-only tracker, since it does not average a slowly wandering error away as white);
- "ranging": ranges and detections alone; a peer's broadcast only starts a track it has none of, and
  only a broadcast of a healthy estimate: it says which peer is where, nothing after. (Started from the
  first broadcast, sent before the peer's own estimate had started, at the origin, the track began
  metres off, its detections then fell outside the association gate and it read 12 m all flight.)

Every `record_every_s` of the flight (both vehicles up: above 1 m), each vehicle records per peer the
relative position error of each tracker, e = (track - own fused position) - (peer's truth - own truth), its
3-D size and its size along the true line of sight (NaN where that tracker has no track): `PeerErrorSample`
in the run trace.

`peer_metrics` turns them into metrics.json's `peer_localization` keys: per tracker the mean 3-D error
over every sample of every vehicle and run (`mean_3d_m`; `mean_along_m` along the line of sight), its p95,
and the ratio broadcast / fused; the
paired difference fused minus broadcast per (run, observer, peer) pair with its bootstrap interval
(`paired_difference_m.peer_fused_minus_broadcast`: below 0 the fused tracks are closer); and during the
scenario's `peer_link_loss` faults, each tracker's mean error on the pairs the outage cut.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np

from edge.core.estimation import peers as peers_module
from edge.core.estimation.peers import OwnPose, PeerTracker, PeerTrackerParams
from edge.core.types import PeerRange, PeerState, VisionFrame
from hil.bench.trace import PeerErrorSample

if TYPE_CHECKING:
    from hil.bench.metrics import RunResult

TRACKERS: Final = ("fused", "broadcast", "ranging")
LABELS: Final = {
    "fused": "fused (broadcasts + ranges + vision)",
    "broadcast": "broadcast only",
    "ranging": "ranges + vision only",
}
FLYING_M: Final = 1.0  # both vehicles above this: the pair is sampled
_TRACKER_LOG: Final = logging.getLogger(peers_module.__name__)


class ShadowTrackers:
    """The broadcast-only and ranges + vision only trackers of one vehicle, fed as its core's own. The
    broadcast-only one takes every broadcast as independent (`broadcast_error_correlation_s` 0), whatever
    the core's setting: with nothing else to fuse, that follows the broadcasts closest (measured: 0.063 /
    0.087 m against 0.069 / 0.092 m with 1 s, peer_localization runs 1 and 2), so it is the baseline the
    fused tracks are compared with."""

    def __init__(self, params: PeerTrackerParams, own_id: int, roster: Iterable[int]) -> None:
        ids = tuple(roster)
        self.broadcast = PeerTracker(replace(params, broadcast_error_correlation_s=0.0), own_id, ids)
        self.ranging = PeerTracker(params, own_id, ids)

    def step(
        self,
        t_ns: int,
        inputs: Sequence[PeerState | PeerRange],
        vision: VisionFrame | None,
        own: OwnPose | None,
    ) -> None:
        """What the core's tracker does in its tick (`Core._track_peers`), split by source. Their log lines
        (a ranges-only track re-anchored again and again) are not the core's: the tracker's logger is off
        meanwhile (lockstep is single-threaded)."""
        was, _TRACKER_LOG.disabled = _TRACKER_LOG.disabled, True
        try:
            self._step(t_ns, inputs, vision, own)
        finally:
            _TRACKER_LOG.disabled = was

    def _step(
        self,
        t_ns: int,
        inputs: Sequence[PeerState | PeerRange],
        vision: VisionFrame | None,
        own: OwnPose | None,
    ) -> None:
        b, r = self.broadcast, self.ranging
        b.predict_to(t_ns)
        r.predict_to(t_ns)
        for x in inputs:
            if isinstance(x, PeerState):
                b.update_state(x, own)
                if x.healthy and r.track(x.vehicle_id) is None:
                    r.update_state(x, own)
            else:
                r.update_range(x, own)
        r.update_vision(vision, own)


def relative_error_m(
    track_pos: Sequence[float],
    own_est: Sequence[float],
    peer_truth: Sequence[float],
    own_truth: Sequence[float],
) -> tuple[float, float]:
    """e = (track - own estimate) - (peer truth - own truth): (|e|, |e . u|) with u the true line of sight,
    metres."""
    e = [(track_pos[k] - own_est[k]) - (peer_truth[k] - own_truth[k]) for k in range(3)]
    d = [peer_truth[k] - own_truth[k] for k in range(3)]
    dist = math.sqrt(sum(x * x for x in d))
    along = abs(sum(e[k] * d[k] for k in range(3))) / dist if dist > 0 else math.nan
    return math.sqrt(sum(x * x for x in e)), along


# ----------------------------------------------------------------------------- metrics
def _outage_windows(result: RunResult) -> list[tuple[float, float, int]]:
    """(start, end, sysid cut off) of every peer_link_loss of a run (sim seconds)."""
    out = []
    for tr in result.traces:
        starts = [t for t, kind, what, _ in tr.faults if kind == "peer_link_loss" and what == "start"]
        ends = [t for t, kind, what, _ in tr.faults if kind == "peer_link_loss" and what == "end"]
        for k, t0 in enumerate(starts):
            out.append((t0, ends[k] if k < len(ends) else tr.t_end_s, tr.sysid))
    return out


def _mean(values: Sequence[float]) -> float | None:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else None


def _beyond_sigmas(ratios: Sequence[float]) -> dict[str, float | None]:
    """How often the fused error was beyond 2 and 3 of the track's sigmas (`PeerErrorSample.fused_sigmas`):
    the separation filter keeps out of a peer by `separation_sigma_k` (default 2) of them, so an error
    beyond that is a keep-out too small. With an honest covariance the error passes 2 of these sigmas
    (sqrt of the trace) 0.7 % of the time when it is round and 4.6 % when one axis holds it all; 3 of them
    at most 0.3 %."""
    finite = [v for v in ratios if math.isfinite(v)]
    if not finite:
        return {"beyond_2_sigma_fraction": None, "beyond_3_sigma_fraction": None}
    return {
        "beyond_2_sigma_fraction": sum(v > 2.0 for v in finite) / len(finite),
        "beyond_3_sigma_fraction": sum(v > 3.0 for v in finite) / len(finite),
    }


def peer_metrics(results: Sequence[RunResult], seed: int) -> dict[str, Any]:
    """metrics.json's `peer_localization` and `paired_difference_m.peer_fused_minus_broadcast` (empty when
    no run recorded peer errors)."""
    from hil.bench.metrics import paired_difference

    per: dict[str, list[float]] = {k: [] for k in TRACKERS}
    along: dict[str, list[float]] = {k: [] for k in TRACKERS}
    pair_rows: list[dict[str, Any]] = []
    outage: dict[str, list[float]] = {k: [] for k in TRACKERS}
    sigmas: list[float] = []
    outage_sigmas: list[float] = []
    outage_s = 0.0
    for r in results:
        windows = _outage_windows(r)
        outage_s += sum(t1 - t0 for t0, t1, _ in windows)
        for tr in r.traces:
            pairs: dict[int, list[PeerErrorSample]] = {}
            for s in tr.peer_errors:
                pairs.setdefault(s.peer, []).append(s)
                cut = any(t0 <= s.t_s < t1 and cutoff in (tr.sysid, s.peer) for t0, t1, cutoff in windows)
                for k in TRACKERS:
                    per[k].append(s.of(k))
                    along[k].append(s.of(k, "along"))
                    if cut:
                        outage[k].append(s.of(k))
                sigmas.append(s.fused_sigmas)
                if cut:
                    outage_sigmas.append(s.fused_sigmas)
            for peer, samples in sorted(pairs.items()):
                row: dict[str, Any] = {"run": r.plan.index + 1, "observer": tr.sysid, "peer": peer}
                row["samples"] = len(samples)
                for k in TRACKERS:
                    row[f"{k}_mean_3d_m"] = _mean([s.of(k) for s in samples])
                pair_rows.append(row)
    if not per["fused"]:
        return {}
    out: dict[str, Any] = {"samples": len(per["fused"]), "pairs": pair_rows}
    for k in TRACKERS:
        finite = [v for v in per[k] if math.isfinite(v)]
        out[k] = {
            "mean_3d_m": float(np.mean(finite)) if finite else None,
            "mean_along_m": _mean(along[k]),
            "p95_3d_m": float(np.percentile(finite, 95)) if finite else None,
            "tracked_fraction": len(finite) / len(per[k]),
        }
    out["fused"] |= _beyond_sigmas(sigmas)
    f, b = out["fused"]["mean_3d_m"], out["broadcast"]["mean_3d_m"]
    out["broadcast_over_fused"] = b / f if f and b is not None else None
    if outage_s > 0:
        out["link_outage"] = {"seconds": outage_s} | {
            k: {"mean_3d_m": _mean(outage[k]), "samples": len(outage[k])} for k in TRACKERS
        }
        out["link_outage"]["fused"] |= _beyond_sigmas(outage_sigmas)
    metrics: dict[str, Any] = {"peer_localization": out}
    diffs = [
        row["fused_mean_3d_m"] - row["broadcast_mean_3d_m"]
        for row in pair_rows
        if row["fused_mean_3d_m"] is not None and row["broadcast_mean_3d_m"] is not None
    ]
    if len(diffs) >= 2:
        metrics["paired_difference_m"] = {"peer_fused_minus_broadcast": paired_difference(diffs, seed)}
    return metrics


# ----------------------------------------------------------------------------- report
def errors_plot(results: Sequence[RunResult], path: Path) -> None:
    """Each tracker's relative error over time in the first run (mean over the vehicle pairs every 0.5 s),
    the link outages shaded."""
    import matplotlib.pyplot as plt

    r = results[0]
    fig, ax = plt.subplots(figsize=(8, 4))
    for k in TRACKERS:
        by_t: dict[float, list[float]] = {}
        for tr in r.traces:
            for s in tr.peer_errors:
                v = s.of(k)
                if math.isfinite(v):
                    by_t.setdefault(round(s.t_s * 2) / 2, []).append(v)
        ts = sorted(by_t)
        ax.plot(ts, [float(np.mean(by_t[t])) for t in ts], label=LABELS[k], lw=1.0)
    for t0, t1, _ in _outage_windows(r):
        ax.axvspan(t0, t1, color="0.85", label="peer link lost")
    ax.set_yscale("log")
    ax.set_xlabel("sim time (s)")
    ax.set_ylabel("relative position error, 3-D (m)")
    ax.set_title(f"{r.plan.run_id}: peer track error against the truth")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _beyond_line(where: str, fused: Mapping[str, Any]) -> str:
    two, three = fused.get("beyond_2_sigma_fraction"), fused.get("beyond_3_sigma_fraction")
    if two is None or three is None:
        return f"Fused error in the tracks' own sigmas over {where}: not recorded."
    return (
        f"Fused error beyond 2 / 3 of the tracks' own sigmas (the separation filter keeps out by "
        f"separation_sigma_k of them, default 2) over {where}: {two:.1%} / {three:.1%} of the samples."
    )


def report_section(metrics: Mapping[str, Any], results: Sequence[RunResult], out_dir: Path) -> list[str]:
    p = metrics["peer_localization"]

    def m(v: Any) -> str:
        return "-" if v is None else f"{v:.3f}"

    errors_plot(results, out_dir / "peer_errors.png")
    lines = [
        "## Peer localization",
        "",
        "Relative position error of every vehicle's peer tracks against the truth, 3-D, over "
        f"{p['samples']} samples (every vehicle, every peer, both flying); the three trackers ran side by "
        "side in the same runs on the same inputs.",
        "",
        "| tracker | mean (m) | along the line of sight (m) | p95 (m) | tracked |",
        "|---|---|---|---|---|",
    ]
    for k in TRACKERS:
        t = p[k]
        tracked = f"{t['tracked_fraction']:.0%}"
        lines.append(
            f"| {LABELS[k]} | {m(t['mean_3d_m'])} | {m(t['mean_along_m'])} | {m(t['p95_3d_m'])} | {tracked} |"
        )
    lines += ["", f"Broadcast-only / fused: {m(p['broadcast_over_fused'])}."]
    lines.append(_beyond_line("the whole run", p["fused"]))
    d = metrics.get("paired_difference_m", {}).get("peer_fused_minus_broadcast")
    if d:
        lines.append(
            f"Fused minus broadcast-only mean error per vehicle pair: {d['mean']:+.4f} m (95 % bootstrap "
            f"interval {d['ci95_low']:+.4f} .. {d['ci95_high']:+.4f}, {d['n']} pairs)."
        )
    out = p.get("link_outage")
    if out:
        lines.append(
            f"During the peer link outages ({out['seconds']:.1f} s), on the pairs they cut: "
            + ", ".join(f"{LABELS[k]} {m(out[k]['mean_3d_m'])} m" for k in TRACKERS)
            + "."
        )
        lines.append(_beyond_line("the outages' cut pairs", out["fused"]))
    lines += ["", "![peer track error over time](peer_errors.png)", ""]
    return lines
