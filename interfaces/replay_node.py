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
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable
from typing import NamedTuple

import zenoh

from pidrone.interfaces.keys import parse
from pidrone.interfaces.node import Node, Rate, RawCallback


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
        self._events: list[tuple[int, int, str, bytes]] = sorted(
            (int(utime), order, key, bytes(payload))
            for order, (utime, key, payload) in enumerate(events)
        )
        self._next = 0  # index of the next event to deliver
        self._local: list[tuple[int, int, str, bytes]] = []  # heap of local publications
        self._order = len(self._events)  # after every event's: a tie goes to the event
        if drone is None:
            parsed = parse(self._events[0][2]) if self._events else None
            drone = parsed.drone if parsed else "replay"
        super().__init__(name, drone)
        self._now_us: float = float(self._events[0][0]) if self._events else 0.0
        last = self._events[-1][0] if self._events else 0
        self.end_utime = last if end_utime is None else end_utime
        self._subscriptions: list[tuple[zenoh.KeyExpr, RawCallback]] = []
        self._routes: dict[str, list[RawCallback]] = {}
        self.outputs: list[Output] = []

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
        events, local, routes = self._events, self._local, self._routes
        count, stopped = len(events), self._shutdown.is_set
        while not stopped():
            if self._next < count and (not local or events[self._next] < local[0]):
                event = events[self._next]
                if event[0] > target_us:
                    break
                self._next += 1
            elif local and local[0][0] <= target_us:
                event = heapq.heappop(local)
            else:
                break
            utime, _, key, payload = event
            if utime > self._now_us:
                self._now_us = float(utime)
            routed = routes.get(key)
            for deliver in self._route(key) if routed is None else routed:
                deliver(key, payload)
        if math.isfinite(target_us):
            self._now_us = max(self._now_us, target_us)
        else:
            self._now_us = max(self._now_us, float(self.end_utime)) + 1.0

    def _route(self, key: str) -> list[RawCallback]:
        routed = self._routes.get(key)
        if routed is None:
            concrete = zenoh.KeyExpr(key)
            routed = [d for expr, d in self._subscriptions if expr.intersects(concrete)]
            self._routes[key] = routed
        return routed

    def _subscribe_raw(self, key: str, deliver: RawCallback) -> Callable[[], None]:
        entry = (zenoh.KeyExpr(key), deliver)
        self._subscriptions.append(entry)
        self._routes.clear()

        def cancel() -> None:
            self._subscriptions = [s for s in self._subscriptions if s is not entry]
            self._routes.clear()  # rebuilt on the next event without it

        return cancel

    def _put(self, key: str, payload: bytes) -> None:
        utime = round(self._now_us)
        self.outputs.append(Output(utime, key, payload))
        routed = self._routes.get(key)
        if routed or (routed is None and self._route(key)):  # queued for local subscribers only
            heapq.heappush(self._local, (utime, self._order, key, payload))
            self._order += 1

    def outputs_on(self, key: str) -> list[Output]:
        return [o for o in self.outputs if o.key == key]
