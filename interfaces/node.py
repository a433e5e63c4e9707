"""The Node runtime: a small rospy-like API that services and the student's class are written
against, with two backends (``ZenohNode`` for real sessions, ``ReplayNode`` for virtual time).

    node.subscribe(key, range_t, callback)     # callback(msg) with a decoded, typed message
    node.subscribe_keyed(key, range_t, cb)     # cb(concrete_key, msg): who sent it, on wildcards
    node.subscribe_keyed(..., queued=True)     # thousands a second, delivered in batches
    pub = node.publisher(key, state_t); pub.publish(msg)
    pub.hand_over(msg)                         # publish, and never touch msg again
    rate = node.rate(30.0); while node.ok(): ...; rate.sleep()
    node.sleep(0.5)                            # on the node's clock; True once it has stopped
    node.now()                                 # seconds on the node's clock
    node.log.info(...)

What is shared lives here: decoding with a log line for every rejected payload (never a
crash), isolation of exceptions raised inside callbacks (logged with the line they came from),
and message counters that benchmarks and the summary read.
"""

from __future__ import annotations

import logging
import threading
import time
import traceback
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, Self, TypeVar

from pidrone.interfaces import codec
from pidrone.interfaces.keys import Keys

M = TypeVar("M")
RawCallback = Callable[[str, bytes], None]
# A raw delivery that names its publisher: (concrete key, payload, publisher id or None).
SourcedCallback = Callable[[str, bytes, str | None], None]
# A typed subscription's delivery: (concrete key, the decoded message or its DecodeError).
TypedCallback = Callable[[str, Any], None]


class ThrottledLog:
    """Log a repeated warning once, then at most once per ``period`` seconds with a count.

    Bad input usually comes in floods (a foreign publisher at 100 Hz); one line per payload
    would bury everything else in the log.
    """

    def __init__(self, log: logging.Logger, period: float = 5.0) -> None:
        self._log = log
        self._period = period
        self._last: dict[str, float] = {}
        self._suppressed: Counter[str] = Counter()
        self._lock = threading.Lock()

    def warning(self, topic: str, message: str) -> None:
        now = time.monotonic()
        with self._lock:
            last = self._last.get(topic)
            if last is not None and now - last < self._period:
                self._suppressed[topic] += 1
                return
            self._last[topic] = now
            repeats = self._suppressed.pop(topic, 0)
        suffix = f" (and {repeats} more like it)" if repeats else ""
        self._log.warning("%s%s", message, suffix)


@dataclass
class NodeStats:
    """Counts per key: what was delivered, rejected (bad payload), failed (callback raised)."""

    received: Counter[str] = field(default_factory=Counter)
    rejected: Counter[str] = field(default_factory=Counter)
    failed: Counter[str] = field(default_factory=Counter)
    published: Counter[str] = field(default_factory=Counter)
    throttled: Counter[str] = field(default_factory=Counter)


class Subscription:
    """What the ``subscribe*`` methods return: ``close()`` (or zenoh's word, ``undeclare()``)
    stops the deliveries. A message already being delivered on another thread may still arrive;
    closing twice, or after the node has closed, does nothing."""

    __slots__ = ("_cancel", "key")

    def __init__(self, key: str, cancel: Callable[[], None]) -> None:
        self.key = key
        self._cancel: Callable[[], None] | None = cancel

    @property
    def closed(self) -> bool:
        """Whether ``close()`` was called (closing the node does not set it)."""
        return self._cancel is None

    def close(self) -> None:
        cancel, self._cancel = self._cancel, None
        if cancel is not None:
            cancel()

    undeclare = close

    def __repr__(self) -> str:
        return f"Subscription({self.key!r}{', closed' if self.closed else ''})"


class Publisher(Generic[M]):
    """Publishes one message type on one key; ``publish`` refuses any other type."""

    def __init__(self, node: Node, key: str, msg_type: type[M]) -> None:
        if msg_type not in codec.MESSAGE_TYPES:
            raise TypeError(f"not a pidrone message type: {msg_type!r}")
        self.node = node
        self.key = key
        self.msg_type = msg_type
        self._encode = codec.encoder(msg_type)
        self._published = node.stats.published

    def publish(self, msg: M) -> None:
        """Send ``msg`` (encoded now: it may be changed and published again afterwards)."""
        if type(msg) is not self.msg_type:  # lcm-gen's classes have no subclasses
            self._refuse(msg)
        self.node._put(self.key, self._encode(msg))
        self._published[self.key] += 1

    def hand_over(self, msg: M) -> None:
        """Send ``msg`` and give it up: neither it nor anything it holds may change afterwards
        (rospy's rule for a publisher with a queue). A replay encodes what it is handed in
        batches, away from the filter steps; a live node encodes it at once."""
        if type(msg) is not self.msg_type:
            self._refuse(msg)
        self.node._put_message(self.key, msg, self._encode)
        self._published[self.key] += 1

    def _refuse(self, msg: object) -> None:
        raise TypeError(
            f"publisher on {self.key!r} sends {self.msg_type.__name__}, got {type(msg).__name__}"
        )


class Rate(ABC):
    """Regulates a loop at ``hz`` (rospy.Rate): ``sleep()`` waits until the next tick."""

    def __init__(self, hz: float) -> None:
        if not hz > 0:
            raise ValueError(f"rate must be positive, got {hz!r} Hz")
        self.hz = float(hz)
        self.period = 1.0 / self.hz

    @abstractmethod
    def sleep(self) -> None: ...


class Node(ABC):
    """One service's view of the bus. Use as a context manager so it always closes."""

    def __init__(self, name: str, drone: str) -> None:
        self.name = name
        self.keys = Keys(drone)
        self.log = logging.getLogger(f"pidrone.{name}")
        self.stats = NodeStats()
        self.warn = ThrottledLog(self.log)
        self._shutdown = threading.Event()
        # Exceptions of these types raised in a callback stop the node rather than being logged
        # and skipped: the student runner stops at the first unfinished TODO this way.
        self.fatal_exceptions: tuple[type[BaseException], ...] = ()
        self.fatal_error: BaseException | None = None
        self._throttle_us: dict[str, int] = {}
        self._last_delivery: dict[str, int] = {}
        self.devices: dict[str, bool] = {}  # device name -> answering, see device_online()

    @property
    def drone(self) -> str:
        return self.keys.drone

    # -- the API ---------------------------------------------------------------------------
    def subscribe(
        self,
        key: str,
        msg_type: type[M],
        callback: Callable[[M], object],
        *,
        on_reject: Callable[[str], None] | None = None,
    ) -> Subscription:
        """Call ``callback(msg)`` for every valid ``msg_type`` payload on ``key`` (may hold
        wildcards). Bad payloads are logged and counted, never passed on;
        ``on_reject(concrete_key)`` is told of each one after it is logged."""
        return self._subscribe_typed(
            key, msg_type, self._typed_delivery(on_reject, callback, keyed=False)
        )

    def subscribe_keyed(
        self,
        key: str,
        msg_type: type[M],
        callback: Callable[[str, M], object],
        *,
        on_reject: Callable[[str], None] | None = None,
        queued: bool = False,
    ) -> Subscription:
        """``subscribe``, calling ``callback(concrete_key, msg)``: on a wildcard subscription
        the drone a message came from is only in its key (the dashboard's intake).

        ``queued=True`` is for an intake of thousands of messages a second that may be a few
        milliseconds late: the transport queues them and one thread of the node delivers them
        in batches, at about half the CPU a message of a callback called by the transport. The
        order is kept per subscription, not between subscriptions."""
        return self._subscribe_typed(
            key, msg_type, self._typed_delivery(on_reject, callback, keyed=True), queued
        )

    def publish_raw(self, key: str, payload: bytes) -> None:
        """Put already-encoded bytes on ``key`` (the player republishing a log)."""
        self._declare_publisher(key)
        self._put(key, payload)
        self.stats.published[key] += 1

    def subscribe_raw(self, key: str, callback: RawCallback) -> Subscription:
        """Call ``callback(key, payload)`` with undecoded bytes (recorder, echo)."""

        def deliver(concrete_key: str, payload: bytes) -> None:
            self.stats.received[concrete_key] += 1
            self._run_callback(concrete_key, callback, concrete_key, payload)

        return self._subscribe(key, deliver)

    def subscribe_raw_with_source(self, key: str, callback: SourcedCallback) -> Subscription:
        """``subscribe_raw``, calling ``callback(key, payload, publisher)``: ``publisher`` names
        the publishing entity (its session and entity ids, a str) when the transport says who
        sent it, else None (a replay, a plain zenoh publisher). A restarted service is a new
        publisher, and so is a second one on the same key (``seq_gaps.GapCounter``)."""

        def deliver(concrete_key: str, payload: bytes, publisher: str | None) -> None:
            self.stats.received[concrete_key] += 1
            self._run_callback(concrete_key, callback, concrete_key, payload, publisher)

        return Subscription(key, self._subscribe_sourced_raw(key, deliver))

    def throttle(self, key: str, hz: float) -> None:
        """Deliver at most ``hz`` messages a second on ``key`` to this node's typed
        subscriptions, dropping the rest (the handout's throttled topics). Time is the node's
        clock, so a replay throttles exactly as the live run did."""
        if not hz > 0:
            raise ValueError(f"throttle rate must be positive, got {hz!r}")
        self._throttle_us[key] = round(1e6 / hz)

    def _throttled(self, key: str) -> bool:
        interval = self._throttle_us.get(key)
        if interval is None:
            return False
        now = self.now_utime()  # integer µs: exact intervals in replay
        last = self._last_delivery.get(key)
        if last is not None and 0 <= now - last < interval:
            self.stats.throttled[key] += 1
            return True
        self._last_delivery[key] = now
        return False

    def publisher(self, key: str, msg_type: type[M]) -> Publisher[M]:
        self._declare_publisher(key)
        return Publisher(self, key, msg_type)

    @abstractmethod
    def rate(self, hz: float) -> Rate: ...

    @abstractmethod
    def now(self) -> float:
        """Seconds on this node's clock (wall clock for Zenoh, virtual time for replay)."""

    def now_utime(self) -> int:
        return round(self.now() * 1e6)

    def ok(self) -> bool:
        return not self._shutdown.is_set()

    def has_subscribers(self, key: str) -> bool:
        """Whether anyone listens on ``key`` (a declared publisher's key). Replay: always."""
        return True

    def wait_for_subscribers(self, keys: list[str], timeout: float = 3.0) -> list[str]:
        """Declare publishers on ``keys`` and wait up to ``timeout`` s until each is matched by
        a subscriber, so the first messages are not lost; log and return those still alone."""
        for key in keys:
            self._declare_publisher(key)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self.ok():
            if all(self.has_subscribers(key) for key in keys):
                self.wait(0.2)  # routes to every subscriber settle shortly after the first
                return []
            self.wait(0.05)
        alone = [key for key in keys if not self.has_subscribers(key)]
        if alone:
            self.log.info("no subscribers yet on %s: publishing anyway", ", ".join(alone))
        return alone

    def device_online(self, device: str, online: bool) -> None:
        """Say whether a device this service drives answers (a sensor, a flight controller).
        On Zenoh this holds the liveliness token ``pidrone/<drone>/device/<device>`` while it
        does, so ``pidrone doctor`` and the dashboard see a sensor unplugged mid-run."""
        if self.devices.get(device) == online:
            return
        self.devices[device] = online
        self._device_changed(device, online)

    def wait(self, seconds: float) -> bool:
        """Sleep up to ``seconds`` of wall-clock time, whatever the node's clock (timeouts of
        I/O and of other processes); return True early when the node is shut down."""
        return self._shutdown.wait(seconds)

    def sleep(self, seconds: float) -> bool:
        """Let ``seconds`` pass on this node's clock and return True once the node has stopped
        (``ok()`` is False): a live node wakes early when it is shut down, a replay delivers
        every event due meanwhile. ``while not node.sleep(period): ...`` ends with the node."""
        self._shutdown.wait(max(0.0, seconds))
        return not self.ok()

    def shutdown(self) -> None:
        """Ask the node to stop: ``ok()`` turns False and ``spin()`` returns."""
        self._shutdown.set()

    def spin(self) -> None:
        """Block until shutdown (callback-driven services)."""
        while not self._shutdown.wait(0.1):
            pass

    def close(self) -> None:
        self.shutdown()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _typed_delivery(
        self,
        on_reject: Callable[[str], None] | None,
        callback: Callable[..., object],
        keyed: bool,
    ) -> TypedCallback:
        """The delivery of a typed subscription, given the decoded message or the
        ``DecodeError`` of its payload: throttle, refuse the error (logged, counted and
        reported, never passed on), count, then ``callback(msg)`` (or
        ``callback(concrete_key, msg)`` when ``keyed``), its exceptions contained.

        This is every message's path, so it is one function with its lookups bound once."""
        received = self.stats.received
        refused = codec.DecodeError

        def deliver(concrete_key: str, msg: Any) -> None:
            if self._throttle_us and self._throttled(concrete_key):
                return
            if type(msg) is refused:
                self.stats.rejected[concrete_key] += 1
                self.warn.warning(f"reject:{concrete_key}", str(msg))
                if on_reject is not None:
                    on_reject(concrete_key)
                return
            received[concrete_key] += 1
            try:
                if keyed:
                    callback(concrete_key, msg)
                else:
                    callback(msg)
            except BaseException as exc:
                if not self._callback_raised(concrete_key, exc):
                    raise

        return deliver

    def _subscribe_typed(
        self, key: str, msg_type: type, deliver: TypedCallback, queued: bool = False
    ) -> Subscription:
        """Decode each payload as it comes and hand it to ``deliver``. A backend that has its
        payloads in advance (the replay) overrides this to decode them in batches."""
        attempt = codec.try_decoder(msg_type)

        def decode_and_deliver(concrete_key: str, payload: bytes) -> None:
            deliver(concrete_key, attempt(payload, concrete_key))

        return self._subscribe(key, decode_and_deliver, queued)

    def _subscribe(self, key: str, deliver: RawCallback, queued: bool = False) -> Subscription:
        backend = self._subscribe_queued_raw if queued else self._subscribe_raw
        return Subscription(key, backend(key, deliver))

    # -- for the backends ------------------------------------------------------------------
    @abstractmethod
    def _subscribe_raw(self, key: str, deliver: RawCallback) -> Callable[[], None]:
        """Call ``deliver(concrete_key, payload)`` for every payload on ``key``; return the
        function that stops it (``Subscription.close`` calls it once)."""

    def _subscribe_sourced_raw(self, key: str, deliver: SourcedCallback) -> Callable[[], None]:
        """``_subscribe_raw`` that also hands over who published each payload; a backend that
        cannot tell says None."""
        return self._subscribe_raw(key, lambda k, payload: deliver(k, payload, None))

    def _subscribe_queued_raw(self, key: str, deliver: RawCallback) -> Callable[[], None]:
        """``_subscribe_raw`` for ``queued=True``; a backend without a cheaper queued
        delivery delivers as it always does."""
        return self._subscribe_raw(key, deliver)

    @abstractmethod
    def _put(self, key: str, payload: bytes) -> None:
        """Send already-encoded ``payload`` on ``key``: the publishing hook of a backend,
        called by ``Publisher.publish`` and ``publish_raw`` after their checks (and by
        ``_put_message`` unless the backend overrides that)."""

    def _put_message(self, key: str, msg: Any, encode: Callable[[Any], bytes]) -> None:
        """Send ``msg``, handed over (``Publisher.hand_over``): a backend may encode it later."""
        self._put(key, encode(msg))

    def _device_changed(self, device: str, online: bool) -> None:  # noqa: B027 (optional hook)
        """Backends that can announce a device's liveliness do it here."""

    def _declare_publisher(self, key: str) -> None:  # noqa: B027 (optional hook)
        """Backends that declare publishers up front do it here (never inside a callback)."""

    def _run_callback(self, key: str, callback: Callable[..., object], *args: Any) -> None:
        """Run ``callback(*args)`` for a message on ``key``; an exception is logged with the
        line it came from, and the node keeps running (a student's bug must not take the other
        services down)."""
        try:
            callback(*args)
        except BaseException as exc:
            if not self._callback_raised(key, exc):
                raise

    def _callback_raised(self, key: str, exc: BaseException) -> bool:
        """Contain a callback's exception, or return False to let it propagate
        (KeyboardInterrupt, SystemExit): one of ``fatal_exceptions`` stops the node, any other
        ``Exception`` is counted and logged with its line."""
        if isinstance(exc, self.fatal_exceptions):
            if self.fatal_error is None:
                self.fatal_error = exc
            self.shutdown()
            return True
        if isinstance(exc, Exception):
            self.stats.failed[key] += 1
            frame = traceback.extract_tb(exc.__traceback__)[-1]
            self.warn.warning(
                f"callback:{key}:{frame.filename}:{frame.lineno}",
                f"callback for {key!r} raised {type(exc).__name__}: {exc} "
                f"(at {frame.filename}:{frame.lineno}, in {frame.name}: {frame.line})",
            )
            return True
        return False
