"""The CAN path end to end: the bench's sonar as a DroneCAN node on udp_multicast, read by `edge run`."""

from __future__ import annotations

import random
import signal
import time
from pathlib import Path

import pytest

from edge.core.types import RangeReading
from edge.service.flightlog import open_flight_log
from tests.integration.conftest import start_autopilots, stop
from tests.integration.test_edge_process import start_edge, write_config

pytestmark = [pytest.mark.slow, pytest.mark.realtime]


def test_the_daemon_reads_the_dronecan_rangefinder_into_the_core_and_logs_it(tmp_path: Path) -> None:
    group = f"239.74.{random.randint(1, 250)}.{random.randint(1, 250)}"
    ap = start_autopilots("--can", f"udp_multicast:{group}")
    try:
        cfg = write_config(tmp_path, f"udpin://127.0.0.1:{ap.api_port()}")
        cfg.write_text(cfg.read_text() + f'\n[can]\ninterface = "udp_multicast"\nchannel = "{group}"\n')
        edge = start_edge(cfg)
        edge.wait_until_logging(tmp_path / "flights")
        time.sleep(5.0)
        edge.proc.send_signal(signal.SIGTERM)
        assert edge.wait(20.0) == 0, edge.output()[-2000:]
    finally:
        stop(ap)
    bags = [p for p in (tmp_path / "flights").iterdir() if p.is_dir()]
    assert len(bags) == 1, [p.name for p in (tmp_path / "flights").iterdir()]
    ranges = [r for r in open_flight_log(bags[0]).records() if isinstance(r, RangeReading)]
    sources = {r.source for r in ranges}
    assert "dronecan" in sources, f"range sources in the log: {sources}"
    can_ranges = [r for r in ranges if r.source == "dronecan"]
    assert len(can_ranges) >= 20  # 10 Hz for a few seconds
    # The same sonar reaches the core twice (DroneCAN and MAVLink DISTANCE_SENSOR): every valid CAN
    # reading has a MAVLink twin within a sample period and a few cm (float16 on CAN, cm on MAVLink).
    mavlink = [r for r in ranges if r.source == "mavlink" and r.distance_m is not None]
    valid = [r for r in can_ranges if r.distance_m is not None]
    for r in valid:
        near = [m for m in mavlink if abs(m.t_ns - r.t_ns) <= 150_000_000]
        assert any(abs(m.distance_m - r.distance_m) <= 0.03 for m in near), (r, near[:3])  # type: ignore[operator]
