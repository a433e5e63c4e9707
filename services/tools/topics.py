"""``pidrone topic list`` and ``pidrone hz KEY``: what is on the bus, and how fast.

``topic list`` listens for a short while (``--seconds``, default 2) and prints each key heard,
its LCM type (from the payload's fingerprint), its message rate, and the services alive on
each drone (their liveliness tokens, ``pidrone/<drone>/alive/<service>``), like
``rostopic list -v``; ``--json`` for scripts. ``hz`` prints, every second, each matching key's
average rate and the min, max and standard deviation of the gaps between its messages, like
``rostopic hz``, until Ctrl-C, ``--count N`` reports or ``--seconds S``.

Keys that do not begin with ``pidrone/`` are the drone's own: ``sensor/range`` is
``pidrone/<drone>/sensor/range`` (``--drone``, default ``$PIDRONE_DRONE`` or the host name).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Self, TextIO

from pidrone.interfaces import Node, codec
from pidrone.interfaces.keys import ANY, ROOT, absolute_key, sanitize_chunk
from pidrone.interfaces.transport_options import options_from_args
from pidrone.services.tools.echo import SILENCE_S, alive_by_drone, silence_notice

REPORT_PERIOD_S = 1.0
DEFAULT_WINDOW = 10_000  # gaps kept per key: rostopic's habit of "all of them", bounded


@dataclass(frozen=True)
class KeyRate:
    """What was heard on one key: ``count`` messages, the gaps between the last ``window``."""

    key: str
    type: str  # the LCM type of its first payload, "unknown" when no pidrone type matches
    count: int
    rate_hz: float  # 1 / mean gap, 0 with fewer than two messages
    min_s: float
    max_s: float
    std_s: float
    window: int  # gaps the figures are over


class Arrivals:
    """Arrival times of every key of a subscription, kept as gaps; safe across callbacks."""

    def __init__(self, window: int = DEFAULT_WINDOW) -> None:
        self.window = window
        self._gaps: dict[str, deque[float]] = {}
        self._last: dict[str, float] = {}
        self._count: dict[str, int] = {}
        self._type: dict[str, str] = {}
        self._lock = threading.Lock()

    def add(self, key: str, payload: bytes, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        with self._lock:
            if key in self._last:
                self._gaps[key].append(now - self._last[key])
            else:
                self._gaps[key] = deque(maxlen=self.window)
                msg_type = codec.identify(payload)
                self._type[key] = codec.type_name(msg_type) if msg_type else "unknown"
            self._last[key] = now
            self._count[key] = self._count.get(key, 0) + 1

    def total(self) -> int:
        with self._lock:
            return sum(self._count.values())

    def rates(self) -> list[KeyRate]:
        """One ``KeyRate`` per key heard, sorted by key."""
        with self._lock:
            return [self._rate(key) for key in sorted(self._count)]

    def _rate(self, key: str) -> KeyRate:
        gaps = list(self._gaps[key])
        if not gaps:
            return KeyRate(key, self._type[key], self._count[key], 0.0, 0.0, 0.0, 0.0, 0)
        mean = sum(gaps) / len(gaps)
        std = math.sqrt(sum((gap - mean) ** 2 for gap in gaps) / len(gaps))
        rate = 1.0 / mean if mean > 0 else math.inf
        return KeyRate(
            key, self._type[key], self._count[key], rate, min(gaps), max(gaps), std, len(gaps)
        )


def hz_line(rate: KeyRate) -> str:
    """One report line of ``pidrone hz``."""
    return (
        f"{rate.key}  average rate: {rate.rate_hz:.3f} Hz  min: {rate.min_s:.4f} s  "
        f"max: {rate.max_s:.4f} s  std dev: {rate.std_s:.5f} s  window: {rate.window}"
    )


class Hz:
    """Prints the rate of each key ``key_expr`` matches every second (``pidrone hz``)."""

    def __init__(
        self,
        node: Node,
        key_expr: str,
        count: int | None = None,
        seconds: float | None = None,
        window: int = DEFAULT_WINDOW,
        out: TextIO = sys.stdout,
    ) -> None:
        self.node = node
        self.key_expr = key_expr
        self.count = count
        self.seconds = seconds
        self.out = out
        self.arrivals = Arrivals(window)
        self.reports = 0
        node.subscribe_raw(key_expr, self.arrivals.add)

    def run(self) -> None:
        start = time.monotonic()
        end = math.inf if self.seconds is None else start + self.seconds
        heard, warned = 0, False
        while self.count is None or self.reports < self.count:
            next_report = min(start + (self.reports + 1) * REPORT_PERIOD_S, end)
            if self.node.wait(max(0.0, next_report - time.monotonic())):
                return
            total = self.arrivals.total()
            self.report(new=total > heard)
            heard = total
            if not warned and total == 0 and time.monotonic() - start >= SILENCE_S:
                warned = True
                self.node.log.warning("%s", silence_notice(self.node, self.key_expr, SILENCE_S))
            if next_report >= end:
                return

    def report(self, new: bool) -> None:
        self.reports += 1
        if not new:
            print(f"{self.key_expr}  no new messages", file=self.out, flush=True)
            return
        for rate in self.arrivals.rates():
            print(hz_line(rate), file=self.out, flush=True)


def add_hz_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "key",
        metavar="KEYEXPR",
        help="sensor/range (this drone's), pidrone/<drone>/sensor/imu, or 'pidrone/*/state/*'",
    )
    parser.add_argument("--count", type=_positive_int, metavar="N", help="stop after N reports")
    parser.add_argument("--seconds", type=_positive_float, metavar="S", help="stop after S seconds")
    parser.add_argument(
        "--window",
        type=_positive_int,
        default=DEFAULT_WINDOW,
        metavar="N",
        help=f"figures over the last N gaps of each key (default {DEFAULT_WINDOW})",
    )


@dataclass(frozen=True)
class HzConfig:
    key: str  # relative keys are the node's drone's: resolved in build, where that is known
    count: int | None = None  # reports; None: until stopped
    seconds: float | None = None
    window: int = DEFAULT_WINDOW

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        return cls(key=args.key, count=args.count, seconds=args.seconds, window=args.window)


def build_hz(node: Node, config: HzConfig) -> Hz:
    key_expr = absolute_key(config.key, node.drone)
    return Hz(node, key_expr, count=config.count, seconds=config.seconds, window=config.window)


def topic_table(rates: list[KeyRate], alive: dict[str, list[str]], seconds: float) -> str:
    """What ``topic list`` prints: the keys heard, then the services alive on each drone."""
    lines = []
    if rates:
        width = max(len("KEY"), *(len(r.key) for r in rates))
        lines.append(f"{'KEY':<{width}}  {'TYPE':<14}  {'HZ':>8}  {'MESSAGES':>8}")
        for r in rates:
            lines.append(f"{r.key:<{width}}  {r.type:<14}  {r.rate_hz:>8.1f}  {r.count:>8}")
    else:
        lines.append(f"no messages heard in {seconds:g} s")
    lines.append("")
    if alive:
        lines.append("services alive (liveliness), by drone:")
        lines += [f"  {drone}: {', '.join(names)}" for drone, names in alive.items()]
    else:
        lines.append("no pidrone service is alive (no liveliness token on pidrone/*/alive/*)")
    return "\n".join(lines)


def list_main(args: argparse.Namespace) -> int:
    """``pidrone topic list``: 0 when something was heard or is alive, 1 when the bus is empty."""
    from pidrone.interfaces.zenoh_node import ZenohNode
    from pidrone.services.runner import setup_logging

    setup_logging(args.verbose)
    try:
        key_expr = absolute_key(args.key, args.drone)
    except ValueError as exc:
        print(f"pidrone topic list: {exc}", file=sys.stderr)
        return 2
    arrivals = Arrivals()
    with ZenohNode("topic_list", drone=args.drone, transport=options_from_args(args)) as node:
        node.subscribe_raw(key_expr, arrivals.add)
        node.wait(args.seconds)
        # the drone the listened expression names, if it names one; every drone otherwise
        chunks = key_expr.split("/")
        drone = chunks[1] if len(chunks) > 2 and sanitize_chunk(chunks[1]) == chunks[1] else ANY
        own = node.keys.alive(node.name)
        alive = alive_by_drone([k for k in node.alive_services(drone) if k != own])
    rates = arrivals.rates()
    if args.json:
        document = {
            "listened": key_expr,
            "seconds": args.seconds,
            "keys": [
                {"key": r.key, "type": r.type, "messages": r.count, "hz": round(r.rate_hz, 3)}
                for r in rates
            ],
            "alive": alive,
        }
        print(json.dumps(document, indent=2))
    else:
        print(topic_table(rates, alive, args.seconds))
    return 0 if rates or alive else 1


def add_list_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "key",
        nargs="?",
        default=f"{ROOT}/**",
        metavar="KEYEXPR",
        help="listen to these keys only (default pidrone/**, every drone; 'sensor/*' is this "
        "drone's sensors)",
    )
    parser.add_argument(
        "--seconds",
        type=_positive_float,
        default=2.0,
        metavar="S",
        help="how long to listen for the rates (default 2)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON document")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"a whole number of 1 or more, not {text!r}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value < math.inf:
        raise argparse.ArgumentTypeError(f"a number of seconds above 0, not {text!r}")
    return value
