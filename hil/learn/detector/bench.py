"""Detector benchmark rows: end-to-end FPS with onnxruntime vs torch eager vs OpenCV DNN, renderer speed, mAP.

End to end means what the daemon does per camera frame: JPEG decode (frames arrive as MJPEG), letterbox
to the model's input size, inference (batch 1), decoding (inside the graph) and NMS. The three backends run
the same committed model on the same frames in the same run: torch eager holds the ONNX file's own weights
(`torch_from_onnx`). The issue's speed aim is at 320 x 320: when the committed file takes another size, the
same weights are exported again at 320 (`hil detector export FILE.onnx --imgsz 320`) and timed as well.
The mAP rows are their own suite ("detector accuracy"): they are read from the committed model's evaluation
(models/detector/metrics.json, written by `hil detector eval --json`), a property of the weights and not of
the machine, so a new model's scores can be written without timing it again.
"""

from __future__ import annotations

import json
import math
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from edge.perception.postprocess import letterbox, postprocess, to_blob
from hil.benchmarks import Row

MODEL_DIR = Path(__file__).resolve().parents[3] / "models" / "detector"
MODEL = MODEL_DIR / "yolov5n_bench.onnx"
METRICS = MODEL_DIR / "metrics.json"
AIM_IMGSZ = 320


def _frames(count: int) -> list[bytes]:
    """Bench camera frames (640 x 480, JPEG) of a scene with a peer, a pad, a target and obstacles."""
    from hil.sim.camera import BenchCamera, CameraMount, Intrinsics, Peer, Scene
    from hil.sim.world import Arena, Box, Cylinder, Target, World

    world = World(
        "bench",
        0.0,
        0.0,
        0.0,
        Arena(-100, 100, -100, 100, 100),
        obstacles=(Cylinder(14.0, -4.0, 0.5, 8.0), Box(25.0, 6.0, 4.0, 6.0, 5.0, 0.4)),
        targets=(
            Target("pad", "landing_pad", (7.0, 1.0, 0.0), 1.5),
            Target("goal", "target", (12.0, 2.0, -3.0), 0.5),
        ),
    )
    cam = BenchCamera(
        Intrinsics.from_hfov(640, 480, math.radians(80)), CameraMount(euler_rad=(0.0, -0.3, 0.0))
    )
    out = []
    for i in range(count):
        scene = Scene(world, peers=(Peer("uav2", (9.0, -2.0 + 0.1 * i, -3.5), (0.0, 0.0, 0.2 * i)),))
        frame = cam.render(scene, (0.0, 0.0, -3.0), (0.0, 0.0, 0.02 * i))
        ok, buf = cv2.imencode(".jpg", frame.image_bgr, [cv2.IMWRITE_JPEG_QUALITY, 85])
        if ok:
            out.append(buf.tobytes())
    return out


def _end_to_end(
    infer: Callable[[NDArray[np.float32]], NDArray[np.float32]], imgsz: int, jpegs: list[bytes], reps: int
) -> tuple[float, float]:
    """(frames per second, median ms per frame) over reps passes of the frames, after one warm-up frame."""

    def one(jpeg: bytes) -> None:
        img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        canvas, lb = letterbox(np.asarray(img, dtype=np.uint8), imgsz)
        postprocess(infer(to_blob(canvas)), lb)

    one(jpegs[0])
    times = []
    t_all = time.perf_counter()
    for _ in range(reps):
        for j in jpegs:
            t0 = time.perf_counter()
            one(j)
            times.append(time.perf_counter() - t0)
    total = time.perf_counter() - t_all
    return len(times) / total, statistics.median(times) * 1e3


def _ort_session(model: str | bytes, threads: int) -> Any:
    """An onnxruntime CPU session on `threads` intra-op threads (a path or the model's bytes)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])


def _backends(model: Path, threads: int) -> dict[str, Callable[[NDArray[np.float32]], NDArray[np.float32]]]:
    import torch

    from hil.learn.detector.export import torch_from_onnx

    sess = _ort_session(str(model), threads)
    torch.set_num_threads(threads)
    tmodel = torch_from_onnx(model)
    net = cv2.dnn.readNetFromONNX(str(model))
    cv2.setNumThreads(threads)

    def run_ort(x: NDArray[np.float32]) -> NDArray[np.float32]:
        return np.asarray(sess.run(None, {"images": x})[0][0], dtype=np.float32)

    def run_torch(x: NDArray[np.float32]) -> NDArray[np.float32]:
        with torch.no_grad():
            return np.asarray(tmodel(torch.from_numpy(x))[0].numpy(), dtype=np.float32)

    def run_cv(x: NDArray[np.float32]) -> NDArray[np.float32]:
        net.setInput(x)
        return np.asarray(net.forward()[0], dtype=np.float32)

    return {"onnxruntime": run_ort, "torch eager": run_torch, "OpenCV DNN": run_cv}


def _render_ms(width: int, height: int, count: int) -> float:
    from hil.sim.camera import BenchCamera, CameraMount, Intrinsics, Peer, Scene
    from hil.sim.world import builtin_world

    cam = BenchCamera(Intrinsics.from_hfov(width, height, math.radians(80)), CameraMount())
    scene = Scene(builtin_world("arena"), peers=(Peer("uav2", (12.0, 9.0, -3.0)),))
    times = []
    for i in range(count):
        t0 = time.perf_counter()
        cam.render(scene, (0.0, 6.0, -3.0), (0.0, 0.0, 0.3 + 0.01 * i))
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def bench_detector_accuracy(quick: bool) -> list[Row]:
    """The "detector accuracy" suite for `make bench` (hil.benchmarks.SUITES): the committed model's mAP."""
    if not METRICS.is_file():
        return [
            Row("detector mAP", "no models/detector/metrics.json", "-", "mAP50 >= 0.90, mAP50-95 >= 0.60")
        ]
    m: dict[str, Any] = json.loads(METRICS.read_text())
    rows = []
    for split, aim in (("test", "mAP50 >= 0.90, mAP50-95 >= 0.60"), ("hard", "reported")):
        if split not in m:
            continue
        s = m[split]
        per = ", ".join(f"{k} {v[0]:.2f}/{v[1]:.2f}" for k, v in s["per_class"].items() if v[0] >= 0)
        rows.append(
            Row(
                f"detector mAP50 / mAP50-95, {split} split ({s['images']} images, {s['objects']} objects)",
                f"{s['map50']:.4f} / {s['map50_95']:.4f} (per class {per})",  # 4 digits: 0.8999 is not 0.90
                "reference YOLOv5n on COCO: 0.457 / 0.280 (a far harder set)",
                aim,
            )
        )
    return rows


def _speed_rows(model: Path, imgsz: int, what: str, jpegs: list[bytes], reps: int) -> tuple[list[Row], float]:
    """End-to-end rows of one model file, one thread (the daemon's, PerceptionConfig.threads) and two,
    and onnxruntime's one-thread fps."""
    rows = []
    one_thread_fps = math.nan
    for threads in (1, 2):
        results = {n: _end_to_end(fn, imgsz, jpegs, reps) for n, fn in _backends(model, threads).items()}
        ort_fps, ort_ms = results["onnxruntime"]
        if threads == 1:
            one_thread_fps = ort_fps
        others = "; ".join(
            f"{name} {fps:.1f} fps ({ms:.1f} ms, onnxruntime x{ort_fps / fps:.2f})"
            for name, (fps, ms) in results.items()
            if name != "onnxruntime"
        )
        if threads > 1:
            aim = "reported (both cores: other work on them slows every backend)"
        else:
            aim = ">= 30 fps" if imgsz == AIM_IMGSZ else f"reported (the aim is at {AIM_IMGSZ}x{AIM_IMGSZ})"
        rows.append(
            Row(
                f"detector end to end (JPEG decode, letterbox, YOLOv5n {imgsz}x{imgsz} batch 1, NMS; "
                f"{what}), {threads} thread(s)",
                f"onnxruntime {ort_fps:.1f} fps (median {ort_ms:.1f} ms)",
                f"{others}; same model and frames. Reference: YOLOv5n 45 ms per 640x640, server CPU",
                aim,
            )
        )
    return rows, one_thread_fps


def conv_gflop(model: Path) -> float:
    """GFLOP (2 x multiply-adds) of the graph's convolutions for one frame, from ONNX shape inference.

    A weight may reach its Conv through a Cast (the committed files keep fp16 initializers)."""
    import onnx
    from onnx import shape_inference

    graph = shape_inference.infer_shapes(onnx.load(str(model))).graph
    dims = {
        v.name: [d.dim_value for d in v.type.tensor_type.shape.dim]
        for v in (*graph.value_info, *graph.output, *graph.input)
    }
    dims.update({i.name: list(i.dims) for i in graph.initializer})
    cast_of = {n.output[0]: n.input[0] for n in graph.node if n.op_type == "Cast"}
    macs = 0
    for node in graph.node:
        if node.op_type != "Conv":
            continue
        weight = dims[cast_of.get(node.input[1], node.input[1])]
        out = dims[node.output[0]]
        macs += math.prod(out[1:]) * math.prod(weight[1:])
    return 2.0 * macs / 1e9


def matmul_gflops(threads: int, n: int = 1024, reps: int = 20) -> float:
    """This machine's dense float32 throughput through onnxruntime: an n x n MatMul, best of reps."""
    from onnx import TensorProto, helper

    spec = [n, n]
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["a", "b"], ["c"])],
        "matmul",
        [helper.make_tensor_value_info(x, TensorProto.FLOAT, spec) for x in ("a", "b")],
        [helper.make_tensor_value_info("c", TensorProto.FLOAT, spec)],
    )
    proto = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    sess = _ort_session(proto.SerializeToString(), threads)
    a = np.random.default_rng(0).random((n, n), dtype=np.float32)
    feed = {"a": a, "b": a}
    sess.run(None, feed)
    best = math.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        sess.run(None, feed)
        best = min(best, time.perf_counter() - t0)
    return 2.0 * n**3 / best / 1e9


def _ceiling_row(model: Path, imgsz: int, measured_fps: float) -> Row:
    """What this machine's arithmetic allows one thread, so a missed fps aim is read against the hardware."""
    gflop = conv_gflop(model)
    peak = matmul_gflops(1)
    ceiling = peak / gflop
    return Row(
        f"detector compute ceiling, YOLOv5n {imgsz}x{imgsz}, 1 thread (convolutions alone at dense "
        "MatMul speed)",
        f"{gflop:.2f} GFLOP per frame (counted from the graph); onnxruntime MatMul 1024x1024 "
        f"{peak:.1f} GFLOP/s; at most {ceiling:.1f} fps",
        f"end to end above: {measured_fps:.1f} fps ({measured_fps / ceiling:.0%} of the ceiling)",
        "reported; under 30 fps no one-thread float32 build of this model meets the aim here"
        if ceiling < 30.0
        else "reported",
    )


def bench_detector(quick: bool) -> list[Row]:
    """The detector speed suite for `make bench` (hil.benchmarks.SUITES)."""
    import tempfile

    from hil.learn.detector.export import export_onnx, onnx_metadata

    jpegs = _frames(8 if quick else 20)
    reps = 2 if quick else 5
    committed = int(onnx_metadata(MODEL)["imgsz"])
    rows: list[Row] = []
    with tempfile.TemporaryDirectory() as tmp:
        # (file, input size, what): the aim's size first, the committed file's own after when it differs.
        timed = [(MODEL, committed, "the committed file")]
        if committed != AIM_IMGSZ:
            again = Path(tmp) / f"yolov5n_bench_{AIM_IMGSZ}.onnx"
            export_onnx(MODEL, again, AIM_IMGSZ)
            timed.insert(0, (again, AIM_IMGSZ, "the committed weights exported again"))
        one_thread_fps = []
        for model, imgsz, what in timed:
            model_rows, fps = _speed_rows(model, imgsz, what, jpegs, reps)
            rows += model_rows
            one_thread_fps.append(fps)
        rows.append(_ceiling_row(timed[0][0], AIM_IMGSZ, one_thread_fps[0]))
    n = 10 if quick else 30
    rows.append(
        Row(
            "bench camera render (ground, sky, obstacles, pad, target, peer) with ground-truth boxes",
            f"640x480 {_render_ms(640, 480, n):.1f} ms, 320x320 {_render_ms(320, 320, n):.1f} ms (median)",
            "a 10-30 Hz camera stream needs 33-100 ms per frame",
            "<= 33 ms at 640x480",
        )
    )
    return rows
