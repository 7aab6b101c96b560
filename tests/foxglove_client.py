"""A minimal Foxglove WebSocket protocol client (foxglove.sdk.v1, as foxglove.websocket.v1) for the tests."""

from __future__ import annotations

import asyncio
import json
import struct
from typing import Any

import websockets

#: The SDK (foxglove-sdk 0.30) speaks "foxglove.sdk.v1", the successor of "foxglove.websocket.v1".
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01


class FoxgloveClient:
    """Connects, subscribes to every advertised channel, decodes JSON message payloads."""

    def __init__(self, url: str):
        self.url = url
        self.channels: dict[int, dict[str, Any]] = {}
        self.messages: dict[str, list[dict[str, Any]]] = {}
        self.server_info: dict[str, Any] | None = None
        self._subs: dict[int, int] = {}  # subscription id -> channel id

    async def run(self, duration_s: float, stop: asyncio.Event | None = None) -> None:
        async with websockets.connect(self.url, subprotocols=SUBPROTOCOLS) as ws:
            loop = asyncio.get_running_loop()
            end = loop.time() + duration_s
            while loop.time() < end and not (stop is not None and stop.is_set()):
                try:
                    raw = await asyncio.wait_for(ws.recv(), timeout=0.2)
                except TimeoutError:
                    continue
                except websockets.ConnectionClosed:
                    return
                if isinstance(raw, str):
                    await self._control(ws, json.loads(raw))
                else:
                    self._data(raw)

    async def _control(self, ws: Any, msg: dict[str, Any]) -> None:
        if msg.get("op") == "serverInfo":
            self.server_info = msg
        elif msg.get("op") == "advertise":
            new = []
            for ch in msg["channels"]:
                self.channels[ch["id"]] = ch
                sub_id = len(self._subs) + 1
                self._subs[sub_id] = ch["id"]
                new.append({"id": sub_id, "channelId": ch["id"]})
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))

    def _data(self, raw: bytes) -> None:
        if raw[0] != MESSAGE_DATA:
            return
        sub_id, _log_time = struct.unpack_from("<IQ", raw, 1)
        channel = self.channels[self._subs[sub_id]]
        assert channel["encoding"] == "json"
        payload = json.loads(raw[13:])
        self.messages.setdefault(channel["topic"], []).append(payload)

    def schema_of(self, topic: str) -> str:
        return next(c["schemaName"] for c in self.channels.values() if c["topic"] == topic)
