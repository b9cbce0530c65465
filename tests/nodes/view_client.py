"""A small Foxglove WebSocket protocol client for the view tests (``websockets``, loopback only).

The Foxglove SDK's server negotiates the subprotocol ``foxglove.sdk.v1`` (its successor of
``foxglove.websocket.v1``, same messages); the client offers both. Text messages are JSON with an
``op``; binary server messages: 1 = message data (u32 subscription id, u64 log time, payload),
2 = time (u64), 5 = playback state. Binary client message 3 = playback control request.
"""

from __future__ import annotations

import asyncio
import json
import struct
from dataclasses import dataclass, field
from typing import Any

SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
OP_MESSAGE_DATA, OP_TIME, OP_PLAYBACK_STATE = 1, 2, 5
OP_PLAYBACK_CONTROL = 3


@dataclass
class Session:
    """What a client saw: server info, channels by id, messages by topic, status, playback states."""

    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    messages: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)
    status: list[dict[str, Any]] = field(default_factory=list)
    playback_states: list[tuple[int, int, float, bool, str]] = field(default_factory=list)
    times_ns: list[int] = field(default_factory=list)
    subprotocol: str = ""

    def topics(self) -> dict[str, dict[str, Any]]:
        """Advertised channels by topic."""
        return {c["topic"]: c for c in self.channels.values()}

    def json_messages(self, topic: str) -> list[dict[str, Any]]:
        """Decoded JSON payloads of a topic."""
        return [json.loads(d) for _, d in self.messages.get(topic, [])]


def playback_control(play: bool, speed: float, seek_ns: int | None, request_id: str) -> bytes:
    """A binary playback control request."""
    rid = request_id.encode()
    return struct.pack("<BBfBQI", OP_PLAYBACK_CONTROL, 0 if play else 1, speed, seek_ns is not None,
                       seek_ns or 0, len(rid)) + rid


class Client:
    """Connects, records everything, subscribes to every advertised channel (or a selection)."""

    def __init__(self, port: int, subscribe: bool = True) -> None:
        self.port = port
        self.subscribe = subscribe
        self.session = Session()
        self._subs: dict[int, str] = {}
        self._next_sub = 1
        self.ws: Any = None

    async def __aenter__(self) -> Client:
        import websockets

        self.ws = await websockets.connect(f"ws://127.0.0.1:{self.port}", subprotocols=SUBPROTOCOLS,
                                           max_size=None, open_timeout=20)
        self.session.subprotocol = self.ws.subprotocol or ""
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.ws.close()

    async def _handle_text(self, msg: dict[str, Any]) -> None:
        op = msg.get("op")
        if op == "serverInfo":
            self.session.server_info = msg
        elif op == "advertise":
            new = []
            for ch in msg["channels"]:
                self.session.channels[ch["id"]] = ch
                new.append(ch)
            if self.subscribe and new:
                subs = []
                for ch in new:
                    self._subs[self._next_sub] = ch["topic"]
                    subs.append({"id": self._next_sub, "channelId": ch["id"]})
                    self._next_sub += 1
                await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        elif op == "status":
            self.session.status.append(msg)

    def _handle_binary(self, data: bytes) -> None:
        op = data[0]
        if op == OP_MESSAGE_DATA:
            sub, log_time = struct.unpack_from("<IQ", data, 1)
            self.session.messages.setdefault(self._subs.get(sub, f"?{sub}"), []).append((log_time, bytes(data[13:])))
        elif op == OP_TIME:
            self.session.times_ns.append(struct.unpack_from("<Q", data, 1)[0])
        elif op == OP_PLAYBACK_STATE:
            status, t, speed, seek, n = struct.unpack_from("<BQfBI", data, 1)
            rid = bytes(data[19:19 + n]).decode()
            self.session.playback_states.append((status, t, speed, bool(seek), rid))

    async def run_for(self, seconds: float, until=None) -> Session:
        """Receive for ``seconds`` (or until ``until(session)`` is true)."""
        loop = asyncio.get_running_loop()
        end = loop.time() + seconds
        while loop.time() < end:
            if until is not None and until(self.session):
                break
            try:
                raw = await asyncio.wait_for(self.ws.recv(), timeout=max(0.01, min(0.5, end - loop.time())))
            except TimeoutError:
                continue
            if isinstance(raw, str):
                await self._handle_text(json.loads(raw))
            else:
                self._handle_binary(raw)
        return self.session

    async def send_json(self, msg: dict[str, Any]) -> None:
        """Send a text message."""
        await self.ws.send(json.dumps(msg))

    async def send_binary(self, data: bytes) -> None:
        """Send a binary message."""
        await self.ws.send(data)
