"""The committed model: onnxruntime and OpenCV DNN agree with torch (same weights) on bench frames."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
import torch

from edge.perception.detector import read_sha256_file
from edge.perception.postprocess import letterbox, to_blob
from hil.learn.detector.dataset import render_sample, split_with_count
from hil.learn.detector.export import file_sha256, onnx_metadata, torch_from_onnx
from hil.learn.detector.model import recalibrate_batchnorm

log = logging.getLogger(__name__)
MODEL_DIR = Path(__file__).resolve().parents[4] / "models" / "detector"
MODEL = MODEL_DIR / "yolov5n_bench.onnx"


def test_the_model_file_its_sha256_file_and_its_card_agree():
    digest = file_sha256(MODEL)
    assert read_sha256_file(MODEL_DIR / "yolov5n_bench.onnx.sha256") == digest
    assert json.loads((MODEL_DIR / "yolov5n_bench.json").read_text())["sha256"] == digest
    assert digest in (MODEL_DIR / "MODEL_CARD.md").read_text()


def test_onnxruntime_and_opencv_dnn_match_torch_on_the_same_images(record_property):
    torch.set_num_threads(1)
    model = torch_from_onnx(MODEL)
    sess = ort.InferenceSession(str(MODEL), providers=["CPUExecutionProvider"])
    net = cv2.dnn.readNetFromONNX(str(MODEL))
    split = split_with_count("test", 3)
    imgsz = onnx_metadata(MODEL)["imgsz"]
    worst_ort = worst_cv = 0.0
    for i in range(3):
        blob = to_blob(letterbox(render_sample(split, i).image_bgr, imgsz)[0])
        with torch.no_grad():
            ref = model(torch.from_numpy(blob)).numpy()
        got = sess.run(None, {"images": blob})[0]
        net.setInput(blob)
        cv_out = net.forward()
        worst_ort = max(worst_ort, float(np.abs(got - ref).max()))
        worst_cv = max(worst_cv, float(np.abs(cv_out - ref).max()))
    record_property("onnxruntime_vs_torch_max_abs_diff", worst_ort)
    record_property("opencv_dnn_vs_torch_max_abs_diff", worst_cv)
    log.info("max abs diff vs torch: onnxruntime %.2e, OpenCV DNN %.2e", worst_ort, worst_cv)
    # Boxes are in input pixels (0..imgsz), scores in 0..1: float32 summation order only.
    assert worst_ort < 2e-3
    assert worst_cv < 2e-3


def test_recalibrated_batchnorms_keep_the_eval_output_and_make_training_mode_agree():
    torch.set_num_threads(1)
    split = split_with_count("test", 2)
    x = torch.from_numpy(
        np.concatenate([to_blob(letterbox(render_sample(split, i).image_bgr, 128)[0]) for i in range(2)])
    )

    def raw_maps(model: torch.nn.Module, bn_training: bool) -> list[torch.Tensor]:
        model.train(bn_training)
        model.detect.train()  # the head (no BatchNorm) returns its raw maps in training mode
        with torch.no_grad():
            return [t.clone() for t in model(x)]

    folded = torch_from_onnx(MODEL)
    with torch.no_grad():
        before = folded(x)
    # Folded as exported, training mode normalises by the batch and is a different function.
    gap_folded = max(
        float((a - b).abs().max())
        for a, b in zip(raw_maps(folded, True), raw_maps(folded, False), strict=True)
    )

    model = torch_from_onnx(MODEL)
    assert recalibrate_batchnorm(model, [x]) == sum(
        isinstance(m, torch.nn.BatchNorm2d) for m in model.modules()
    )
    with torch.no_grad():
        after = model.eval()(x)
    assert float((after - before).abs().max()) < 1e-2  # boxes in pixels, scores in 0..1
    assert torch.allclose(after[..., 4:], before[..., 4:], atol=1e-4)
    eval_maps = raw_maps(model, False)
    train_maps = raw_maps(model, True)  # the statistics came from this very batch: the same function
    gap = max(float((a - b).abs().max()) for a, b in zip(train_maps, eval_maps, strict=True))
    log.info("train- vs eval-mode raw maps, max abs diff: folded %.2f, recalibrated %.2e", gap_folded, gap)
    assert gap < 1e-2
    assert gap_folded > 100 * gap
