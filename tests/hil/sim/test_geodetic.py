"""ned_to_geodetic against pymap3d.ned2geodetic, bit for bit, on random origins and offsets."""

from __future__ import annotations

import numpy as np
import pymap3d

from hil.sim.geodetic import ned_to_geodetic


def _ref(n: float, e: float, d: float, lat0: float, lon0: float, h0: float) -> tuple[float, float, float]:
    lat, lon, alt = pymap3d.ned2geodetic(n, e, d, lat0, lon0, h0)
    return float(lat), float(lon), float(alt)


def test_bit_identical_to_pymap3d_on_random_points() -> None:
    rng = np.random.default_rng(19)
    for i in range(3000):
        if i % 2:  # anywhere on earth, a few km off, above and below the ellipsoid
            lat0, lon0, h0 = rng.uniform(-85, 85), rng.uniform(-180, 180), rng.uniform(-500, 9000)
        else:  # the bench's arena origin and its neighbourhood
            lat0, lon0, h0 = 47.397742 + rng.normal() * 1e-3, 8.545594, 488.0 + rng.normal()
        n, e, d = (rng.normal(size=3) * rng.choice([0.5, 30.0, 3000.0])).tolist()
        if i % 3 == 0:  # numpy scalars, as the sensors' noise makes them
            n, e, d = np.float64(n), np.float64(e), np.float64(d)
        assert ned_to_geodetic(n, e, d, lat0, lon0, h0) == _ref(n, e, d, lat0, lon0, h0), (
            n,
            e,
            d,
            lat0,
            lon0,
            h0,
        )


def test_pole_and_centre_go_to_pymap3d() -> None:
    # At the pole pymap3d takes its special branch (hxy == 0); deep below, the inside-ellipsoid sign.
    for args in (
        (0.0, 0.0, 0.0, 90.0, 0.0, 0.0),
        (0.0, 0.0, 0.0, -90.0, 10.0, 100.0),
        (0.0, 0.0, 6e6, 10.0, 20.0, 0.0),
    ):
        assert ned_to_geodetic(*args) == _ref(*args)
