"""ONNX export of trained weights: static 1x3xSxS input 'images', decoded output 'output0' (1, rows, 5 + nc).

The graph is traced by torch's TorchScript-based exporter (opset 17, IR 8: onnxruntime 1.20+ and OpenCV's DNN
both load it). With fp16_weights the float initializers are stored as float16 and cast back to float32 by
Cast nodes at load: the file is half the size while every operator still computes in float32, which is
what onnxruntime's and OpenCV's CPU kernels are fast at. The sha256 of the file goes to PATH.sha256 in
`sha256sum` format, the form the edge config names.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path

import numpy as np

from hil.errors import ConfigError

OPSET = 17
INPUT_NAME = "images"
OUTPUT_NAME = "output0"


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _fp16_initializers(model_proto: object) -> None:
    """Store float32 initializers as float16 plus a Cast to float32 (numerics: weights rounded to fp16)."""
    import onnx
    from onnx import helper, numpy_helper

    graph = model_proto.graph  # type: ignore[attr-defined]
    keep, casts = [], []
    for init in graph.initializer:
        if init.data_type != onnx.TensorProto.FLOAT or int(np.prod(init.dims)) < 16:
            keep.append(init)
            continue
        arr = numpy_helper.to_array(init).astype(np.float16)
        half = numpy_helper.from_array(arr, init.name + "_fp16")
        keep.append(half)
        casts.append(helper.make_node("Cast", [half.name], [init.name], to=onnx.TensorProto.FLOAT))
    del graph.initializer[:]
    graph.initializer.extend(keep)
    nodes = list(graph.node)
    del graph.node[:]
    graph.node.extend(casts + nodes)


def export_onnx(weights: Path, out: Path, imgsz: int = 320, fp16_weights: bool = True) -> str:
    """Export weights to out (ONNX), write out.sha256 and out.json (classes, anchors); returns the sha256."""
    import onnx
    import torch

    from hil.learn.detector.train import load_model

    if imgsz % 32:
        raise ConfigError(f"--imgsz {imgsz}: expected a multiple of 32")
    model, meta = load_model(weights)
    out.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros(1, 3, imgsz, imgsz)
    with warnings.catch_warnings():
        # The TorchScript exporter warns that it is legacy; it needs no onnxscript, the dynamo one does.
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model,
            (dummy,),
            str(out),
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            opset_version=OPSET,
            dynamo=False,
            do_constant_folding=True,
        )
    proto = onnx.load(str(out))
    if fp16_weights:
        _fp16_initializers(proto)
    proto.ir_version = min(proto.ir_version, 8)
    proto.metadata_props.add(key="classes", value=json.dumps(meta["classes"]))
    proto.metadata_props.add(key="imgsz", value=str(imgsz))
    onnx.checker.check_model(proto)
    onnx.save(proto, str(out))
    digest = file_sha256(out)
    out.with_name(out.name + ".sha256").write_text(f"{digest}  {out.name}\n")
    info = {"classes": meta["classes"], "imgsz": imgsz, "anchors_px": meta["anchors_px"], "sha256": digest}
    out.with_name(out.stem + ".json").write_text(json.dumps(info, indent=2) + "\n")
    return digest
