"""`edge run` and `hil autopilot` with MAVLink 2 signing from one key file: signed, they fly; keyless, no."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.integration.conftest import start_autopilots, stop
from tests.integration.test_edge_process import ARMED, GcsListener, start_edge, write_config

pytestmark = [pytest.mark.slow, pytest.mark.realtime]


def test_a_daemon_with_the_key_flies_a_vehicle_that_requires_signing(tmp_path: Path) -> None:
    key = tmp_path / "signing.key"
    key.write_text("correct horse battery staple\n")
    ap = start_autopilots("--signing-key", str(key), "--require-signing")
    gcs = GcsListener(14550 + ap.offset)
    try:
        cfg = write_config(tmp_path, f"udpin://127.0.0.1:{ap.api_port()}")
        cfg.write_text(
            cfg.read_text().replace("target_sysid = 1\n", f'target_sysid = 1\nsigning_key_file = "{key}"\n')
        )
        edge = start_edge(cfg)
        try:
            # The daemon's GUIDED and ARM commands are only obeyed when signed with the right key.
            gcs.vehicle_heartbeat(lambda m: m.base_mode & ARMED and m.custom_mode == 4, 25.0)
        finally:
            edge.proc.terminate()
            edge.wait(20.0)
    finally:
        gcs.close()
        stop(ap)


def test_a_daemon_without_the_key_cannot_command_a_vehicle_that_requires_signing(tmp_path: Path) -> None:
    key = tmp_path / "signing.key"
    key.write_text("correct horse battery staple\n")
    ap = start_autopilots("--signing-key", str(key), "--require-signing")
    gcs = GcsListener(14550 + ap.offset)
    try:
        edge = start_edge(write_config(tmp_path, f"udpin://127.0.0.1:{ap.api_port()}"))
        try:
            edge.wait_until_logging(tmp_path / "flights")  # commanding from here on, unsigned
            with pytest.raises(AssertionError):
                gcs.vehicle_heartbeat(lambda m: m.custom_mode == 4, 8.0)
        finally:
            edge.proc.terminate()
            edge.wait(20.0)
    finally:
        gcs.close()
        out = stop(ap)
    assert "unsigned" in out.lower() or "refused" in out.lower()
