"""The bench's depth camera served over HTTP, as the daemon reads it (`edge.mapping.depth_stream`).

`DepthStreamServer(port)` serves `/depth` on 127.0.0.1: every published frame as a 16-bit PNG part of a
multipart/x-mixed-replace stream (millimetres along the optical axis, 0: no data; the wire format is
in `edge.mapping.depth_stream`). A frame rendered by `hil.sim.depth.DepthRenderer` is `publish`ed; a
client that connects gets the frames published after it connected. `drop_clients()` cuts every
connection, as a camera reboot does. Not yet wired into `hil autopilot` / process-mode runs: a bench
that renders depth publishes into it.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from edge.mapping.depth_stream import BOUNDARY, SCALE_M, encode_depth_png
from edge.mapping.scans import DepthFrame

log = logging.getLogger(__name__)


class _Handler(BaseHTTPRequestHandler):
    server: _Server

    def log_message(self, format: str, *args: Any) -> None:
        log.debug("depth %s: " + format, self.address_string(), *args)

    def do_GET(self) -> None:
        if self.path.split("?", 1)[0] != "/depth":
            self.send_error(404, "the depth stream is /depth")
            return
        self.send_response(200)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        self.send_header("Cache-Control", "no-cache")
        self.end_headers()
        srv = self.server
        with srv.cond:
            srv.conns.add(self.connection)
            seq = srv.seq
        try:
            while not srv.closing:
                last = seq
                with srv.cond:
                    srv.cond.wait_for(lambda: srv.seq != last or srv.closing, timeout=1.0)  # noqa: B023
                    png, seq_now = srv.png, srv.seq
                if png is None or seq_now == seq:
                    continue
                seq = seq_now
                head = (
                    f"--{BOUNDARY}\r\nContent-Type: image/png\r\nContent-Length: {len(png)}\r\n"
                    f"X-Depth-Scale-M: {SCALE_M}\r\n\r\n"
                ).encode()
                self.wfile.write(head + png + b"\r\n")
                self.wfile.flush()
        except OSError:
            pass  # the client went away
        finally:
            with srv.cond:
                srv.conns.discard(self.connection)


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    cond: threading.Condition
    conns: set[socket.socket]
    png: bytes | None
    seq: int
    closing: bool


class DepthStreamServer:
    """See the module docstring."""

    def __init__(self, port: int = 0, host: str = "127.0.0.1") -> None:
        self._server = _Server((host, port), _Handler)
        s = self._server
        s.cond, s.conns, s.png, s.seq, s.closing = threading.Condition(), set(), None, 0, False
        self._thread = threading.Thread(target=s.serve_forever, name="depth-stream", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self._server.server_address[1])

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/depth"

    def publish(self, frame: DepthFrame) -> None:
        png = encode_depth_png(frame.depth_m, frame.width_px, frame.height_px)
        s = self._server
        with s.cond:
            s.png, s.seq = png, s.seq + 1
            s.cond.notify_all()

    def drop_clients(self) -> None:
        s = self._server
        with s.cond:
            conns = list(s.conns)
        for c in conns:
            with contextlib.suppress(OSError):
                c.shutdown(socket.SHUT_RDWR)

    def close(self) -> None:
        s = self._server
        with s.cond:
            s.closing = True
            s.cond.notify_all()
        self.drop_clients()
        s.shutdown()
        s.server_close()
        self._thread.join(2.0)

    def __enter__(self) -> DepthStreamServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
