"""The YOLOv5 detector at the edge: an ONNX model checked against its sha256, run by onnxruntime.

The file is read once, hashed, and the session is built from those same bytes, so what runs is what was
checked. The model's input must be (1, 3, S, S) and its output (1, rows, 5 + classes) with as many classes
as the config names: a model that does not fit is refused at start, never at the first frame.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from edge.perception.postprocess import letterbox, postprocess, to_blob
from edge.perception.types import Detection, FrameError, ModelFileError

_SHA256 = re.compile(r"^[0-9a-f]{64}$")


def read_verified(path: Path, sha256: str) -> bytes:
    """The model file's bytes, after checking them against the sha256 the config names."""
    want = sha256.strip().lower()
    if not _SHA256.match(want):
        raise ModelFileError(f"model sha256 {sha256!r}: expected 64 hex digits")
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ModelFileError(f"model file {path}: no such file") from None
    except OSError as exc:
        raise ModelFileError(f"model file {path}: cannot be read ({exc.strerror})") from None
    got = hashlib.sha256(data).hexdigest()
    if got != want:
        raise ModelFileError(f"model file {path}: sha256 {got} does not match the configured {want}")
    return data


def read_sha256_file(path: Path) -> str:
    """The digest in a `sha256sum`-style file (first field of the first line)."""
    try:
        text = path.read_text().split()
    except OSError as exc:
        raise ModelFileError(f"sha256 file {path}: cannot be read ({exc.strerror})") from None
    if not text or not _SHA256.match(text[0].lower()):
        raise ModelFileError(f"sha256 file {path}: expected a 64-hex-digit digest first, got {text[:1]}")
    return text[0].lower()


class OnnxDetector:
    """Letterbox, onnxruntime inference, NMS; one call per frame (not thread-safe: one thread uses it)."""

    def __init__(
        self,
        path: Path,
        sha256: str,
        class_names: tuple[str, ...],
        *,
        conf_threshold: float = 0.25,
        iou_threshold: float = 0.45,
        threads: int = 1,
    ) -> None:
        import onnxruntime as ort

        data = read_verified(path, sha256)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        try:
            self._session = ort.InferenceSession(data, opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises several unrelated types for a bad file
            raise ModelFileError(f"model file {path}: onnxruntime cannot load it ({exc})") from None
        inputs, outputs = self._session.get_inputs(), self._session.get_outputs()
        shape = inputs[0].shape
        if (
            len(inputs) != 1
            or len(shape) != 4
            or shape[1] != 3
            or shape[2] != shape[3]
            or not isinstance(shape[2], int)
        ):
            raise ModelFileError(f"model file {path}: expected one input (1, 3, S, S), got {shape}")
        out_shape = outputs[0].shape
        if len(out_shape) != 3 or out_shape[2] != 5 + len(class_names):
            raise ModelFileError(
                f"model file {path}: output {out_shape} does not fit {len(class_names)} classes "
                f"(expected (1, rows, {5 + len(class_names)}))"
            )
        self.path = path
        self.input_size = int(shape[2])
        self.class_names = class_names
        self.conf_threshold = conf_threshold
        self.iou_threshold = iou_threshold
        self._input = inputs[0].name

    def raw(self, blob: NDArray[np.float32]) -> NDArray[np.float32]:
        """The model's decoded output for one preprocessed blob (1, 3, S, S)."""
        out = self._session.run(None, {self._input: blob})[0]
        return np.asarray(out[0], dtype=np.float32)

    def detect(self, frame_bgr: NDArray[np.uint8], t_ns: int) -> list[Detection]:
        """Detections in one BGR frame; an unusable frame raises FrameError naming what is wrong."""
        check_frame(frame_bgr)
        canvas, lb = letterbox(frame_bgr, self.input_size)
        found = postprocess(self.raw(to_blob(canvas)), lb, self.conf_threshold, self.iou_threshold)
        return [Detection(t_ns, self.class_names[d.class_index], d.score, d.box_xyxy_px) for d in found]


def check_frame(frame: object, expected_wh: tuple[int, int] | None = None) -> None:
    """Raise FrameError unless frame is a non-empty H x W x 3 uint8 image (of expected_wh when given)."""
    if not isinstance(frame, np.ndarray):
        raise FrameError(f"frame: expected a numpy image, got {type(frame).__name__}")
    if frame.size == 0:
        raise FrameError(f"frame: empty image (shape {frame.shape})")
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise FrameError(f"frame: expected H x W x 3 uint8 (BGR), got shape {frame.shape} {frame.dtype}")
    if expected_wh is not None and (frame.shape[1], frame.shape[0]) != expected_wh:
        raise FrameError(
            f"frame: size {frame.shape[1]}x{frame.shape[0]} differs from the configured "
            f"{expected_wh[0]}x{expected_wh[1]} (the camera geometry would be wrong)"
        )
