"""``pidrone log export LOG --mcap OUT``: an LCM event log as an MCAP file, for Foxglove.

Every key of the log (or of ``--keys``, matched as ``pidrone play`` matches them) is one MCAP
channel whose topic is the key; its messages are JSON (message encoding ``json``) described by
a JSON Schema (schema encoding ``jsonschema``, one schema per LCM type, named ``pidrone.<type>``),
both from ``pidrone.interfaces.lcm_json``: nested structs as objects, arrays of several
dimensions row-major, a non-finite float as ``null``, and Foxglove's ``timestamp`` (and
``sigma`` on ``state_t``) beside the LCM fields.

**Time.** Each message's log time and publish time are its ``header.utime`` (µs → ns): the
sensor's clock, which the estimators use too, so a plot of a log lines up with the replay of
it. A message with no ``header`` (a type without one, or a stamp MCAP cannot hold: negative, or
past 2^64 ns) takes the time of its event in the log instead, and is counted as such.

**What is not written**, counted per key and named in the summary, never a crash: a payload
that does not decode as its key's type (truncated, foreign, or of no pidrone type at all), and
a message whose header and event times are both out of MCAP's range. The output is written to
a temporary file beside ``OUT`` and renamed when complete, so a log that turns out corrupt
half-way leaves no half file and ``--force`` loses the old file only to a whole new one.

Bad input is one line and exit code 2: a missing log, a file that is no LCM log, ``OUT``
existing without ``--force``, a pattern Zenoh refuses or that takes no key of the log.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, TextIO

import zenoh
from mcap.writer import LIBRARY_IDENTIFIER, Writer

from pidrone.interfaces import codec, lcm_json
from pidrone.interfaces.eventlog import Event, EventLogError, iter_events
from pidrone.interfaces.keys import message_type_for
from pidrone.services.recorder import included, key_patterns
from pidrone.services.tools.log_info import size_text
from pidrone.services.tools.progress_line import ProgressLine

# An LCM log event is a 28-byte record head (sync word, event number, time, two lengths), its
# channel and its payload: what has been read so far, for the progress line, without a
# private look into LCM's reader.
EVENT_HEAD_BYTES = 28
MAX_NS = 2**64 - 1  # MCAP's times are unsigned 64-bit nanoseconds
PROGRESS_AFTER_S = 1.0  # a log exported faster than this shows no progress line
PROGRESS_EVERY_S = 0.25


@dataclass
class ChannelCount:
    """One key of the log: what became of its events."""

    key: str
    type: str = "unknown"  # the LCM type of its channel; "unknown" when it has none
    written: int = 0
    event_timed: int = 0  # written with the event's time: no usable header time
    non_finite: int = 0  # written, with a NaN or infinity as null
    undecodable: int = 0  # not written: the payload is no message of the key's type
    untimed: int = 0  # not written: neither time fits MCAP


@dataclass
class ExportSummary:
    out: Path
    channels: dict[str, ChannelCount] = field(default_factory=dict)
    log_keys: set[str] = field(default_factory=set)  # every key of the log, taken or not
    events_read: int = 0
    bytes_written: int = 0

    @property
    def written(self) -> int:
        return sum(c.written for c in self.channels.values())

    @property
    def skipped(self) -> int:
        return sum(c.undecodable + c.untimed for c in self.channels.values())


class Progress(ProgressLine):
    """A line on standard error while a long export runs: how much of the log is read and
    about how long the rest will take. Shown only after ``PROGRESS_AFTER_S`` and only on a
    terminal (a redirected stderr gets nothing); erased when done, before the summary."""

    def __init__(
        self, total_bytes: int, out: TextIO, clock: Callable[[], float] = time.monotonic
    ) -> None:
        super().__init__(out, PROGRESS_EVERY_S, clock)
        self.total = max(total_bytes, 1)
        self.start = clock()
        self.live = out.isatty()

    def text(self, done_bytes: int, messages: int, now: float) -> str:
        share = min(done_bytes / self.total, 1.0)
        line = f"log export: {share:.0%} of the log, {messages} messages"
        elapsed = now - self.start
        if share > 0:
            line += f", about {elapsed * (1 - share) / share:.0f} s left"
        return line

    def update(self, done_bytes: int, messages: int) -> None:
        if not self.live:
            return
        now = self.clock()
        if now - self.start < PROGRESS_AFTER_S or not self.due(now):
            return
        self.draw(self.text(done_bytes, messages, now), now)


def _header_ns(msg: Any) -> int | None:
    """``msg.header.utime`` in ns, when the message has a header and MCAP can hold the time."""
    header = getattr(msg, "header", None)
    utime = getattr(header, "utime", None)
    if not isinstance(utime, int):
        return None
    return _ns(utime)


def _ns(utime: int) -> int | None:
    ns = utime * 1000
    return ns if 0 <= ns <= MAX_NS else None


def _sequence(msg: Any) -> int:
    """``header.seq`` as MCAP's sequence (unsigned 32-bit; 0, "none", for one out of range)."""
    seq = getattr(getattr(msg, "header", None), "seq", 0)
    return seq if isinstance(seq, int) and 0 <= seq < 2**32 else 0


class _Exporter:
    """Writes decoded events to one MCAP writer: a schema per LCM type, a channel per key."""

    def __init__(self, stream: BinaryIO, summary: ExportSummary) -> None:
        self.writer = Writer(stream)
        self.writer.start(profile="", library=f"pidrone log export ({LIBRARY_IDENTIFIER})")
        self.summary = summary
        self.schemas: dict[type, int] = {}
        self.channels: dict[str, int] = {}
        self.types: dict[str, type | None] = {}

    def channel(self, key: str, msg_type: type) -> int:
        found = self.channels.get(key)
        if found is None:
            schema_id = self.schemas.get(msg_type)
            if schema_id is None:
                schema = json.dumps(lcm_json.json_schema(msg_type)).encode()
                schema_id = self.writer.register_schema(
                    lcm_json.schema_name(msg_type), "jsonschema", schema
                )
                self.schemas[msg_type] = schema_id
            found = self.channels[key] = self.writer.register_channel(
                key, "json", schema_id, {"lcm_type": codec.type_name(msg_type)}
            )
        return found

    def type_of(self, key: str, payload: bytes) -> type | None:
        """The key's type: the key scheme's, else that of the first payload with a pidrone
        fingerprint (a key outside the scheme, as a foreign recording may hold)."""
        if key not in self.types or self.types[key] is None:
            self.types[key] = message_type_for(key) or codec.identify(payload)
        return self.types[key]

    def add(self, utime: int, key: str, payload: bytes) -> None:
        count = self.summary.channels.get(key)
        if count is None:
            count = self.summary.channels[key] = ChannelCount(key)
        msg_type = self.type_of(key, payload)
        if msg_type is None:
            count.undecodable += 1
            return
        count.type = codec.type_name(msg_type)
        try:
            msg: Any = codec.decode(payload, msg_type, key)
        except codec.DecodeError:
            count.undecodable += 1
            return
        log_ns = _header_ns(msg)
        if log_ns is None:
            log_ns = _ns(utime)
            if log_ns is None:
                count.untimed += 1
                return
            count.event_timed += 1
        value = lcm_json.to_json_dict(msg)
        if lcm_json.non_finite_count(value):
            count.non_finite += 1
        data = json.dumps(value, allow_nan=False, separators=(",", ":")).encode()
        self.writer.add_message(self.channel(key, msg_type), log_ns, data, log_ns, _sequence(msg))
        count.written += 1

    def finish(self) -> None:
        self.writer.finish()


def _selected(
    events: Iterable[Event], patterns: list[zenoh.KeyExpr], summary: ExportSummary
) -> Iterator[Event]:
    """The events on a key one of ``patterns`` includes (all of them without patterns)."""
    taken: dict[str, bool] = {}
    for event in events:
        summary.events_read += 1
        key = event[1]
        keep = taken.get(key)
        if keep is None:
            summary.log_keys.add(key)
            keep = taken[key] = not patterns or included(patterns, key)
        if keep:
            yield event


def export(
    log: Path,
    out: Path,
    patterns: list[zenoh.KeyExpr],
    progress: Progress | None = None,
) -> ExportSummary:
    """Write the events of ``log`` that ``patterns`` take to the MCAP file ``out``.

    Raises ``EventLogError`` for a log that cannot be read (``out`` is then left as it was).
    """
    summary = ExportSummary(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, temp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent)
    temp = Path(temp_name)
    try:
        with os.fdopen(fd, "wb") as stream:
            exporter = _Exporter(stream, summary)
            read_bytes = 0
            for utime, key, payload in _selected(iter_events(log), patterns, summary):
                exporter.add(utime, key, payload)
                if progress is not None:
                    read_bytes += EVENT_HEAD_BYTES + len(key.encode()) + len(payload)
                    progress.update(read_bytes, summary.written)
            exporter.finish()
        temp.replace(out)
    finally:
        temp.unlink(missing_ok=True)
        if progress is not None:
            progress.erase()
    summary.bytes_written = out.stat().st_size
    return summary


def summary_text(summary: ExportSummary) -> str:
    written = [c for c in summary.channels.values() if c.written]
    lines = [
        f"wrote {summary.out}: {len(written)} channels, {summary.written} messages, "
        f"{size_text(summary.bytes_written)}"
    ]
    width = max((len(c.key) for c in summary.channels.values()), default=0)
    for count in sorted(summary.channels.values(), key=lambda c: c.key):
        notes = [
            f"{n} {what}"
            for n, what in (
                (count.undecodable, "undecodable, not written"),
                (count.untimed, "with no time MCAP holds, not written"),
                (count.event_timed, "timed by the log: no header time"),
                (count.non_finite, "with NaN or inf written as null"),
            )
            if n
        ]
        lines.append(
            f"  {count.key:<{width}}  {count.written:>7} msgs  {count.type}"
            + (f"  ({'; '.join(notes)})" if notes else "")
        )
    if summary.skipped:
        lines.append(f"skipped: {summary.skipped} messages (see the keys above)")
    return "\n".join(lines)


def export_main(args: argparse.Namespace) -> int:
    def bad(reason: str) -> int:
        print(f"pidrone log export: {reason}", file=sys.stderr)
        return 2

    log: Path = args.log
    out: Path = args.mcap
    if not log.is_file():
        return bad(f"no such log file: {log}")
    if out.resolve() == log.resolve():
        return bad(f"--mcap {out} is the log itself")
    if out.exists() and not args.force:
        return bad(f"{out} exists (pass --force to overwrite)")
    try:
        patterns = key_patterns(args.keys or [])
    except ValueError as exc:
        return bad(str(exc))
    progress = Progress(log.stat().st_size, sys.stderr)
    try:
        summary = export(log, out, patterns, progress)
    except (EventLogError, OSError) as exc:
        return bad(str(exc))
    if summary.events_read == 0 and log.stat().st_size > 0:  # LCM's reader skips non-events
        out.unlink()
        return bad(f"{log} holds no LCM event: is it an LCM log?")
    idle = [
        text
        for text, pattern in zip(args.keys or [], patterns, strict=True)
        if not any(included([pattern], key) for key in summary.log_keys)
    ]
    if idle:
        out.unlink()
        keys = ", ".join(sorted(summary.log_keys))
        return bad(f"--keys {' '.join(idle)} takes no key of the log (its keys: {keys})")
    if summary.written == 0 and summary.skipped:
        out.unlink()
        return bad(f"no event of {log} decodes as a pidrone message ({summary.skipped} tried)")
    print(summary_text(summary))
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, metavar="LOG.lcmlog", help="an LCM event log")
    parser.add_argument(
        "--mcap", type=Path, required=True, metavar="OUT.mcap", help="the MCAP file to write"
    )
    parser.add_argument(
        "--keys",
        nargs="+",
        metavar="PATTERN",
        help="export only the keys these include, as pidrone play --keys: "
        "'pidrone/pi7/sensor/*', or 'state/*' for those keys of every drone in the log",
    )
    parser.add_argument("--force", action="store_true", help="overwrite OUT.mcap if it exists")
