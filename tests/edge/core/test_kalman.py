"""LinearKalman and predict_stacked against filterpy's KalmanFilter, bit for bit, on random filters."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from edge.core.estimation.kalman import LinearKalman, predict_stacked


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.normal(size=(n, n))
    return a @ a.T * rng.uniform(1e-4, 10.0) + np.eye(n) * 1e-6


def _cv_transition(rng: np.random.Generator, dim: int) -> np.ndarray:
    """A constant-velocity F with a decaying tail, as the estimators build them."""
    F = np.eye(dim)
    dt = rng.uniform(0.0, 0.2)
    half = min(3, dim // 2)
    F[0:half, half : 2 * half] = np.eye(half) * dt
    F[dim - 1, dim - 1] = np.exp(-dt / 10.0)
    return F


@pytest.mark.parametrize("dim_x, dim_z", [(4, 2), (6, 1), (10, 6), (10, 1), (10, 3)])
def test_predict_and_update_are_filterpys_bit_for_bit(dim_x: int, dim_z: int) -> None:
    rng = np.random.default_rng(dim_x * 100 + dim_z)
    x0, P0 = rng.normal(size=(dim_x, 1)), _spd(rng, dim_x)
    ref = KalmanFilter(dim_x=dim_x, dim_z=dim_z, dim_u=1)
    ref.x, ref.P = x0.copy(), P0.copy()
    lean = LinearKalman(x0.copy(), P0.copy())
    for step in range(200):
        F, Q = _cv_transition(rng, dim_x), _spd(rng, dim_x) * 1e-3
        if step % 3 == 0:
            B, u = rng.normal(size=(dim_x, 1)), rng.normal(size=(1, 1))
            ref.predict(u=u, B=B, F=F, Q=Q)
            lean.predict(F, Q, B, u)
        else:
            ref.predict(F=F, Q=Q)
            lean.predict(F, Q)
        H, z = rng.normal(size=(dim_z, dim_x)), rng.normal(size=(dim_z, 1))
        R: np.ndarray | float = _spd(rng, dim_z)
        if dim_z == 1 and step % 2 == 0:
            R = float(rng.uniform(0.01, 1.0))  # a scalar R, as the altitude filter passes it
        ref.update(z, R=R, H=H)
        lean.update(z, R, H)
        assert np.array_equal(ref.x, lean.x), f"x differs at step {step}"
        assert np.array_equal(ref.P, lean.P), f"P differs at step {step}"


def test_predict_stacked_is_one_by_one_bit_for_bit() -> None:
    rng = np.random.default_rng(7)
    for n in (1, 2, 7, 15):
        F = _cv_transition(rng, 10)
        xs = rng.normal(size=(n, 10, 1))
        Ps = np.stack([_spd(rng, 10) for _ in range(n)])
        Qs = np.stack([_spd(rng, 10) * 1e-3 for _ in range(n)])
        xb, Pb = predict_stacked(F, xs, Ps, Qs)
        for i in range(n):
            kf = LinearKalman(xs[i].copy(), Ps[i].copy())
            kf.predict(F, Qs[i])
            assert np.array_equal(kf.x, xb[i]) and np.array_equal(kf.P, Pb[i])


def test_shapes_are_checked() -> None:
    with pytest.raises(ValueError, match=r"x must be \(n, 1\)"):
        LinearKalman(np.zeros(4), np.eye(4))
    with pytest.raises(ValueError, match="P"):
        LinearKalman(np.zeros((4, 1)), np.eye(3))


def test_a_scalar_innovation_is_inverted_by_its_reciprocal_as_lapack_inverts_it() -> None:
    # LinearKalman.update inverts a 1 x 1 S as 1 / S: the same number numpy.linalg.inv gives, bit for bit,
    # over the magnitudes a filter meets (and far beyond them).
    rng = np.random.default_rng(11)
    values = np.concatenate(
        [rng.uniform(1e-6, 1e3, 20_000), 10.0 ** rng.uniform(-300, 300, 20_000), [1.0, 3.0, 1e-308, 7e307]]
    )
    for s in values * rng.choice([-1.0, 1.0], values.size):
        S = np.array([[s]])
        assert np.array_equal(1.0 / S, np.linalg.inv(S)), s


def test_a_scalar_r_is_the_one_by_one_matrix_filterpy_makes_of_it() -> None:
    rng = np.random.default_rng(12)
    for _ in range(50):
        x0, P0 = rng.normal(size=(6, 1)), _spd(rng, 6)
        H, z, r = rng.normal(size=(1, 6)), rng.normal(size=(1, 1)), float(rng.uniform(1e-4, 10.0))
        a, b = LinearKalman(x0.copy(), P0.copy()), LinearKalman(x0.copy(), P0.copy())
        a.update(z, r, H)
        b.update(z, np.eye(1) * r, H)
        assert np.array_equal(a.x, b.x) and np.array_equal(a.P, b.P)
