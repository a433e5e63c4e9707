"""``pidrone foxglove``: the bus live in Foxglove, as a Foxglove WebSocket server.

Each Zenoh key that the patterns match becomes a Foxglove channel when its first message
arrives: its topic is the key itself (``pidrone/pi7/state/ukf2d``), its messages JSON, its
schema the JSON Schema of the key's LCM type (``pidrone.interfaces.lcm_json``). A key silent for
``--silence`` seconds (default 5) is taken off, and advertised again when it speaks. Relative
patterns are this drone's keys (``--drone``, default ``$PIDRONE_DRONE`` or the host name), or
every drone's with ``--all-drones``. In Foxglove: Open connection, Foxglove WebSocket,
``ws://127.0.0.1:8766``; the layout ``course_docs/foxglove/pidrone-layout.json`` shows the
handout's Height Readings and UKF Analysis plots.

It never slows the bus: a message is handed to the server without waiting for any client (the
server keeps a queue of 1024 messages for each client and, when a client does not read, drops
that client's oldest message to make room), and a key that no client
subscribes to is neither decoded nor encoded.
"""

# Why a service here, beside the dashboard, and not a desk tool in services/tools/: like the
# dashboard it is a viewer's server that runs on the bus for as long as it is wanted, that
# `pidrone up --foxglove` and a launch file keep alive, and that a drone may run itself.

from __future__ import annotations

import argparse
import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Self

import foxglove
import zenoh
from foxglove.websocket import WebSocketServer

from pidrone.interfaces import codec
from pidrone.interfaces.keys import ANY, absolute_key, message_type_for
from pidrone.interfaces.lcm_json import json_schema, to_json_dict

if TYPE_CHECKING:
    from pidrone.interfaces import Node

DEFAULT_PORT = 8766  # the dashboard has 8765
DEFAULT_HOST = "127.0.0.1"
SILENCE_S = 5.0
# Outgoing messages the server queues for each client before it drops that client's oldest
# one (the SDK's own default, said here so that it is ours): every key of one drone of
# `pidrone up --others simulator` is 500 messages a second, so about 2 s of it.
MESSAGE_BACKLOG = 1024
REAP_PERIOD_S = 0.5  # how often silent keys are looked for (at most)
STOP_WAIT_S = 2.0  # for the server to say goodbye to its clients, at Ctrl-C


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        metavar="N",
        help=f"WebSocket port (default {DEFAULT_PORT}; 0 picks a free one)",
    )
    parser.add_argument(
        "--host",
        default=DEFAULT_HOST,
        help=f"address to listen on (default {DEFAULT_HOST}, this machine only; "
        "0.0.0.0 lets other machines connect)",
    )
    parser.add_argument(
        "--keys",
        nargs="+",
        default=["**"],
        metavar="PATTERN",
        help="key expressions to serve: relative ones are the drone's (sensor/range, state/*), "
        "pidrone/... as given (default: **, every key of the drone)",
    )
    parser.add_argument(
        "--all-drones",
        action="store_true",
        help="relative patterns name every drone's keys (pidrone/*/...), not --drone's",
    )
    parser.add_argument(
        "--silence",
        type=float,
        default=SILENCE_S,
        metavar="S",
        help=f"take a key's channel off after S seconds without a message (default {SILENCE_S:g})",
    )


@dataclass(frozen=True)
class FoxgloveConfig:
    """What ``pidrone foxglove`` serves, and where."""

    port: int = DEFAULT_PORT
    host: str = DEFAULT_HOST
    keys: tuple[str, ...] = ("**",)  # relative ones resolved in build, where the drone is known
    all_drones: bool = False
    silence: float = SILENCE_S

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ValueError(f"--port must be in 0..65535, got {self.port}")
        if not self.silence > 0:  # NaN too
            raise ValueError(f"--silence must be a positive number of seconds, got {self.silence}")
        for key in self.keys:
            absolute_key(key, ANY)  # one line for what Zenoh refuses, before anything starts

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        return cls(
            port=args.port,
            host=args.host,
            keys=tuple(args.keys),
            all_drones=args.all_drones,
            silence=args.silence,
        )


def check_args(args: argparse.Namespace) -> None:
    """What ``pidrone up --foxglove`` checks before it starts anything (``ValueError``)."""
    FoxgloveConfig.from_args(args)


def key_patterns(keys: tuple[str, ...], drone: str) -> list[str]:
    """The patterns as absolute key expressions, without those another one includes (each
    subscription delivers its own copy of a message that two of them match)."""
    exprs = list(dict.fromkeys(absolute_key(key, drone) for key in keys))
    kept = [
        expr
        for i, expr in enumerate(exprs)
        if not any(
            j != i and zenoh.KeyExpr(other).includes(zenoh.KeyExpr(expr))
            for j, other in enumerate(exprs)
        )
    ]
    return kept or exprs[:1]  # never empty: equal patterns were merged above


@dataclass
class KeyChannel:
    """The Foxglove channel of one key, and what it carries."""

    channel: foxglove.Channel
    msg_type: type
    last_seen: float  # on the bridge's clock
    messages: int = 0  # received on the bus
    sent: int = 0  # handed to the server (some client subscribed)


class FoxgloveBridge:
    """The keys that ``patterns`` match as channels of a Foxglove WebSocket server.

    Messages arrive on Zenoh's threads (``_on_message``), which hand each to the server at
    once: ``Channel.log`` puts it in each subscribed client's queue without waiting, and drops
    that client's oldest message when its queue is full. ``run`` takes silent keys off every
    ``REAP_PERIOD_S`` until the node stops, then stops the server.
    """

    def __init__(
        self,
        node: Node,
        server: WebSocketServer,
        context: foxglove.Context,
        patterns: list[str],
        silence: float = SILENCE_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.node = node
        self.server = server
        self.context = context
        self.patterns = patterns
        self.silence = silence
        self.clock = clock
        self.channels: dict[str, KeyChannel] = {}
        self._schemas: dict[type, foxglove.Schema] = {}
        self._lock = threading.Lock()  # channels: Zenoh's threads, and run's
        self._closed = False
        for pattern in patterns:
            node.subscribe_raw(pattern, self._on_message)

    def run(self) -> None:
        period = min(REAP_PERIOD_S, self.silence / 4)
        try:
            while not self.node.sleep(period):
                self.reap()
        finally:
            self.close()

    def _on_message(self, key: str, payload: bytes) -> None:
        with self._lock:
            if self._closed:
                return
            entry = self.channels.get(key) or self._advertise(key, payload)
            if entry is None:
                return
            entry.last_seen = self.clock()
            entry.messages += 1
        if not entry.channel.has_sinks():
            return  # no client looks at it: neither decoded nor encoded
        try:
            msg: object = codec.decode(payload, entry.msg_type, key)
        except codec.DecodeError as exc:
            self.node.warn.warning(f"bad:{key}", f"{exc}: not sent to Foxglove")
            return
        data = json.dumps(to_json_dict(msg)).encode()
        with self._lock:
            if self.channels.get(key) is entry:  # not taken off meanwhile
                # Log time: when it arrived here. Keys of several drones, or of a drone on its
                # boot clock, share one time axis so; each message's own time is its header's.
                entry.channel.log(data)
                entry.sent += 1

    def _advertise(self, key: str, payload: bytes) -> KeyChannel | None:
        """A new channel for ``key`` (under ``_lock``); None when the key has no LCM type."""
        msg_type = message_type_for(key) or codec.identify(payload)
        if msg_type is None:  # neither the key scheme nor the payload's fingerprint names one
            self.node.warn.warning(
                f"type:{key}",
                f"{key}: {len(payload)} bytes of no known LCM type: not sent to Foxglove",
            )
            return None
        schema = self._schemas.get(msg_type)
        if schema is None:
            schema = self._schemas[msg_type] = foxglove.Schema(
                name=f"pidrone.{codec.type_name(msg_type)}",
                encoding="jsonschema",
                data=json.dumps(json_schema(msg_type)).encode(),
            )
        channel = foxglove.Channel(
            key, schema=schema, message_encoding="json", context=self.context
        )
        entry = self.channels[key] = KeyChannel(channel, msg_type, self.clock())
        self.node.log.info("advertised %s (%s)", key, schema.name)
        return entry

    def reap(self) -> list[str]:
        """Take off the channels of keys silent for longer than ``silence``; their keys."""
        now = self.clock()
        with self._lock:
            silent = [(k, e) for k, e in self.channels.items() if now - e.last_seen > self.silence]
            for key, entry in silent:
                del self.channels[key]
                entry.channel.close()
        for key, entry in silent:
            self.node.log.info(
                "removed %s: silent for %g s (%d messages, %d sent to Foxglove)",
                key,
                self.silence,
                entry.messages,
                entry.sent,
            )
        return [key for key, _ in silent]

    def close(self) -> None:
        with self._lock:
            self._closed = True
            entries, self.channels = list(self.channels.values()), {}
        for entry in entries:
            entry.channel.close()
        # The SDK's stop waits until every client has been sent its close frame, which never
        # happens for a client whose connection has stalled (the send has no deadline): such a
        # client is left behind, and the runtime's end at exit drops its connection.
        stopping = threading.Thread(target=self.server.stop, name="foxglove-stop", daemon=True)
        stopping.start()
        stopping.join(STOP_WAIT_S)
        if stopping.is_alive():
            self.node.log.warning(
                "a Foxglove client that reads nothing did not take its close frame within "
                "%g s: its connection is dropped",
                STOP_WAIT_S,
            )


def start_server(config: FoxgloveConfig, name: str) -> tuple[WebSocketServer, foxglove.Context]:
    """A listening server and the context of its channels; ``ValueError`` (one line) when
    the port cannot be had."""
    context = foxglove.Context()
    try:
        server = foxglove.start_server(
            name=name,
            host=config.host,
            port=config.port,
            context=context,
            message_backlog_size=MESSAGE_BACKLOG,
        )
    except RuntimeError as exc:  # the SDK's FoxgloveError: "Failed to bind port: ..."
        raise ValueError(
            f"cannot serve Foxglove on {config.host}:{config.port}: {exc}. Is another "
            "pidrone foxglove running? Choose another port with --port N (0: any free one)."
        ) from None
    return server, context


def build(node: Node, config: FoxgloveConfig) -> FoxgloveBridge:
    # The SDK's own lines (a client connected, a client's queue full) in this process's log.
    foxglove.set_log_level("INFO")
    drone = ANY if config.all_drones else node.drone
    patterns = key_patterns(config.keys, drone)
    server, context = start_server(config, f"pidrone {'(every drone)' if drone == ANY else drone}")
    bridge = FoxgloveBridge(node, server, context, patterns, config.silence)
    node.log.info(
        "Foxglove WebSocket server on ws://%s:%d for %s (Ctrl-C stops it); in the browser: %s",
        config.host,
        server.port,
        " ".join(patterns),
        server.app_url(),
    )
    if config.host in ("0.0.0.0", "::"):
        node.log.info("listening on every interface: other machines use this one's address")
    return bridge
