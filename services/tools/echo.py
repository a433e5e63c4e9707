"""``pidrone echo KEYEXPR``: print messages as they arrive, like ``rostopic echo``.

Types are recognised by their LCM fingerprint, so any pidrone key works. ``--field F`` prints one
value per line (``--field range`` is what ``ir_sample_variance_calculation.py`` reads from
``ir_data.txt``); nested and array fields take dots and indices (``linear_acceleration.2``).

A key that does not begin with ``pidrone/`` is the drone's own: ``sensor/range`` is
``pidrone/<drone>/sensor/range`` (``--drone``, default ``$PIDRONE_DRONE`` or the host name).
When nothing has arrived after 3 s, echo says so once, with the drones it can see alive.

With ``-n N`` and standard error on a terminal, a line there shows how many have been printed,
at what rate, and about how long the rest will take (``pidrone echo sensor/range --field range
-n 2000 > ir_data.txt``); redirected, standard error gets nothing of it, and standard output
never does.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Self, TextIO

from pidrone.interfaces import codec
from pidrone.interfaces.keys import ANY, absolute_key, parse
from pidrone.services.tools.progress_line import ProgressLine

if TYPE_CHECKING:
    from pidrone.interfaces import Node

SILENCE_S = 3.0
PROGRESS_EVERY_S = 0.25  # the progress line is redrawn at most this often


class Progress(ProgressLine):
    """One line on a terminal: ``done/total`` messages, their rate and the time left; redrawn in
    place, and erased before each message printed to the same terminal."""

    def __init__(self, total: int, out: TextIO, clock: Any = time.monotonic) -> None:
        super().__init__(out, PROGRESS_EVERY_S, clock)
        self.total = total
        self.first: float | None = None

    def text(self, done: int, now: float) -> str:
        line = f"echo: {done}/{self.total}"
        span = now - self.first if self.first is not None else 0.0
        if done > 1 and span > 0:
            rate = (done - 1) / span
            left = (self.total - done) / rate
            line += f", {rate:.1f} Hz, about {_duration(left)} left"
        return line

    def update(self, done: int) -> None:
        now = self.clock()
        if self.first is None:
            self.first = now
        if done < self.total and not self.due(now):
            return
        self.draw(self.text(done, now), now)

    def finish(self, done: int) -> None:
        """The last line stays: how many, in how long."""
        self.erase()
        span = self.clock() - self.first if self.first is not None else 0.0
        self.out.write(f"echo: {done}/{self.total} in {_duration(span)}\n")
        self.out.flush()


def _duration(seconds: float) -> str:
    seconds = max(0.0, seconds)
    if seconds < 60:
        return f"{seconds:.0f} s"
    minutes, rest = divmod(round(seconds), 60)
    return f"{minutes} min {rest:02d} s"


def to_plain(msg: Any) -> Any:
    """An LCM message as nested dicts and lists."""
    if hasattr(msg, "__slots__"):
        return {name: to_plain(getattr(msg, name)) for name in msg.__slots__}
    if isinstance(msg, list | tuple):
        return [to_plain(v) for v in msg]
    return msg


def field_value(plain: Any, path: str) -> Any:
    value = plain
    for part in path.split("."):
        if isinstance(value, dict) and part in value:
            value = value[part]
        elif isinstance(value, list) and part.isdigit() and int(part) < len(value):
            value = value[int(part)]
        else:
            raise KeyError(path)
    return value


def format_message(key: str, plain: dict, type_name: str) -> str:
    lines = [f"--- {key} ({type_name})"]

    def walk(value: Any, indent: str) -> None:
        for name, item in value.items():
            if isinstance(item, dict):
                lines.append(f"{indent}{name}:")
                walk(item, indent + "  ")
            else:
                lines.append(f"{indent}{name}: {item}")

    walk(plain, "  ")
    return "\n".join(lines)


class Echo:
    def __init__(
        self,
        node: Node,
        key_expr: str,
        field: str | None = None,
        count: int | None = None,
        out: TextIO = sys.stdout,
        progress: Progress | None = None,
    ) -> None:
        self.node = node
        self.field = field
        self.count = count
        self.out = out
        self.progress = progress
        self.key_expr = key_expr
        self.printed = 0
        self.received = 0
        self._lock = threading.Lock()
        node.subscribe_raw(key_expr, self._on_message)

    def run(self) -> None:
        if not self.node.wait(SILENCE_S) and self.received == 0:
            self.node.log.warning("%s", silence_notice(self.node, self.key_expr, SILENCE_S))
        self.node.spin()
        with self._lock:
            if self.progress is not None:  # stopped before N: the log's next line starts clean
                self.progress.erase()

    def _on_message(self, key: str, payload: bytes) -> None:
        self.received += 1
        msg_type = codec.identify(payload)
        if msg_type is None:
            self.node.warn.warning(f"unknown:{key}", f"{key}: {len(payload)} bytes of unknown type")
            return
        try:
            plain = to_plain(codec.decode(payload, msg_type, key))
        except codec.DecodeError as exc:
            self.node.warn.warning(f"bad:{key}", str(exc))
            return
        if self.field:
            try:
                text = str(field_value(plain, self.field))
            except KeyError:
                self.node.warn.warning(
                    f"field:{key}", f"{key}: {msg_type.__name__} has no field {self.field!r}"
                )
                return
        else:
            text = format_message(key, plain, msg_type.__name__)
        with self._lock:
            if self.count is not None and self.printed >= self.count:
                return
            if self.progress is not None and self.out.isatty():
                self.progress.erase()  # the same terminal: the message goes above the line
            print(text, file=self.out, flush=True)
            self.printed += 1
            if self.progress is not None:
                self.progress.update(self.printed)
            if self.count is not None and self.printed >= self.count:
                if self.progress is not None:
                    self.progress.finish(self.printed)
                    self.progress = None
                self.node.shutdown()


def alive_by_drone(alive: list[str]) -> dict[str, list[str]]:
    """Liveliness keys ``pidrone/<drone>/alive/<service>`` as drone -> sorted services."""
    services: dict[str, list[str]] = {}
    for parsed in filter(None, map(parse, alive)):
        services.setdefault(parsed.drone, []).append(parsed.name)
    return {drone: sorted(names) for drone, names in sorted(services.items())}


def silence_notice(node: Node, key_expr: str, seconds: float) -> str:
    """One line for a key that stays silent: which drones are alive, and how to pick one."""
    alive_services = getattr(node, "alive_services", None)  # only a live bus has liveliness
    own = node.keys.alive(node.name)
    tokens = alive_services(ANY) if alive_services else []
    services = alive_by_drone([token for token in tokens if token != own])
    line = f"nothing has arrived on {key_expr} in {seconds:g} s; "
    if not services:
        return line + "no pidrone service is alive (no liveliness token on pidrone/*/alive/*)"
    seen = "; ".join(f"{drone} ({', '.join(names)})" for drone, names in services.items())
    hint = "" if node.drone in services else f"; pick one with --drone {next(iter(services))}"
    return line + f"drones alive: {seen}{hint}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "key",
        metavar="KEYEXPR",
        help="sensor/range (this drone's), pidrone/<drone>/sensor/range, or pidrone/**",
    )
    parser.add_argument("--field", metavar="F", help="print only this field, one value a line")
    parser.add_argument("-n", "--count", type=int, metavar="N", help="exit after N messages")


@dataclass(frozen=True)
class EchoConfig:
    """What ``pidrone echo`` prints."""

    key: str  # relative keys are the node's drone's: resolved in build, where that is known
    field: str | None = None
    limit: int | None = None  # --count

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        return cls(key=args.key, field=args.field, limit=args.count)


def build(node: Node, config: EchoConfig) -> Echo:
    progress = None
    if config.limit is not None and sys.stderr.isatty():
        progress = Progress(config.limit, sys.stderr)
    return Echo(
        node,
        absolute_key(config.key, node.drone),
        field=config.field,
        count=config.limit,
        progress=progress,
    )
