"""``pidrone record`` and ``pidrone play``: LCM event logs of any set of keys.

The recorder writes what ``lcm-logger`` would: one event per message, its channel the Zenoh key
and its timestamp the arrival time (µs). Callbacks only queue; one writer thread does the I/O,
so a slow disk never stalls Zenoh. A recording is a scenario: ``pidrone replay`` and the grader
read it as they read a simulated one.

The writer thread also reads each message's ``header.seq`` and counts, per key and publisher
(the ``source_info`` every pidrone publisher attaches), what was lost on the way
(``pidrone.interfaces.seq_gaps``: a publisher that starts over, a new one, a duplicate or a late
message is no loss): ``lost N of M on KEY`` is logged when it happens, at most once per key
every ``LOSS_LOG_PERIOD_S`` seconds, and every key that lost anything is named again when the
recording ends.

Keys that do not begin with ``pidrone/`` are the drone's own (``sensor/*`` is
``pidrone/<drone>/sensor/*``, ``--drone`` picks the drone). ``play`` publishes a log's events on
their own keys, or, with ``--drone``, ``--remap`` and ``--keys``, a chosen part of them on other
keys: an imported flight reaches a filter that runs under another drone's name.
"""

from __future__ import annotations

import argparse
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Self

import zenoh

from pidrone.interfaces import Node
from pidrone.interfaces.eventlog import Event, EventLogError, EventLogWriter, read_events
from pidrone.interfaces.keys import ANY, ROOT, absolute_key
from pidrone.interfaces.seq_gaps import LOSS_LOG_PERIOD_S, Arrival, GapCounter, LossLog, loss_text

Remap = tuple[str, str]  # (FROM, TO) of --remap


class Recorder:
    """Writes every message on ``key_exprs`` to ``path`` until the node stops, counting what
    was lost on the way (``gaps``). ``clock`` paces the loss lines (seconds, monotonic)."""

    def __init__(
        self,
        node: Node,
        key_exprs: list[str],
        path: Path,
        overwrite: bool = False,
        duration: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.node = node
        self.duration = duration
        self.writer = EventLogWriter(path, overwrite=overwrite)
        self.gaps = GapCounter()  # the writer thread's until close() has joined it
        self._loss_log = LossLog(node.log, LOSS_LOG_PERIOD_S, clock)
        self._queue: queue.SimpleQueue[tuple[int, str, bytes, str | None] | None] = (
            queue.SimpleQueue()
        )
        self._thread = threading.Thread(
            target=self._write_loop, name="recorder-writer", daemon=True
        )
        self._thread.start()
        self._subscriptions = [
            node.subscribe_raw_with_source(expr, self._on_message) for expr in key_exprs
        ]

    def _on_message(self, key: str, payload: bytes, publisher: str | None) -> None:
        self._queue.put((time.time_ns() // 1000, key, payload, publisher))

    def _write_loop(self) -> None:
        gaps, changed = self.gaps, self._loss_log.changed
        while (item := self._queue.get()) is not None:
            utime, key, payload, publisher = item
            self.writer.write(utime, key, payload)
            arrival = gaps.add_payload(key, payload, publisher)
            if arrival in (Arrival.GAP, Arrival.RESTART) or (
                arrival is Arrival.FIRST and gaps[key].publishers > 1
            ):
                changed(key, gaps[key])

    def run(self) -> None:
        deadline = None if self.duration is None else time.monotonic() + self.duration
        while self.node.ok() and (deadline is None or time.monotonic() < deadline):
            self.node.wait(0.1)
        self.close()

    def close(self) -> None:
        # Intake first, then the writer: what arrived before the subscriptions closed is in the
        # log, nothing is queued behind the writer's end.
        for subscription in self._subscriptions:
            subscription.close()
        self._queue.put(None)
        self._thread.join()
        self.writer.close()
        self.node.log.info("recorded %d messages to %s", self.writer.count, self.writer.path)
        for line in self.summary():
            self.node.log.warning("%s", line)
        if self.writer.count and not self.gaps.lost:
            self.node.log.info("none lost on the way (by header.seq)")

    def summary(self) -> list[str]:
        """A line for each key that lost messages, had a publisher start over or more than one
        publisher, or carried payloads that did not decode (empty when none did)."""
        return [
            loss_text(key, gaps)
            for key, gaps in self.gaps.items()
            if gaps.lost or gaps.restarts or gaps.publishers > 1 or gaps.undecoded
        ]


def parse_remap(text: str) -> Remap:
    """``FROM=TO`` of ``--remap``: two plain keys, absolute or relative to each key's drone."""
    source, sep, target = (part.strip() for part in text.partition("="))
    if not (sep and source and target):
        raise argparse.ArgumentTypeError(
            f"{text!r} is not FROM=TO, e.g. pidrone/flight=pidrone/pi7"
        )
    if any(char in source + target for char in "*$"):
        raise argparse.ArgumentTypeError(f"{text!r}: --remap takes plain keys, no wildcards")
    for key in (source, target):
        try:
            absolute_key(key, ANY)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return source, target


def _drone_of(key: str) -> str | None:
    parts = key.split("/", 2)
    return parts[1] if len(parts) == 3 and parts[0] == ROOT else None


def key_patterns(keys: list[str]) -> list[zenoh.KeyExpr]:
    """The key expressions of ``--keys`` patterns (``play``'s, ``log export``'s): a relative one
    is that part of every drone's keys. Raises ``ValueError`` for one Zenoh refuses."""
    return [zenoh.KeyExpr(absolute_key(pattern, ANY)) for pattern in keys]


def included(patterns: list[zenoh.KeyExpr], key: str) -> bool:
    """Whether one of ``patterns`` includes the log channel ``key``."""
    try:
        concrete = zenoh.KeyExpr(key)
    except zenoh.ZError:  # a channel of a foreign log that is no key: no pattern takes it
        return False
    return any(pattern.includes(concrete) for pattern in patterns)


def _remapped(key: str, remaps: list[Remap]) -> str:
    """``key`` after the first remap whose FROM is it or its start, chunk by chunk."""
    own = _drone_of(key) or ANY
    for source, target in remaps:
        try:
            source, target = absolute_key(source, own), absolute_key(target, own)
        except ValueError:  # this key's drone is no safe chunk: its relative remaps do not apply
            continue
        if key == source or key.startswith(source + "/"):
            return target + key[len(source) :]
    return key


def _as_drone(key: str, drone: str) -> str:
    """``pidrone/<any drone>/rest`` as ``pidrone/<drone>/rest``; other keys as they are."""
    return f"{ROOT}/{drone}/{key.split('/', 2)[2]}" if _drone_of(key) is not None else key


def play_plan(
    events: list[Event],
    keys: list[str] | None = None,
    remaps: list[Remap] | None = None,
    drone: str | None = None,
) -> list[Event]:
    """The events ``play`` publishes, on the keys it publishes them on.

    Only the events on a key one of ``keys`` includes (all of them when there are none; a
    relative pattern matches that part of every drone's keys), each renamed by the first of
    ``remaps`` that matches and then given ``drone``'s name. Raises ``ValueError`` when
    nothing is left, or when ``drone`` would merge the keys of several drones into one.
    """
    patterns = key_patterns(keys or [])
    kept = [event for event in events if not patterns or included(patterns, event[1])]
    if events and not kept:
        raise ValueError(
            f"no event of the log is on a key that --keys {' '.join(keys or [])} takes"
        )
    renamed = {key: _remapped(key, remaps or []) for key in {k for _, k, _ in kept}}
    if drone is not None:
        drones = sorted({d for key in renamed.values() if (d := _drone_of(key)) is not None})
        if len(drones) > 1:
            raise ValueError(
                f"the log holds the keys of drones {', '.join(drones)}: --drone {drone} would "
                f"merge them; choose one with --keys 'pidrone/{drones[0]}/**' or use --remap"
            )
        renamed = {key: _as_drone(new, drone) for key, new in renamed.items()}
    return [(utime, renamed[key], payload) for utime, key, payload in kept]


class Player:
    """Publishes a log's events on their keys, at ``speed`` × real time (0: as fast as possible),
    once or, with ``loop``, over and over until the node stops; ``play_plan`` says which."""

    def __init__(
        self,
        node: Node,
        path: Path,
        speed: float = 1.0,
        loop: bool = False,
        keys: list[str] | None = None,
        remaps: list[Remap] | None = None,
        drone: str | None = None,
    ) -> None:
        if speed < 0:
            raise ValueError(f"speed must be >= 0, got {speed}")
        self.node = node
        self.speed = speed
        self.loop = loop
        try:
            self.events = play_plan(read_events(path), keys, remaps, drone)
        except EventLogError as exc:
            raise FileNotFoundError(str(exc)) from None
        self.published = 0

    def run(self) -> None:
        if not self.events:
            self.node.log.warning("the log holds no events")
            return
        self.node.wait_for_subscribers(sorted({key for _, key, _ in self.events}), timeout=2.0)
        passes = 0
        while self._play_once():
            passes += 1
            if not self.loop or self.node.wait(self._pause_between_passes()):
                break
        if self.loop:
            self.node.log.info("played %d events, %d whole passes", self.published, passes)
        else:
            self.node.log.info("played %d of %d events", self.published, len(self.events))

    def _play_once(self) -> bool:
        """One pass over the events; False when the node stopped before its end."""
        first = self.events[0][0]
        start = time.monotonic()
        for utime, key, payload in self.events:
            if self.speed > 0:
                delay = start + (utime - first) / 1e6 / self.speed - time.monotonic()
                if delay > 0 and self.node.wait(delay):
                    return False
            if not self.node.ok():
                return False
            self.node.publish_raw(key, payload)
            self.published += 1
        return True

    def _pause_between_passes(self) -> float:
        """The mean gap between events (1 s when they share one time), so a loop stays a
        steady stream; none at speed 0."""
        if self.speed == 0:
            return 0.0
        span_s = (self.events[-1][0] - self.events[0][0]) / 1e6
        gap_s = span_s / (len(self.events) - 1) if span_s > 0 else 1.0
        return gap_s / self.speed


def add_record_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "keys",
        nargs="+",
        metavar="KEYEXPR",
        help="key expressions to record: 'pidrone/**', 'pidrone/*/sensor/*', or this drone's "
        "'sensor/*' (relative to --drone)",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="LOG.lcmlog")
    parser.add_argument("--force", action="store_true", help="overwrite an existing log")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")


def add_play_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, metavar="LOG.lcmlog")
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="playback speed: 1 real time, 2 twice as fast, 0 as fast as possible",
    )
    parser.add_argument(
        "--loop", action="store_true", help="play the log over and over until Ctrl-C"
    )
    parser.add_argument(
        "--keys",
        nargs="+",
        metavar="PATTERN",
        help="play only the events on keys these include: 'pidrone/flight/sensor/*', or "
        "'sensor/range' for that key of every drone in the log",
    )
    parser.add_argument(
        "--remap",
        type=parse_remap,
        action="append",
        default=[],
        metavar="FROM=TO",
        help="publish FROM (a key, or the start of keys, chunk by chunk) as TO; relative "
        "ones are read under each key's own drone, e.g. state/ukf2d=state/reference (repeatable)",
    )


@dataclass(frozen=True)
class RecordConfig:
    """``pidrone record``: relative ``keys`` are the node's drone's, resolved in the build."""

    keys: tuple[str, ...]
    out: Path
    force: bool = False  # overwrite an existing log
    duration: float | None = None  # seconds; None records until stopped

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        return cls(keys=tuple(args.keys), out=args.out, force=args.force, duration=args.duration)


@dataclass(frozen=True)
class PlayConfig:
    """``pidrone play``: which events of ``log`` go out, on which keys, how fast."""

    log: Path
    speed: float = 1.0  # 0: as fast as possible
    loop: bool = False
    keys: tuple[str, ...] | None = None  # None: every event
    remaps: tuple[Remap, ...] = ()
    drone: str | None = None  # None: the log's own keys

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        return cls(
            log=args.log,
            speed=args.speed,
            loop=args.loop,
            keys=None if args.keys is None else tuple(args.keys),
            remaps=tuple(args.remap),
            drone=getattr(args, "drone", None),  # None unless given: then the log's own keys
        )


def build_recorder(node: Node, config: RecordConfig) -> Recorder:
    keys = [absolute_key(key, node.drone) for key in config.keys]
    return Recorder(node, keys, config.out, overwrite=config.force, duration=config.duration)


def build_player(node: Node, config: PlayConfig) -> Player:
    return Player(
        node,
        config.log,
        speed=config.speed,
        loop=config.loop,
        keys=None if config.keys is None else list(config.keys),
        remaps=list(config.remaps),
        drone=config.drone,
    )
