"""The air-ground radio model: path loss, shadowing, blockage, interference, outage, seeds, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hil.errors import ConfigError
from hil.sim.radio import (
    RADIO_PAPER,
    RadioField,
    RadioMap,
    RadioParams,
    generate_radio_map,
    world_obstacles,
)
from hil.sim.world import Box, Cylinder, builtin_world

NO_OBSTACLES = (np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=bool))


def _field(params: RadioParams, stations: list[tuple[float, float]], obstacles=NO_OBSTACLES) -> RadioField:
    """One map with stations placed by hand (the shadowing grid of a seeded map)."""
    f = RadioField(params, 1000.0, 1)
    base = generate_radio_map(params, 1000.0, *NO_OBSTACLES, seed=0)
    f.load(0, dataclasses.replace(base, stations_ne_m=np.asarray(stations, dtype=np.float64)), *obstacles)
    return f


def test_path_loss_is_monotone_in_distance() -> None:
    # A noisy receiver, so that distance alone reaches the outage threshold within the arena.
    p = dataclasses.replace(RADIO_PAPER, base_stations=1, shadowing_sigma_db=0.0, noise_dbm=-70.0)
    f = _field(p, [(0.0, 0.0)])
    d = np.linspace(0.0, 1400.0, 200)
    pos = np.stack([d / np.sqrt(2), d / np.sqrt(2)], axis=1)
    s = f.sample(np.zeros(len(d), dtype=np.int64), pos)
    rx = s.received_dbm[:, 0]
    assert np.all(np.diff(rx) < 0.0)
    # The log-distance law exactly: 10 n dB per decade of 3-D distance.
    d3 = np.hypot(d, p.uav_height_m - p.bs_height_m)
    expected = p.tx_power_dbm - p.reference_loss_db - 10 * p.path_loss_exponent * np.log10(d3)
    assert np.allclose(rx, expected)
    # One station, no interference: the SINR is the SNR, and outage sets in at the threshold distance.
    assert np.allclose(s.sinr_db, rx - p.noise_dbm)
    assert np.all(np.diff(s.outage.astype(int)) >= 0) and s.outage[-1] and not s.outage[0]


def test_an_obstacle_on_the_line_of_sight_blocks_it() -> None:
    p = dataclasses.replace(RADIO_PAPER, base_stations=1, shadowing_sigma_db=0.0)
    cyl = (np.array([[300.0, 0.0]]), np.array([60.0]), np.array([True]))
    f = _field(p, [(0.0, 0.0)], cyl)
    behind, beside = np.array([[600.0, 0.0]]), np.array([[0.0, 600.0]])
    free = _field(p, [(0.0, 0.0)])
    for pos, blocked in ((behind, 1), (beside, 0)):
        s, s0 = f.sample([0], pos), free.sample([0], pos)
        assert s.blocked[0, 0] == blocked
        assert s0.received_dbm[0, 0] - s.received_dbm[0, 0] == pytest.approx(blocked * p.blockage_loss_db)
    # An obstacle lower than the line of sight where the line passes it does not block.
    low = dataclasses.replace(p, obstacle_height_m=30.0)
    assert _field(low, [(0.0, 0.0)], cyl).sample([0], behind).blocked[0, 0] == 0
    # A gap (present False) blocks nothing.
    gap = (cyl[0], cyl[1], np.array([False]))
    assert _field(p, [(0.0, 0.0)], gap).sample([0], behind).blocked[0, 0] == 0


def test_interference_lowers_the_sinr_and_picks_the_strongest_station() -> None:
    p = dataclasses.replace(RADIO_PAPER, base_stations=2, shadowing_sigma_db=0.0)
    pos = np.array([[100.0, 0.0]])
    quiet = _field(dataclasses.replace(p, load=0.0), [(0.0, 0.0), (800.0, 0.0)]).sample([0], pos)
    busy = _field(dataclasses.replace(p, load=1.0), [(0.0, 0.0), (800.0, 0.0)]).sample([0], pos)
    assert quiet.serving[0] == 0 and busy.serving[0] == 0
    assert busy.sinr_db[0] < quiet.sinr_db[0] - 10.0
    gap = busy.received_dbm[0, 0] - busy.received_dbm[0, 1]
    assert busy.sinr_db[0] == pytest.approx(gap, abs=0.01)  # interference-limited: SIR


def test_shadowing_is_seeded_correlated_and_has_the_set_spread() -> None:
    a = generate_radio_map(RADIO_PAPER, 1000.0, *NO_OBSTACLES, seed=3)
    b = generate_radio_map(RADIO_PAPER, 1000.0, *NO_OBSTACLES, seed=3)
    c = generate_radio_map(RADIO_PAPER, 1000.0, *NO_OBSTACLES, seed=4)
    assert np.array_equal(a.stations_ne_m, b.stations_ne_m) and np.array_equal(a.shadow_unit, b.shadow_unit)
    assert not np.array_equal(a.stations_ne_m, c.stations_ne_m)
    f = RadioField(RADIO_PAPER, 1000.0, 1)
    f.load(0, a, *NO_OBSTACLES)
    pos = np.random.default_rng(0).uniform(-990, 990, (4000, 2))
    x = f.shadowing_db(np.zeros(4000, dtype=np.int64), pos)
    assert x.std() == pytest.approx(RADIO_PAPER.shadowing_sigma_db, rel=0.1)
    near = f.shadowing_db(np.zeros(4000, dtype=np.int64), pos + 5.0)
    assert np.corrcoef(x.ravel(), near.ravel())[0, 1] > 0.9  # 5 m apart: nearly the same


def test_stations_avoid_obstacles() -> None:
    centers = np.array([[0.0, 0.0]])
    m = generate_radio_map(RADIO_PAPER, 100.0, centers, np.array([90.0]), np.array([True]), seed=1)
    assert np.all(np.hypot(*m.stations_ne_m.T) >= 90.0)


def test_bad_input_is_named() -> None:
    with pytest.raises(ConfigError, match=r"radio\.load"):
        RadioParams(load=1.5)
    with pytest.raises(ConfigError, match=r"radio\.path_loss_exponent"):
        RadioParams(path_loss_exponent=float("nan"))
    with pytest.raises(ConfigError, match=r"radio\.base_stations"):
        RadioParams(base_stations=0)
    f = _field(RADIO_PAPER, [(0.0, 0.0)] * 4)
    with pytest.raises(ConfigError, match="positions of shape"):
        f.sample([0], np.zeros((2, 2)))
    with pytest.raises(ConfigError, match="not finite"):
        f.sample([0], np.array([[np.nan, 0.0]]))
    with pytest.raises(ConfigError, match="env indices"):
        f.sample([3], np.zeros((1, 2)))
    with pytest.raises(ConfigError, match="radio map seed"):
        generate_radio_map(RADIO_PAPER, 100.0, *NO_OBSTACLES, seed=-1)
    assert isinstance(generate_radio_map(RADIO_PAPER, 100.0, *NO_OBSTACLES, seed=0), RadioMap)


def test_a_bench_worlds_obstacles_block_by_their_own_heights() -> None:
    base = builtin_world("arena")
    world = dataclasses.replace(
        base, obstacles=(Cylinder(300.0, 0.0, 20.0, 100.0), Box(0.0, 300.0, 30.0, 30.0, 10.0))
    )
    centers, radii, present, heights = world_obstacles(world)
    assert np.allclose(radii, [20.0, 0.5 * np.hypot(30.0, 30.0)]) and np.allclose(heights, [100.0, 10.0])
    p = dataclasses.replace(RADIO_PAPER, base_stations=1, shadowing_sigma_db=0.0)
    f = RadioField(p, 1000.0, 1)
    m = generate_radio_map(p, 1000.0, *NO_OBSTACLES, seed=0)
    f.load(0, dataclasses.replace(m, stations_ne_m=np.zeros((1, 2))), centers, radii, present, heights)
    # Behind the tall cylinder: blocked; behind the 10 m box (the line passes it at ~40 m): not.
    s = f.sample([0, 0], np.array([[600.0, 0.0], [0.0, 600.0]]))
    assert s.blocked[:, 0].tolist() == [1, 0]
