"""``pidrone bridge lcm``: the live Zenoh bus on LCM's own UDP multicast, so that LCM's tools
(``lcm-spy``, ``lcm-logger``, ``lcm-logplayer``) work on it unchanged.

The channel is the Zenoh key and the payload the same bytes: the bus carries lcm-gen encoded
messages already. Zenoh → LCM: every message on a key the ``--keys`` patterns take (default
this drone's ``pidrone/<drone>/**``), as it is. LCM → Zenoh: only the channels the
``--to-zenoh`` patterns take, and only a payload that decodes as the type the key scheme gives
that key (``keys.message_type_for``, ``codec``); anything else is refused with a rate-limited
line. LCM limits a channel to ``LCM_MAX_CHANNEL`` bytes: a longer key is refused too.

No echo loops, by what each side says:

* Zenoh names the publisher of each sample in its ``source_info``, and every put of this node
  carries its session's id: a sample that the bridge put on Zenoh comes back to its own
  subscription (Zenoh delivers a session's puts to its own subscribers) and is not sent to LCM.
* LCM says nothing of who sent a datagram, and its multicast loops every send back to the
  bridge's own subscription (so that lcm-spy on this host sees it). So the bridge remembers
  what it sent on a channel that ``--to-zenoh`` takes (``RecentSends``: channel and bytes, for
  ``ECHO_WINDOW_S``) and takes each looped-back copy for its own once. Every pidrone payload
  opens with its header's time and sequence number, so another publisher's message has the
  same bytes only if it replays one of the bridge's own within the window; a copy that came
  back later than the window would be bridged once more (the loopback, measured to a Python
  subscriber on this shared two-core machine: 61 µs median, 0.9 ms the longest of 500).

LCM's receive loop runs in a thread of its own (``handle_timeout``), so Ctrl-C stops it within
``HANDLE_TIMEOUT_MS``. At exit the bridge logs what it bridged each way and what it refused.
"""

from __future__ import annotations

import argparse
import functools
import ipaddress
import os
import re
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Self

import lcm
import zenoh

from pidrone.interfaces import codec
from pidrone.interfaces.keys import absolute_key, message_type_for

if TYPE_CHECKING:
    from pidrone.interfaces import Node

CLI_DESCRIPTION = """\
The live Zenoh bus on LCM's UDP multicast, so that lcm-spy and lcm-logger see it unchanged:
each LCM channel is a Zenoh key, each payload the same LCM bytes.

Zenoh to LCM: the keys --keys takes (default: this drone's, pidrone/<drone>/**). LCM to Zenoh:
only the channels --to-zenoh takes, each payload checked against the key's type (refused
otherwise, with a line in the log). A message is never sent back where it came from. Keys that
do not begin with pidrone/ are the drone's own (sensor/range is pidrone/<drone>/sensor/range).
"""

LCM_DEFAULT_URL = "udpm://239.255.76.67:7667?ttl=0"  # LCM's own default: this host only
URL_ENV = "LCM_DEFAULT_URL"  # what LCM's tools read, so they and the bridge meet
LCM_MAX_CHANNEL = 63  # bytes: LCM_MAX_CHANNEL_NAME_LENGTH, lcm_publish refuses longer
HANDLE_TIMEOUT_MS = 100  # how long the LCM thread may take to see that the bridge stops
# Messages LCM keeps for a subscription between two reads: its default, 30, dropped a range
# reading (silently) when the intake thread waited for a CPU in a loaded test run; this is
# seconds of a 1 kHz IMU.
LCM_QUEUE_CAPACITY = 10_000
ECHO_WINDOW_S = 2.0  # how long a send is remembered, waiting for its looped-back copy
ECHO_LIMIT = 8192  # sends remembered at most (2 s of a 1 kHz IMU and more)
ROUTE_CACHE = 1024  # channels whose route is remembered; a flood of new names starts it over


def default_url() -> str:
    """``$LCM_DEFAULT_URL`` when set, as LCM's tools take it, else LCM's own default."""
    return os.environ.get(URL_ENV) or LCM_DEFAULT_URL


def check_url(url: str) -> str:
    """``url`` if LCM can take it; ``ValueError`` in one line otherwise. Only ``udpm://`` is
    read here (group, port, ttl); other providers are left to LCM."""
    provider, sep, rest = url.partition("://")
    if not sep or not provider:
        raise ValueError(f"--url {url!r} is no LCM URL (provider://address?options)")
    if provider != "udpm":
        return url
    network, _, options = rest.partition("?")
    group, colon, port = network.rpartition(":") if ":" in network else (network, "", "")
    if group:
        try:
            multicast = ipaddress.IPv4Address(group).is_multicast
        except ValueError:
            multicast = False
        if not multicast:
            raise ValueError(f"--url {url!r}: {group!r} is no IPv4 multicast group")
    if colon and not (port.isdigit() and 0 < int(port) < 65536):
        raise ValueError(f"--url {url!r}: port {port!r} is not 1 to 65535")
    for option in filter(None, options.split("&")):
        name, _, value = option.partition("=")
        if name == "ttl" and not (value.isdigit() and int(value) <= 255):
            raise ValueError(f"--url {url!r}: ttl {value!r} is not 0 to 255")
    return url


def lcm_channel_regex(patterns: list[str]) -> str:
    """A regular expression (LCM's subscriptions take one, anchored) of every channel one of
    the key expressions ``patterns`` may take: each one's text up to its first wildcard chunk,
    then anything. A superset: the bridge checks each channel with Zenoh's own ``includes``."""
    alternatives = []
    for pattern in patterns:
        chunks = pattern.split("/")
        wild = next((i for i, chunk in enumerate(chunks) if "*" in chunk), None)
        if wild is None:
            alternatives.append(re.escape(pattern))
        else:
            alternatives.append(re.escape("/".join(chunks[:wild]) + "/") + ".*")
    return "(" + "|".join(alternatives) + ")"


class RecentSends:
    """What the bridge put on LCM on the channels it also takes from LCM, for ``window_s``
    seconds (``limit`` sends at most): LCM's multicast brings each send back to the bridge's
    own subscription, and ``take`` tells that copy from a message of someone else's.

    A channel and payload sent twice are taken twice, in the order they were sent.
    """

    def __init__(
        self,
        window_s: float = ECHO_WINDOW_S,
        limit: int = ECHO_LIMIT,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.window_s = window_s
        self.limit = limit
        self.clock = clock
        self._waiting: Counter[tuple[str, bytes]] = Counter()  # sent, copy not back yet
        self._taken: Counter[tuple[str, bytes]] = Counter()  # copy back, send still listed
        self._sent: deque[tuple[float, tuple[str, bytes]]] = deque()
        self._lock = threading.Lock()

    def add(self, channel: str, payload: bytes) -> None:
        sent = (channel, payload)
        with self._lock:
            now = self.clock()
            self._sent.append((now, sent))
            self._waiting[sent] += 1
            self._forget(now)

    def take(self, channel: str, payload: bytes) -> bool:
        """Whether ``payload`` on ``channel`` is a send of the bridge's coming back (each send
        is taken once)."""
        sent = (channel, payload)
        with self._lock:
            self._forget(self.clock())
            if not self._waiting[sent]:
                return False
            _drop_one(self._waiting, sent)
            self._taken[sent] += 1
            return True

    def __len__(self) -> int:
        with self._lock:
            return self._waiting.total()

    def _forget(self, now: float) -> None:
        """Sends older than the window, or beyond the limit, oldest first (under the lock)."""
        sent = self._sent
        while sent and (now - sent[0][0] > self.window_s or len(sent) > self.limit):
            _, item = sent.popleft()
            # the oldest listed send of an item is the first one taken (FIFO)
            _drop_one(self._taken if self._taken[item] else self._waiting, item)


def _drop_one(counter: Counter[tuple[str, bytes]], item: tuple[str, bytes]) -> None:
    counter[item] -= 1
    if counter[item] <= 0:
        del counter[item]


@dataclass
class BridgeCounts:
    """What crossed the bridge, each way, and what it did not let cross."""

    to_lcm: int = 0  # Zenoh → LCM
    to_zenoh: int = 0  # LCM → Zenoh
    refused_to_lcm: int = 0  # a key too long for an LCM channel, or a send that failed
    refused_to_zenoh: int = 0  # a channel without a pidrone type, or a payload not of it
    own_from_lcm: int = 0  # the bridge's LCM sends, looped back: not sent to Zenoh
    own_from_zenoh: int = 0  # the bridge's Zenoh puts, back at its subscription: not to LCM

    def lines(self) -> list[str]:
        return [
            f"bridged {self.to_lcm} messages Zenoh → LCM and {self.to_zenoh} LCM → Zenoh; "
            f"refused {self.refused_to_lcm} Zenoh → LCM and {self.refused_to_zenoh} "
            "LCM → Zenoh",
            f"its own messages back and not sent again: {self.own_from_lcm} from LCM, "
            f"{self.own_from_zenoh} from Zenoh",
        ]


class _NotTaken:
    """The route of an LCM channel that no --to-zenoh pattern takes."""


NOT_TAKEN = _NotTaken()
Route = type | str | _NotTaken  # the channel's message type, why it is refused, or NOT_TAKEN


class LcmBridge:
    """Bridges ``node``'s Zenoh session and LCM at ``url`` until the node stops: keys that
    ``keys`` (absolute key expressions) take to LCM, channels that ``to_zenoh`` take to Zenoh.
    ``own_session`` is the node's session id as ``source_info`` names it (``session_id``)."""

    def __init__(
        self,
        node: Node,
        url: str,
        keys: list[str],
        to_zenoh: list[str],
        own_session: str,
        recent: RecentSends | None = None,
    ) -> None:
        self.node = node
        self.url = url
        self.counts = BridgeCounts()
        self._own_prefix = own_session + "/"
        self._count_lock = threading.Lock()
        # Held over each send to LCM and its count: closing takes it once the subscriptions
        # are gone, so a callback still running then is counted in the summary (a send after
        # the counts were read once made them one short of what lcm-spy saw).
        self._send_lock = threading.Lock()
        self._closed = False
        self._keys = [zenoh.KeyExpr(key) for key in keys]
        self._first_pattern: dict[str, int] = {}  # key -> the first of _keys that takes it
        self._to_zenoh = [zenoh.KeyExpr(key) for key in to_zenoh]
        self._routes: dict[str, Route] = {}
        self._recent = recent or RecentSends()
        try:
            self.lcm = lcm.LCM(url)
        except RuntimeError as exc:  # LCM's one word for it; its reason went to stderr
            raise ValueError(f"LCM cannot open {url!r}: {exc}") from None
        self._stop = threading.Event()
        self._lcm_subscription: lcm.LCMSubscription | None = None
        self._thread: threading.Thread | None = None
        if self._to_zenoh:
            self._lcm_subscription = self.lcm.subscribe(lcm_channel_regex(to_zenoh), self._on_lcm)
            self._lcm_subscription.set_queue_capacity(LCM_QUEUE_CAPACITY)
            self._thread = threading.Thread(
                target=self._handle_loop, name="lcm-intake", daemon=True
            )
            self._thread.start()
        self._subscriptions = [
            node.subscribe_raw_with_source(key, functools.partial(self._on_zenoh, i))
            for i, key in enumerate(keys)
        ]

    # -- Zenoh → LCM (Zenoh's threads) ---------------------------------------------------------
    def _on_zenoh(self, index: int, key: str, payload: bytes, publisher: str | None) -> None:
        if publisher is not None and publisher.startswith(self._own_prefix):
            self._count("own_from_zenoh")
            return
        if len(self._keys) > 1 and self._first_of(key) != index:
            return  # two --keys patterns take it: the first one's subscription sends it
        if len(key.encode()) > LCM_MAX_CHANNEL:
            self._refuse_to_lcm(
                key, f"{key}: longer than the {LCM_MAX_CHANNEL} bytes of an LCM channel"
            )
            return
        if not isinstance(self._route(key), _NotTaken):
            self._recent.add(key, payload)  # before the send: its copy may come back at once
        with self._send_lock:
            if self._closed:
                return
            try:
                self.lcm.publish(key, payload)
            except OSError as exc:
                self._refuse_to_lcm(key, f"{key}: LCM could not send it ({exc})")
                return
            self._count("to_lcm")

    def _first_of(self, key: str) -> int:
        found = self._first_pattern.get(key)
        if found is None:
            concrete = zenoh.KeyExpr(key)
            takes = (i for i, pattern in enumerate(self._keys) if pattern.includes(concrete))
            found = next(takes, 0)
            if len(self._first_pattern) >= ROUTE_CACHE:
                self._first_pattern.clear()
            self._first_pattern[key] = found
        return found

    def _refuse_to_lcm(self, key: str, why: str) -> None:
        self._count("refused_to_lcm")
        self.node.warn.warning(f"to-lcm:{key}", f"not bridged to LCM: {why}")

    # -- LCM → Zenoh (the LCM thread) ----------------------------------------------------------
    def _handle_loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.lcm.handle_timeout(HANDLE_TIMEOUT_MS)
            except OSError as exc:
                self.node.warn.warning("lcm-receive", f"LCM receive failed: {exc}")
                self._stop.wait(HANDLE_TIMEOUT_MS / 1000)

    def _on_lcm(self, channel: str, data: bytes) -> None:
        # An exception here would leave LCM's handle_timeout: none may.
        try:
            self._to_zenoh_one(channel, bytes(data))
        except Exception as exc:
            self.node.warn.warning(
                f"from-lcm:{channel}", f"LCM channel {channel!r}: could not bridge it ({exc!r})"
            )

    def _to_zenoh_one(self, channel: str, payload: bytes) -> None:
        route = self._route(channel)
        if isinstance(route, _NotTaken):
            return  # the regex's superset, or the bridge's own copy of a key not asked for
        if self._recent.take(channel, payload):
            self._count("own_from_lcm")
            return
        if isinstance(route, str):
            self._refuse_to_zenoh(channel, route)
            return
        try:
            codec.decode(payload, route, channel)
        except codec.DecodeError as exc:
            self._refuse_to_zenoh(channel, str(exc))
            return
        self.node.publish_raw(channel, payload)
        self._count("to_zenoh")

    def _route(self, channel: str) -> Route:
        """Where a message on ``channel`` goes LCM → Zenoh: its type, or why it is refused, or
        ``NOT_TAKEN`` when no --to-zenoh pattern takes it."""
        route = self._routes.get(channel)
        if route is None:
            route = self._find_route(channel)
            if len(self._routes) >= ROUTE_CACHE:
                self._routes.clear()
            self._routes[channel] = route
        return route

    def _find_route(self, channel: str) -> Route:
        if not self._to_zenoh:
            return NOT_TAKEN
        try:
            concrete = zenoh.KeyExpr(channel)
        except zenoh.ZError:
            return NOT_TAKEN  # no key expression at all: no pattern takes it
        if not any(pattern.includes(concrete) for pattern in self._to_zenoh):
            return NOT_TAKEN
        if "*" in channel or "$" in channel:
            return f"LCM channel {channel!r} is a key expression with wildcards, not a key"
        msg_type = message_type_for(channel)
        if msg_type is None:
            return f"LCM channel {channel!r}: the key scheme gives this key no message type"
        return msg_type

    def _refuse_to_zenoh(self, channel: str, why: str) -> None:
        self._count("refused_to_zenoh")
        self.node.warn.warning(f"to-zenoh:{channel}", f"not bridged to Zenoh: {why}")

    def _count(self, name: str) -> None:
        with self._count_lock:
            setattr(self.counts, name, getattr(self.counts, name) + 1)

    # -- running -------------------------------------------------------------------------------
    def run(self) -> None:
        self.node.log.info(
            "bridging %s to LCM on %s%s",
            " ".join(str(k) for k in self._keys),
            self.url,
            f", and from LCM {' '.join(str(k) for k in self._to_zenoh)}" if self._to_zenoh else "",
        )
        try:
            self.node.spin()
        finally:
            self.close()

    def close(self) -> None:
        """Stop both ways (Zenoh's subscriptions, then LCM's thread) and log the counts."""
        for subscription in self._subscriptions:
            subscription.close()
        with self._send_lock:
            self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._lcm_subscription is not None:
            self.lcm.unsubscribe(self._lcm_subscription)
            self._lcm_subscription = None
        with self._count_lock:
            lines = self.counts.lines()
        for line in lines:
            self.node.log.info("%s", line)


def session_id(node: Node) -> str:
    """The id of ``node``'s Zenoh session as ``zenoh_node.source_of`` writes it: the first
    part of the publisher each of its puts names."""
    session = getattr(node, "session", None)
    if session is None:
        raise ValueError("pidrone bridge lcm runs on a live Zenoh session")
    zid: Any = session.info.zid()  # the stub omits ZenohId.__bytes__ (source_of's reading)
    return bytes(zid).hex()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--url",
        metavar="URL",
        help=f"the LCM network (default: ${URL_ENV} when set, as LCM's tools take it, "
        f"else {LCM_DEFAULT_URL}, this host only)",
    )
    parser.add_argument(
        "--keys",
        nargs="+",
        metavar="PATTERN",
        help="Zenoh keys to send to LCM (default: this drone's, pidrone/<drone>/**): "
        "'sensor/*', 'pidrone/*/state/*'",
    )
    parser.add_argument(
        "--to-zenoh",
        nargs="+",
        default=[],
        metavar="PATTERN",
        help="LCM channels to send to Zenoh (default: none): pidrone keys with a type, "
        "e.g. sensor/range; a payload that is not of the key's type is refused",
    )


@dataclass(frozen=True)
class BridgeConfig:
    """``pidrone bridge lcm``: relative patterns are the node's drone's, resolved in build."""

    url: str = LCM_DEFAULT_URL
    keys: tuple[str, ...] | None = None  # None: the drone's every key
    to_zenoh: tuple[str, ...] = ()

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        return cls(
            url=check_url(args.url or default_url()),
            keys=None if args.keys is None else tuple(args.keys),
            to_zenoh=tuple(args.to_zenoh),
        )


def _to_zenoh_pattern(pattern: str, drone: str) -> str:
    """An absolute --to-zenoh pattern; a plain key must be one the key scheme types."""
    key = absolute_key(pattern, drone)
    if "*" not in key and "$" not in key and message_type_for(key) is None:
        raise ValueError(
            f"--to-zenoh {pattern!r}: the key scheme (pidrone.interfaces.keys) gives {key} "
            "no message type"
        )
    return key


def build(node: Node, config: BridgeConfig) -> LcmBridge:
    keys = [absolute_key(key, node.drone) for key in config.keys or [node.keys.everything]]
    to_zenoh = [_to_zenoh_pattern(pattern, node.drone) for pattern in config.to_zenoh]
    return LcmBridge(node, config.url, keys, to_zenoh, session_id(node))
