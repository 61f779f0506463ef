"""Anchor fitting as the reference's auto-anchor: best possible recall (BPR) check, then k-means + evolution.

A label matches an anchor when both its width and height ratios to it are within 1 / thr .. thr (thr = 4,
the loss's anchor_t). BPR is the share of labels that at least one anchor matches; the reference refits
when BPR < 0.98. Fitting: k-means on (w, h) scaled by their standard deviation, then a genetic mutation
search that maximises the mean best-ratio fitness; anchors are sorted by area, three per scale P3-P5.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
from numpy.typing import NDArray

from hil.errors import ConfigError
from hil.learn.detector.model import DEFAULT_ANCHORS

BPR_REFIT_BELOW: Final = 0.98
THRESHOLD: Final = 4.0


@dataclass(frozen=True, slots=True)
class AnchorReport:
    """The anchors chosen (pixels, (w, h) pairs per scale) and the recall figures behind the choice."""

    anchors_px: list[list[float]]
    bpr_default: float
    bpr: float
    anchors_above_threshold: float
    refitted: bool

    def summary(self) -> str:
        what = "k-means refit" if self.refitted else "reference defaults kept"
        return (
            f"{what}: best possible recall {self.bpr:.4f} (defaults {self.bpr_default:.4f}), "
            f"{self.anchors_above_threshold:.2f} anchors per label above threshold"
        )


def metrics(
    wh: NDArray[np.float64], anchors: NDArray[np.float64], thr: float = THRESHOLD
) -> tuple[float, float]:
    """(BPR, mean number of anchors above threshold per label) for labels wh (n, 2) and anchors (k, 2)."""
    r = wh[:, None] / anchors[None]
    x = np.minimum(r, 1 / r).min(2)
    best = x.max(1)
    return float((best > 1 / thr).mean()), float((x > 1 / thr).sum(1).mean())


def _fitness(wh: NDArray[np.float64], k: NDArray[np.float64], thr: float) -> float:
    r = wh[:, None] / k[None]
    best = np.minimum(r, 1 / r).min(2).max(1)
    return float((best * (best > 1 / thr)).mean())


def kmeans_anchors(
    wh: NDArray[np.float64], n: int = 9, thr: float = THRESHOLD, generations: int = 300, seed: int = 0
) -> NDArray[np.float64]:
    """n anchors (sorted by area) fitted to label sizes wh (n_labels, 2), in the same units."""
    if len(wh) < n:
        raise ConfigError(f"anchor fitting: need at least {n} labels, got {len(wh)}")
    rng = np.random.default_rng(seed)
    wh = wh[(wh >= 2.0).any(1)]  # the reference drops labels under 2 px: they carry no shape
    s = wh.std(0)
    x = wh / s
    k = x[rng.choice(len(x), n, replace=False)]
    for _ in range(30):
        d = ((x[:, None] - k[None]) ** 2).sum(2)
        a = d.argmin(1)
        k = np.array([x[a == j].mean(0) if (a == j).any() else k[j] for j in range(n)])
    k = k * s
    f = _fitness(wh, k, thr)
    for _ in range(generations):
        v = np.ones_like(k)
        while (v == 1).all():
            v = ((rng.random(k.shape) < 0.9) * rng.random() * rng.standard_normal(k.shape) * 0.1 + 1).clip(
                0.3, 3.0
            )
        kg = (k * v).clip(min=2.0)
        fg = _fitness(wh, kg, thr)
        if fg > f:
            f, k = fg, kg
    out: NDArray[np.float64] = k[np.argsort(k.prod(1))]
    return out


def label_wh(root: Path, split: str, imgsz: int) -> NDArray[np.float64]:
    """Label widths and heights in letterboxed input pixels (longer image side = imgsz)."""
    path = root / "annotations" / f"{split}.json"
    if not path.is_file():
        raise ConfigError(f"{path}: no annotations for split {split!r}")
    data = json.loads(path.read_text())
    size = {im["id"]: max(im["width"], im["height"]) for im in data["images"]}
    rows = [
        (a["bbox"][2] * imgsz / size[a["image_id"]], a["bbox"][3] * imgsz / size[a["image_id"]])
        for a in data["annotations"]
    ]
    return np.array(rows, dtype=np.float64).reshape(-1, 2)


def fit_anchors(wh: NDArray[np.float64], seed: int = 0, refit: bool = True) -> AnchorReport:
    """Keep the reference anchors when their BPR >= 0.98, else k-means (kept only if it recalls more)."""
    default = np.array(DEFAULT_ANCHORS, dtype=np.float64).reshape(-1, 2)
    bpr0, aat0 = metrics(wh, default)
    if bpr0 >= BPR_REFIT_BELOW or not refit:
        return AnchorReport(default.reshape(3, -1).tolist(), bpr0, bpr0, aat0, False)
    k = kmeans_anchors(wh, seed=seed)
    bpr, aat = metrics(wh, k)
    if bpr <= bpr0:
        return AnchorReport(default.reshape(3, -1).tolist(), bpr0, bpr0, aat0, False)
    return AnchorReport(np.round(k, 2).reshape(3, -1).tolist(), bpr0, bpr, aat, True)
