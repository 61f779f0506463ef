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
from typing import Any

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
    # The EMA averages the constant anchor buffer too, leaving float noise (10.000001): round it off.
    meta["anchors_px"] = [[round(float(a), 3) for a in row] for row in meta["anchors_px"]]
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
    proto.metadata_props.add(key="anchors_px", value=json.dumps(meta["anchors_px"]))
    onnx.checker.check_model(proto)
    onnx.save(proto, str(out))
    digest = file_sha256(out)
    out.with_name(out.name + ".sha256").write_text(f"{digest}  {out.name}\n")
    info = {"classes": meta["classes"], "imgsz": imgsz, "anchors_px": meta["anchors_px"], "sha256": digest}
    out.with_name(out.stem + ".json").write_text(json.dumps(info, indent=2) + "\n")
    return digest


def onnx_metadata(path: Path) -> dict[str, Any]:
    """The classes, anchors (pixels) and input size an exported file was written with."""
    return _read_exported(path)[1]


def _read_exported(path: Path) -> tuple[Any, dict[str, Any]]:
    import onnx

    if not path.is_file():
        raise ConfigError(f"{path}: no such model file")
    try:
        proto = onnx.load(str(path))
    except Exception as exc:  # protobuf's DecodeError and onnx's own errors
        raise ConfigError(f"{path}: not a readable ONNX file ({exc})") from None
    props = {p.key: p.value for p in proto.metadata_props}
    if "classes" not in props or "anchors_px" not in props:
        raise ConfigError(f"{path}: no classes/anchors_px metadata (not exported by hil detector export)")
    dims = proto.graph.input[0].type.tensor_type.shape.dim
    meta = {
        "classes": json.loads(props["classes"]),
        "anchors_px": json.loads(props["anchors_px"]),
        "imgsz": int(dims[-1].dim_value),
    }
    return proto, meta


def torch_from_onnx(path: Path) -> Any:
    """A YoloV5 (torch, eval mode) holding an exported file's weights, for same-model comparisons.

    The exporter folds each BatchNorm into its convolution; the rebuilt model keeps the folded kernel and
    moves the folded bias into a BatchNorm set to the identity (mean 0, variance 1 - eps, scale 1).
    """
    import torch
    from onnx import numpy_helper

    from hil.learn.detector.model import YoloV5

    proto, meta = _read_exported(path)
    inits = {i.name: numpy_helper.to_array(i).astype(np.float32) for i in proto.graph.initializer}

    def tensor(name: str) -> Any:
        arr = inits.get(name, inits.get(name + "_fp16"))
        if arr is None:
            raise ConfigError(f"{path}: initializer {name!r} not found")
        return torch.from_numpy(arr.copy())

    model = YoloV5(len(meta["classes"]), meta["anchors_px"])
    modules = dict(model.named_modules())
    seen = 0
    with torch.no_grad():
        for node in proto.graph.node:
            if node.op_type != "Conv":
                continue
            # Scope "/b2/m/m.0/cv1/conv/Conv" is module b2.m.0.cv1.conv: a container's child repeats its name.
            parts: list[str] = []
            for part in node.name.strip("/").split("/")[:-1]:
                if parts and part.startswith(parts[-1] + "."):
                    parts[-1] = part
                else:
                    parts.append(part)
            name = ".".join(parts)
            conv = modules.get(name)
            if not isinstance(conv, torch.nn.Conv2d):
                raise ConfigError(f"{path}: Conv node {node.name!r} has no matching module {name!r}")
            conv.weight.copy_(tensor(node.input[1]))
            bias = tensor(node.input[2])
            if conv.bias is not None:
                conv.bias.copy_(bias)
            else:
                bn = modules[name.rsplit(".", 1)[0] + ".bn"]
                if not isinstance(bn, torch.nn.BatchNorm2d):
                    raise ConfigError(f"{path}: {name} is not followed by a BatchNorm")
                bn.weight.fill_(1.0)
                bn.bias.copy_(bias)
                bn.running_mean.zero_()  # type: ignore[union-attr]
                bn.running_var.fill_(1.0 - bn.eps)  # type: ignore[union-attr]
            seen += 1
    n_convs = sum(isinstance(m, torch.nn.Conv2d) for m in model.modules())
    if seen != n_convs:
        raise ConfigError(f"{path}: {seen} Conv nodes for a model with {n_convs} convolutions")
    return model.eval()
