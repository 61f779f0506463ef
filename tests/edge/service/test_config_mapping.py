"""The optional [mapping] section (the occupancy map): a good one parses into the octree's settings, and
each bad key exits 2 from `edge check-config` naming it: types, ranges, a box with no cell or no free
space, a pool too small for the box, a missing or corrupted prior map, a map file with no folder."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from edge.cli import EXIT_OK, EXIT_USAGE, main
from edge.mapping.config import DepthCameraConfig, MappingConfig
from edge.mapping.diffs import REFRESH_BYTES_PER_S
from edge.mapping.occupancy import MapConfig, MissionBox, OccupancyMap, ScanBatch
from edge.service.config import parse_config
from tests.edge.service.configs import MINIMAL

BOX = "box_min_ned_m = [-10.0, -10.0, -4.0]\nbox_max_ned_m = [10.0, 10.0, 0.0]\n"


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "edge.toml"
    p.write_text(text)
    return p


def test_a_mapping_section_parses_into_the_map_and_camera_settings(tmp_path: Path) -> None:
    assert parse_config(MINIMAL).mapping is None
    c = parse_config(
        MINIMAL + f'\n[mapping]\n{BOX}pool_mb = 8\nmap_file = "map.ot"\n[mapping.depth]\nhfov_deg = 90\n',
        tmp_path / "edge.toml",
    )
    m = c.mapping
    assert m is not None
    assert m.map_file == tmp_path / "map.ot"
    assert m.map_config() == MapConfig(
        box=MissionBox((-10.0, -10.0, -4.0), (10.0, 10.0, 0.0)), resolution_m=0.2, pool_bytes=8 * 1024 * 1024
    )
    assert m.depth == DepthCameraConfig(hfov_deg=90.0)
    assert m.depth is not None and math.isclose(m.depth.camera().hfov_rad, math.pi / 2)
    assert m.share_diffs and m.diff_period_s == 1.0  # the map sharing's defaults (used with a [swarm])
    shared = parse_config(MINIMAL + f"\n[mapping]\n{BOX}share_diffs = false\ndiff_period_s = 0.5\n").mapping
    assert shared is not None and not shared.share_diffs and shared.diff_period_s == 0.5
    assert m.diff_refresh_bytes_per_s == REFRESH_BYTES_PER_S  # the refresh of lost diffs, on by default
    off = parse_config(MINIMAL + f"\n[mapping]\n{BOX}diff_refresh_bytes_per_s = 0\n").mapping
    assert off is not None and off.diff_refresh_bytes_per_s == 0.0
    assert parse_config(MINIMAL + f"\n[mapping]\n{BOX}enabled = false\n").mapping is None
    assert main(["check-config", str(write(tmp_path, MINIMAL + f"\n[mapping]\n{BOX}"))]) == EXIT_OK


def _ot(tmp_path: Path) -> Path:
    """A small real map file."""
    config = MappingConfig((-10.0, -10.0, -4.0), (10.0, 10.0, 0.0)).map_config()
    omap = OccupancyMap(config)
    hits = np.array([[3.0, 0.0, -1.0], [0.0, 3.0, -1.0], [-3.0, 0.0, -1.0]])
    omap.insert(ScanBatch((0.0, 0.0, -1.0), hits, np.zeros((0, 3)), 8.0))
    path = tmp_path / "prior.ot"
    omap.write(path)
    return path


def _corrupted(tmp_path: Path) -> str:
    path = _ot(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 7])  # truncated body
    return 'prior_map_file = "prior.ot"'


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ("box_max_ned_m = [1.0, 1.0, 0.0]", "mapping.box_min_ned_m: missing; expected an array of 3 numbers"),
        ("resolutoin_m = 0.2\n" + BOX, "mapping.resolutoin_m: unknown key (did you mean 'resolution_m'?)"),
        ("resolution_m = 0.001\n" + BOX, "mapping.resolution_m: expected a value in [0.02, 5]"),
        ('resolution_m = "fine"\n' + BOX, "mapping.resolution_m: expected a number"),
        ("pool_mb = 0\n" + BOX, "mapping.pool_mb: expected a value > 0"),
        ("pool_mb = 0.01\n" + BOX, "mapping.pool_mb: 0.01 MiB is pool_bytes = 10485: too small"),
        ("view_period_s = 0\n" + BOX, "mapping.view_period_s: expected a value in [0.05, 60]"),
        ("snapshot_period_s = -1\n" + BOX, "mapping.snapshot_period_s: expected a value in [0.5, 3600]"),
        ("queue_size = 0\n" + BOX, "mapping.queue_size: expected a value in [1, 10000]"),
        ("diff_period_s = 0\n" + BOX, "mapping.diff_period_s: expected a value in [0.05, 60]"),
        ("diff_period_s = -1.0\n" + BOX, "mapping.diff_period_s: expected a value in [0.05, 60]"),
        ("diff_period_s = nan\n" + BOX, "mapping.diff_period_s: expected a finite number, got nan"),
        ('diff_period_s = "1 s"\n' + BOX, "mapping.diff_period_s: expected a number"),
        ('share_diffs = "yes"\n' + BOX, "mapping.share_diffs: expected a boolean"),
        (
            "diff_refresh_bytes_per_s = -1\n" + BOX,
            "mapping.diff_refresh_bytes_per_s: expected a value in [0, 1e+06], got -1",
        ),
        (
            "diff_refresh_bytes_per_s = 2e6\n" + BOX,
            "mapping.diff_refresh_bytes_per_s: expected a value in [0, 1e+06]",
        ),
        ("diff_refresh_bytes_per_s = nan\n" + BOX, "diff_refresh_bytes_per_s: expected a finite number"),
        ('diff_refresh_bytes_per_s = "2 kB/s"\n' + BOX, "diff_refresh_bytes_per_s: expected a number"),
        (
            "diff_refresh_bytes_per_s = 50\n" + BOX,
            "mapping.diff_refresh_bytes_per_s: 50.0: 50 B a diff period of 1.0 s buys no run",
        ),
        (
            "diff_period_s = 0.1\ndiff_refresh_bytes_per_s = 500\n" + BOX,
            "mapping.diff_refresh_bytes_per_s: 500.0: 50 B a diff period of 0.1 s buys no run",
        ),
        ("enabled = 1\n" + BOX, "mapping.enabled: expected a boolean"),
        (
            "box_min_ned_m = [-10.0, -10.0, -4.0]\nbox_max_ned_m = [10.0, 10.0]",
            "mapping.box_max_ned_m: expected an array of 3 numbers, got 2 values",
        ),
        (
            "box_min_ned_m = [-10.0, 5.0, -4.0]\nbox_max_ned_m = [10.0, 5.1, 0.0]",
            "mapping.box_max_ned_m[1]: the box's E extent [5.0, 5.1] holds no cell",
        ),
        (
            "box_min_ned_m = [-10.0, -10.0, 4.0]\nbox_max_ned_m = [10.0, 10.0, 0.0]",
            "mapping.box_max_ned_m[2]: the box's D extent [4.0, 0.0] holds no cell",
        ),
        (
            "box_min_ned_m = [-10.0, -10.0, 0.0]\nbox_max_ned_m = [10.0, 10.0, 2.0]",
            "mapping.box_min_ned_m[2]: 0.0: the box is all at or below the take-off ground",
        ),
        (BOX + 'map_file = "nowhere/map.ot"', "mapping.map_file: "),
        (BOX + 'prior_map_file = "missing.ot"', "mapping.prior_map_file: "),
        (BOX + "[mapping.depth]\nwidth_px = 0", "mapping.depth.width_px: expected a value in [1, 4096]"),
        (BOX + "[mapping.depth]\nhfov_deg = 200", "mapping.depth.hfov_deg: expected a value in [1, 179]"),
        (BOX + "[mapping.depth]\nmax_m = 0", "mapping.depth.max_m: expected a value in [0.1, 100]"),
        (BOX + "[mapping.depth]\npitch_down_deg = 95", "mapping.depth.pitch_down_deg: expected a value in"),
        (BOX + "[mapping.depth]\nstride_px = 0", "mapping.depth.stride_px: expected a value in [1, 64]"),
        (BOX + "[mapping.depth]\nheight_px = 1.5", "mapping.depth.height_px: expected an integer"),
        (BOX + "[mapping.depth]\nvfov_deg = 0", "mapping.depth.vfov_deg: expected a value in [1, 179]"),
        (BOX + "[mapping.depth]\nwidht_px = 64", "mapping.depth.widht_px: unknown key (did you mean"),
        (BOX + "depth = 3", "mapping.depth: expected a table [mapping.depth]"),
        (
            BOX + '[mapping.depth]\nurl = "rtsp://cam/depth"',
            "mapping.depth.url: expected an http://HOST:PORT",
        ),
        (
            BOX + '[mapping.depth]\nurl = "http://cam/depth"',
            "mapping.depth.url: expected an http://HOST:PORT",
        ),
    ],
)
def test_a_bad_mapping_key_exits_2_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], table: str, message: str
) -> None:
    assert main(["check-config", str(write(tmp_path, MINIMAL + f"\n[mapping]\n{table}\n"))]) == EXIT_USAGE
    assert message in capsys.readouterr().err


def test_a_corrupted_prior_map_file_is_a_clear_error_at_load(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good = _ot(tmp_path)
    text = MINIMAL + f'\n[mapping]\n{BOX}prior_map_file = "prior.ot"\n'
    assert parse_config(text, tmp_path / "edge.toml").mapping is not None
    assert good.is_file()
    _corrupted(tmp_path)
    assert main(["check-config", str(write(tmp_path, text))]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert "mapping.prior_map_file: " in err and "truncated or corrupted map file" in err


def test_mapping_that_is_not_a_table_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-config", str(write(tmp_path, "mapping = 1\n" + MINIMAL))]) == EXIT_USAGE
    assert "mapping: expected a table [mapping]" in capsys.readouterr().err
