"""State estimation of the pure core: altitude (GPS, baro, ultrasonic, IMU) and horizontal position."""

from edge.core.estimation.altitude import (
    AltitudeFilter,
    AltitudeFilterParams,
    isa_altitude_m,
    isa_pressure_pa,
    vertical_accel_up_mps2,
)
from edge.core.estimation.common import EstimationError, Source, Verdict
from edge.core.estimation.horizontal import (
    GeodeticOrigin,
    HorizontalFilter,
    HorizontalFilterParams,
    fix_to_ne,
    geodetic_to_ned,
)

__all__ = [
    "AltitudeFilter",
    "AltitudeFilterParams",
    "EstimationError",
    "GeodeticOrigin",
    "HorizontalFilter",
    "HorizontalFilterParams",
    "Source",
    "Verdict",
    "fix_to_ne",
    "geodetic_to_ned",
    "isa_altitude_m",
    "isa_pressure_pa",
    "vertical_accel_up_mps2",
]
