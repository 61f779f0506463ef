"""Plane geometry in numpy batches, shared by the single-agent and swarm navigation environments (metres)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]


def segment_closest(p0: F64, p1: F64, points: F64) -> tuple[F64, F64]:
    """Segments p0 -> p1 [N, 2] against points [N, K, 2]: closest distances and segment fractions [N, K]."""
    d = p1 - p0
    dd = np.einsum("nd,nd->n", d, d)
    w = points - p0[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(dd[:, None] > 0.0, np.einsum("nkd,nd->nk", w, d) / dd[:, None], 0.0)
    frac = np.clip(frac, 0.0, 1.0)
    closest = p0[:, None, :] + frac[..., None] * d[:, None, :]
    return np.asarray(np.linalg.norm(points - closest, axis=-1), dtype=np.float64), frac
