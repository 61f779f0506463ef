"""The linear Kalman filter the estimators run on: filterpy's `KalmanFilter.predict` and `update`
(filterpy 1.4.5, the Joseph-form update), the same numpy calls in the same order, without the
bookkeeping a tick pays for and never reads (copies of the prior and posterior, `deepcopy(z)`, the
argument dispatch): about half the cost of a call, 25 -> 12 us for a 10-state predict here. A scalar
measurement's 1 x 1 innovation covariance is inverted by its reciprocal, which is LAPACK's answer too.

    predict:  x = F x + B u             P = F P F' + Q
    update:   y = z - H x               S = H P H' + R          K = P H' S^-1
              x = x + K y               P = (I - K H) P (I - K H)' + K R K'

Because each product is the same `numpy.dot` filterpy makes (alpha_sq = 1 leaves its `alpha_sq * ...`
exact), the results are bit-identical to filterpy's: a flight log replays the same either way
(tests/edge/core/test_kalman.py holds them side by side).

`predict_stacked` predicts several filters that share F (the peer tracks at one tick) in one batched
`numpy.matmul`, which multiplies each slice with the same BLAS call as `numpy.dot`, so it too is
bit-identical to predicting them one by one.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, ValuesView
from typing import Generic, TypeVar

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
K = TypeVar("K", bound=Hashable)
M = TypeVar("M", bound=tuple[FloatArray, ...])

_dot = np.dot
_inv = np.linalg.inv


class LinearKalman:
    """State `x` (dim_x x 1) and covariance `P` (dim_x x dim_x); F, Q, H, R come with each call."""

    __slots__ = ("P", "_eye", "x")

    def __init__(self, x: FloatArray, P: FloatArray) -> None:
        dim_x = x.shape[0]
        if x.shape != (dim_x, 1) or P.shape != (dim_x, dim_x):
            raise ValueError(f"LinearKalman: x must be (n, 1) and P (n, n), got {x.shape} and {P.shape}")
        self.x = x
        self.P = P
        self._eye = np.eye(dim_x)

    def predict(
        self, F: FloatArray, Q: FloatArray, B: FloatArray | None = None, u: FloatArray | None = None
    ) -> None:
        """x = F x (+ B u), P = F P F' + Q."""
        if B is not None and u is not None:
            self.x = _dot(F, self.x) + _dot(B, u)
        else:
            self.x = _dot(F, self.x)
        self.P = _dot(_dot(F, self.P), F.T) + Q

    def update(self, z: FloatArray, R: FloatArray | float, H: FloatArray) -> None:
        """The Joseph-form update with measurement z (dim_z x 1), its covariance R (a scalar: R I, as
        filterpy takes it) and model H."""
        if not isinstance(R, np.ndarray):
            # filterpy's eye(dim_z) * R; for one measurement [[R]], the same number (1.0 * R is R)
            R = np.array([[R]], dtype=np.float64) if z.shape[0] == 1 else np.eye(z.shape[0]) * R
        P = self.P
        y = z - _dot(H, self.x)
        PHT = _dot(P, H.T)
        S = _dot(H, PHT) + R
        # A 1 x 1 S is inverted by its reciprocal: LAPACK's inverse of [[s]] is 1 / s, the same correctly
        # rounded quotient (tests/edge/core/test_kalman.py), at a sixth of numpy.linalg.inv's 5 us a call.
        K = _dot(PHT, 1.0 / S if S.shape == (1, 1) else _inv(S))
        self.x = self.x + _dot(K, y)
        I_KH = self._eye - _dot(K, H)
        self.P = _dot(_dot(I_KH, P), I_KH.T) + _dot(_dot(K, R), K.T)


def predict_stacked(
    F: FloatArray, xs: FloatArray, Ps: FloatArray, Qs: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """(F x_i, F P_i F' + Q_i) of filters stacked along axis 0: xs n x dim x 1, Ps and Qs n x dim x dim."""
    return np.matmul(F, xs), np.matmul(np.matmul(F, Ps), F.T) + Qs


class KeptMatrices(Generic[K, M]):
    """Matrices built once per key and kept read-only: a filter's (F, Q, ...) of one predict interval. The
    inputs come at a few fixed intervals, so a tick's predict takes the matrices of the last one instead
    of building them again (the same numbers). At most `limit` keys: irregular intervals (a replay's
    jitter) clear the store, so it stays bounded and never stale."""

    __slots__ = ("_build", "_kept", "_limit")

    def __init__(self, build: Callable[[K], M], limit: int = 64) -> None:
        self._build = build
        self._kept: dict[K, M] = {}
        self._limit = limit

    def __call__(self, key: K) -> M:
        kept = self._kept.get(key)
        if kept is None:
            kept = self._build(key)
            for a in kept:
                a.flags.writeable = False
            if len(self._kept) >= self._limit:
                self._kept.clear()
            self._kept[key] = kept
        return kept

    def __len__(self) -> int:
        return len(self._kept)

    def values(self) -> ValuesView[M]:
        return self._kept.values()

    def clear(self) -> None:
        self._kept.clear()
