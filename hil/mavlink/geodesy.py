"""The geodetic anchor of a vehicle's local NED frame, for the MAVLink messages that speak lat/lon/alt."""

from __future__ import annotations

from dataclasses import dataclass

import pymap3d

from hil.sim.autopilot_api import Home
from hil.sim.geodetic import ned_to_geodetic
from hil.sim.state import Vec3


@dataclass(frozen=True, slots=True)
class LocalOrigin:
    """Where the local NED frame's origin is on the WGS84 ellipsoid (altitude above mean sea level)."""

    lat_deg: float
    lon_deg: float
    alt_msl_m: float

    def to_geodetic(self, pos_ned_m: Vec3) -> tuple[float, float, float]:
        return ned_to_geodetic(
            pos_ned_m[0], pos_ned_m[1], pos_ned_m[2], self.lat_deg, self.lon_deg, self.alt_msl_m
        )

    def to_ned(self, lat_deg: float, lon_deg: float, alt_msl_m: float) -> Vec3:
        n, e, d = pymap3d.geodetic2ned(
            lat_deg, lon_deg, alt_msl_m, self.lat_deg, self.lon_deg, self.alt_msl_m
        )
        return float(n), float(e), float(d)

    @classmethod
    def from_home(cls, home: Home) -> LocalOrigin:
        """The origin that puts `home` at `home.pos_ned_m`.

        Stepping back from home along its own tangent plane misses by about distance^2 / earth radius (some
        centimetres for a home a kilometre out), so the guess is corrected until home maps onto itself.
        """
        n, e, d = home.pos_ned_m
        origin = cls(*_floats(pymap3d.ned2geodetic(-n, -e, -d, home.lat_deg, home.lon_deg, home.alt_msl_m)))
        for _ in range(3):
            lat, lon, alt = origin.to_geodetic(home.pos_ned_m)
            origin = cls(
                origin.lat_deg + (home.lat_deg - lat),
                origin.lon_deg + (home.lon_deg - lon),
                origin.alt_msl_m + (home.alt_msl_m - alt),
            )
        return origin


def _floats(values: tuple[float, float, float]) -> tuple[float, float, float]:
    return float(values[0]), float(values[1]), float(values[2])
