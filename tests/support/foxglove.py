"""A Foxglove WebSocket client for the tests (the ``websockets`` library's, speaking the SDK's
protocol), and the series of the course's Foxglove layout, read from its file."""

from __future__ import annotations

import json
import re
import socket
import struct
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from websockets.sync.client import ClientConnection, connect

ROOT = Path(__file__).resolve().parents[2]
LAYOUT = ROOT / "course_docs" / "foxglove" / "pidrone-layout.json"
LAYOUT_DRONE = "sim"
# Foxglove's WebSocket protocol goes by two names: foxglove.websocket.v1 (the ws-protocol
# servers and clients) and foxglove.sdk.v1 (foxglove-sdk's, the same protocol renamed). A
# client of both kinds, as Foxglove's app and Lichtblick are, offers both; the SDK takes only
# the second (since foxglove-sdk 0.5 a handshake offering the first alone gets HTTP 400).
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
SUBPROTOCOL = "foxglove.sdk.v1"
RESUBSCRIBE_S = 3.0
MESSAGE_DATA = 0x01  # opcode of a binary message-data frame
_MESSAGE_HEADER = struct.Struct("<BIQ")  # opcode, subscription id, timestamp (ns)


@dataclass(frozen=True)
class Message:
    subscription: int
    timestamp_ns: int
    payload: dict[str, Any]
    arrival: float  # time.monotonic()


@contextmanager
def foxglove_client(
    port: int, receive_buffer: int | None = None, **options: Any
) -> Iterator[FoxgloveClient]:
    """A connection to ``ws://127.0.0.1:port``; ``receive_buffer`` sets its socket's SO_RCVBUF
    (a client that stops reading then stalls its TCP connection soon)."""
    sock = socket.socket()
    if receive_buffer is not None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
    sock.connect(("127.0.0.1", port))
    url = f"ws://127.0.0.1:{port}"
    # Closing a connection the server was still sending on took websockets its whole
    # close_timeout here (10 s by default), waiting for a closing handshake that never ended.
    options.setdefault("close_timeout", 0.5)
    with connect(url, sock=sock, subprotocols=SUBPROTOCOLS, **options) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        yield FoxgloveClient(ws)


@dataclass
class FoxgloveClient:
    """One connection: the server's info, the channels it advertises (and takes off), and the
    messages of this client's subscriptions."""

    ws: ClientConnection
    server_info: dict[str, Any] | None = None
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)  # advertised now, by id
    unadvertised: list[int] = field(default_factory=list)
    subscriptions: dict[int, int] = field(default_factory=dict)  # subscription id -> channel id
    messages: list[Message] = field(default_factory=list)

    def receive(self, timeout: float) -> bool:
        """Take one frame (waiting up to ``timeout`` s); False when none came."""
        try:
            frame = self.ws.recv(timeout=timeout)
        except TimeoutError:
            return False
        if isinstance(frame, str):
            self._control(json.loads(frame))
        elif frame[0] == MESSAGE_DATA:
            _, subscription, stamp = _MESSAGE_HEADER.unpack_from(frame)
            payload = json.loads(frame[_MESSAGE_HEADER.size :])
            self.messages.append(Message(subscription, stamp, payload, time.monotonic()))
        return True

    def _control(self, message: dict[str, Any]) -> None:
        op = message["op"]
        if op == "serverInfo":
            self.server_info = message
        elif op == "advertise":
            self.channels.update({c["id"]: c for c in message["channels"]})
        elif op == "unadvertise":
            for channel_id in message["channelIds"]:
                self.channels.pop(channel_id, None)
                self.unadvertised.append(channel_id)

    def wait_for(self, condition: Callable[[], bool], timeout: float = 15.0) -> bool:
        """Receive frames until ``condition()`` holds or ``timeout`` s pass; its last value."""
        deadline = time.monotonic() + timeout
        while not condition():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self.receive(min(left, 0.2))
        return True

    def channel(self, topic: str) -> dict[str, Any] | None:
        return next((c for c in self.channels.values() if c["topic"] == topic), None)

    def channel_id(self, topic: str) -> int:
        channel = self.channel(topic)
        assert channel is not None, f"{topic} is not advertised: {sorted(self.topics())}"
        return int(channel["id"])

    def topics(self) -> set[str]:
        return {c["topic"] for c in self.channels.values()}

    def subscribe(self, channel_ids: list[int]) -> dict[int, int]:
        """Subscribe to ``channel_ids``; channel id -> its subscription id."""
        first = max(self.subscriptions, default=0) + 1
        new = {first + i: channel_id for i, channel_id in enumerate(channel_ids)}
        self.subscriptions.update(new)
        subscriptions = [{"id": sid, "channelId": cid} for sid, cid in new.items()]
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
        return {cid: sid for sid, cid in new.items()}

    def subscribe_flowing(self, channel_ids: list[int], timeout: float = 20.0) -> dict[int, int]:
        """Subscribe to ``channel_ids`` and wait until each has a message; channel id -> its
        subscription id. foxglove-sdk refuses, now and then on a loaded machine, a subscription
        sent just after the channel's advertisement ("attempted to subscribe to unknown
        channel", its own race); a subscription still silent after ``RESUBSCRIBE_S`` is taken
        back and sent again, as a client reconnecting would."""
        ids = self.subscribe(channel_ids)
        deadline = time.monotonic() + timeout
        while True:
            silent = [cid for cid, sid in ids.items() if not self.on(sid)]
            if not silent or time.monotonic() > deadline:
                return ids
            waiting = [ids[c] for c in silent]
            if not self.wait_for(lambda w=waiting: all(self.on(s) for s in w), RESUBSCRIBE_S):
                still = [c for c in silent if not self.on(ids[c])]
                stale = [ids[c] for c in still]
                self.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": stale}))
                ids.update(self.subscribe(still))

    def on(self, subscription: int) -> list[Message]:
        return [m for m in self.messages if m.subscription == subscription]


# -- the layout ------------------------------------------------------------------------------
_PATH = re.compile(
    r"^(?P<topic>[A-Za-z0-9_-][A-Za-z0-9_/-]*)(?P<fields>(?:\.[A-Za-z0-9_]+(?:\[\d+\])?)+)"
)
_FIELD = re.compile(r"\.([A-Za-z0-9_]+)(?:\[(\d+)\])?")
_MODIFIER = re.compile(r"\.@([a-z0-9]+)$")


@dataclass(frozen=True)
class Series:
    """One message path of a Plot panel: ``topic.field[index].field.@modifier``."""

    panel: str
    label: str
    topic: str
    fields: tuple[tuple[str, int | None], ...]  # each field name, and its index if any
    modifier: str | None


def parse_path(panel: str, label: str, path: str) -> Series:
    """A message path as the layout writes them (a topic without a leading slash, fields, an
    index, one modifier); ``ValueError`` for any other shape."""
    modifier = _MODIFIER.search(path)
    body = path[: modifier.start()] if modifier else path
    match = _PATH.fullmatch(body)
    if match is None:
        raise ValueError(f"{panel}: {path!r} is not topic.field[.field...][.@modifier]")
    fields = tuple(
        (name, int(index) if index else None) for name, index in _FIELD.findall(match["fields"])
    )
    return Series(panel, label, match["topic"], fields, modifier[1] if modifier else None)


def layout_series(layout: dict[str, Any]) -> list[Series]:
    """Every series of every Plot panel of a layout (``configById``)."""
    series = []
    for panel_id, config in layout["configById"].items():
        if panel_id.split("!")[0] == "Plot":
            title = config.get("foxglovePanelTitle", panel_id)
            for path in config["paths"]:
                series.append(parse_path(title, path.get("label", ""), path["value"]))
    return series


def as_drone(topic: str, drone: str) -> str:
    """A layout topic (drone ``sim``'s key) as ``drone``'s."""
    prefix = f"pidrone/{LAYOUT_DRONE}/"
    assert topic.startswith(prefix), topic
    return f"pidrone/{drone}/{topic[len(prefix) :]}"
