"""A dronecan CAN driver over any python-can bus, without the three bugs of dronecan's own python-can driver.

dronecan 1.0.27's `driver.python_can.PythonCAN` builds the bus itself and needs a 'bitrate' even for buses
that have none (KeyError), calls `flush_tx_buffer()` after every send (NotImplementedError on the virtual
bus) and multiplies the receive timeout by 1000 (a 0.1 s poll waits 100 s). This adapter takes a bus the
caller opened, sends synchronously without flushing, and passes timeouts through in seconds.

Buses that loop a node's own frames back to it (python-can's udp_multicast does) can drop those echoes, as a
real CAN controller would: pass drop_own_echo=True.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Final

import can
from dronecan.driver.common import AbstractDriver, CANFrame, DriverError

# Echoes arrive in send order within milliseconds; this many outstanding frames is far more than a burst.
_ECHO_WINDOW: Final = 1024


class PythonCanDriver(AbstractDriver):  # type: ignore[misc]  # dronecan ships no type information
    """dronecan driver (`dronecan.node.Node(PythonCanDriver(bus), node_id=...)`) over a `can.BusABC`.

    close() shuts the bus down (a dronecan Node's close() closes its driver).
    """

    def __init__(self, bus: can.BusABC, *, drop_own_echo: bool = False, send_timeout_s: float = 0.1) -> None:
        super().__init__()
        if not send_timeout_s > 0:
            raise ValueError(f"PythonCanDriver: send_timeout_s must be positive, got {send_timeout_s!r}")
        self.bus = bus
        self._send_timeout_s = send_timeout_s
        self._drop_own_echo = drop_own_echo
        # Frames sent and not yet echoed: in order (to forget the oldest) and counted (for O(1) lookup).
        self._sent_order: deque[tuple[int, bytes]] = deque()
        self._sent_count: dict[tuple[int, bytes], int] = {}

    def send_frame(self, frame: CANFrame) -> None:
        """Send one frame now; a bus error raises dronecan's DriverError naming the frame and the bus."""
        data = bytes(frame.data)
        msg = can.Message(
            arbitration_id=frame.id,
            is_extended_id=frame.extended,
            is_fd=frame.canfd,
            data=data,
        )
        try:
            self.bus.send(msg, timeout=self._send_timeout_s)
        except can.CanError as exc:
            raise DriverError(
                f"CAN send of frame 0x{frame.id:08x} on {self.bus.channel_info} failed: {exc}"
            ) from exc
        if self._drop_own_echo:
            self._remember((frame.id, data))
        frame.ts_monotonic = time.monotonic()
        frame.ts_real = time.time()
        self._tx_hook(frame)

    def receive(self, timeout: float | None = None) -> CANFrame | None:
        """The next data frame within timeout seconds (None waits forever, 0 polls); None if none came.

        Error frames, remote frames and (with drop_own_echo) this driver's own echoes are skipped.
        """
        deadline = None if timeout is None else time.monotonic() + max(timeout, 0.0)
        while True:
            remaining = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            try:
                msg = self.bus.recv(timeout=remaining)
            except can.CanError as exc:
                raise DriverError(f"CAN receive on {self.bus.channel_info} failed: {exc}") from exc
            if msg is None:
                return None
            if msg.is_error_frame or msg.is_remote_frame:
                continue
            data = bytes(msg.data)
            if self._drop_own_echo and self._is_echo(msg.arbitration_id, data):
                continue
            frame = CANFrame(
                msg.arbitration_id,
                bytearray(data),
                msg.is_extended_id,
                ts_monotonic=time.monotonic(),
                ts_real=msg.timestamp or time.time(),
                canfd=msg.is_fd,
            )
            self._rx_hook(frame)
            return frame

    def _remember(self, key: tuple[int, bytes]) -> None:
        if len(self._sent_order) >= _ECHO_WINDOW:
            self._forget(self._sent_order.popleft())
        self._sent_order.append(key)
        self._sent_count[key] = self._sent_count.get(key, 0) + 1

    def _forget(self, key: tuple[int, bytes]) -> None:
        n = self._sent_count[key] - 1
        if n:
            self._sent_count[key] = n
        else:
            del self._sent_count[key]

    def _is_echo(self, can_id: int, data: bytes) -> bool:
        # DroneCAN frame ids carry the source node id and the tail byte a transfer id, so another node
        # cannot send a frame identical to one of ours unless it has our node id.
        key = (can_id, data)
        if key not in self._sent_count:
            return False
        # Echoes come back in send order, so this one is at or near the head: remove() stops early.
        self._sent_order.remove(key)
        self._forget(key)
        return True

    def close(self) -> None:
        """Shut the bus down (idempotent, as python-can's shutdown is)."""
        self.bus.shutdown()
