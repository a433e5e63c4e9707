"""The Zenoh backend of the Node runtime: a real session, wall-clock time.

Callbacks run directly on the thread of Zenoh that receives the sample (``indirect=False``):
zenoh-python's default gives every subscription a thread of its own, which let an IMU reading
overtake the range reading published just before it. Now messages that come over one
connection are handled one at a time, in the order they were sent; messages from different
processes (a range driver and an IMU bridge) can still arrive concurrently, which is why the
handout's ``in_callback`` flag exists. Keep callbacks short: a slow one holds up that connection
for this process. Closing undeclares subscribers and publishers before the session, which is
what lets a service exit promptly on SIGINT.

A queued subscription (``queued=True``, the dashboard's intake of every drone's 1 kHz IMU) is
the cheaper path for thousands of messages a second: Zenoh puts its samples in a bounded FIFO
without taking the GIL, and one thread of the node empties every queued subscription's FIFO in
turn, sleeping ``QUEUE_POLL_S`` when all are empty. Measured here at 12k samples a second: 12 µs
of CPU a sample against 30 µs for a callback that Zenoh's thread calls (which has to take the
GIL for each sample and contends for it with the process's other threads).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import zenoh

from pidrone.interfaces.keys import Keys, default_drone_name
from pidrone.interfaces.node import Node, Rate, RawCallback
from pidrone.interfaces.transport import open_session
from pidrone.interfaces.transport_options import TransportOptions

QUEUE_SAMPLES = 1 << 16  # per queued subscription (~4 s of 4 drones x 1 kHz); full: Zenoh waits
QUEUE_POLL_S = 0.005  # the drain thread's sleep when every queue is empty
QUEUE_BATCH = 512  # samples taken from one queue before the next queue's turn


class WallRate(Rate):
    """rospy.Rate on the monotonic clock; after a long stall it re-anchors instead of
    bursting to catch up."""

    def __init__(self, node: ZenohNode, hz: float) -> None:
        super().__init__(hz)
        self._node = node
        self._next = time.monotonic() + self.period

    def sleep(self) -> None:
        delay = self._next - time.monotonic()
        if delay > 0:
            self._node.sleep(delay)
            self._next += self.period
        else:
            self._next = time.monotonic() + self.period


class ZenohNode(Node):
    """A Node over a real Zenoh session. Declares the liveliness token
    ``pidrone/<drone>/alive/<name>`` for as long as it is open."""

    def __init__(
        self,
        name: str,
        drone: str | None = None,
        transport: TransportOptions | None = None,
    ) -> None:
        super().__init__(name, drone or default_drone_name())
        self.transport = transport or TransportOptions()
        self.session = open_session(self.transport, self.log)
        self._subscribers: list[zenoh.Subscriber] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()
        # Held across each put: zenoh refuses to undeclare a publisher while another thread is
        # inside its put() ("RuntimeError: Already borrowed"), so close() waits for it.
        self._put_lock = threading.Lock()
        self._closed = False
        # Queued subscriptions: (subscriber, deliver), replaced (never mutated) under _lock so
        # the drain thread can iterate it; _drain_lock is held while a subscriber's queue is
        # emptied, so undeclaring never meets a try_recv on another thread.
        self._queued: tuple[tuple[zenoh.Subscriber, RawCallback], ...] = ()
        self._drain_lock = threading.RLock()
        self._drain_stop = threading.Event()
        self._drainer: threading.Thread | None = None
        self._token = self.session.liveliness().declare_token(self.keys.alive(name))
        self._device_tokens: dict[str, zenoh.LivelinessToken] = {}

    def now(self) -> float:
        return time.time()

    def rate(self, hz: float) -> Rate:
        return WallRate(self, hz)

    def _subscribe_raw(self, key: str, deliver: RawCallback) -> Callable[[], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            deliver(str(sample.key_expr), sample.payload.to_bytes())

        sub = self.session.declare_subscriber(
            key, zenoh.handlers.Callback(on_sample, indirect=False)
        )
        with self._lock:
            self._subscribers.append(sub)

        def cancel() -> None:
            with self._lock:
                listed = self._forget(sub)
            if listed:
                sub.undeclare()

        return cancel

    def _forget(self, sub: zenoh.Subscriber) -> bool:
        """Take ``sub`` off the list (under ``_lock``); False when it was not on it: close() has
        taken it, and undeclared it there, with the session."""
        if not any(s is sub for s in self._subscribers):
            return False
        self._subscribers = [s for s in self._subscribers if s is not sub]
        return True

    def _subscribe_queued_raw(self, key: str, deliver: RawCallback) -> Callable[[], None]:
        sub = self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(QUEUE_SAMPLES))
        entry = (sub, deliver)
        with self._lock:
            self._subscribers.append(sub)
            self._queued = (*self._queued, entry)
            if self._drainer is None:
                self._drainer = threading.Thread(
                    target=self._drain, name=f"{self.name}-queued-intake", daemon=True
                )
                self._drainer.start()

        def cancel() -> None:
            with self._drain_lock, self._lock:
                self._queued = tuple(e for e in self._queued if e is not entry)
                listed = self._forget(sub)
            if listed:
                sub.undeclare()

        return cancel

    def _drain(self) -> None:
        """The queued subscriptions' thread: deliver what their FIFOs hold, batch by batch."""
        while not self._drain_stop.is_set():
            delivered = 0
            for entry in self._queued:
                with self._drain_lock:
                    if self._drain_stop.is_set():
                        return
                    if not any(e is entry for e in self._queued):
                        continue  # cancelled meanwhile: its subscriber is undeclared
                    delivered += self._deliver_queued(*entry)
            if not delivered:
                self._drain_stop.wait(QUEUE_POLL_S)

    def _deliver_queued(self, sub: zenoh.Subscriber, deliver: RawCallback) -> int:
        """Up to ``QUEUE_BATCH`` samples of ``sub``'s queue to ``deliver``; how many there were."""
        for taken in range(QUEUE_BATCH):
            try:
                sample = sub.try_recv()
            except zenoh.ZError:  # a callback cancelled this subscription: nothing more comes
                return taken
            if sample is None:
                return taken
            key = str(sample.key_expr)
            try:
                deliver(key, sample.payload.to_bytes())
            except Exception as exc:  # the callbacks' own are contained in deliver already
                self.warn.warning(f"queued:{key}", f"delivery on {key!r} failed: {exc!r}")
        return QUEUE_BATCH

    def _declare_publisher(self, key: str) -> None:
        with self._lock:
            if key not in self._publishers:
                self._publishers[key] = self.session.declare_publisher(key)

    def _put(self, key: str, payload: bytes) -> None:
        with self._put_lock:
            if self._closed:
                return
            publisher = self._publishers.get(key)
            if publisher is None:
                self._declare_publisher(key)
                publisher = self._publishers[key]
            publisher.put(payload)

    def _device_changed(self, device: str, online: bool) -> None:
        with self._lock:
            if self._closed:
                return
            token = self._device_tokens.pop(device, None)
            if online:
                key = self.keys.device(device)
                self._device_tokens[device] = self.session.liveliness().declare_token(key)
        if token is not None:
            token.undeclare()

    def has_subscribers(self, key: str) -> bool:
        publisher = self._publishers.get(key)
        if publisher is None:
            return False
        return publisher.matching_status.matching  # type: ignore[attr-defined]  # stub says bool

    def alive_services(self, drone: str = "*", timeout: float = 1.0) -> list[str]:
        """Keys of the liveliness tokens currently declared (``pidrone/<drone>/alive/*``)."""
        return self._liveliness(Keys(drone).alive(), timeout)

    def online_devices(self, drone: str = "*", timeout: float = 1.0) -> list[str]:
        """Keys of the devices that answer (``pidrone/<drone>/device/*``)."""
        return self._liveliness(Keys(drone).device(), timeout)

    def _liveliness(self, key: str, timeout: float) -> list[str]:
        replies = self.session.liveliness().get(key, timeout=timeout)
        return sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)

    def close(self) -> None:
        self.shutdown()
        self._drain_stop.set()
        drainer = self._drainer
        if drainer is not None and drainer is not threading.current_thread():
            drainer.join(timeout=5.0)
        with self._put_lock, self._drain_lock, self._lock:
            if self._closed:
                return
            self._closed = True
            subscribers, self._subscribers = self._subscribers, []
            publishers, self._publishers = list(self._publishers.values()), {}
            devices, self._device_tokens = list(self._device_tokens.values()), {}
        entities: list[zenoh.Subscriber | zenoh.Publisher | zenoh.LivelinessToken]
        entities = [*subscribers, *publishers, *devices, self._token]
        for entity in entities:
            try:
                entity.undeclare()
            except zenoh.ZError as exc:
                self.log.debug("undeclare failed during close: %s", exc)
        self.session.close()
