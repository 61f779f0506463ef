"""The systemd unit passes `systemd-analyze verify` with nothing on stderr, and says what the daemon needs."""

from __future__ import annotations

import configparser
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
UNIT = ROOT / "firmware_configs" / "systemd" / "edge.service"
INSTALL_HINT = (
    "systemd-analyze is missing: install it with `apt-get install -y systemd` (Debian package systemd)"
)


def unit_options() -> configparser.ConfigParser:
    cp = configparser.ConfigParser(interpolation=None, strict=False)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read_string(UNIT.read_text())
    return cp


def edge_binary() -> Path:
    edge = Path(sys.executable).parent / "edge"
    assert edge.is_file(), f"the edge console script is not installed next to {sys.executable}"
    return edge


def test_the_unit_verifies_cleanly_with_systemd_analyze(tmp_path: Path) -> None:
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.fail(INSTALL_HINT)
    # verify checks that ExecStart's binary exists: point a copy at the venv's real `edge`.
    text = UNIT.read_text()
    lines = [
        f"ExecStart={edge_binary()} run --config /etc/edge/edge.toml"
        if line.startswith("ExecStart=")
        else line
        for line in text.splitlines()
    ]
    unit = tmp_path / "edge.service"
    unit.write_text("\n".join(lines) + "\n")
    proc = subprocess.run(
        [analyze, "verify", str(unit)], check=False, capture_output=True, text=True, timeout=60
    )
    # Unknown keys and bad values are only warnings with exit code 0: anything on stderr fails.
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == "", proc.stderr


def test_the_unit_runs_the_daemon_as_a_notify_service_with_a_watchdog_and_room_for_the_handover() -> None:
    service = unit_options()["Service"]
    assert service["Type"] == "notify"
    assert service["NotifyAccess"] == "main"
    assert service["ExecStart"].split()[1:] == ["run", "--config", "/etc/edge/edge.toml"]
    assert service["ExecStart"].split()[0].endswith("/edge")
    assert int(service["WatchdogSec"]) > 0
    assert service["Restart"] == "on-failure"
    assert service["User"] == "edge"
    assert service["StateDirectory"] == "edge"
    assert service["ProtectSystem"] == "strict"
    assert service["KillSignal"] == "SIGTERM"
    # The default handover timeout is 5 s; the log must still close after it.
    assert int(service["TimeoutStopSec"]) >= 10
