"""Detector evaluation with pycocotools: mAP50 and mAP50-95 per split and per class.

Predictions go through the same letterbox and NMS as the edge runtime (`edge.perception.postprocess`), at
the reference's validation thresholds (confidence 0.001, IoU 0.65), so the figures describe the deployed
pipeline. A predictor is any callable image -> detections: torch eager or an ONNX file through onnxruntime.
"""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from edge.perception.postprocess import RawDetection, letterbox, postprocess, to_blob
from hil.errors import ConfigError
from hil.sim.camera import CLASS_NAMES

Predictor = Callable[[NDArray[np.uint8]], list[RawDetection]]
VAL_CONF = 0.001
VAL_IOU = 0.65


@dataclass(frozen=True, slots=True)
class SplitMetrics:
    """COCO AP on one split: all classes (mean over classes with objects) and each class."""

    split: str
    images: int
    objects: int
    map50: float
    map50_95: float
    per_class: dict[str, tuple[float, float]]  # class -> (AP50, AP50-95); -1 when the split has none

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def torch_predictor(model: Any, imgsz: int, conf: float = VAL_CONF, iou: float = VAL_IOU) -> Predictor:
    """A predictor running a YoloV5 module in eval mode (torch is imported only here)."""
    import torch

    model.eval()

    def run(img: NDArray[np.uint8]) -> list[RawDetection]:
        canvas, lb = letterbox(img, imgsz)
        with torch.no_grad():
            pred = model(torch.from_numpy(to_blob(canvas)))[0].numpy()
        return postprocess(pred, lb, conf, iou)

    return run


def onnx_predictor(path: Path, imgsz: int, conf: float = VAL_CONF, iou: float = VAL_IOU) -> Predictor:
    """A predictor running an exported model through onnxruntime on the CPU, one thread."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    if not path.is_file():
        raise ConfigError(f"{path}: no such model file")
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    name, exported_at = sess.get_inputs()[0].name, sess.get_inputs()[0].shape[-1]
    if exported_at != imgsz:
        raise ConfigError(
            f"{path}: exported for {exported_at} x {exported_at} input, not --imgsz {imgsz} "
            "(export it again at that size, or score its .safetensors)"
        )

    def run(img: NDArray[np.uint8]) -> list[RawDetection]:
        canvas, lb = letterbox(img, imgsz)
        pred = sess.run(None, {name: to_blob(canvas)})[0][0]
        return postprocess(pred, lb, conf, iou)

    return run


def evaluate(
    predictor: Predictor, root: Path, split: str, max_images: int | None = None, progress: bool = False
) -> SplitMetrics:
    """Run predictor over a written split and score it against annotations/SPLIT.json."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    ann_path = root / "annotations" / f"{split}.json"
    if not ann_path.is_file():
        raise ConfigError(f"{ann_path}: no annotations for split {split!r} (write the dataset first)")
    data = json.loads(ann_path.read_text())
    images = data["images"][:max_images] if max_images else data["images"]
    ids = {im["id"] for im in images}
    data["images"] = images
    data["annotations"] = [a for a in data["annotations"] if a["image_id"] in ids]
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools reports progress on stdout
        gt = COCO()
        gt.dataset = data
        gt.createIndex()
    results: list[dict[str, Any]] = []
    seq: Any = images
    if progress:
        from tqdm import tqdm

        seq = tqdm(images, desc=f"eval {split}", unit="img")
    for im in seq:
        img = cv2.imread(str(root / "images" / im["file_name"]), cv2.IMREAD_COLOR)
        if img is None:
            raise ConfigError(f"{root / 'images' / im['file_name']}: OpenCV cannot read this image")
        for d in predictor(np.asarray(img, dtype=np.uint8)):
            x1, y1, x2, y2 = d.box_xyxy_px
            results.append(
                {
                    "image_id": im["id"],
                    "category_id": d.class_index + 1,
                    "bbox": [x1, y1, x2 - x1, y2 - y1],
                    "score": d.score,
                }
            )
    per_class = {n: (-1.0, -1.0) for n in CLASS_NAMES}
    n_obj = len(data["annotations"])
    if not results or not n_obj:
        # pycocotools' loadRes([]) raises IndexError: no detections scores 0 on every class with objects.
        present = {CLASS_NAMES[a["category_id"] - 1] for a in data["annotations"]}
        per_class = {n: ((0.0, 0.0) if n in present else (-1.0, -1.0)) for n in CLASS_NAMES}
        return SplitMetrics(split, len(images), n_obj, 0.0, 0.0, per_class)
    with contextlib.redirect_stdout(io.StringIO()):
        dt = gt.loadRes(results)
        ev = COCOeval(gt, dt, "bbox")
        ev.params.imgIds = sorted(ids)
        ev.evaluate()
        ev.accumulate()
    prec = ev.eval["precision"]  # (iou thresholds, recall, classes, area ranges, max dets)
    ap50s, aps = [], []
    for k, cat_id in enumerate(ev.params.catIds):
        p_all = prec[:, :, k, 0, -1]
        if (p_all > -1).sum() == 0:
            continue
        ap = float(p_all[p_all > -1].mean())
        p50 = prec[0, :, k, 0, -1]
        ap50 = float(p50[p50 > -1].mean()) if (p50 > -1).any() else 0.0
        per_class[CLASS_NAMES[cat_id - 1]] = (ap50, ap)
        ap50s.append(ap50)
        aps.append(ap)
    return SplitMetrics(
        split,
        len(images),
        n_obj,
        float(np.mean(ap50s)) if ap50s else 0.0,
        float(np.mean(aps)) if aps else 0.0,
        per_class,
    )
