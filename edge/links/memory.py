"""An in-memory datagram pipe: the virtual twin of a UDP link, used by the lockstep bench and the tests."""

from __future__ import annotations

from collections import deque


class PipeEnd:
    """One end of a MemoryPipe: `send` puts a datagram in the peer's inbox, `drain` takes ours."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._inbox: deque[bytes] = deque()
        self.peer: PipeEnd | None = None
        self.closed = False
        self.sent_datagrams = 0

    def send(self, data: bytes) -> None:
        # A closed pipe drops datagrams like an unplugged radio: the sender cannot tell.
        if self.closed or self.peer is None or self.peer.closed:
            return
        self.sent_datagrams += 1
        self.peer._inbox.append(bytes(data))

    def drain(self) -> list[bytes]:
        out = list(self._inbox)
        self._inbox.clear()
        return out

    def pending(self) -> int:
        return len(self._inbox)

    def close(self) -> None:
        self.closed = True
        self._inbox.clear()


class MemoryPipe:
    """Two connected ends, `a` and `b`."""

    def __init__(self, name: str = "pipe") -> None:
        self.a = PipeEnd(f"{name}.a")
        self.b = PipeEnd(f"{name}.b")
        self.a.peer = self.b
        self.b.peer = self.a
