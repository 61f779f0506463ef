"""The `edge` command: check-config and run exit 2 with the config error on stderr; a good config is 0."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from edge.cli import EXIT_FAIL, EXIT_OK, EXIT_USAGE, main

ROOT = Path(__file__).resolve().parents[3]
BENCH = ROOT / "firmware_configs" / "edge" / "bench.toml"


def test_check_config_accepts_the_bench_config() -> None:
    assert main(["check-config", str(BENCH)]) == EXIT_OK


def test_check_config_exits_2_naming_the_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(BENCH.read_text().replace("climb_alt_m = 3.0", "climb_alt = 3.0"))
    assert main(["check-config", str(bad)]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert f"{bad}: mission.climb_alt: unknown key (did you mean 'climb_alt_m'?)" in err


def test_run_with_a_bad_config_exits_2_before_opening_anything(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[link\nurl = 1\n")
    assert main(["run", "--config", str(bad)]) == EXIT_USAGE
    assert "not valid TOML" in capsys.readouterr().err


def test_the_console_script_is_installed_and_reports_a_bad_config_on_stderr(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(BENCH.read_text().replace("udpin://", "udp://"))
    edge = Path(sys.executable).parent / "edge"
    proc = subprocess.run(
        [str(edge), "run", "--config", str(bad)], check=False, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == EXIT_USAGE
    assert "link.url: link URL 'udp://0.0.0.0:14540': unknown scheme 'udp'" in proc.stderr


def test_log_recover_on_a_complete_bag_has_nothing_to_do_and_on_a_stranger_fails(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from edge.service.recorder import FlightRecorder

    FlightRecorder.open(tmp_path / "bag", "[link]\n").close()
    assert main(["log", "recover", str(tmp_path / "bag")]) == EXIT_OK
    (tmp_path / "not-a-bag").mkdir()
    assert main(["log", "recover", str(tmp_path / "not-a-bag")]) == EXIT_FAIL
    assert "not a flight log" in capsys.readouterr().err
