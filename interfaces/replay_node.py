"""The replay backend of the Node runtime: virtual time, deterministic, as fast as the CPU allows.

Events (``utime``, key, payload) are delivered in timestamp order (ties keep their input order).
A callback-driven service runs with ``spin()``, which delivers everything. A loop-driven one
(the student's ``start_loop``) runs unmodified: each ``rate.sleep()`` advances the virtual clock
to the next tick and first delivers every event due at or before it; ``ok()`` turns False once
the events are exhausted and the clock has passed the end.

What the services publish is kept in ``outputs`` and also delivered, at the current virtual time,
to this node's own subscribers, so several services can share one replay (an estimator and the
analytics that watches it).

The events are sorted once and read in order; only those local publications go through a heap.
A heap of every event would also give the order, but each pop then reads a dozen tuples spread
over memory, which the filter's own work between two events has pushed out of the caches.

For the same reason the codec runs in batches, not between two filter steps: the events'
payloads are decoded ``WINDOW`` at a time for the typed subscriptions that will receive them
(each subscription its own message, as on a live node), and what is handed over
(``Publisher.hand_over``, the estimators' states) is encoded when the next window is prepared,
or when ``outputs`` is read. A payload that does not decode is refused at its delivery, in its
turn, as on a live node. ``bench/replay_speed.py`` measures what this saves.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any, NamedTuple

import zenoh

from pidrone.interfaces import codec
from pidrone.interfaces.keys import parse
from pidrone.interfaces.node import Node, Rate, RawCallback, Subscription, TypedCallback

WINDOW = 256  # events decoded at a time, ahead of their delivery
# A route: who receives a key's payloads, and how each is decoded for it (None: raw bytes).
Route = tuple[Callable[[str, Any], None], Callable[[bytes, str], Any] | None]


class Output(NamedTuple):
    """One published message: a tuple of atoms, which the garbage collector soon stops
    tracking (a long replay keeps thousands of them)."""

    utime: int
    key: str
    payload: bytes


class VirtualRate(Rate):
    def __init__(self, node: ReplayNode, hz: float) -> None:
        super().__init__(hz)
        self._node = node
        self._period_us = 1e6 / self.hz
        self._next_us = node._now_us + self._period_us

    def sleep(self) -> None:
        self._node._advance_to(self._next_us)
        self._next_us += self._period_us


class ReplayNode(Node):
    """A Node whose clock is the timestamps of a recorded or simulated event stream."""

    def __init__(
        self,
        events: Iterable[tuple[int, str, bytes]],
        name: str = "replay",
        drone: str | None = None,
        end_utime: int | None = None,
    ) -> None:
        # (utime, order, key, payload); ties of utime keep their input order
        self._events: list[tuple[int, int, str, bytes]] = [
            (int(utime), order, key, bytes(payload))
            for order, (utime, key, payload) in enumerate(events)
        ]
        self._events.sort()
        self._next = 0  # index of the next event to deliver
        self._local: list[tuple[int, int, str, bytes]] = []  # heap of local publications
        self._order = len(self._events)  # after every event's: a tie goes to the event
        if drone is None:
            parsed = parse(self._events[0][2]) if self._events else None
            drone = parsed.drone if parsed else "replay"
        super().__init__(name, drone)
        self._now_us: float = float(self._events[0][0]) if self._events else 0.0
        self._stopped = False  # shutdown() called: a plain flag, read before every event
        last = self._events[-1][0] if self._events else 0
        self.end_utime = last if end_utime is None else end_utime
        self._subscriptions: list[tuple[zenoh.KeyExpr, Route]] = []
        self._routes: dict[str, list[Route]] = {}
        # The deliveries of events [_window_start, _window_end): (receiver, what it receives).
        self._window: list[Sequence[tuple[Callable[[str, Any], None], Any]]] = []
        self._window_start = self._window_end = 0
        self._outputs: list[Output] = []
        # Publications not yet in _outputs: (utime, key, payload or message, its encoder or None)
        self._unencoded: list[tuple[int, str, Any, Callable[[Any], bytes] | None]] = []

    @property
    def outputs(self) -> list[Output]:
        """Everything published so far, in order."""
        self._encode_outputs()
        return self._outputs

    # -- clock -----------------------------------------------------------------------------
    def now(self) -> float:
        return self._now_us / 1e6

    def now_utime(self) -> int:
        return round(self._now_us)

    def rate(self, hz: float) -> Rate:
        return VirtualRate(self, hz)

    def ok(self) -> bool:
        return super().ok() and (self.pending > 0 or self._now_us <= self.end_utime)

    @property
    def pending(self) -> int:
        return len(self._events) - self._next + len(self._local)

    def shutdown(self) -> None:
        super().shutdown()
        self._stopped = True

    # -- delivery --------------------------------------------------------------------------
    def spin(self) -> None:
        """Deliver every remaining event (callback-driven services)."""
        self._advance_to(math.inf)

    def run_until(self, utime: float) -> None:
        self._advance_to(utime)

    def sleep(self, seconds: float) -> bool:
        """Advance the virtual clock by ``seconds``, delivering every event due by then; True
        once the node has stopped (shut down, or its events exhausted and their end passed)."""
        self._advance_to(self._now_us + max(0.0, seconds) * 1e6)
        return not self.ok()

    def _advance_to(self, target_us: float) -> None:
        events, local = self._events, self._local
        count = len(events)
        while not self._stopped:
            at = self._next
            if at < count and (not local or events[at] < local[0]):
                event = events[at]
                if event[0] > target_us:
                    break
                if at >= self._window_end:
                    self._prepare_window()
                deliveries = self._window[at - self._window_start]
                self._next = at + 1
            elif local and local[0][0] <= target_us:
                event = heapq.heappop(local)
                deliveries = self._deliveries(event[2], event[3])
            else:
                break
            utime, _, key, _ = event
            if utime > self._now_us:
                self._now_us = float(utime)
            for deliver, item in deliveries:
                deliver(key, item)
        self._encode_outputs()
        if math.isfinite(target_us):
            self._now_us = max(self._now_us, target_us)
        else:
            self._now_us = max(self._now_us, float(self.end_utime)) + 1.0

    def _prepare_window(self) -> None:
        """Decode the next ``WINDOW`` events for their subscribers (and, first, encode what was
        handed over meanwhile): the codec's work in one batch."""
        self._encode_outputs()
        start = self._next
        end = min(start + WINDOW, len(self._events))
        deliveries = self._deliveries
        self._window = [deliveries(key, payload) for _, _, key, payload in self._events[start:end]]
        self._window_start, self._window_end = start, end

    def _deliveries(self, key: str, payload: bytes) -> list[tuple[TypedCallback, Any]]:
        return [
            (deliver, payload if attempt is None else attempt(payload, key))
            for deliver, attempt in self._route(key)
        ]

    def _route(self, key: str) -> list[Route]:
        routed = self._routes.get(key)
        if routed is None:
            concrete = zenoh.KeyExpr(key)
            routed = [r for expr, r in self._subscriptions if expr.intersects(concrete)]
            self._routes[key] = routed
        return routed

    def _subscribe_raw(self, key: str, deliver: RawCallback) -> Callable[[], None]:
        return self._add_route(key, (deliver, None))

    def _subscribe_typed(
        self, key: str, msg_type: type, deliver: TypedCallback, queued: bool = False
    ) -> Subscription:
        return Subscription(key, self._add_route(key, (deliver, codec.try_decoder(msg_type))))

    def _add_route(self, key: str, route: Route) -> Callable[[], None]:
        entry = (zenoh.KeyExpr(key), route)
        self._subscriptions.append(entry)
        self._routes_changed()

        def cancel() -> None:
            self._subscriptions = [s for s in self._subscriptions if s is not entry]
            self._routes_changed()

        return cancel

    def _routes_changed(self) -> None:
        """Routes are rebuilt on the next event, and the events decoded ahead for the old ones
        are decoded again (a callback may subscribe or cancel mid-window)."""
        self._routes.clear()
        self._window_end = min(self._window_end, self._next)

    def _put(self, key: str, payload: bytes) -> None:
        self._put_message(key, payload, None)

    def _put_message(self, key: str, item: Any, encode: Callable[[Any], bytes] | None) -> None:
        """Every publication of this node passes here once, when it is made (``item`` is the
        payload when ``encode`` is None): kept for ``outputs`` (a handed-over message unencoded
        until the next batch) and, when this node subscribes to ``key`` itself, queued for
        delivery at the current virtual time."""
        utime = round(self._now_us)
        routed = self._routes.get(key)
        if routed or (routed is None and self._route(key)):  # local subscribers need bytes now
            if encode is not None:
                item, encode = encode(item), None
            heapq.heappush(self._local, (utime, self._order, key, item))
            self._order += 1
        self._unencoded.append((utime, key, item, encode))

    def _encode_outputs(self) -> None:
        """Encode what was handed over since the last batch, into ``outputs`` in order. A
        message that does not encode (a field of the wrong type) is logged and left out."""
        unencoded = self._unencoded
        if not unencoded:
            return
        keep = self._outputs.append
        for utime, key, item, encode in unencoded:
            if encode is not None:
                try:
                    item = encode(item)
                except codec.ENCODE_ERRORS as exc:
                    self.stats.failed[key] += 1
                    self.log.error("a message handed over on %r did not encode: %s", key, exc)
                    continue
            keep(Output(utime, key, item))
        unencoded.clear()

    def outputs_on(self, key: str) -> list[Output]:
        return [o for o in self.outputs if o.key == key]
