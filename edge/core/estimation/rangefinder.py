"""Checks a downward rangefinder reading must pass before it is fused: range, tilt and "stuck".

Adopted from PX4 EKF2 (`src/modules/ekf2/EKF/aid_sources/range_finder/sensor_range_finder.{hpp,cpp}`,
and the older `EKF/range_finder_checks.cpp` that set `_rng_hgt_valid`):

- in range: `isDataInRange()` accepts `_rng_valid_min_val <= rng <= _rng_valid_max_val`, the limits the
  sensor itself reports. Here the window is shrunk by a margin, because an ultrasonic clamps at its
  limits: a reading at the limit means "at most" or "at least", not a distance.
- tilt: `isTiltOk()` is `_cos_tilt_rng_to_earth > _range_cos_max_tilt`, default 0.7071 (45 degrees),
  where the cosine is element (2, 2) of the sensor-to-earth rotation. For a sensor pointing straight down
  that is cos(roll) * cos(pitch), which is also PX4's tilt compensation
  (`getDistBottom() = range * cos_tilt`).
- stuck: `updateStuckCheck()` declares the sensor stuck when its readings vary by less than
  `_stuck_threshold` (0.1 m), and clears it only once they vary by more than that again. PX4 runs it after
  10 s without valid data, for lidars that freeze. Here a freeze is judged against motion instead: a run
  of readings within `band_m` of the run's first value, lasting at least `min_readings` readings and
  `min_duration_ns`, while the vehicle's vertical motion over the run is at least `min_motion_m`. The
  motion is dead-reckoned from the climb rate at the run's start plus the IMU acceleration, so the range
  being judged has no part in it. As in PX4 it is sticky: only a reading outside the band ends it.
  The readings of the run fused before the verdict have pulled the filter towards the frozen value, so
  when a run is first judged stuck the filter resets height and climb to that dead reckoning (see
  `AltitudeFilter`); PX4 resets its height to another source in the same spirit when a sensor fails.
- innovation gate: `updateRangeHagl()` gates with `ekf2_rng_gate` (default 5 sigma) against the innovation
  variance H P H' + R. That gate lives in the filter (`altitude.py`).

Not adopted: the kinematic-consistency mini filter (`range_finder_consistency_check.cpp`, which compares
the range rate with the EKF's vertical velocity). The stuck check and the innovation gate catch the
failures that matter for a landing, and a second filter per reading is not worth its cost here.
"""

from __future__ import annotations

import math


def tilt_cosine(roll_rad: float, pitch_rad: float) -> float:
    """Element (2, 2) of the body-to-earth rotation: the cosine of the angle between body down and down."""
    return math.cos(roll_rad) * math.cos(pitch_rad)


def in_valid_range(distance_m: float, min_m: float, max_m: float, margin_m: float) -> bool:
    return min_m + margin_m <= distance_m <= max_m - margin_m


class StuckDetector:
    """Flags a rangefinder that repeats one value while the vehicle moves (see the module docstring)."""

    def __init__(self, band_m: float, min_readings: int, min_duration_ns: int, min_motion_m: float) -> None:
        self._band_m = band_m
        self._min_readings = min_readings
        self._min_duration_ns = min_duration_ns
        self._min_motion_m = min_motion_m
        self._ref_m: float | None = None
        self._count = 0
        self._t0_ns = 0
        self._climb_mps = 0.0
        self._motion_m = 0.0
        self.stuck = False
        self.run_started = False  # the last reading began a new run
        self.newly_stuck = False  # the last reading made the current run stuck

    @property
    def run_value_m(self) -> float | None:
        return self._ref_m

    @property
    def run_t0_ns(self) -> int:
        return self._t0_ns

    @property
    def motion_m(self) -> float:
        """Vertical motion (up) dead-reckoned since the run's first reading."""
        return self._motion_m

    @property
    def climb_mps(self) -> float:
        """Climb rate dead-reckoned since the run's first reading."""
        return self._climb_mps

    def advance(self, dt_s: float, accel_up_mps2: float) -> None:
        """Dead-reckon the vertical motion of the current run over `dt_s` (called by the filter's predict)."""
        if self._ref_m is None:
            return
        self._motion_m += self._climb_mps * dt_s + 0.5 * accel_up_mps2 * dt_s * dt_s
        self._climb_mps += accel_up_mps2 * dt_s

    def observe(self, distance_m: float, t_ns: int, climb_mps: float) -> bool:
        """Take one in-range reading; True when the sensor is judged stuck."""
        self.newly_stuck = False
        self.run_started = False
        if self._ref_m is None or abs(distance_m - self._ref_m) > self._band_m:
            # A new value starts a new run, seeded with the filter's climb while it still trusts it.
            self._ref_m = distance_m
            self._count = 1
            self._t0_ns = t_ns
            self._climb_mps = climb_mps
            self._motion_m = 0.0
            self.stuck = False
            self.run_started = True
            return False
        self._count += 1
        if (
            not self.stuck
            and self._count >= self._min_readings
            and t_ns - self._t0_ns >= self._min_duration_ns
            and abs(self._motion_m) >= self._min_motion_m
        ):
            self.stuck = True
            self.newly_stuck = True
        return self.stuck
