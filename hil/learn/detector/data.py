"""Reading a written dataset split for training: YOLO labels, letterbox, flips, scale and HSV jitter."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from numpy.typing import NDArray

from edge.perception.postprocess import PAD_VALUE
from hil.errors import ConfigError


@dataclass(frozen=True, slots=True)
class Augment:
    """Training-time augmentation; all off for evaluation."""

    flip_lr: float = 0.5
    scale: tuple[float, float] = (0.6, 1.4)
    translate: float = 0.15
    hsv: tuple[float, float, float] = (0.015, 0.6, 0.4)  # the reference's gains: hue, saturation, value


NO_AUGMENT = Augment(flip_lr=0.0, scale=(1.0, 1.0), translate=0.0, hsv=(0.0, 0.0, 0.0))


def read_labels(path: Path) -> NDArray[np.float32]:
    """YOLO txt -> (n, 5) class, cx, cy, w, h; a missing file is an image without objects."""
    if not path.exists():
        return np.zeros((0, 5), np.float32)
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    try:
        arr = np.array(rows, dtype=np.float32).reshape(-1, 5)
    except ValueError:
        raise ConfigError(f"{path}: expected rows of 'class cx cy w h', got {rows[:2]}") from None
    return arr


class SplitImages:
    """The images and labels of one split (root/images/NAME, root/labels/NAME)."""

    def __init__(self, root: Path, split: str) -> None:
        self.image_dir = root / "images" / split
        self.label_dir = root / "labels" / split
        self.files = sorted(self.image_dir.glob("*.jpg"))
        if not self.files:
            raise ConfigError(
                f"{self.image_dir}: no .jpg images (write the dataset first: hil detector dataset)"
            )

    def __len__(self) -> int:
        return len(self.files)

    def load(self, i: int) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        img = cv2.imread(str(self.files[i]), cv2.IMREAD_COLOR)
        if img is None:
            raise ConfigError(f"{self.files[i]}: OpenCV cannot read this image")
        return np.asarray(img, dtype=np.uint8), read_labels(self.label_dir / (self.files[i].stem + ".txt"))


def _hsv_jitter(img: NDArray[np.uint8], gains: tuple[float, float, float], rng: np.random.Generator) -> None:
    r = rng.uniform(-1, 1, 3) * np.asarray(gains) + 1
    hue, sat, val = cv2.split(cv2.cvtColor(img, cv2.COLOR_BGR2HSV))
    x = np.arange(256, dtype=np.float32)
    lut_h = ((x * r[0]) % 180).astype(np.uint8)
    lut_s = np.clip(x * r[1], 0, 255).astype(np.uint8)
    lut_v = np.clip(x * r[2], 0, 255).astype(np.uint8)
    merged = cv2.merge((cv2.LUT(hue, lut_h), cv2.LUT(sat, lut_s), cv2.LUT(val, lut_v)))
    cv2.cvtColor(merged, cv2.COLOR_HSV2BGR, dst=img)


def prepare(
    img: NDArray[np.uint8],
    labels: NDArray[np.float32],
    size: int,
    aug: Augment,
    rng: np.random.Generator,
) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """Letterbox into size x size through one affine warp (with random scale, shift, flip when training).

    Returns the canvas and labels (n, 5) normalised to it; boxes cut to under 30% of their area are dropped.
    """
    h, w = img.shape[:2]
    s = min(size / h, size / w) * rng.uniform(*aug.scale)
    tx = (size - w * s) / 2 + rng.uniform(-aug.translate, aug.translate) * size
    ty = (size - h * s) / 2 + rng.uniform(-aug.translate, aug.translate) * size
    flip = rng.random() < aug.flip_lr
    m = np.array([[-s if flip else s, 0.0, (tx + w * s) if flip else tx], [0.0, s, ty]])
    canvas = np.asarray(
        cv2.warpAffine(
            img, m, (size, size), flags=cv2.INTER_LINEAR, borderValue=(PAD_VALUE, PAD_VALUE, PAD_VALUE)
        ),
        dtype=np.uint8,
    )
    if any(aug.hsv):
        _hsv_jitter(canvas, aug.hsv, rng)
    if not len(labels):
        return canvas, labels
    cx, cy, bw, bh = labels[:, 1] * w, labels[:, 2] * h, labels[:, 3] * w, labels[:, 4] * h
    x1, x2 = cx - bw / 2, cx + bw / 2
    y1, y2 = (cy - bh / 2) * s + ty, (cy + bh / 2) * s + ty
    if flip:
        x1, x2 = m[0, 2] - x2 * s, m[0, 2] - x1 * s
    else:
        x1, x2 = x1 * s + tx, x2 * s + tx
    area0 = (x2 - x1) * (y2 - y1)
    x1c, x2c = np.clip(x1, 0, size), np.clip(x2, 0, size)
    y1c, y2c = np.clip(y1, 0, size), np.clip(y2, 0, size)
    area = (x2c - x1c) * (y2c - y1c)
    keep = (area > 0.3 * np.maximum(area0, 1e-6)) & (x2c - x1c >= 2) & (y2c - y1c >= 2)
    out = np.stack(
        [
            labels[:, 0],
            (x1c + x2c) / 2 / size,
            (y1c + y2c) / 2 / size,
            (x2c - x1c) / size,
            (y2c - y1c) / size,
        ],
        axis=1,
    )[keep]
    return canvas, out.astype(np.float32)


def batches(
    split: SplitImages,
    size: int,
    batch_size: int,
    aug: Augment,
    rng: np.random.Generator,
    *,
    start: int = 0,
) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
    """One epoch of (images (b, 3, size, size) float in 0..1, targets (n, 6) image, class, cx, cy, w, h).

    `start` skips that many batches of this epoch's order (resuming mid-epoch gives the same batches).
    """
    order = rng.permutation(len(split))
    n_batches = math.ceil(len(order) / batch_size)
    for b in range(n_batches):
        # One seed per batch, drawn even for skipped batches, so a resumed epoch augments as the first run.
        seed = int(rng.integers(2**63))
        if b < start:
            continue
        brng = np.random.default_rng(seed)
        idx = order[b * batch_size : (b + 1) * batch_size]
        imgs = []
        targets = []
        for j, i in enumerate(idx):
            img, labels = split.load(int(i))
            canvas, lab = prepare(img, labels, size, aug, brng)
            imgs.append(canvas[:, :, ::-1].transpose(2, 0, 1))
            if len(lab):
                targets.append(np.concatenate([np.full((len(lab), 1), j, np.float32), lab], 1))
        x = torch.from_numpy(np.ascontiguousarray(np.stack(imgs))).float() / 255.0
        t = torch.from_numpy(np.concatenate(targets)) if targets else torch.zeros((0, 6))
        yield x, t
