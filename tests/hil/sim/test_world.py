"""The world: ray distances against hand-computed geometry, contact, world files and their errors, gusts."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from hil.errors import WorldError
from hil.sim.world import (
    TARGET_KINDS,
    Arena,
    Box,
    Cylinder,
    GustGenerator,
    Target,
    WindModel,
    World,
    builtin_world,
    builtin_world_names,
    builtin_world_path,
    load_world,
)

ARENA = Arena(-100.0, 100.0, -100.0, 100.0, 50.0)
NORTH, EAST, SOUTH, WEST = 0.0, math.pi / 2, math.pi, -math.pi / 2
S2 = math.sqrt(2.0)


def world_of(*obstacles: Cylinder | Box) -> World:
    return World("t", 44.7, -93.0, 285.0, ARENA, obstacles)


# --- ray distances -----------------------------------------------------------------------------------------


def test_a_ray_straight_at_a_cylinder_stops_at_its_surface() -> None:
    w = world_of(Cylinder(10.0, 0.0, 1.0, 5.0))
    assert w.ray_distance(0.0, 0.0, -2.0, NORTH, 50.0) == pytest.approx(9.0, abs=1e-12)


def test_an_off_centre_ray_hits_the_cylinder_where_the_chord_begins() -> None:
    w = world_of(Cylinder(10.0, 0.0, 1.0, 5.0))
    # The ray e = 0.5 meets the circle n = 10 - sqrt(1 - 0.25).
    assert w.ray_distance(0.0, 0.5, -2.0, NORTH, 50.0) == pytest.approx(10.0 - math.sqrt(0.75), abs=1e-12)


def test_a_ray_that_passes_beside_a_cylinder_sees_nothing() -> None:
    w = world_of(Cylinder(10.0, 0.0, 1.0, 5.0))
    assert w.ray_distance(0.0, 1.01, -2.0, NORTH, 50.0) == 50.0


def test_bearing_pi_over_2_points_east() -> None:
    w = world_of(Cylinder(0.0, 10.0, 1.0, 5.0))
    assert w.ray_distance(0.0, 0.0, -2.0, EAST, 50.0) == pytest.approx(9.0)
    assert w.ray_distance(0.0, 0.0, -2.0, NORTH, 50.0) == 50.0


def test_a_diagonal_ray_hits_a_cylinder_on_the_diagonal() -> None:
    w = world_of(Cylinder(10.0, 10.0, 2.0, 5.0))
    assert w.ray_distance(0.0, 0.0, -1.0, math.pi / 4, 50.0) == pytest.approx(10.0 * S2 - 2.0)


def test_an_obstacle_behind_the_ray_is_not_seen() -> None:
    w = world_of(Cylinder(10.0, 0.0, 1.0, 5.0))
    assert w.ray_distance(20.0, 0.0, -2.0, NORTH, 50.0) == 50.0
    assert w.ray_distance(20.0, 0.0, -2.0, SOUTH, 50.0) == pytest.approx(9.0)


def test_the_nearest_of_several_obstacles_on_the_ray_wins() -> None:
    w = world_of(Cylinder(30.0, 0.0, 1.0, 5.0), Box(15.0, 0.0, 2.0, 2.0, 5.0), Cylinder(10.0, 0.0, 0.5, 5.0))
    assert w.ray_distance(0.0, 0.0, -2.0, NORTH, 50.0) == pytest.approx(9.5)


def test_an_obstacle_beyond_max_range_reads_max_range() -> None:
    w = world_of(Cylinder(10.0, 0.0, 1.0, 5.0))
    assert w.ray_distance(0.0, 0.0, -2.0, NORTH, 8.5) == 8.5
    assert w.ray_distance(0.0, 0.0, -2.0, NORTH, 9.5) == pytest.approx(9.0)


def test_an_axis_aligned_box_is_hit_on_its_near_face() -> None:
    w = world_of(Box(10.0, 0.0, 4.0, 2.0, 5.0))
    assert w.ray_distance(0.0, 0.0, -1.0, NORTH, 50.0) == pytest.approx(8.0)
    assert w.ray_distance(0.0, 0.9, -1.0, NORTH, 50.0) == pytest.approx(8.0)
    assert w.ray_distance(0.0, 1.1, -1.0, NORTH, 50.0) == 50.0
    # Side-on from the west: the size_e side spans e in [-1, 1].
    assert w.ray_distance(10.0, -7.0, -1.0, EAST, 50.0) == pytest.approx(6.0)


def test_a_box_rotated_45_degrees_is_hit_on_its_corner_and_its_faces() -> None:
    # A 2 m square turned 45 deg is a diamond |n - 10| + |e| <= sqrt(2).
    w = world_of(Box(10.0, 0.0, 2.0, 2.0, 5.0, yaw_rad=math.pi / 4))
    assert w.ray_distance(0.0, 0.0, -1.0, NORTH, 50.0) == pytest.approx(10.0 - S2)
    assert w.ray_distance(0.0, 0.5, -1.0, NORTH, 50.0) == pytest.approx(10.5 - S2)
    assert w.ray_distance(0.0, -0.5, -1.0, NORTH, 50.0) == pytest.approx(10.5 - S2)
    assert w.ray_distance(0.0, 1.5, -1.0, NORTH, 50.0) == 50.0
    # Unrotated, the same square would be hit at n = 9 on the e = 0.5 ray.
    assert world_of(Box(10.0, 0.0, 2.0, 2.0, 5.0)).ray_distance(0.0, 0.5, -1.0, NORTH, 50.0) == pytest.approx(
        9.0
    )


def test_a_box_yaw_turns_its_north_side_towards_east() -> None:
    # 10 m along its own x, 2 m along y, turned 90 deg: it now spans 10 m east-west and 2 m north-south.
    w = world_of(Box(10.0, 0.0, 10.0, 2.0, 5.0, yaw_rad=math.pi / 2))
    assert w.ray_distance(0.0, 0.0, -1.0, NORTH, 50.0) == pytest.approx(9.0)
    assert w.ray_distance(0.0, 4.5, -1.0, NORTH, 50.0) == pytest.approx(9.0)
    assert w.ray_distance(10.0, -20.0, -1.0, EAST, 50.0) == pytest.approx(15.0)


def test_a_cylinder_lower_than_the_flight_height_is_invisible() -> None:
    w = world_of(Cylinder(10.0, 0.0, 1.0, 2.0), Box(0.0, 10.0, 2.0, 2.0, 2.0))
    assert w.ray_distance(0.0, 0.0, -3.0, NORTH, 50.0) == 50.0
    assert w.ray_distance(0.0, 0.0, -3.0, EAST, 50.0) == 50.0
    assert w.ray_distance(0.0, 0.0, -1.0, NORTH, 50.0) == pytest.approx(9.0)
    assert w.ray_distance(0.0, 0.0, -1.0, EAST, 50.0) == pytest.approx(9.0)
    # A ray at exactly the top height grazes the top and counts as a hit.
    assert w.ray_distance(0.0, 0.0, -2.0, NORTH, 50.0) == pytest.approx(9.0)


def test_a_ray_from_inside_an_obstacle_reads_zero() -> None:
    w = world_of(Cylinder(10.0, 0.0, 1.0, 5.0), Box(-10.0, 0.0, 2.0, 2.0, 5.0, yaw_rad=0.3))
    assert w.ray_distance(10.2, 0.3, -1.0, NORTH, 50.0) == 0.0
    assert w.ray_distance(-10.5, 0.2, -1.0, SOUTH, 50.0) == 0.0
    assert w.ray_distances(10.0, 0.0, -1.0, [NORTH, EAST, WEST], 50.0) == [0.0, 0.0, 0.0]


def test_an_empty_world_reads_max_range_everywhere() -> None:
    w = builtin_world("empty")
    assert w.ray_distances(5.0, 5.0, -3.0, [0.0, 1.0, 2.0, 3.0], 20.0) == [20.0] * 4


def test_ray_distances_agree_with_marching_along_each_ray() -> None:
    rng = np.random.default_rng(7)
    obstacles: list[Cylinder | Box] = []
    for i in range(30):
        n, e = rng.uniform(-25, 25, 2)
        if i % 2:
            obstacles.append(
                Cylinder(float(n), float(e), float(rng.uniform(0.3, 3)), float(rng.uniform(1, 10)))
            )
        else:
            size_n, size_e = rng.uniform(0.5, 6, 2)
            obstacles.append(
                Box(
                    float(n),
                    float(e),
                    float(size_n),
                    float(size_e),
                    float(rng.uniform(1, 10)),
                    float(rng.uniform(-3, 3)),
                )
            )
    w = world_of(*obstacles)
    step_m = 0.002
    ts = np.arange(0.0, 20.0, step_m)
    for _ in range(40):
        n0, e0 = rng.uniform(-30, 30, 2)
        height = float(rng.uniform(0.5, 9.5))
        bearings = rng.uniform(-math.pi, math.pi, 9).tolist()
        got = w.ray_distances(float(n0), float(e0), -height, bearings, 20.0)
        for bearing, dist in zip(bearings, got, strict=True):
            pn = n0 + ts * math.cos(bearing)
            pe = e0 + ts * math.sin(bearing)
            inside = np.zeros(ts.shape, dtype=bool)
            for o in obstacles:
                if o.height_m < height:
                    continue
                if isinstance(o, Cylinder):
                    inside |= np.hypot(pn - o.center_n_m, pe - o.center_e_m) <= o.radius_m
                else:
                    fn, fe = pn - o.center_n_m, pe - o.center_e_m
                    x = fn * math.cos(o.yaw_rad) + fe * math.sin(o.yaw_rad)
                    y = -fn * math.sin(o.yaw_rad) + fe * math.cos(o.yaw_rad)
                    inside |= (np.abs(x) <= o.size_n_m / 2) & (np.abs(y) <= o.size_e_m / 2)
            marched = float(ts[np.argmax(inside)]) if inside.any() else 20.0
            assert dist == pytest.approx(marched, abs=step_m), (n0, e0, height, bearing)
            assert w.ray_distance(float(n0), float(e0), -height, bearing, 20.0) == dist


# --- contact and arena -------------------------------------------------------------------------------------


def test_a_sphere_touching_a_cylinder_side_is_a_contact() -> None:
    cyl = Cylinder(10.0, 0.0, 1.0, 5.0)
    w = world_of(cyl)
    assert w.contact((8.75, 0.0, -2.0), 0.3) is cyl
    assert w.contact((8.65, 0.0, -2.0), 0.3) is None


def test_a_sphere_above_an_obstacle_touches_it_only_within_its_radius() -> None:
    cyl = Cylinder(10.0, 0.0, 1.0, 5.0)
    w = world_of(cyl)
    assert w.contact((10.0, 0.0, -5.2), 0.3) is cyl
    assert w.contact((10.0, 0.0, -5.4), 0.3) is None
    # Past the rim diagonally: the nearest point is the edge of the top.
    assert w.contact((11.2, 0.0, -5.2), 0.3) is cyl
    assert w.contact((11.25, 0.0, -5.25), 0.3) is None


def test_a_sphere_near_a_rotated_box_corner_is_a_contact_only_when_it_reaches_it() -> None:
    box = Box(10.0, 0.0, 2.0, 2.0, 5.0, yaw_rad=math.pi / 4)
    w = world_of(box)
    corner_n = 10.0 - S2
    assert w.contact((corner_n - 0.25, 0.0, -1.0), 0.3) is box
    assert w.contact((corner_n - 0.35, 0.0, -1.0), 0.3) is None
    # Where an unrotated box's corner would be, the diamond is far.
    assert w.contact((9.0 - 0.1, 1.0, -1.0), 0.3) is None


def test_contact_names_the_nearest_obstacle_when_several_touch() -> None:
    a, b = Cylinder(0.0, 0.0, 1.0, 5.0), Box(2.5, 0.0, 1.0, 1.0, 5.0)
    w = world_of(a, b)
    assert w.contact((1.6, 0.0, -1.0), 1.0) is b
    assert w.contact((1.3, 0.0, -1.0), 1.0) is a


def test_the_landing_pad_and_the_climb_above_it_are_clear_of_obstacles() -> None:
    w = builtin_world("arena")
    pad = w.target("pad")
    assert pad.kind == "landing_pad"
    assert pad.pos_ned_m == (8.0, 8.0, 0.0)
    for down in np.arange(0.0, -3.01, -0.25):
        assert w.contact((8.0, 8.0, float(down)), 3.0) is None


def test_inside_arena_checks_the_rectangle_and_the_ceiling() -> None:
    w = builtin_world("arena")
    assert w.inside_arena((0.0, 0.0, 0.0))
    assert w.inside_arena((2000.0, 2000.0, -120.0))
    assert not w.inside_arena((-0.1, 5.0, -1.0))
    assert not w.inside_arena((5.0, 2000.1, -1.0))
    assert not w.inside_arena((5.0, 5.0, -120.1))


# --- built-in worlds ---------------------------------------------------------------------------------------


def test_the_builtin_worlds_are_found_as_package_resources() -> None:
    assert {"arena", "empty", "obstacles"} <= set(builtin_world_names())
    path = builtin_world_path("arena")
    assert path.is_file()
    assert path.parent.name == "worlds"


def test_the_default_arena_is_the_papers_2_km_square_at_the_jsbsim_start_point() -> None:
    w = builtin_world("arena")
    assert (w.origin_lat_deg, w.origin_lon_deg, w.origin_alt_msl_m) == (44.725801, -93.075866, 285.2111)
    a = w.arena
    assert (a.n_min_m, a.e_min_m) == (0.0, 0.0)
    assert (a.n_max_m - a.n_min_m) * (a.e_max_m - a.e_min_m) == pytest.approx(4e6)
    assert w.obstacles
    assert 0 < math.hypot(*w.wind.mean_ned_mps) < 2.0


def test_the_empty_world_has_no_obstacles_and_no_wind() -> None:
    w = builtin_world("empty")
    assert w.obstacles == ()
    assert w.wind == WindModel()


def test_the_obstacles_world_has_both_cylinders_and_boxes() -> None:
    w = builtin_world("obstacles")
    assert any(isinstance(o, Cylinder) for o in w.obstacles)
    assert any(isinstance(o, Box) and o.yaw_rad != 0 for o in w.obstacles)


def test_an_unknown_builtin_world_suggests_the_closest_name() -> None:
    with pytest.raises(WorldError, match=r"no built-in world 'arnea' \(did you mean 'arena'\?\)"):
        builtin_world("arnea")


def test_loading_the_same_file_twice_gives_equal_worlds() -> None:
    path = builtin_world_path("obstacles")
    assert load_world(path) == load_world(str(path))


# --- bad world files ---------------------------------------------------------------------------------------

HEADER = """
origin_lat_deg = 44.7
origin_lon_deg = -93.0
origin_alt_msl_m = 285.0
[arena]
n_min_m = 0.0
n_max_m = 100.0
e_min_m = 0.0
e_max_m = 100.0
ceiling_m = 50.0
"""

CYL = '[[obstacles]]\ntype = "cylinder"\ncenter_n_m = 1.0\ncenter_e_m = 2.0\nradius_m = {r}\nheight_m = 3.0\n'


def write(tmp_path: Path, text: str, name: str = "x.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_a_minimal_world_file_loads_with_defaults(tmp_path: Path) -> None:
    w = load_world(write(tmp_path, HEADER, "tiny.toml"))
    assert w.name == "tiny"
    assert w.obstacles == ()
    assert w.targets == ()
    assert w.wind == WindModel()


@pytest.mark.parametrize(
    ("body", "message"),
    [
        (
            CYL.format(r=1) * 2 + CYL.format(r=-1),
            r"obstacles\[2\]\.radius_m: expected a positive number, got -1$",
        ),
        (
            CYL.format(r=1).replace("radius_m", "radus_m"),
            r"obstacles\[0\]\.radus_m: unknown key \(did you mean 'radius_m'\?\)",
        ),
        (CYL.format(r='"big"'), r"obstacles\[0\]\.radius_m: expected a number, got a string 'big'"),
        (CYL.format(r="true"), r"obstacles\[0\]\.radius_m: expected a number, got a boolean True"),
        (
            CYL.format(r=1).replace('"cylinder"', '"cylnder"'),
            r"obstacles\[0\]\.type: unknown obstacle type "
            r"'cylnder' \(did you mean 'cylinder'\?\)",
        ),
        (CYL.format(r=1) + "colour = 3\n", r"obstacles\[0\]\.colour: unknown key"),
        (
            "[wind]\nmean_ned_mps = [1, 2]\n",
            r"wind\.mean_ned_mps: expected an array of 3 numbers, got 2 values \[1, 2\]",
        ),
        ("[wind]\ngust_tau_s = 0\n", r"wind\.gust_tau_s: expected a positive number, got 0"),
        ("[wind]\ngust_sigma = 0.3\n", r"wind\.gust_sigma: unknown key \(did you mean 'gust_sigma_mps'\?\)"),
        (
            '[[targets]]\nname = "p"\nkind = "landing_pat"\npos_ned_m = [0, 0, 0]\nsize_m = 1\n',
            r"targets\[0\]\.kind: unknown target kind 'landing_pat' \(did you mean 'landing_pad'\?\)",
        ),
        (
            '[[targets]]\nname = "p"\nkind = "target"\npos_ned_m = [0, 0, 0]\nsize_m = 1\n' * 2,
            r"targets\[1\]\.name: duplicate target name 'p'",
        ),
        (
            '[[targets]]\nname = "p"\nkind = "target"\npos_ned_m = [0, 0, 0]\n',
            r"targets\[0\]\.size_m: missing",
        ),
        ("obstacles = 3\n", r"obstacles: expected an array of tables"),
    ],
)
def test_a_bad_world_file_names_the_file_and_the_field(tmp_path: Path, body: str, message: str) -> None:
    # Keys after the [arena] header would belong to it, so the broken part goes in front of the header
    # when it is a top-level key and after it when it is a table.
    text = body + HEADER if not body.startswith("[") else HEADER + body
    path = write(tmp_path, text)
    with pytest.raises(WorldError) as info:
        load_world(path)
    # Every problem at once, a line each, each naming the file once (a misspelt key is also a missing one).
    lines = str(info.value).splitlines()
    assert all(line.startswith(f"{path}: ") and line.count(str(path)) == 1 for line in lines), lines
    assert re.search(message, str(info.value)), str(info.value)


def test_every_problem_of_a_world_file_is_reported_at_once(tmp_path: Path) -> None:
    text = "origin_lat_deg = nan\n" + HEADER.replace("origin_lat_deg = 44.7\n", "").replace(
        "ceiling_m = 50.0", 'ceiling_m = "high"'
    )
    text += CYL.format(r=-1) + CYL.format(r=1).replace('"cylinder"', '"cone"') + "[wind]\ngust_tau_s = 0\n"
    path = write(tmp_path, text)
    with pytest.raises(WorldError) as info:
        load_world(path)
    assert [line.removeprefix(f"{path}: ") for line in str(info.value).splitlines()] == [
        "origin_lat_deg: expected a finite number, got nan",
        "arena.ceiling_m: expected a number, got a string 'high'",
        "wind.gust_tau_s: expected a positive number, got 0",
        "obstacles[0].radius_m: expected a positive number, got -1",
        "obstacles[1].type: unknown obstacle type 'cone'; known: cylinder, box",
    ]


def test_a_key_of_the_other_obstacle_type_is_refused(tmp_path: Path) -> None:
    path = write(tmp_path, HEADER + CYL.format(r=1) + "yaw_rad = 0.3\n")
    with pytest.raises(WorldError, match=r"obstacles\[0\]\.yaw_rad: unknown key"):
        load_world(path)


def test_an_unknown_top_level_key_is_reported(tmp_path: Path) -> None:
    path = write(tmp_path, "orgin_lat_deg = 3\n" + HEADER)
    with pytest.raises(
        WorldError, match=r"x\.toml: orgin_lat_deg: unknown key \(did you mean 'origin_lat_deg'\?\)"
    ):
        load_world(path)


def test_a_world_without_an_arena_is_refused(tmp_path: Path) -> None:
    path = write(tmp_path, "origin_lat_deg = 1\norigin_lon_deg = 2\norigin_alt_msl_m = 3\n")
    with pytest.raises(WorldError, match=r"x\.toml: arena: missing required table \[arena\]"):
        load_world(path)


def test_an_arena_with_its_bounds_reversed_is_refused(tmp_path: Path) -> None:
    path = write(tmp_path, HEADER.replace("n_max_m = 100.0", "n_max_m = -5"))
    with pytest.raises(
        WorldError, match=r"x\.toml: arena\.n_max_m: expected more than n_min_m \(0\), got -5"
    ):
        load_world(path)


def test_a_latitude_out_of_range_is_refused(tmp_path: Path) -> None:
    path = write(tmp_path, HEADER.replace("origin_lat_deg = 44.7", "origin_lat_deg = 144.7"))
    with pytest.raises(
        WorldError, match=r"x\.toml: origin_lat_deg: expected a latitude in \[-90, 90\], got 144.7"
    ):
        load_world(path)


def test_a_missing_world_file_names_the_path(tmp_path: Path) -> None:
    path = tmp_path / "nowhere.toml"
    with pytest.raises(WorldError, match=rf"^{re.escape(str(path))}: no such world file$"):
        load_world(path)


def test_a_file_that_is_not_toml_names_the_file(tmp_path: Path) -> None:
    path = write(tmp_path, "origin_lat_deg = = 3\n")
    with pytest.raises(WorldError, match=r"x\.toml: not valid TOML: .*line 1"):
        load_world(path)


def test_constructing_a_cylinder_with_a_negative_radius_names_the_field() -> None:
    with pytest.raises(WorldError, match=r"^radius_m: expected a positive number, got -1$"):
        Cylinder(0.0, 0.0, -1.0, 2.0)


def test_every_documented_target_kind_is_accepted() -> None:
    for kind in TARGET_KINDS:
        assert Target("t", kind, (0.0, 0.0, 0.0), 1.0).kind == kind


# --- gusts -------------------------------------------------------------------------------------------------

WIND = WindModel((2.0, -1.0, 0.0), gust_sigma_mps=0.5, gust_tau_s=2.0)


def test_the_same_seed_gives_the_same_gusts_and_another_seed_different_ones() -> None:
    a = [GustGenerator(WIND, 3).step(0.004) for _ in range(1)]
    g1, g2, g3 = GustGenerator(WIND, 3), GustGenerator(WIND, 3), GustGenerator(WIND, 4)
    s1 = [g1.step(0.004) for _ in range(1000)]
    s2 = [g2.step(0.004) for _ in range(1000)]
    s3 = [g3.step(0.004) for _ in range(1000)]
    assert s1 == s2
    assert s1[0] == a[0]
    assert s1 != s3


def test_gusts_have_the_stated_mean_std_and_correlation_time() -> None:
    dt = 0.05
    g = GustGenerator(WIND, 11)
    x = np.array([g.step(dt) for _ in range(200_000)])
    assert x.mean(axis=0) == pytest.approx(WIND.mean_ned_mps, abs=0.03)
    assert x.std(axis=0) == pytest.approx([0.5] * 3, rel=0.05)
    dev = x - x.mean(axis=0)
    lag1 = (dev[1:] * dev[:-1]).mean(axis=0) / dev.var(axis=0)
    assert lag1 == pytest.approx([math.exp(-dt / 2.0)] * 3, abs=0.005)


def test_calm_air_is_exactly_the_mean_wind() -> None:
    g = GustGenerator(WindModel((1.0, 2.0, 0.0)), 0)
    assert {g.step(0.004) for _ in range(100)} == {(1.0, 2.0, 0.0)}


def test_a_non_positive_gust_step_is_refused() -> None:
    with pytest.raises(ValueError, match="dt_s must be positive, got 0"):
        GustGenerator(WIND, 0).step(0.0)
