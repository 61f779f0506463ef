"""Fan-out over Ray: a bench run against a local Ray instance the test starts (and stops) itself."""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

pytestmark = pytest.mark.realtime


@pytest.fixture
def ray_address() -> Iterator[str]:
    import ray

    # Its own short session folder: Ray's socket paths must stay under 108 bytes.
    tmp = tempfile.mkdtemp(prefix="ray-", dir="/tmp")
    ray.init(num_cpus=1, include_dashboard=False, logging_level=logging.WARNING, _temp_dir=tmp)
    try:
        yield str(ray.get_runtime_context().gcs_address)
    finally:
        ray.shutdown()
        shutil.rmtree(tmp, ignore_errors=True)


def _run_module(module: str, *args: str) -> None:
    """`python -m module args` as a user runs it (no RAY_ADDRESS of this shell's), which must exit 0."""
    proc = subprocess.run(
        [sys.executable, "-m", module, *args],
        check=False,
        capture_output=True,
        text=True,
        timeout=240,
        env=dict(os.environ, RAY_ADDRESS=""),
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.slow
def test_a_scenario_runs_on_a_ray_cluster_and_writes_the_same_report(
    ray_address: str, tiny_scenario: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    _run_module(
        "hil.bench.cli",
        "bench",
        "run",
        str(tiny_scenario),
        "--ray",
        ray_address,
        "--out",
        str(out),
        "--no-progress",
    )
    m = json.loads((out / "metrics.json").read_text())
    assert m["verdict"] == "pass" and m["runs"]["ok"] == 1
    assert (out / "runs" / "001-fused" / "flight" / "metadata.yaml").is_file()


@pytest.mark.slow
def test_a_swarm_mission_runs_on_a_ray_cluster_with_the_rows_it_flies_here(
    ray_address: str, tmp_path: Path
) -> None:
    """The swarm mission's runs go through the same fan-out: on the cluster, the row this process flies."""
    from hil.bench.swarm_mission import load_swarm_mission_scenario, run_scenario
    from tests.hil.bench.test_swarm_mission import SCENARIO, _write

    path = _write(tmp_path, SCENARIO.replace("max_sim_s = 60.0", "max_sim_s = 10.0"))
    out = tmp_path / "out"
    _run_module("hil.bench.swarm_mission", str(path), "--ray", ray_address, "--out", str(out))
    there = json.loads((out / "metrics.json").read_text())
    here = run_scenario(load_swarm_mission_scenario(path), None)
    assert [{k: v for k, v in r.items() if k != "wall_s"} for r in there["runs"]] == [
        {k: v for k, v in r.items() if k != "wall_s"} for r in json.loads(json.dumps(here["runs"]))
    ]
