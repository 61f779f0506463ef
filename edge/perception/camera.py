"""Camera sources through cv2.VideoCapture (device index, device path, file, RTSP or HTTP URL) and back-off.

A source is named by one string in the config: "0" or "/dev/video0" (a V4L2 device), a file path, or an
rtsp://, http:// or https:// URL (an IP camera or the bench's MJPEG stream). `parse_source` checks it at
start; opening and reading happen in the capture thread, where a failure means "reopen after a back-off",
never an exception into the daemon.

Frames the detector will not look at (a paced detector, `[perception] max_rate_hz` or `cpu_budget`) are
taken off the stream without decoding them where the stream allows it (`FrameSource.skip`): an MJPEG
stream or file (the bench's camera, most IP cameras' HTTP stream) is read as its JPEG packets, each
decoded only when it is read; a V4L2 device hands over its buffer without the colour conversion (an
MJPEG webcam's decode). Other codecs (H.264 over RTSP) code frames against earlier ones: every frame is
still decoded, as before.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from edge.perception.types import FrameError, PerceptionConfigError

URL_SCHEMES = ("rtsp", "rtsps", "http", "https")
#: Codecs whose every frame stands alone (FOURCC), so a frame can be skipped without decoding it.
INTRA_ONLY_FOURCC = frozenset({"MJPG"})


@dataclass(frozen=True, slots=True)
class SourceSpec:
    """A parsed camera source: kind is 'device', 'file' or 'url'."""

    kind: str
    target: int | str

    def describe(self) -> str:
        return f"{self.kind} {self.target}"


def parse_source(text: str | int) -> SourceSpec:
    """Check a configured source string; a configuration problem raises PerceptionConfigError."""
    if isinstance(text, int) or (isinstance(text, str) and text.strip().isdigit()):
        index = int(text)
        if index < 0:
            raise PerceptionConfigError(f"camera source {text!r}: a device index must be >= 0")
        return SourceSpec("device", index)
    if not isinstance(text, str) or not text.strip():
        raise PerceptionConfigError(f"camera source {text!r}: expected a device index, a path or a URL")
    s = text.strip()
    if s.lstrip("-").isdigit():
        raise PerceptionConfigError(f"camera source {text!r}: a device index must be >= 0")
    if "://" in s:
        scheme = s.split("://", 1)[0].lower()
        if scheme not in URL_SCHEMES:
            raise PerceptionConfigError(
                f"camera source {text!r}: unsupported URL scheme {scheme!r} "
                f"(expected {', '.join(URL_SCHEMES)})"
            )
        if not s.split("://", 1)[1]:
            raise PerceptionConfigError(f"camera source {text!r}: the URL has no host")
        return SourceSpec("url", s)
    if s.startswith("/dev/"):
        return SourceSpec("device", s)
    path = Path(s)
    if not path.is_file():
        raise PerceptionConfigError(f"camera source {text!r}: no such video file")
    return SourceSpec("file", str(path))


class FrameSource(Protocol):
    """What the capture thread needs from a camera (cv2.VideoCapture or a test double)."""

    def open(self) -> bool: ...

    def read(self) -> tuple[bool, NDArray[np.uint8] | None]:
        """The next frame, decoded (BGR); (False, None) when the stream failed; FrameError when a frame
        came but does not decode."""
        ...

    def skip(self) -> bool:
        """Take the next frame off the stream without decoding it where the stream allows; False when the
        stream failed."""
        ...

    def release(self) -> None: ...


class CvCapture:
    """A FrameSource over cv2.VideoCapture with open and read timeouts (so a stalled stream returns)."""

    def __init__(self, spec: SourceSpec, open_timeout_s: float = 5.0, read_timeout_s: float = 2.0) -> None:
        self.spec = spec
        self.open_timeout_ms = round(open_timeout_s * 1000)
        self.read_timeout_ms = round(read_timeout_s * 1000)
        self._cap: Any = None
        self._lock = threading.Lock()
        self.raw = False
        """Whether the open stream is read as coded packets (decoded only in read())."""

    def open(self) -> bool:
        self.release()
        params = [
            cv2.CAP_PROP_OPEN_TIMEOUT_MSEC,
            self.open_timeout_ms,
            cv2.CAP_PROP_READ_TIMEOUT_MSEC,
            self.read_timeout_ms,
        ]
        # FFMPEG reads files and network streams and honours both timeouts; devices go to V4L2 or the default.
        api = cv2.CAP_ANY if self.spec.kind == "device" else cv2.CAP_FFMPEG
        cap = cv2.VideoCapture(self.spec.target, api, params)
        opened = bool(cap.isOpened())
        # FFMPEG's raw mode (CAP_PROP_FORMAT -1) hands over the coded packet: a JPEG, decoded in read()
        # only. It is one-way for the capture, and set only where every packet is a whole frame.
        self.raw = opened and api == cv2.CAP_FFMPEG and fourcc(cap) in INTRA_ONLY_FOURCC
        if self.raw:
            self.raw = bool(cap.set(cv2.CAP_PROP_FORMAT, -1))
        with self._lock:
            self._cap = cap
        return opened

    def read(self) -> tuple[bool, NDArray[np.uint8] | None]:
        cap = self._cap
        if cap is None:
            return False, None
        ok, frame = cap.read()
        if not ok or frame is None:
            return False, None
        if not self.raw:
            return True, frame
        image = cv2.imdecode(frame, cv2.IMREAD_COLOR)
        if image is None:
            raise FrameError(
                f"frame: a JPEG packet of {frame.size} bytes from {self.spec.describe()} does not decode"
            )
        return True, image.astype(np.uint8, copy=False)

    def skip(self) -> bool:
        cap = self._cap
        # In raw mode grab() reads the packet only; on V4L2 it dequeues the buffer (retrieve() converts).
        return cap is not None and bool(cap.grab())

    def release(self) -> None:
        with self._lock:
            cap, self._cap = self._cap, None
        if cap is not None:
            cap.release()


def fourcc(cap: Any) -> str:
    """The four-character code of an open capture's codec ("" when the backend does not say)."""
    code = int(cap.get(cv2.CAP_PROP_FOURCC))
    return code.to_bytes(4, "little").decode("ascii", "replace").strip("\x00 ") if code > 0 else ""


@dataclass
class Backoff:
    """Exponential back-off between reopen attempts: min_s, doubling, capped at max_s; reset on success."""

    min_s: float = 0.5
    max_s: float = 8.0
    factor: float = 2.0
    _attempt: int = 0

    def __post_init__(self) -> None:
        if not (0 < self.min_s <= self.max_s and math.isfinite(self.max_s)):
            raise PerceptionConfigError(
                f"reopen back-off {self.min_s}..{self.max_s} s: expected 0 < min <= max"
            )
        if self.factor < 1:
            raise PerceptionConfigError(f"reopen back-off factor {self.factor}: expected >= 1")

    def next_delay_s(self) -> float:
        delay = min(self.max_s, self.min_s * self.factor**self._attempt)
        self._attempt += 1
        return delay

    def reset(self) -> None:
        self._attempt = 0
