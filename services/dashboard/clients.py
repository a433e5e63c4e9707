"""The dashboard's pages, one ``Client`` each: the one message a page may send, and the bounded
queue of frames the hub (:mod:`pidrone.services.dashboard.hub`) offers it.

A page speaks one message, ``{"subscribe": "<drone>"}`` (``parse_client_message``); anything
else is answered with an error frame and otherwise ignored. Each page has a queue of its own,
emptied by its own sender task, so a page slower than the stream loses its oldest frames
(counted) and no other page does.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections import deque

from pidrone.interfaces.keys import sanitize_chunk

CLIENT_QUEUE_FRAMES = 16  # ~1.2 s of frames; beyond that the oldest are dropped
MAX_CLIENT_MESSAGE_CHARS = 1024
MAX_DRONE_NAME_CHARS = 64


class ClientMessageError(ValueError):
    """A message from a page that is not ``{"subscribe": "<drone>"}``."""


def parse_client_message(text: str | None) -> str:
    """The drone a page asks to watch. ``text`` is None for a binary message.

    >>> parse_client_message('{"subscribe": "vm"}')
    'vm'
    """
    if text is None:
        raise ClientMessageError("binary messages are not part of the protocol")
    if len(text) > MAX_CLIENT_MESSAGE_CHARS:
        raise ClientMessageError(
            f"a message of {len(text)} characters (the limit is {MAX_CLIENT_MESSAGE_CHARS})"
        )
    try:
        data = json.loads(text)
    except (ValueError, RecursionError):
        raise ClientMessageError(f"not JSON: {text[:60]!r}") from None
    if not isinstance(data, dict) or set(data) != {"subscribe"}:
        raise ClientMessageError(f'expected {{"subscribe": "<drone>"}}, got {text[:60]!r}')
    drone = data["subscribe"]
    if (
        not isinstance(drone, str)
        or not 0 < len(drone) <= MAX_DRONE_NAME_CHARS
        or sanitize_chunk(drone) != drone
    ):
        raise ClientMessageError(f"not a drone name: {str(drone)[:60]!r}")
    return drone


class Client:
    """One page: the drone it watches, its bounded queue of frames and its counters.

    Lives on the event loop; ``offer`` never blocks: when the queue is full the oldest frame
    goes (a frame is a short slice of the stream, so the page shows a gap and carries on)."""

    def __init__(self, client_id: int, peer: str = "") -> None:
        self.id = client_id
        self.peer = peer
        self.drone: str | None = None  # None: shown the default drone once there is one
        self.frames_sent = 0
        self.frames_dropped = 0
        self.bad_messages = 0
        self.connected_at = time.monotonic()
        self._queue: deque[str | None] = deque()
        self._ready = asyncio.Event()

    def offer(self, frame: str) -> None:
        if len(self._queue) >= CLIENT_QUEUE_FRAMES:
            self._queue.popleft()
            self.frames_dropped += 1
        self._queue.append(frame)
        self._ready.set()

    def close(self) -> None:
        """Make ``next_frame`` return None: the sender stops."""
        self._queue.append(None)
        self._ready.set()

    @property
    def queued(self) -> int:
        return len(self._queue)

    async def next_frame(self) -> str | None:
        while not self._queue:
            self._ready.clear()
            await self._ready.wait()
        return self._queue.popleft()

    def summary(self) -> dict[str, object]:
        return {
            "id": self.id,
            "peer": self.peer,
            "drone": self.drone,
            "frames_sent": self.frames_sent,
            "frames_dropped": self.frames_dropped,
            "queued": self.queued,
            "bad_messages": self.bad_messages,
            "connected_s": round(time.monotonic() - self.connected_at, 1),
        }
