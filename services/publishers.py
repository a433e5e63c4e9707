"""Who publishes on a key, from what arrives on it: how the tools (``hz``, ``topic info``,
``doctor``) and the dashboard see two publishers on one sensor key (the simulator and
``ir_driver`` both on ``sensor/range``), which makes a rate look doubled and a filter fuse two
sensors as one.

A sample's Zenoh timestamp names the session that published it (every pidrone session stamps
what it puts: ``interfaces/transport.py``), so a subscriber that sees samples carries that
*source*; a tool that gets payloads alone (``pidrone hz``, ``pidrone doctor``), and the
dashboard (its queued intake reads no source), tell publishers apart by their ``header.seq``:
one publisher counts up, so two at once make two interleaved sequences. A publisher that starts
over (a restart: ``seq`` back to 0) makes a second sequence too, but one that begins after the
first has ended; only sequences that run at the same time count as two publishers.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from pidrone.interfaces import codec

MIN_MESSAGES = 3  # a sequence this long counts (a lone stray message is no publisher)
SEQ_JUMP_MAX = 1000  # messages one publisher may lose between two that arrive


@dataclass
class Stream:
    """Messages that came, by every sign, from one publisher."""

    source: str  # the publishing session's id, or "seq N" when only the sequence tells
    first: float  # arrival, monotonic seconds
    last: float
    count: int = 0
    last_seq: int | None = None
    frame_ids: set[str] = field(default_factory=set)

    @property
    def rate_hz(self) -> float:
        span = self.last - self.first
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


def header_of(payload: bytes) -> tuple[int, str] | None:
    """``(header.seq, header.frame_id)`` of a pidrone message, or None (not one, or bad)."""
    msg_type = codec.identify(payload)
    if msg_type is None or not hasattr(msg_type, "__slots__") or "header" not in msg_type.__slots__:
        return None
    try:
        header: Any = codec.decode(payload, msg_type).header
    except codec.DecodeError:
        return None
    return int(header.seq), str(header.frame_id)


class Sources:
    """Per key, the streams its messages make (thread-safe: Zenoh calls back on its threads)."""

    def __init__(self, forget_after_s: float | None = None) -> None:
        """``forget_after_s``: drop a stream silent that long when its key gets a new one (a
        long-running viewer, where every restart makes a stream); None keeps them all."""
        self.forget_after_s = forget_after_s
        self._streams: dict[str, list[Stream]] = {}
        self._lock = threading.Lock()

    def add(
        self, key: str, payload: bytes, source: str | None = None, now: float | None = None
    ) -> None:
        header = header_of(payload)
        seq, frame_id = header if header is not None else (None, None)
        self.note(key, seq, frame_id, source, now)

    def note(
        self,
        key: str,
        seq: int | None,
        frame_id: str | None = None,
        source: str | None = None,
        now: float | None = None,
    ) -> None:
        """One message of ``key`` whose header is read already (the dashboard decodes each
        message for itself): its ``header.seq`` and ``frame_id``, and its session if known."""
        now = time.monotonic() if now is None else now
        if source is None and seq is None:
            return  # nothing tells whose it is
        with self._lock:
            streams = self._streams.setdefault(key, [])
            stream = self._match(streams, source, seq)
            if stream is None:
                if self.forget_after_s is not None:
                    streams[:] = [s for s in streams if now - s.last <= self.forget_after_s]
                name = source if source is not None else f"seq {seq}"
                stream = Stream(name, now, now)
                streams.append(stream)
            stream.count += 1
            stream.last = now
            if seq is not None:
                stream.last_seq = seq
            if frame_id is not None:
                stream.frame_ids.add(frame_id)

    @staticmethod
    def _match(streams: list[Stream], source: str | None, seq: int | None) -> Stream | None:
        if source is not None:
            return next((s for s in streams if s.source == source), None)
        if seq is None:
            return None
        # the sequence this seq continues: the one whose last seq it follows most closely;
        # the next seq of one is the closest there can be (a message in order: the common case,
        # looked for first because the dashboard takes thousands a second)
        for stream in streams:
            if stream.last_seq is not None and seq - stream.last_seq == 1:
                return stream
        following = [
            s for s in streams if s.last_seq is not None and 0 < seq - s.last_seq <= SEQ_JUMP_MAX
        ]
        return min(following, key=lambda s: seq - (s.last_seq or 0), default=None)

    def streams(self, key: str) -> list[Stream]:
        with self._lock:
            return [
                dataclasses.replace(s, frame_ids=set(s.frame_ids))
                for s in self._streams.get(key, [])
            ]

    def heard(self) -> list[str]:
        with self._lock:
            return sorted(self._streams)

    def publishers(self, key: str, since: float | None = None) -> list[Stream]:
        """The streams of ``key`` that ran at the same time as another: its publishers when
        there are two or more; [] when one publisher (or one after another) explains it all.
        ``since``: only streams heard at or after that time (monotonic s) count."""
        streams = [
            s
            for s in self.streams(key)
            if s.count >= MIN_MESSAGES and (since is None or s.last >= since)
        ]
        together = [
            s
            for s in streams
            if any(o is not s and o.first < s.last and s.first < o.last for o in streams)
        ]
        return together if len(together) >= 2 else []

    def warning(self, key: str, since: float | None = None) -> str | None:
        """One line when two or more publishers share ``key`` (heard ``since``), else None."""
        publishers = self.publishers(key, since)
        if not publishers:
            return None
        by = (
            "sessions"
            if all(not s.source.startswith("seq ") for s in publishers)
            else ("interleaved header.seq sequences")
        )
        rates = ", ".join(f"{s.rate_hz:.1f} Hz" for s in publishers)
        return (
            f"{key} has {len(publishers)} publishers at once ({by}; {rates}): two sources "
            f"on one key add up as one (`pidrone topic info {key}` names them)"
        )
