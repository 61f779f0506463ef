"""Targets in world files: static, on posts, walking a path; a target in an obstacle is a load error."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hil.errors import WorldError
from hil.sim.world import Arena, Cylinder, Target, World, builtin_world, load_world

HEADER = """\
origin_lat_deg = 45.0
origin_lon_deg = 7.0
origin_alt_msl_m = 100.0
[arena]
n_min_m = -50.0
n_max_m = 50.0
e_min_m = -50.0
e_max_m = 50.0
ceiling_m = 40.0
[[obstacles]]
type = "cylinder"
center_n_m = 10.0
center_e_m = 0.0
radius_m = 2.0
height_m = 8.0
[[obstacles]]
type = "box"
center_n_m = -10.0
center_e_m = 10.0
size_n_m = 4.0
size_e_m = 4.0
height_m = 5.0
"""


def target(body: str) -> str:
    return '[[targets]]\nname = "t1"\nkind = "target"\nsize_m = 1.0\n' + body


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "w.toml"
    path.write_text(text)
    return path


def test_a_world_file_declares_static_raised_and_walking_targets(tmp_path: Path) -> None:
    text = HEADER + target("pos_ned_m = [0.0, 5.0, -0.5]\n")
    text += '[[targets]]\nname = "post"\nkind = "target"\nsize_m = 1.0\npos_ned_m = [0.0, -5.0, -2.5]\n'
    text += "post_m = 2.0\n"
    text += '[[targets]]\nname = "walker"\nkind = "target"\nsize_m = 1.0\npos_ned_m = [20.0, 20.0, -0.5]\n'
    text += "path_ne_m = [[20.0, 30.0], [30.0, 30.0]]\nspeed_mps = 1.0\n"
    w = load_world(write(tmp_path, text))
    static, post, walker = w.targets
    assert not static.moving and static.position_at(100.0) == (0.0, 5.0, -0.5)
    assert post.post_m == 2.0
    assert walker.moving and walker.path_length_m() == pytest.approx(20.0)
    # Out along the path at 1 m/s, then back.
    assert walker.position_at(0.0) == pytest.approx((20.0, 20.0, -0.5))
    assert walker.position_at(5.0) == pytest.approx((20.0, 25.0, -0.5))
    assert walker.position_at(15.0) == pytest.approx((25.0, 30.0, -0.5))
    assert walker.position_at(25.0) == pytest.approx((25.0, 30.0, -0.5))  # on the way back
    assert walker.position_at(40.0) == pytest.approx((20.0, 20.0, -0.5))
    assert math.hypot(*walker.velocity_at(5.0)[:2]) == pytest.approx(1.0)
    assert walker.velocity_at(25.0)[0] == pytest.approx(-1.0)
    # The world at a time has every walker where it is and nothing moving; a still world is itself.
    later = w.at(15.0)
    assert later.target("walker").pos_ned_m == pytest.approx((25.0, 30.0, -0.5))
    assert not any(t.moving for t in later.targets)
    assert later.target("t1") == static
    still = World("s", 0.0, 0.0, 0.0, Arena(-9, 9, -9, 9, 9), targets=(static,))
    assert still.at(3.0) is still


@pytest.mark.parametrize(
    ("body", "message"),
    [
        (
            target("pos_ned_m = [10.5, 0.5, -0.5]\n"),
            r"targets\[0\]\.pos_ned_m: target 't1' is inside obstacles\[0\] \(cylinder at \(10, 0\)\)",
        ),
        (
            # Next to the cylinder, but the ball's 0.5 m radius reaches into it.
            target("pos_ned_m = [10.0, 2.3, -0.5]\n"),
            r"targets\[0\]\.pos_ned_m: target 't1' is inside obstacles\[0\]",
        ),
        (
            target("pos_ned_m = [-20.0, 10.0, -0.5]\npath_ne_m = [[0.0, 10.0]]\nspeed_mps = 1.2\n"),
            r"targets\[0\]\.path_ne_m\[0\]: target 't1' is inside obstacles\[1\] \(box at \(-10, 10\)\) "
            r"\(its walk reaches",
        ),
        (
            target("pos_ned_m = [0.0, 0.0, -0.5]\npath_ne_m = [[0.0, 10.0]]\nspeed_mps = 9.0\n"),
            r"targets\[0\]\.speed_mps: expected a speed in \[0, 3\] m/s \(walking pace\), got 9",
        ),
        (
            target("pos_ned_m = [0.0, 0.0, -0.5]\nspeed_mps = 1.0\n"),
            r"targets\[0\]\.path_ne_m: a target moving at 1 m/s needs a path to walk",
        ),
        (
            target("pos_ned_m = [0.0, 0.0, -0.5]\npath_ne_m = [[0.0, 10.0]]\n"),
            r"targets\[0\]\.speed_mps: a target with a path_ne_m needs a speed above 0",
        ),
        (
            target("pos_ned_m = [0.0, 0.0, -0.5]\npath_ne_m = [0.0, 10.0]\nspeed_mps = 1.0\n"),
            r"targets\[0\]\.path_ne_m\[0\]: expected an array of 2 numbers, got a float 0\.0",
        ),
        (
            target("pos_ned_m = [0.0, 0.0, -0.5]\npost_m = -1.0\n"),
            r"targets\[0\]\.post_m: expected a number >= 0",
        ),
        (target("pos_ned_m = [0.0, 0.0, -0.5]\nspeed = 1.0\n"), r"targets\[0\]\.speed: unknown key"),
    ],
)
def test_a_bad_target_is_a_load_error_naming_the_key(tmp_path: Path, body: str, message: str) -> None:
    path = write(tmp_path, HEADER + body)
    with pytest.raises(WorldError, match=message) as info:
        load_world(path)
    assert str(info.value).startswith(f"{path}: ")


def test_only_targets_are_kept_clear_of_obstacles() -> None:
    # A marker fixed on an obstacle is meant to touch it; a target there is refused in code as in files.
    pole = Cylinder(0.0, 0.0, 1.0, 5.0)
    arena = Arena(-9, 9, -9, 9, 9)
    World("m", 0.0, 0.0, 0.0, arena, (pole,), (Target("m", "obstacle_marker", (1.0, 0.0, -2.0), 0.6),))
    with pytest.raises(WorldError, match=r"targets\[0\]\.pos_ned_m: target 'x' is inside obstacles\[0\]"):
        World("t", 0.0, 0.0, 0.0, arena, (pole,), (Target("x", "target", (0.0, 0.0, -6.0), 2.5),))
    # Above the obstacle's top and clear of it: fine (a target on a tall post beside nothing).
    World("t", 0.0, 0.0, 0.0, arena, (pole,), (Target("x", "target", (0.0, 0.0, -6.0), 1.0),))


def test_the_built_in_target_field_loads() -> None:
    w = builtin_world("targets")
    assert len(w.targets) == 6 and all(t.kind == "target" for t in w.targets)
    assert [t.name for t in w.targets if t.moving] == ["walker"]
    assert w.target("raised").post_m == 2.0
