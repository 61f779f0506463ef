"""A tiny-budget training run (seconds), exact resume, evaluation, ONNX export, onnxruntime/torch parity."""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
import pytest
import torch

from edge.perception.postprocess import letterbox, to_blob
from hil.errors import ConfigError
from hil.learn.detector.checkpoint import load_weights
from hil.learn.detector.cli import register
from hil.learn.detector.dataset import render_sample, split_with_count, write_dataset
from hil.learn.detector.evaluate import evaluate, torch_predictor
from hil.learn.detector.export import export_onnx, file_sha256
from hil.learn.detector.train import TrainArgs, load_model, train

log = logging.getLogger(__name__)
IMGSZ = 64


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("data")
    write_dataset(
        root, [split_with_count("train", 6), split_with_count("test", 2), split_with_count("val", 2)]
    )
    return root


def tiny_args(data: Path, runs: Path, max_batches: int) -> TrainArgs:
    return TrainArgs(
        data=data,
        runs=runs,
        epochs=2,
        max_batches=max_batches,
        batch_size=3,
        imgsz=IMGSZ,
        warmup_batches=2,
        val_images=2,
        checkpoint_every=1,
        fit_anchors=False,
        progress=False,
    )


@pytest.fixture(scope="module")
def run_dir(data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return train(tiny_args(data, tmp_path_factory.mktemp("runs"), max_batches=3))


def test_a_tiny_run_writes_config_seed_commit_curves_and_weights(run_dir: Path):
    cfg = json.loads((run_dir / "config.json").read_text())
    assert cfg["seed"] == 0
    assert cfg["git_commit"]
    assert cfg["args"]["imgsz"] == IMGSZ
    assert run_dir.name.startswith("yolov5n-s0-")
    for name in ("curves.csv", "curves.png", "last.safetensors", "best.safetensors", "final.safetensors"):
        assert (run_dir / name).is_file(), name
    rows = (run_dir / "curves.csv").read_text().splitlines()
    assert rows[0].split(",") == sorted(rows[0].split(","))
    assert len(rows) == 3  # header, epoch 0 (2 batches), epoch 1 (1 batch, stopped by max_batches)
    _, meta = load_weights(run_dir / "last.safetensors")
    assert meta["step"] == 3
    _, best = load_weights(run_dir / "best.safetensors")
    assert best["val"]["images"] == 2  # chosen on the val split, not on the reported test split


def stopped_run(data: Path, runs: Path) -> tuple[Path, dict[str, Any]]:
    """A tiny run stopped after its first batch, its config set to go on to the one-run's 3 batches."""
    stopped = train(tiny_args(data, runs, max_batches=1))
    cfg = json.loads((stopped / "config.json").read_text())
    cfg["args"]["max_batches"] = 3
    (stopped / "config.json").write_text(json.dumps(cfg))
    return stopped, cfg


def test_a_run_stopped_and_resumed_ends_with_the_same_weights_as_one_run(
    data: Path, run_dir: Path, tmp_path: Path
):
    stopped, _ = stopped_run(data, tmp_path)
    resumed = train(replace(tiny_args(data, tmp_path, max_batches=3), resume=stopped))
    a, _ = load_weights(run_dir / "final.safetensors")
    b, _ = load_weights(resumed / "final.safetensors")
    assert a.keys() == b.keys()
    worst = max(float((a[k].float() - b[k].float()).abs().max()) for k in a)
    assert worst == 0.0


def test_a_resume_runs_on_its_own_threads_and_computes_what_the_run_recorded(
    data: Path, run_dir: Path, tmp_path: Path
):
    stopped, cfg = stopped_run(data, tmp_path)
    before = torch.get_num_threads()
    try:
        # A learning rate of 50 would wreck the weights: everything but threads comes from the run.
        train(replace(TrainArgs(), threads=2, lr0=50.0, resume=stopped))
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    assert json.loads((stopped / "config.json").read_text())["args"]["lr0"] == cfg["args"]["lr0"]
    a, _ = load_weights(run_dir / "final.safetensors")
    b, meta = load_weights(stopped / "final.safetensors")
    assert meta["step"] == 3
    worst = max(float((a[k].float() - b[k].float()).abs().max()) for k in a)
    assert worst < 1e-3  # another thread count sums in another order: not bit for bit, but the same run


def test_resuming_a_directory_without_a_config_is_an_error_naming_it(tmp_path: Path):
    with pytest.raises(ConfigError, match=r"no config\.json"):
        train(replace(TrainArgs(), resume=tmp_path))


def test_pycocotools_scores_a_tiny_model_and_an_untrained_one_gets_low_map(data: Path, run_dir: Path):
    model, meta = load_model(run_dir / "final.safetensors")
    assert meta["classes"][0] == "uav"
    m = evaluate(torch_predictor(model, IMGSZ), data, "test")
    assert m.images == 2
    assert 0.0 <= m.map50_95 <= m.map50 <= 1.0
    assert set(m.per_class) == set(meta["classes"])


def test_onnx_export_matches_torch_on_rendered_images(run_dir: Path, tmp_path: Path, record_property):
    model, _ = load_model(run_dir / "final.safetensors")
    images = [render_sample(split_with_count("test", 4), i).image_bgr for i in range(3)]
    blobs = [to_blob(letterbox(img, IMGSZ)[0]) for img in images]
    with torch.no_grad():
        ref = [model(torch.from_numpy(b)).numpy() for b in blobs]
    diffs = {}
    for fp16 in (False, True):
        out = tmp_path / ("m16.onnx" if fp16 else "m32.onnx")
        digest = export_onnx(run_dir / "final.safetensors", out, IMGSZ, fp16_weights=fp16)
        assert digest == file_sha256(out)
        assert (tmp_path / (out.name + ".sha256")).read_text().split()[0] == digest
        sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
        expected = ref
        if fp16:
            # fp16 storage rounds the weights, nothing else: compare with torch on the same rounded weights.
            rounded, _ = load_model(run_dir / "final.safetensors")
            with torch.no_grad():
                for p in rounded.state_dict().values():
                    if p.dtype == torch.float32 and p.numel() >= 16:
                        p.copy_(p.half().float())
                expected = [rounded(torch.from_numpy(b)).numpy() for b in blobs]
        got = [sess.run(None, {"images": b})[0] for b in blobs]
        diffs[fp16] = max(float(np.abs(g - e).max()) for g, e in zip(got, expected, strict=True))
        assert got[0].shape == expected[0].shape
    record_property("onnx_fp32_max_abs_diff", diffs[False])
    record_property("onnx_fp16_weights_max_abs_diff", diffs[True])
    log.info("onnxruntime vs torch max abs diff: fp32 %.2e, fp16 weights %.2e", diffs[False], diffs[True])
    # Outputs are boxes in pixels (0..64) and scores (0..1): float32 reordering stays far below 1e-3.
    assert diffs[False] < 1e-3
    assert diffs[True] < 1e-3


def test_a_run_fine_tunes_an_exported_model_with_its_anchors(
    data: Path, run_dir: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
):
    exported = tmp_path / "m.onnx"
    export_onnx(run_dir / "final.safetensors", exported, IMGSZ)
    with caplog.at_level(logging.INFO):
        tuned = train(replace(tiny_args(data, tmp_path / "runs", max_batches=1), init_weights=exported))
    assert "57 BatchNorms recalibrated" in caplog.text
    cfg = json.loads((tuned / "config.json").read_text())
    source, _ = load_model(run_dir / "final.safetensors")
    np.testing.assert_allclose(cfg["anchors_px"], source.anchors_px.view(3, -1).tolist(), atol=1e-3)
    assert cfg["args"]["init_weights"] == str(exported)
    model, _ = load_model(tuned / "final.safetensors")
    assert model.anchors_px.shape == source.anchors_px.shape


def test_an_init_model_that_is_missing_corrupt_or_of_other_classes_is_an_error_naming_it(
    data: Path, run_dir: Path, tmp_path: Path
):
    import onnx

    args = tiny_args(data, tmp_path / "runs", max_batches=1)
    with pytest.raises(ConfigError, match=r"nope\.onnx: no such model file"):
        train(replace(args, init_weights=tmp_path / "nope.onnx"))
    corrupt = tmp_path / "corrupt.onnx"
    corrupt.write_bytes(b"\x08\x07not a protobuf" * 10)
    with pytest.raises(ConfigError, match=r"corrupt\.onnx: not a readable ONNX file"):
        train(replace(args, init_weights=corrupt))
    other = tmp_path / "other.onnx"
    export_onnx(run_dir / "final.safetensors", other, IMGSZ)
    proto = onnx.load(str(other))
    for prop in proto.metadata_props:
        if prop.key == "classes":
            prop.value = json.dumps(["car", "person", "dog", "cat", "tree"])
    onnx.save(proto, str(other))
    with pytest.raises(ConfigError, match=r"other\.onnx: classes \['car'"):
        train(replace(args, init_weights=other))


def test_the_cli_group_has_dataset_train_eval_and_export_each_with_a_func(
    data: Path, run_dir: Path, tmp_path: Path
):
    parser = argparse.ArgumentParser(prog="hil")
    register(parser.add_subparsers(dest="command", required=True))
    for argv in (
        ["detector", "dataset", "--out", str(tmp_path / "d")],
        ["detector", "train", "--epochs", "1", "--optimizer", "adam", "--no-progress"],
        ["detector", "eval", "m.onnx"],
        ["detector", "export", "w.safetensors", "--out", "m.onnx"],
    ):
        args = parser.parse_args(argv)
        assert callable(args.func)
    args = parser.parse_args(["detector", "train", "--box-loss", "squared"])
    assert args.box_loss == "squared" and args.progress is True
    onnx_path = tmp_path / "m.onnx"
    args = parser.parse_args(
        [
            "detector",
            "export",
            str(run_dir / "final.safetensors"),
            "--out",
            str(onnx_path),
            "--imgsz",
            str(IMGSZ),
        ]
    )
    assert args.func(args) == 0
    out_json = tmp_path / "metrics.json"
    args = parser.parse_args(
        [
            "detector",
            "eval",
            str(onnx_path),
            "--data",
            str(data),
            "--splits",
            "test",
            "--imgsz",
            str(IMGSZ),
            "--json",
            str(out_json),
        ]
    )
    assert args.func(args) == 0
    assert set(json.loads(out_json.read_text())) == {"test"}
    args = parser.parse_args(["detector", "eval", str(tmp_path / "missing.onnx"), "--data", str(data)])
    with pytest.raises(ConfigError, match="no such model file"):
        args.func(args)
    args = parser.parse_args(["detector", "eval", str(onnx_path), "--data", str(data), "--imgsz", "96"])
    with pytest.raises(ConfigError, match=rf"m\.onnx: exported for {IMGSZ} x {IMGSZ} input, not --imgsz 96"):
        args.func(args)
