"""The Zenoh backend of the Node runtime: a real session, wall-clock time.

Callbacks run directly on the thread of Zenoh that receives the sample (``indirect=False``):
zenoh-python's default gives every subscription a thread of its own, which let an IMU reading
overtake the range reading published just before it. Now messages that come over one
connection are handled one at a time, in the order they were sent; messages from different
processes (a range driver and an IMU bridge) can still arrive concurrently, which is why the
handout's ``in_callback`` flag exists. Keep callbacks short: a slow one holds up that connection
for this process. Closing undeclares subscribers and publishers before the session, which is
what lets a service exit promptly on SIGINT.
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
                # not listed once close() has taken it: undeclared there, with the session
                if not any(s is sub for s in self._subscribers):
                    return
                self._subscribers = [s for s in self._subscribers if s is not sub]
            sub.undeclare()

        return cancel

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
        with self._put_lock, self._lock:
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
