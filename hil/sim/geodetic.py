"""Local NED to WGS84 geodetic, as `pymap3d.ned2geodetic` (pymap3d 3.2) computes it, ten times cheaper.

The sim converts a position every GNSS fix and every GLOBAL_POSITION_INT of every vehicle; pymap3d's
general array code (isclose, masks, empty_like, `where`, an Ellipsoid made per call) costs about 0.7 ms a
call here, a tenth of a loaded 8-vehicle lockstep run. `ned_to_geodetic` runs the same formulas (You 2000,
"Transformation of Cartesian to Geodetic Coordinates without Iterations", pymap3d's `enu2ecef` then
`ecef2geodetic`) with the same numpy functions on the same types, in the same order, for the ordinary
case only: the results are bit-identical to pymap3d's (tests/hil/sim/test_geodetic.py compares them on
random points), and a point at a pole or at the earth's centre, where pymap3d takes its special branch, is
handed to pymap3d itself.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
import pymap3d

A_M: Final = 6378137.0  # WGS84 semi-major axis (pymap3d's Ellipsoid "wgs84")
B_M: Final = 6356752.31424518  # WGS84 semi-minor axis
_LIM_PI2: Final = math.pi / 2 - float(np.finfo(np.float64).eps)
_ISCLOSE_ZERO: Final = 1e-8  # numpy.isclose(x, 0)'s default atol: pymap3d's test for its special branch

_sqrt, _hypot, _atan, _atan2 = np.sqrt, np.hypot, np.arctan, np.arctan2
_sin, _cos, _tan, _radians, _degrees = np.sin, np.cos, np.tan, np.radians, np.degrees


def ned_to_geodetic(
    n: float, e: float, d: float, lat0_deg: float, lon0_deg: float, h0_m: float
) -> tuple[float, float, float]:
    """(lat deg, lon deg, height above the ellipsoid m) of the point n, e, d metres from the origin."""
    # enu2ecef(e, n, -d, lat0, lon0, h0): the origin's ECEF (geodetic2ecef) plus the rotated offset (enu2uvw)
    la, lo = _radians(lat0_deg), _radians(lon0_deg)
    N = A_M**2 / _hypot(A_M * _cos(la), B_M * _sin(la))
    x0 = (N + h0_m) * _cos(la) * _cos(lo)
    y0 = (N + h0_m) * _cos(la) * _sin(lo)
    z0 = (N * (B_M / A_M) ** 2 + h0_m) * _sin(la)
    up = -d
    t = _cos(la) * up - _sin(la) * n
    w = _sin(la) * up + _cos(la) * n
    u = _cos(lo) * t - _sin(lo) * e
    v = _sin(lo) * t + _cos(lo) * e
    # ecef2geodetic: pymap3d makes its inputs arrays, and so does this (the same numpy code paths)
    x, y, z = np.asarray(x0 + u), np.asarray(y0 + v), np.asarray(z0 + w)
    r = _sqrt(x**2 + y**2 + z**2)
    E = _sqrt(A_M**2 - B_M**2)
    uu = _sqrt(0.5 * (r**2 - E**2) + 0.5 * _hypot(r**2 - E**2, 2 * E * z))
    hxy = _hypot(x, y)
    if abs(uu) <= _ISCLOSE_ZERO or abs(hxy) <= _ISCLOSE_ZERO:
        return _pymap3d(n, e, d, lat0_deg, lon0_deg, h0_m)
    huE = _hypot(uu, E)
    beta = _atan(huE / uu * z / hxy)
    beta += ((B_M * uu - A_M * huE + E**2) * _sin(beta)) / (A_M * huE * 1 / _cos(beta) - E**2 * _cos(beta))
    if abs(beta) >= _LIM_PI2:
        return _pymap3d(n, e, d, lat0_deg, lon0_deg, h0_m)
    lat = _atan(A_M / B_M * _tan(beta))
    lon = _atan2(y, x)
    alt = _hypot(z - B_M * _sin(beta), hxy - A_M * _cos(beta))
    if x**2 / A_M**2 + y**2 / A_M**2 + z**2 / B_M**2 < 1:  # inside the ellipsoid
        alt = -alt
    return float(_degrees(lat)), float(_degrees(lon)), float(alt)


def _pymap3d(n: float, e: float, d: float, lat0: float, lon0: float, h0: float) -> tuple[float, float, float]:
    lat, lon, alt = pymap3d.ned2geodetic(n, e, d, lat0, lon0, h0)
    return float(lat), float(lon), float(alt)
