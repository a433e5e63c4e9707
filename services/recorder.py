"""``pidrone record`` and ``pidrone play``: LCM event logs of any set of keys.

The recorder writes what ``lcm-logger`` would: one event per message, its channel the Zenoh key
and its timestamp the arrival time (µs). Callbacks only queue; one writer thread does the I/O,
so a slow disk never stalls Zenoh. A recording is a scenario: ``pidrone replay`` and the grader
read it as they read a simulated one.
"""

from __future__ import annotations

import argparse
import queue
import threading
import time
from pathlib import Path

from pidrone.interfaces import Node
from pidrone.interfaces.eventlog import EventLogError, EventLogWriter, read_events


class Recorder:
    """Writes every message on ``key_exprs`` to ``path`` until the node stops."""

    def __init__(
        self,
        node: Node,
        key_exprs: list[str],
        path: Path,
        overwrite: bool = False,
        duration: float | None = None,
    ) -> None:
        self.node = node
        self.duration = duration
        self.writer = EventLogWriter(path, overwrite=overwrite)
        self._queue: queue.SimpleQueue[tuple[int, str, bytes] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(
            target=self._write_loop, name="recorder-writer", daemon=True
        )
        self._thread.start()
        for expr in key_exprs:
            node.subscribe_raw(expr, self._on_message)

    def _on_message(self, key: str, payload: bytes) -> None:
        self._queue.put((time.time_ns() // 1000, key, payload))

    def _write_loop(self) -> None:
        while (item := self._queue.get()) is not None:
            self.writer.write(*item)

    def run(self) -> None:
        deadline = None if self.duration is None else time.monotonic() + self.duration
        while self.node.ok() and (deadline is None or time.monotonic() < deadline):
            self.node.wait(0.1)
        self.close()

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join()
        self.writer.close()
        self.node.log.info("recorded %d messages to %s", self.writer.count, self.writer.path)


class Player:
    """Publishes a log's events on their keys, at ``speed`` × real time (0: as fast as possible)."""

    def __init__(self, node: Node, path: Path, speed: float = 1.0) -> None:
        if speed < 0:
            raise ValueError(f"speed must be >= 0, got {speed}")
        self.node = node
        self.speed = speed
        try:
            self.events = read_events(path)
        except EventLogError as exc:
            raise FileNotFoundError(str(exc)) from None
        self.published = 0

    def run(self) -> None:
        if not self.events:
            self.node.log.warning("the log holds no events")
            return
        self.node.wait_for_subscribers(sorted({key for _, key, _ in self.events}), timeout=2.0)
        first = self.events[0][0]
        start = time.monotonic()
        for utime, key, payload in self.events:
            if self.speed > 0:
                delay = start + (utime - first) / 1e6 / self.speed - time.monotonic()
                if delay > 0 and self.node.wait(delay):
                    break
            if not self.node.ok():
                break
            self.node.publish_raw(key, payload)
            self.published += 1
        self.node.log.info("played %d of %d events", self.published, len(self.events))


def add_record_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "keys",
        nargs="+",
        metavar="KEYEXPR",
        help="key expressions to record, e.g. 'pidrone/**' or 'pidrone/*/sensor/*'",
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


def build_recorder(node: Node, args: argparse.Namespace) -> Recorder:
    return Recorder(node, args.keys, args.out, overwrite=args.force, duration=args.duration)


def build_player(node: Node, args: argparse.Namespace) -> Player:
    return Player(node, args.log, speed=args.speed)
