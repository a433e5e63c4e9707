"""``pidrone topic list`` and ``pidrone hz KEY``: what is on the bus, and how fast.

``topic list`` listens for a short while (``--seconds``, default 2) and prints each key heard,
its LCM type (from the payload's fingerprint), its message rate, and the services alive on
each drone (their liveliness tokens, ``pidrone/<drone>/alive/<service>``), like
``rostopic list -v``; ``--json`` for scripts. ``hz`` prints, every second, each matching key's
average rate and the min, max and standard deviation of the gaps between its messages, like
``rostopic hz``, until Ctrl-C, ``--count N`` reports or ``--seconds S``. ``topic info KEY`` is
``rostopic info``: a key's types, its publishers (the publishing sessions, with the service
each runs, their rates and frame ids) and its subscribers, ``--json`` for scripts. ``hz`` and
``topic info`` warn when two publishers share a key (``pidrone.services.publishers``).

Keys that do not begin with ``pidrone/`` are the drone's own: ``sensor/range`` is
``pidrone/<drone>/sensor/range`` (``--drone``, default ``$PIDRONE_DRONE`` or the host name).
"""

# The docstring above is the commands' --help. Whose sessions `topic info` names is read from
# Zenoh's admin space in admin_space.py; who publishes, from what arrives, in publishers.py.

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Self, TextIO

import zenoh

from pidrone.interfaces import Node, codec
from pidrone.interfaces.keys import ANY, ROOT, absolute_key, sanitize_chunk
from pidrone.interfaces.transport import open_session
from pidrone.interfaces.transport_options import options_from_args
from pidrone.interfaces.zenoh_node import ZenohNode
from pidrone.services.publishers import Sources
from pidrone.services.runner import setup_logging
from pidrone.services.tools.admin_space import AdminView, Session, remote_subscribers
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
        self.sources = Sources()
        self.warned: set[str] = set()
        self.reports = 0
        node.subscribe_raw_with_source(key_expr, self._add)

    def _add(self, key: str, payload: bytes, publisher: str | None = None) -> None:
        self.arrivals.add(key, payload)
        self.sources.add(key, payload, publisher)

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
            warning = self.sources.warning(rate.key) if rate.key not in self.warned else None
            if warning is not None:
                self.warned.add(rate.key)
                self.node.log.warning("%s", warning)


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


# -- topic info ------------------------------------------------------------------------------
def info_document(
    key_expr: str,
    seconds: float,
    arrivals: Arrivals,
    sources: Sources,
    types: dict[str, set[str]],
    admin: AdminView,
    any_subscriber: dict[str, bool],
    alive: dict[str, list[str]],
) -> dict:
    """What ``topic info`` found, shaped like ``topic list --json`` (one entry a key)."""
    entries = []
    rates = {r.key: r for r in arrivals.rates()}
    keys = sorted(rates) or ([key_expr] if "*" not in key_expr else [])
    for key in keys:
        rate = rates.get(key)
        publishers = []
        for stream in sources.streams(key):
            known = not stream.source.startswith("seq ")
            who = admin.session(stream.source) if known else Session("unknown")
            publishers.append(
                {
                    **who.as_json(),
                    "messages": stream.count,
                    "hz": round(stream.rate_hz, 3),
                    "frame_ids": sorted(stream.frame_ids),
                }
            )
        subscribers = (
            [{**who.as_json(), "expression": expr} for who, expr in admin.subscribers_of(key)]
            if admin.known
            else None
        )
        entries.append(
            {
                "key": key,
                "types": sorted(types.get(key, set())),
                "messages": rate.count if rate else 0,
                "hz": round(rate.rate_hz, 3) if rate else 0.0,
                "publishers": publishers,
                "subscribers": subscribers,
                "any_subscriber": any_subscriber.get(key),
                "warning": sources.warning(key),
            }
        )
    return {"listened": key_expr, "seconds": seconds, "keys": entries, "alive": alive}


def info_text(document: dict) -> str:
    lines: list[str] = []
    if not document["keys"]:
        lines.append(f"no messages heard on {document['listened']} in {document['seconds']:g} s")
    for entry in document["keys"]:
        types = ", ".join(entry["types"]) or "no message heard"
        lines.append(
            f"{entry['key']}  ({types}; {entry['hz']:.1f} Hz, {entry['messages']} messages)"
        )
        lines.append(f"  publishers: {len(entry['publishers'])}")
        for pub in entry["publishers"]:
            who = Session(pub["session"], pub["drone"], pub["service"])
            frames = ", ".join(f"'{f}'" for f in pub["frame_ids"]) or "none"
            label = who.label() if pub["session"] != "unknown" else "a publisher (session unknown)"
            lines.append(
                f"    {label}: {pub['hz']:.1f} Hz, {pub['messages']} messages, frame_id {frames}"
            )
        if entry["subscribers"] is None:
            answer = {True: "some (a client session cannot see whose)", False: "none", None: "?"}
            lines.append(f"  subscribers: {answer[entry['any_subscriber']]}")
        else:
            lines.append(f"  subscribers: {len(entry['subscribers'])}")
            for sub in entry["subscribers"]:
                who = Session(sub["session"], sub["drone"], sub["service"])
                lines.append(f"    {who.label()} on {sub['expression']}")
        if entry["warning"]:
            lines.append(f"  warning: {entry['warning']}")
    return "\n".join(lines)


def info_main(args: argparse.Namespace) -> int:
    """``pidrone topic info KEY``: 0 when something was heard or subscribes, 1 otherwise."""
    setup_logging(args.verbose)
    try:
        key_expr = absolute_key(args.key, args.drone)
    except ValueError as exc:
        print(f"pidrone topic info: {exc}", file=sys.stderr)
        return 2
    arrivals, sources = Arrivals(), Sources()
    types: dict[str, set[str]] = {}
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        stamp = sample.timestamp
        arrivals.add(key, payload)
        sources.add(key, payload, str(stamp.get_id()) if stamp is not None else None)
        msg_type = codec.identify(payload)
        with lock:
            types.setdefault(key, set()).add(codec.type_name(msg_type) if msg_type else "unknown")

    session = open_session(
        options_from_args(args), logging.getLogger("pidrone.topic_info"), adminspace=True
    )
    try:
        subscriber = session.declare_subscriber(key_expr, on_sample)
        time.sleep(args.seconds)
        subscriber.undeclare()
        admin = AdminView(session)
        heard = [r.key for r in arrivals.rates()] or ([key_expr] if "*" not in key_expr else [])
        any_subscriber = {} if admin.known else {k: remote_subscribers(session, k) for k in heard}
        tokens = [
            str(r.ok.key_expr)
            for r in session.liveliness().get(f"{ROOT}/*/alive/*", timeout=1.0)
            if r.ok
        ]
    finally:
        session.close()
    document = info_document(
        key_expr,
        args.seconds,
        arrivals,
        sources,
        types,
        admin,
        any_subscriber,
        alive_by_drone(tokens),
    )
    print(json.dumps(document, indent=2) if args.json else info_text(document))
    found = any(e["messages"] or e["subscribers"] or e["any_subscriber"] for e in document["keys"])
    return 0 if found else 1


def add_info_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "key",
        metavar="KEY",
        help="sensor/range (this drone's), pidrone/<drone>/sensor/range, or 'pidrone/*/sensor/*'",
    )
    parser.add_argument(
        "--seconds",
        type=_positive_float,
        default=2.0,
        metavar="S",
        help="how long to listen for the publishers (default 2)",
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
