"""The detector benchmark's compute ceiling: convolution work counted from an ONNX graph."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from hil.learn.detector.bench import conv_gflop, matmul_gflops


def _two_convs(path: Path) -> None:
    """(1, 3, 32, 32) -> Conv 8x3x3x3 stride 2 (fp32 weight) -> Conv 4x8x1x1 (fp16 weight through a Cast)."""
    w1 = numpy_helper.from_array(np.ones((8, 3, 3, 3), np.float32), "w1")
    w2 = numpy_helper.from_array(np.ones((4, 8, 1, 1), np.float16), "w2_half")
    nodes = [
        helper.make_node("Conv", ["x", "w1"], ["y1"], pads=[1, 1, 1, 1], strides=[2, 2]),
        helper.make_node("Cast", ["w2_half"], ["w2"], to=TensorProto.FLOAT),
        helper.make_node("Conv", ["y1", "w2"], ["y2"]),
    ]
    graph = helper.make_graph(
        nodes,
        "two",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 32, 32])],
        [helper.make_tensor_value_info("y2", TensorProto.FLOAT, [1, 4, 16, 16])],
        initializer=[w1, w2],
    )
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))


def test_the_conv_count_follows_fp16_weights_through_their_cast(tmp_path: Path) -> None:
    model = tmp_path / "two.onnx"
    _two_convs(model)
    # Output 8 x 16 x 16 cells, 3*3*3 MACs each; then 4 x 16 x 16 cells, 8 MACs each; 2 FLOP per MAC.
    expected = 2 * (8 * 16 * 16 * 27 + 4 * 16 * 16 * 8) / 1e9
    assert abs(conv_gflop(model) - expected) < 1e-12


def test_the_committed_detector_counts_as_yolov5n_at_its_input_size() -> None:
    # YOLOv5n is 4.5 GFLOP at 640 x 640 with 80 classes: at 416 x 416 (0.42 of the pixels) some 1.9,
    # a little less with a 5-class head.
    model = Path(__file__).resolve().parents[4] / "models" / "detector" / "yolov5n_bench.onnx"
    gflop_416 = conv_gflop(model)
    assert 1.6 < gflop_416 < 1.9, gflop_416


def test_the_matmul_probe_measures_a_positive_finite_rate() -> None:
    rate = matmul_gflops(1, n=128, reps=3)
    assert np.isfinite(rate) and rate > 0.1
