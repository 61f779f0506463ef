"""Detector pre- and post-processing shared by the edge runtime and the bench's evaluation: letterbox and NMS.

The model's output is already decoded (boxes in input pixels, sigmoid scores); what is left is the
reference's step: score = objectness x class probability, a confidence threshold, class-aware NMS
(`cv2.dnn.NMSBoxes` on class-offset boxes, the reference's trick to run one NMS for all classes) and the
letterbox undone.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

PAD_VALUE = 114  # the reference's letterbox grey
_CLASS_OFFSET_PX = 4096.0  # larger than any input: boxes of two classes never overlap after the shift


@dataclass(frozen=True, slots=True)
class Letterbox:
    """How an image was fitted into the square input: scale, then padding (left, top) in input pixels."""

    scale: float
    pad_x: float
    pad_y: float
    width_px: int
    height_px: int


@dataclass(frozen=True, slots=True)
class RawDetection:
    """One detection in original image pixels (x1, y1, x2, y2) with its class index and score."""

    class_index: int
    score: float
    box_xyxy_px: tuple[float, float, float, float]


def letterbox(image_bgr: NDArray[np.uint8], size: int) -> tuple[NDArray[np.uint8], Letterbox]:
    """Resize keeping the aspect ratio and pad to size x size with grey, centred as the reference does."""
    h, w = image_bgr.shape[:2]
    scale = min(size / h, size / w)
    nw, nh = round(w * scale), round(h * scale)
    resized = (
        image_bgr if (nw, nh) == (w, h) else cv2.resize(image_bgr, (nw, nh), interpolation=cv2.INTER_LINEAR)
    )
    pad_x, pad_y = (size - nw) / 2, (size - nh) / 2
    top, left = round(pad_y - 0.1), round(pad_x - 0.1)
    canvas = np.asarray(
        cv2.copyMakeBorder(
            resized,
            top,
            size - nh - top,
            left,
            size - nw - left,
            cv2.BORDER_CONSTANT,
            value=(PAD_VALUE, PAD_VALUE, PAD_VALUE),
        ),
        dtype=np.uint8,
    )
    return canvas, Letterbox(scale, float(left), float(top), w, h)


def to_blob(canvas_bgr: NDArray[np.uint8]) -> NDArray[np.float32]:
    """HWC BGR uint8 -> NCHW RGB float32 in [0, 1], batch 1."""
    rgb = canvas_bgr[:, :, ::-1].transpose(2, 0, 1)
    return (np.ascontiguousarray(rgb, dtype=np.float32) / np.float32(255.0))[None]


def postprocess(
    pred: NDArray[np.float32],
    lb: Letterbox,
    conf_threshold: float = 0.25,
    iou_threshold: float = 0.45,
    max_detections: int = 300,
) -> list[RawDetection]:
    """Decoded rows (n, 5 + nc) for one image -> detections in original pixels, best first."""
    if pred.ndim != 2 or pred.shape[1] < 6:
        raise ValueError(f"detector output: expected (rows, 5 + classes), got shape {pred.shape}")
    obj = pred[:, 4]
    keep = obj > conf_threshold
    rows = pred[keep]
    if not len(rows):
        return []
    cls_scores = rows[:, 5:] * rows[:, 4:5]
    cls = cls_scores.argmax(1)
    score = cls_scores[np.arange(len(rows)), cls]
    keep = score > conf_threshold
    rows, cls, score = rows[keep], cls[keep], score[keep]
    if not len(rows):
        return []
    xywh = np.empty((len(rows), 4), dtype=np.float32)
    xywh[:, 0] = rows[:, 0] - rows[:, 2] / 2 + cls * _CLASS_OFFSET_PX
    xywh[:, 1] = rows[:, 1] - rows[:, 3] / 2
    xywh[:, 2:] = rows[:, 2:4]
    kept = cv2.dnn.NMSBoxes(xywh.tolist(), score.astype(float).tolist(), conf_threshold, iou_threshold)
    idx = np.asarray(kept, dtype=np.int64).reshape(-1)[:max_detections]
    out = []
    for i in idx:
        cx, cy, bw, bh = (float(v) for v in rows[i, :4])
        x1 = (cx - bw / 2 - lb.pad_x) / lb.scale
        y1 = (cy - bh / 2 - lb.pad_y) / lb.scale
        x2 = (cx + bw / 2 - lb.pad_x) / lb.scale
        y2 = (cy + bh / 2 - lb.pad_y) / lb.scale
        box = (
            min(max(x1, 0.0), lb.width_px),
            min(max(y1, 0.0), lb.height_px),
            min(max(x2, 0.0), lb.width_px),
            min(max(y2, 0.0), lb.height_px),
        )
        out.append(RawDetection(int(cls[i]), float(score[i]), box))
    return out
