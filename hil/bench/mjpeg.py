"""Virtual cameras served as MJPEG over HTTP (multipart/x-mixed-replace), the way many IP cameras stream.

`MjpegServer(port)` serves `/stream.mjpg` (every published frame, as JPEG parts) and `/snapshot.jpg` (the
latest frame) on 127.0.0.1. The daemon reads it exactly like a real camera:
`cv2.VideoCapture("http://127.0.0.1:PORT/stream.mjpg")` (OpenCV's FFMPEG backend, mpjpeg demuxer). A
stream is stalled by just not publishing; `drop_clients()` cuts every connection, as a camera reboot does.
`VehicleCameraStreams` serves every vehicle of a lockstep bench this way, rendered by its bench camera,
either from the bench loop (`tick()`) or from a thread of its own beside a real-time bench (`start()`,
what `hil autopilot --camera-port` does), so that rendering never holds up the physics.
"""

from __future__ import annotations

import logging
import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import NDArray

from hil.errors import ConfigError

if TYPE_CHECKING:
    from hil.lockstep import LockstepWorld
    from hil.sim.camera import BenchCamera

log = logging.getLogger(__name__)
BOUNDARY = "hilframe"


class _Handler(BaseHTTPRequestHandler):
    server: _Server

    def log_message(self, format: str, *args: Any) -> None:
        log.debug("mjpeg %s: " + format, self.address_string(), *args)

    def do_GET(self) -> None:
        hub = self.server.hub
        path = self.path.split("?", 1)[0]
        if path == "/snapshot.jpg":
            jpeg, _ = hub.latest()
            if jpeg is None:
                self.send_error(503, "no frame yet")
                return
            self._headers("image/jpeg", len(jpeg))
            self.wfile.write(jpeg)
            return
        if path != "/stream.mjpg":
            self.send_error(404, "try /stream.mjpg or /snapshot.jpg")
            return
        self.send_response(200)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        self.send_header("Cache-Control", "no-cache, private")
        self.send_header("Pragma", "no-cache")
        self.end_headers()
        hub.register(self.connection)
        seq = -1
        try:
            while not hub.closed:
                jpeg, seq = hub.wait_newer(seq, timeout_s=0.5)
                if jpeg is None:
                    continue
                head = f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n"
                self.wfile.write(head.encode())
                self.wfile.write(jpeg)
                self.wfile.write(b"\r\n")
                self.wfile.flush()
        except (BrokenPipeError, ConnectionResetError, OSError):
            return  # the client went away, or drop_clients() cut it
        finally:
            hub.unregister(self.connection)

    def _headers(self, ctype: str, length: int) -> None:
        self.send_response(200)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(length))
        self.end_headers()


class _Hub:
    """The latest JPEG and a condition the stream handlers wait on."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.jpeg: bytes | None = None
        self.seq = 0
        self.closed = False
        self.conns: set[socket.socket] = set()

    def publish(self, jpeg: bytes) -> None:
        with self.cond:
            self.jpeg = jpeg
            self.seq += 1
            self.cond.notify_all()

    def latest(self) -> tuple[bytes | None, int]:
        with self.cond:
            return self.jpeg, self.seq

    def wait_newer(self, seq: int, timeout_s: float) -> tuple[bytes | None, int]:
        with self.cond:
            if self.seq == seq or self.jpeg is None:
                self.cond.wait(timeout_s)
            if self.seq == seq or self.jpeg is None:
                return None, seq
            return self.jpeg, self.seq

    def register(self, conn: socket.socket) -> None:
        with self.cond:
            self.conns.add(conn)

    def unregister(self, conn: socket.socket) -> None:
        with self.cond:
            self.conns.discard(conn)


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    hub: _Hub


class MjpegServer:
    """One virtual camera's MJPEG stream on 127.0.0.1:port (port 0 picks a free one)."""

    def __init__(self, port: int = 0, host: str = "127.0.0.1", jpeg_quality: int = 85) -> None:
        if not 0 <= port <= 65535:
            raise ConfigError(f"mjpeg port {port}: expected 0..65535")
        if not 1 <= jpeg_quality <= 100:
            raise ConfigError(f"mjpeg jpeg_quality {jpeg_quality}: expected 1..100")
        try:
            self._server = _Server((host, port), _Handler)
        except OSError as exc:
            raise ConfigError(f"mjpeg {host}:{port}: cannot listen ({exc.strerror})") from None
        self._server.hub = _Hub()
        self.host = host
        self.quality = jpeg_quality
        self._thread = threading.Thread(target=self._server.serve_forever, name=f"mjpeg-{port}", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self._server.server_address[1])

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("", "0.0.0.0") else self.host
        return f"http://{host}:{self.port}/stream.mjpg"

    @property
    def clients(self) -> int:
        hub = self._server.hub
        with hub.cond:
            return len(hub.conns)

    def publish(self, frame_bgr: NDArray[np.uint8]) -> None:
        """Encode a BGR frame and hand it to every connected client."""
        ok, buf = cv2.imencode(".jpg", frame_bgr, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:
            raise ConfigError(f"mjpeg: cannot encode a frame of shape {frame_bgr.shape}")
        self._server.hub.publish(buf.tobytes())

    def drop_clients(self) -> None:
        """Cut every open stream (a camera reboot, a cable pulled); new connections are still accepted."""
        hub = self._server.hub
        with hub.cond:
            conns = list(hub.conns)
        for c in conns:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                continue

    def close(self) -> None:
        """Stop serving and cut clients (idempotent)."""
        hub = self._server.hub
        if hub.closed:
            return
        hub.closed = True
        with hub.cond:
            hub.cond.notify_all()
        self.drop_clients()
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(5.0)

    def __enter__(self) -> MjpegServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class VehicleCameraStreams:
    """One MJPEG stream per vehicle of a lockstep bench, rendered from its camera at rate_hz of sim time.

    Call `tick()` after bench steps (cheap when no frame is due); each vehicle's stream URL is in `urls`.
    """

    def __init__(
        self,
        bench: LockstepWorld,
        camera: BenchCamera,
        rate_hz: float = 15.0,
        base_port: int = 0,
        host: str = "127.0.0.1",
    ) -> None:
        if not 0 < rate_hz <= 120:
            raise ConfigError(f"camera rate_hz {rate_hz}: expected 0 < rate <= 120")
        self.bench = bench
        self.camera = camera
        self.period_s = 1.0 / rate_hz
        self.render_errors = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.servers: dict[int, MjpegServer] = {}
        try:
            for i, sysid in enumerate(sorted(bench.vehicles)):
                self.servers[sysid] = MjpegServer(base_port + i if base_port else 0, host)
        except ConfigError:
            self.close()
            raise
        self._next_s = 0.0
        self.frames = 0

    @property
    def urls(self) -> dict[int, str]:
        return {sysid: s.url for sysid, s in self.servers.items()}

    def tick(self) -> bool:
        """Render and publish every vehicle's view if a frame is due at the bench's sim time."""
        if self.bench.t_s + 1e-9 < self._next_s:
            return False
        from hil.sim.camera import render_vehicle_view

        for sysid, server in self.servers.items():
            server.publish(render_vehicle_view(self.bench, sysid, self.camera).image_bgr)
        self.frames += 1
        self._next_s += self.period_s
        if self._next_s <= self.bench.t_s:
            # Rendering fell behind (a busy machine): skip the missed frames rather than burst them.
            self._next_s = self.bench.t_s + self.period_s
        return True

    def start(self, speedup: float = 1.0) -> VehicleCameraStreams:
        """Render from a thread of its own while another thread steps the bench at `speedup` x real time.

        The renderer reads each vehicle's truth, a frozen snapshot the physics replaces every step, so it
        needs no lock and never delays a physics step.
        """
        if not speedup > 0:
            raise ConfigError(f"camera speedup {speedup}: must be > 0")
        if self._thread is not None:
            return self

        def run() -> None:
            errors = 0
            while not self._stop.is_set():
                try:
                    rendered = self.tick()
                except Exception:
                    errors += 1
                    if errors == 1:
                        log.exception("camera: rendering failed (further failures are counted)")
                    self.render_errors = errors
                    rendered = False
                if not rendered:
                    due_s = (self._next_s - self.bench.t_s) / speedup
                    self._stop.wait(min(max(due_s, 0.001), self.period_s))

        self._thread = threading.Thread(target=run, name="camera-render", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        for s in self.servers.values():
            s.close()
