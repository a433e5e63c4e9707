"""``pidrone log info LOG``: what an LCM event log holds, like ``rosbag info``.

The path and size, when it starts and ends and how long it lasts (from the events'
timestamps: arrival times for a recording, the simulated clock for ``pidrone simulate``), how
many messages of which LCM types, and for each key its messages, rate, type and the messages
lost on the way. ``--json`` for scripts. A log that is missing, corrupt or no LCM log at all is
named in one line, exit code 2.

Losses come from each message's ``header.seq`` (every pidrone type opens with its header), by
the rules of ``pidrone.interfaces.seq_gaps``: a publisher that starts over, a duplicate and a
late message are no loss. A log keeps no publisher's id, so a key's messages are one stream. A
payload that does not decode is counted on its key as ``undecoded``, not as a loss.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from pidrone.interfaces import codec
from pidrone.interfaces.eventlog import Event, EventLogError, iter_events
from pidrone.interfaces.seq_gaps import GapCounter

# Timestamps above this (2001-09-09 in µs since 1970) are wall-clock times, worth a date.
EPOCH_UTIME = 10**15


@dataclass
class KeySummary:
    key: str
    type: str  # LCM type of its first payload; "unknown" when no pidrone type matches
    messages: int = 0
    first_utime: int = 0
    last_utime: int = 0
    lost: int = 0  # by header.seq (seq_gaps' rules)
    restarts: int = 0  # a publisher started over
    undecoded: int = 0  # payloads whose header could not be read

    @property
    def rate_hz(self) -> float:
        span_s = (self.last_utime - self.first_utime) / 1e6
        return (self.messages - 1) / span_s if self.messages > 1 and span_s > 0 else 0.0


@dataclass
class LogSummary:
    path: str
    size_bytes: int
    keys: dict[str, KeySummary] = field(default_factory=dict)

    @property
    def messages(self) -> int:
        return sum(k.messages for k in self.keys.values())

    @property
    def start_utime(self) -> int:
        return min((k.first_utime for k in self.keys.values()), default=0)

    @property
    def end_utime(self) -> int:
        return max((k.last_utime for k in self.keys.values()), default=0)

    @property
    def lost(self) -> int:
        return sum(k.lost for k in self.keys.values())

    @property
    def duration_s(self) -> float:
        return (self.end_utime - self.start_utime) / 1e6

    def types(self) -> dict[str, int]:
        """Messages per LCM type, by name."""
        counts: dict[str, int] = {}
        for summary in self.keys.values():
            counts[summary.type] = counts.get(summary.type, 0) + summary.messages
        return dict(sorted(counts.items()))

    def as_dict(self) -> dict:
        return {
            "path": self.path,
            "size_bytes": self.size_bytes,
            "start_utime": self.start_utime,
            "end_utime": self.end_utime,
            "duration_s": self.duration_s,
            "messages": self.messages,
            "lost": self.lost,
            "types": self.types(),
            "keys": [
                {**asdict(k), "rate_hz": round(k.rate_hz, 3)}
                for k in sorted(self.keys.values(), key=lambda k: k.key)
            ],
        }


def summarize(path: Path, events: Iterable[Event]) -> LogSummary:
    keys: dict[str, KeySummary] = {}
    gaps = GapCounter()
    for utime, key, payload in events:
        entry = keys.get(key)
        if entry is None:
            msg_type = codec.identify(payload)
            name = codec.type_name(msg_type) if msg_type else "unknown"
            entry = keys[key] = KeySummary(key, name, 0, utime, utime)
        entry.messages += 1
        entry.first_utime = min(entry.first_utime, utime)
        entry.last_utime = max(entry.last_utime, utime)
        gaps.add_payload(key, payload)
    for key, entry in keys.items():
        entry.lost = gaps[key].lost
        entry.restarts = gaps[key].restarts
        entry.undecoded = gaps[key].undecoded
    return LogSummary(str(path), path.stat().st_size, keys)  # read first: it names a bad path


def when(utime: int) -> str:
    if utime >= EPOCH_UTIME:
        stamp = datetime.fromtimestamp(utime / 1e6, tz=UTC).strftime("%Y-%m-%d %H:%M:%S.%f")
        return f"{stamp[:-3]} UTC (utime {utime})"
    return f"{utime / 1e6:.3f} s (utime {utime})"


def size_text(size: int) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if size >= scale:
            return f"{size / scale:.1f} {unit} ({size} bytes)"
    return f"{size} bytes"


def info_text(summary: LogSummary) -> str:
    lines = [
        f"path:      {summary.path}",
        f"size:      {size_text(summary.size_bytes)}",
    ]
    if not summary.keys:
        return "\n".join([*lines, "messages:  0 (the log holds no events)"])
    lines += [
        f"start:     {when(summary.start_utime)}",
        f"end:       {when(summary.end_utime)}",
        f"duration:  {summary.duration_s:.3f} s",
        f"messages:  {summary.messages}",
        f"lost:      {summary.lost} (by header.seq)",
    ]
    types = summary.types()
    width = max(map(len, types))
    for i, (name, count) in enumerate(types.items()):
        lines.append(f"{'types:' if i == 0 else '':<11}{name:<{width}}  {count:>7} msgs")
    width = max(len(k) for k in summary.keys)
    for i, entry in enumerate(sorted(summary.keys.values(), key=lambda k: k.key)):
        notes = [f"{entry.restarts} restarts"] if entry.restarts else []
        notes += [f"{entry.undecoded} undecoded"] if entry.undecoded else []
        lines.append(
            f"{'keys:' if i == 0 else '':<11}{entry.key:<{width}}  {entry.messages:>7} msgs  "
            f"{entry.rate_hz:>8.2f} Hz  {entry.lost:>6} lost  {entry.type}"
            + (f"  ({', '.join(notes)})" if notes else "")
        )
    return "\n".join(lines)


def info_main(args: argparse.Namespace) -> int:
    try:
        summary = summarize(args.log, iter_events(args.log))
    except (EventLogError, OSError) as exc:
        print(f"pidrone log info: {exc}", file=sys.stderr)
        return 2
    if not summary.keys and summary.size_bytes > 0:  # LCM's reader skips what is no event
        print(
            f"pidrone log info: {args.log} holds no LCM event: is it an LCM log?", file=sys.stderr
        )
        return 2
    print(json.dumps(summary.as_dict(), indent=2) if args.json else info_text(summary))
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, metavar="LOG.lcmlog", help="an LCM event log")
    parser.add_argument("--json", action="store_true", help="print one JSON document")
