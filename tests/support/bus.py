"""A plain Zenoh peer session on a test's rendezvous: publish raw bytes, collect samples in
arrival order. The ``open_bus`` fixture of ``tests/conftest.py`` opens them.
"""

from __future__ import annotations

import contextlib
import json
import math
import threading
import time
from dataclasses import dataclass
from typing import TypeVar

import zenoh

from pidrone.interfaces import Keys, codec
from tests.support.waiting import wait_until

M = TypeVar("M")


@dataclass(frozen=True)
class Received:
    key: str
    payload: bytes
    arrival: float  # time.monotonic() at delivery


class Collector:
    """The samples of one subscription, in arrival order."""

    def __init__(self) -> None:
        self._items: list[Received] = []
        self._lock = threading.Lock()

    def add(self, sample: zenoh.Sample) -> None:
        item = Received(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic())
        with self._lock:
            self._items.append(item)

    @property
    def items(self) -> list[Received]:
        with self._lock:
            return list(self._items)

    def on(self, key: str, since: float = -math.inf) -> list[Received]:
        return [r for r in self.items if r.key == key and r.arrival > since]

    def decoded(self, key: str, msg_type: type[M], since: float = -math.inf) -> list[M]:
        """Every payload on ``key`` that arrived after ``since`` (monotonic), decoded; one that
        does not decode raises ``DecodeError`` and fails the test."""
        return [codec.decode(r.payload, msg_type, r.key) for r in self.on(key, since)]

    def wait_for(
        self, key: str, count: int = 1, timeout: float = 15.0, since: float = -math.inf
    ) -> list[Received]:
        """Wait until ``count`` samples on ``key`` arrived after ``since``; fail otherwise."""
        wait_until(lambda: len(self.on(key, since)) >= count, timeout)
        samples = self.on(key, since)
        assert len(samples) >= count, (
            f"{len(samples)} of {count} samples on {key!r} within {timeout:g} s "
            f"(keys seen: {sorted({r.key for r in self.items})})"
        )
        return samples


class Bus:
    """A plain peer session on a test's rendezvous: publish raw bytes, collect samples."""

    def __init__(self, endpoint: str) -> None:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("peer"))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        self.session = zenoh.open(conf)
        self._subscribers: list[zenoh.Subscriber] = []
        self._publishers: dict[str, zenoh.Publisher] = {}

    def collect(self, key_expr: str) -> Collector:
        collector = Collector()
        self._subscribers.append(self.session.declare_subscriber(key_expr, collector.add))
        return collector

    def publisher(self, key: str) -> zenoh.Publisher:
        if key not in self._publishers:
            self._publishers[key] = self.session.declare_publisher(key)
        return self._publishers[key]

    def put(self, key: str, payload: bytes) -> None:
        self.publisher(key).put(payload)

    def wait_subscribed(self, key: str, timeout: float = 10.0) -> None:
        """Wait until a subscriber matches ``key``: until then a put reaches nobody."""
        publisher = self.publisher(key)
        matched = wait_until(lambda: publisher.matching_status.matching, timeout)
        assert matched, f"no subscriber on {key!r} within {timeout:g} s"

    def alive(self, keys: Keys) -> set[str]:
        """Names of the services whose liveliness tokens are declared for ``keys``' drone."""
        replies = self.session.liveliness().get(keys.alive(), timeout=1.0)
        return {str(r.ok.key_expr).rsplit("/", 1)[1] for r in replies if r.ok is not None}

    def wait_alive(self, keys: Keys, names: set[str], timeout: float = 15.0) -> None:
        """Wait until every service in ``names`` has declared its liveliness token."""
        seen: set[str] = set()

        def ready() -> bool:
            nonlocal seen
            seen = self.alive(keys)
            return names <= seen

        assert wait_until(ready, timeout, 0.2), f"alive {sorted(seen)}, wanted {sorted(names)}"

    def close(self) -> None:
        for entity in [*self._subscribers, *self._publishers.values()]:
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()
        self.session.close()
