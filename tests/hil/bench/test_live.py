"""`hil bench run ... --live`: a two-vehicle lockstep run watched by a real Foxglove WebSocket client (the
`websockets` package on foxglove.sdk.v1): the topics it advertises, their messages decoded by their schemas,
the truth, tracks and separation consistent with the run's own records; and its bad input (a port already
taken, options that do not go together) exits 2 naming the option."""

from __future__ import annotations

import asyncio
import json
import math
import os
import socket
import statistics
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from hil.bench.cli import main
from hil.bench.runner import run_scenario
from hil.bench.scenario import load_scenario
from tests.edge.live.client import Received, watch
from tests.hil.bench.test_swarm import short

ROOT = Path(__file__).resolve().parents[3]
TOPICS = (
    "/tf",
    "/vehicles",
    "/separation",
    *(f"/uav{i}/{t}" for i in (1, 2) for t in ("truth", "fused", "tracks", "peer_tracks", "separation")),
)


def xyz(p: dict[str, float]) -> tuple[float, float, float]:
    """A decoded Vector3 (protobuf leaves zeros out)."""
    return (p.get("x", 0.0), p.get("y", 0.0), p.get("z", 0.0))


def nearest(stamped: dict[int, object], t: int) -> int:
    return min(stamped, key=lambda s: abs(s - t))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.realtime  # a server, a client and a process on real sockets
def test_a_live_run_publishes_the_vehicles_tracks_and_separation_a_client_decodes(tmp_path: Path) -> None:
    port = free_port()
    out = tmp_path / "out"
    # The short swap is cut off mid-crossing: judged here only on the vehicles keeping apart.
    scenario = short(tmp_path, 2, max_sim_s=5.0)
    scenario.write_text(
        scenario.read_text().replace('metric = "runs.failed"\nmax = 0', 'metric = "swarm.conflicts"\nmax = 0')
    )
    cmd = [
        sys.executable, "-m", "hil.cli", "bench", "run", str(scenario), "--out", str(out), "--no-progress",
        "--live", "--live-port", str(port), "--live-speed", "0", "--live-wait", "120",
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = f"ws://127.0.0.1:{port}"
        # Started, it waits for this client; then flies 5 sim seconds unpaced, and the server goes.
        got = asyncio.run(watch(url, TOPICS, seconds=200.0, min_messages=10**6, connect_timeout_s=120.0))
        _, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    assert f"live view: ws://127.0.0.1:{port}" in stderr
    assert got.server_info["name"] == "hil bench short_swarm"
    assert set(TOPICS) <= set(got.channels)
    schema = {t: got.channels[t].schema_name for t in TOPICS}
    assert schema["/tf"] == "foxglove.FrameTransforms" and schema["/uav2/tracks"] == "foxglove.SceneUpdate"
    assert schema["/uav1/truth"] == "foxglove.PoseInFrame" and schema["/separation"] == "edge.live.Proximity"
    for t in TOPICS:
        assert got.of(t), f"no message on {t}"
    # The truth, at 10 Hz of sim time: both vehicles' frames under map, their spheres, stamped in sim time.
    tfs = got.of("/tf")
    assert {tf["child_frame_id"] for m in tfs for tf in m["transforms"]} == {"uav1", "uav2"}
    assert {e["id"] for m in got.of("/vehicles") for e in m["entities"]} == {"uav1", "uav2"}
    times = [t for t, _ in got.messages["/uav1/truth"]]
    assert times == sorted(times) and times[-1] <= 5.0e9 and len(times) >= 30
    # Each core's fused pose in the same map frame as the truth (the bench's estimate is good to centimetres
    # once it flies; north for east or up for down would be a metre or several off).
    for me, peer in ((1, 2), (2, 1)):
        truth = {t: xyz(m["pose"]["position"]) for t, m in got.messages[f"/uav{me}/truth"]}
        fused = [(t, xyz(m["pose"]["position"])) for t, m in got.messages[f"/uav{me}/fused"] if t > 1.0e9]
        errors = [
            math.dist(p, truth[near]) for t, p in fused if abs((near := nearest(truth, t)) - t) < 0.02e9
        ]
        assert len(errors) >= 10 and statistics.median(errors) < 0.2, (me, errors)
        # Its track of the other: the ellipsoid drawn where the JSON says (ENU of NED), its covariance in the
        # metadata; a confident track (sigma under 0.3 m) near the peer's truth (the tracker lags a climb by
        # some tenths of a metre: its business, not the view's).
        peer_truth = {t: xyz(m["pose"]["position"]) for t, m in got.messages[f"/uav{peer}/truth"]}
        drawn = {t: m.get("entities", []) for t, m in got.messages[f"/uav{me}/tracks"]}
        compared = near_truth = 0
        for t, m in got.messages[f"/uav{me}/peer_tracks"]:
            for tr in m["tracks"]:
                n, e, d = tr["pos_ned_m"]
                (ent,) = [x for x in drawn[t] if x["id"] == f"uav{me}/track/uav{tr['peer_id']}"]
                assert xyz(ent["spheres"][0]["pose"]["position"]) == pytest.approx((e, n, -d))
                meta = {kv["key"]: kv["value"] for kv in ent["metadata"]}
                cov = [float(x) for x in meta["cov_ned_m2"].split(",")]
                assert cov == pytest.approx([x for row in tr["pos_cov_m2"] for x in row], rel=1e-5)
                compared += 1
                if tr["peer_id"] == peer and tr["pos_sigma_m"] < 0.3:
                    near = nearest(peer_truth, t)
                    if abs(near - t) < 0.05e9:
                        assert math.dist((e, n, -d), peer_truth[near]) < 1.5
                        near_truth += 1
        assert compared >= 20 and near_truth >= 5
    # The separation: each core's filter reports (JSON), and the truth's closest pair agrees with swarm.json.
    for me in (1, 2):
        assert all("changed" in s and "filtered_ned_mps" in s for s in got.of(f"/uav{me}/separation"))
    run = out / "runs" / "001-fused"
    recorded = json.loads((run / "swarm.json").read_text())["separation"]
    prox = got.of("/separation")
    assert min(p["min_distance_m"] for p in prox) >= recorded["min_distance_m"] - 1e-9
    assert prox[-1]["run_min_distance_m"] == pytest.approx(recorded["min_distance_m"], abs=0.05)
    assert sorted(prox[-1]["pair"]) == ["uav1", "uav2"]
    # Off the control path: watched and paced or not, the run flies the same, byte for byte.
    again = run_scenario(load_scenario(scenario), out_dir=tmp_path / "again")
    for k in (1, 2):
        for name in ("flight/flight.mcap", "flight.tlog"):
            a, b = run / f"uav{k}" / name, again.out_dir / "runs" / "001-fused" / f"uav{k}" / name
            assert a.read_bytes() == b.read_bytes(), name


def test_a_live_port_already_taken_exits_2_naming_the_option_and_the_address(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        code = main(
            [
                "bench",
                "run",
                str(short(tmp_path, 2)),
                "--out",
                str(tmp_path / "o"),
                "--live",
                "--live-port",
                str(port),
            ]
        )
    assert code == 2
    err = capsys.readouterr().err
    assert f"--live-port {port}: cannot serve the live view on 127.0.0.1:{port}" in err and "in use" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--live", "--live-port", "0", "--workers", "2"], "--live shows the runs flown one at a time"),
        (["--live", "--live-speed", "2", "--mode", "process"], "--live-speed: lockstep only"),
        (["--live-port", "8765"], "--live-port: needs --live"),
        (["--live", "--live-port", "0", "--live-speed", "-1"], "--live-speed -1.0: expected"),
        (["--live", "--live-port", "70000"], "--live-port 70000: expected a TCP port"),
    ],
)
def test_live_options_that_do_not_go_together_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    code = main(["bench", "run", str(short(tmp_path, 2)), "--out", str(tmp_path / "o"), *extra])
    assert code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def free_port_pair() -> int:
    """A port P with P and P + 1 both free (process mode: uav k serves on P + k - 1)."""
    for _ in range(50):
        p = free_port()
        with socket.socket() as a, socket.socket() as b:
            try:
                a.bind(("127.0.0.1", p))
                b.bind(("127.0.0.1", p + 1))
            except OSError:
                continue
        return p
    raise AssertionError("no two free ports in a row")


@pytest.mark.slow
@pytest.mark.realtime  # two daemons, an autopilot process and two clients on real sockets
def test_in_process_mode_each_daemon_serves_its_own_live_view(tmp_path: Path) -> None:
    port = free_port_pair()
    out = tmp_path / "out"
    # (20 s of sim: the daemons start in parallel with the vehicles, seconds of it on a loaded machine)
    scenario = short(tmp_path, 2, layout="line", max_sim_s=20.0)
    cmd = [
        sys.executable, "-m", "hil.cli", "bench", "run", str(scenario), "--out", str(out), "--no-progress",
        "--mode", "process", "--live", "--live-port", str(port),
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    async def both() -> list[Received]:
        # Each daemon's server comes up once it starts; the clients watch until the daemons exit.
        return list(
            await asyncio.gather(
                *(
                    watch(f"ws://127.0.0.1:{port + k - 1}", [f"/uav{k}/fused", f"/uav{k}/peer_tracks", "/tf"],
                          seconds=150.0, min_messages=10**6, connect_timeout_s=120.0)
                    for k in (1, 2)
                )
            )
        )  # fmt: skip

    try:
        got = asyncio.run(both())
        _, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode in (0, 1), stderr  # (the swap is cut off mid-way: its verdict is not the point)
    run = out / "runs" / "001-fused"
    for k, r in zip((1, 2), got, strict=True):
        config = tomllib.loads((run / f"uav{k}" / "edge.toml").read_text())
        assert config["live"] == {"port": port + k - 1, "host": "127.0.0.1", "rate_hz": 10.0,
                                  "name": f"hil bench short_swarm uav{k}"}  # fmt: skip
        assert r.server_info["name"] == f"hil bench short_swarm uav{k}"
        assert r.channels[f"/uav{k}/fused"].schema_name == "foxglove.PoseInFrame"
        assert len(r.of(f"/uav{k}/fused")) >= 10
        assert {tf["child_frame_id"] for m in r.of("/tf") for tf in m["transforms"]} == {f"uav{k}"}
        # Its track of the other vehicle, heard over zenoh.
        peers = {t["peer_id"] for m in r.of(f"/uav{k}/peer_tracks") for t in m["tracks"]}
        assert peers == {3 - k}
