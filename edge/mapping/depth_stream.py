"""Depth frames over HTTP: 16-bit PNG parts in a multipart/x-mixed-replace stream, like an MJPEG camera.

The wire format (what `hil.bench.depth_stream.DepthStreamServer` serves at `/depth`): each part is

    --depthframe
    Content-Type: image/png
    Content-Length: N
    X-Depth-Scale-M: 0.001
    <blank line>
    N bytes: a single-channel 16-bit PNG, depth along the optical axis in units of X-Depth-Scale-M
    (0: no data; at or beyond the camera's max_m: no return within it)

`encode_depth_png` / `decode_depth_png` are the two ends. `HttpDepthSource` is the daemon's
`edge.service.mapservice.DepthSource` for it: a thread reads the stream (reconnecting with back-off when
it drops) and keeps the newest frame, stamped with the daemon's clock at reception; `poll()` takes it
without waiting. A part that is not a 16-bit single-channel PNG is dropped and counted (`bad_parts`);
the frame's size is checked later against the configured camera (`edge.mapping.scans.depth_batch`).
"""

from __future__ import annotations

import http.client
import logging
import threading
import time
import urllib.parse
from collections.abc import Callable
from typing import Final

import cv2
import numpy as np

from edge.mapping.scans import DepthFrame

log = logging.getLogger(__name__)

BOUNDARY: Final = "depthframe"
SCALE_M: Final = 0.001  # millimetres: 65.535 m at most


def encode_depth_png(depth_m: np.ndarray, width_px: int, height_px: int) -> bytes:
    """Depth in metres (NaN, inf, negative or beyond 65.5 m: 0, no data) as a 16-bit PNG of mm."""
    d = np.asarray(depth_m, dtype=np.float64).reshape(height_px, width_px)
    ok = np.isfinite(d) & (d > 0.0) & (d < 65535 * SCALE_M)
    mm = np.where(ok, np.round(np.where(ok, d, 0.0) / SCALE_M), 0).astype(np.uint16)
    good, png = cv2.imencode(".png", mm)
    if not good:  # pragma: no cover - OpenCV encodes any uint16 image
        raise ValueError("OpenCV could not encode the depth frame as PNG")
    return png.tobytes()


def decode_depth_png(data: bytes, scale_m: float = SCALE_M) -> np.ndarray | None:
    """(H, W) float32 metres from a 16-bit single-channel PNG; None when the bytes are not one."""
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint16 or img.ndim != 2:
        return None
    out: np.ndarray = img.astype(np.float32) * np.float32(scale_m)
    return out


class HttpDepthSource:
    """The newest depth frame of an HTTP depth stream; see the module docstring."""

    def __init__(
        self,
        url: str,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        *,
        reconnect_min_s: float = 0.25,
        reconnect_max_s: float = 5.0,
        timeout_s: float = 2.0,
    ) -> None:
        parts = urllib.parse.urlsplit(url)
        if parts.scheme != "http" or not parts.hostname or parts.port is None:
            raise ValueError(f"{url!r}: expected http://HOST:PORT/PATH")
        self.url = url
        self._host, self._port = parts.hostname, parts.port
        self._path = parts.path or "/"
        self._clock = clock_ns
        self._min_s, self._max_s, self._timeout_s = reconnect_min_s, reconnect_max_s, timeout_s
        self._latest: DepthFrame | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.frames = 0
        self.bad_parts = 0
        self.reconnects = 0
        self._thread = threading.Thread(target=self._run, name="edge-depth", daemon=True)
        self._thread.start()

    def poll(self) -> DepthFrame | None:
        with self._lock:
            frame, self._latest = self._latest, None
        return frame

    def close(self) -> None:
        self._stop.set()
        self._thread.join(self._timeout_s + 1.0)

    def _run(self) -> None:
        backoff = self._min_s
        while not self._stop.is_set():
            try:
                self._read_stream()
                backoff = self._min_s
            except (OSError, http.client.HTTPException, ValueError) as exc:
                log.debug("depth stream %s: %s", self.url, exc)
            if self._stop.wait(backoff):
                return
            backoff = min(self._max_s, 2.0 * backoff)
            self.reconnects += 1

    def _read_stream(self) -> None:
        conn = http.client.HTTPConnection(self._host, self._port, timeout=self._timeout_s)
        try:
            conn.request("GET", self._path)
            resp = conn.getresponse()
            if resp.status != 200:
                raise ValueError(f"HTTP {resp.status} {resp.reason}")
            while not self._stop.is_set():
                headers = _part_headers(resp)
                if headers is None:
                    return  # the server ended the stream
                length = int(headers.get("content-length", "-1"))
                if length < 0:
                    raise ValueError("a part without Content-Length")
                data = resp.read(length)
                if len(data) != length:
                    return  # cut mid-part
                scale = float(headers.get("x-depth-scale-m", SCALE_M))
                depth = decode_depth_png(data, scale)
                if depth is None:
                    self.bad_parts += 1
                    continue
                h, w = depth.shape
                frame = DepthFrame(self._clock(), w, h, depth.reshape(-1))
                with self._lock:
                    self._latest = frame
                self.frames += 1
        finally:
            conn.close()


def _part_headers(resp: http.client.HTTPResponse) -> dict[str, str] | None:
    """The next part's headers (lower-case names), after its boundary line; None at the end."""
    line = b""
    while line.strip() != f"--{BOUNDARY}".encode():
        line = resp.readline()
        if not line:
            return None
        if line.strip() == f"--{BOUNDARY}--".encode():
            return None
    headers: dict[str, str] = {}
    while True:
        line = resp.readline()
        if not line:
            return None
        text = line.decode("latin-1").strip()
        if not text:
            return headers
        name, _, value = text.partition(":")
        headers[name.strip().lower()] = value.strip()
