"""A Foxglove WebSocket client for the tests: the `websockets` package speaking the subprotocol
foxglove-sdk's server serves (`foxglove.sdk.v1`), decoding each message by its channel's schema (JSON, or
protobuf from the FileDescriptorSet the server advertises, with google.protobuf)."""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory

from edge.live.view import SUBPROTOCOL

MESSAGE_DATA = 0x01  # server binary opcode: op u8, subscription id u32, log time u64 (little-endian), payload


@dataclass
class Channel:
    id: int
    topic: str
    encoding: str
    schema_name: str
    schema_encoding: str
    schema: str

    def decode(self, payload: bytes) -> dict[str, Any]:
        if self.encoding == "json":
            return dict(json.loads(payload))
        assert self.encoding == "protobuf", self.encoding
        fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(self.schema))
        pool = descriptor_pool.DescriptorPool()
        for f in fds.file:
            pool.Add(f)
        cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(self.schema_name))
        msg = cls.FromString(payload)
        return dict(json_format.MessageToDict(msg, preserving_proto_field_name=True))


@dataclass
class Received:
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[str, Channel] = field(default_factory=dict)  # by topic
    messages: dict[str, list[tuple[int, dict[str, Any]]]] = field(default_factory=dict)  # topic -> (t, msg)

    def of(self, topic: str) -> list[dict[str, Any]]:
        return [m for _, m in self.messages.get(topic, [])]


async def watch(
    url: str,
    topics: Iterable[str],
    *,
    seconds: float,
    min_messages: int = 1,
    connect_timeout_s: float = 10.0,
) -> Received:
    """Connect, read serverInfo and the advertisements, subscribe to `topics` as they are advertised, and
    collect their decoded messages for `seconds` (or until every topic has `min_messages`)."""
    want = set(topics)
    got = Received()
    by_sub: dict[int, Channel] = {}
    deadline = time.monotonic() + connect_timeout_s
    while True:
        try:
            ws = await websockets.connect(url, subprotocols=[websockets.Subprotocol(SUBPROTOCOL)])
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.05)
    async with ws:
        assert ws.subprotocol == SUBPROTOCOL
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            if all(len(got.messages.get(t, [])) >= min_messages for t in want):
                break
            try:
                raw = await asyncio.wait_for(ws.recv(), left)
            except (TimeoutError, websockets.ConnectionClosed):
                break  # the time is up, or the server went (the run is over)
            if isinstance(raw, str):
                doc = json.loads(raw)
                if doc["op"] == "serverInfo":
                    got.server_info = doc
                elif doc["op"] == "advertise":
                    subs = []
                    for c in doc["channels"]:
                        ch = Channel(
                            c["id"],
                            c["topic"],
                            c["encoding"],
                            c["schemaName"],
                            c.get("schemaEncoding", ""),
                            c["schema"],
                        )
                        got.channels[ch.topic] = ch
                        if ch.topic in want:
                            sub_id = len(by_sub) + 1
                            by_sub[sub_id] = ch
                            subs.append({"id": sub_id, "channelId": ch.id})
                    if subs:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            op, sub_id, log_time = struct.unpack_from("<BIQ", raw)
            if op != MESSAGE_DATA or sub_id not in by_sub:
                continue
            ch = by_sub[sub_id]
            got.messages.setdefault(ch.topic, []).append((log_time, ch.decode(bytes(raw[13:]))))
    return got
