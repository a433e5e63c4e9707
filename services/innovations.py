"""Each measurement update's innovation on the bus (``innovation/<estimator>``, ``innovation_t``),
so a filter's consistency can be judged on a flight with no ground truth (``pidrone checkoff``).

The reference filters say what they folded in (:meth:`AltitudeEstimator.take_innovation`); a
student's filter is watched from outside, with no change to its code: its FilterPy UKF keeps
the innovation ``y`` and its covariance ``S`` after each ``update`` (:class:`UpdateWatcher`).
"""

from __future__ import annotations

import collections
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from pidrone.interfaces import Node, innovation_t, range_t


@dataclass(frozen=True)
class Innovation:
    """One update: the reading's time, the state predicted to it (before the update), the
    innovation z - h(prior) and its predicted covariance S."""

    utime: int
    prior_mean: np.ndarray
    prior_covariance: np.ndarray
    innovation: np.ndarray
    covariance: np.ndarray
    sensor: str = "range"


def innovation_msg(estimator: str, seq: int, update: Innovation) -> innovation_t | None:
    """The message of one update, or None when any of its numbers is not finite."""
    mean = np.asarray(update.prior_mean, dtype=float).ravel().tolist()
    y = np.asarray(update.innovation, dtype=float).ravel().tolist()
    n, m = len(mean), len(y)
    prior = np.asarray(update.prior_covariance, dtype=float).reshape(n, n).tolist()
    s = np.asarray(update.covariance, dtype=float).reshape(m, m).tolist()
    # one sum is finite unless a value is not (or it overflows: then each is looked at)
    if not math.isfinite(sum(mean) + sum(y) + sum(map(sum, prior)) + sum(map(sum, s))):
        values = [*mean, *y, *(v for row in (*prior, *s) for v in row)]
        if not all(map(math.isfinite, values)):
            return None
    msg = innovation_t()
    msg.header.utime = int(update.utime)
    msg.header.seq = int(seq) & 0x7FFFFFFF
    msg.header.frame_id = "world_z_up"
    msg.estimator, msg.sensor = estimator, update.sensor
    msg.n, msg.prior_mean, msg.prior_covariance = n, mean, prior
    msg.m, msg.innovation, msg.innovation_covariance = m, y, s
    return msg


class InnovationPublisher:
    """Publishes one estimator's updates; a non-finite one is skipped with a log line."""

    def __init__(self, node: Node, estimator: str) -> None:
        self.node, self.estimator = node, estimator
        self.pub = node.publisher(node.keys.innovation(estimator), innovation_t)
        self.seq = 0

    def publish(self, update: Innovation) -> None:
        msg = innovation_msg(self.estimator, self.seq, update)
        if msg is None:
            self.node.warn.warning(
                f"nan-innovation:{self.estimator}",
                f"{self.estimator}: an update with a non-finite innovation: not published",
            )
            return
        self.pub.hand_over(msg)
        self.seq += 1


# How many recent readings a watcher remembers to find the one an update used, and how many
# updates it keeps waiting for theirs.
RECENT_READINGS = 64
# An update whose reading is not heard yet: z, then the prior's mean and covariance, y and S.
Waiting = tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


class UpdateWatcher:
    """Watches a FilterPy UKF's ``update`` from outside: before it, the state (the prior the
    student's predict left); after it, ``y`` and ``S``. The reading's time is that of the
    latest range reading on the bus whose value is the ``z`` the update took (``ukf.z``; a
    student's loop may fuse a reading late). Created before the student's class, so that in a
    replay it hears each reading before the student's callback does; live, where callbacks run
    on threads of their own, an update whose reading it has not heard yet waits for it."""

    def __init__(self, node: Node, publish: Callable[[Innovation], None]) -> None:
        self.publish = publish
        self.readings: collections.deque[tuple[int, float]] = collections.deque(
            maxlen=RECENT_READINGS
        )
        self.waiting: collections.deque[Waiting] = collections.deque(maxlen=RECENT_READINGS)
        self.lock = threading.Lock()
        node.subscribe(node.keys.range, range_t, self._on_range)

    def watch(self, ukf: Any) -> None:
        """Wrap ``ukf.update`` (on the instance: the student's ``self.ukf.update(z)`` calls it)."""
        original = ukf.update

        def update(*args: Any, **kwargs: Any) -> Any:
            prior_mean = np.array(ukf.x, dtype=float, copy=True)
            prior_covariance = np.array(ukf.P, dtype=float, copy=True)
            result = original(*args, **kwargs)
            self._after(ukf, prior_mean, prior_covariance)
            return result

        ukf.update = update

    def _on_range(self, msg: range_t) -> None:
        utime, value = msg.header.utime, float(msg.range)
        with self.lock:
            self.readings.append((utime, value))
            ready = [w for w in self.waiting if w[0] == value]
            for entry in ready:
                self.waiting.remove(entry)
        for _, prior_mean, prior_covariance, y, s in ready:
            self.publish(Innovation(utime, prior_mean, prior_covariance, y, s))

    def _after(self, ukf: Any, prior_mean: np.ndarray, prior_covariance: np.ndarray) -> None:
        try:
            y = np.array(ukf.y, dtype=float, copy=True)
            s = np.array(ukf.S, dtype=float, copy=True)
            z = float(np.asarray(ukf.z, dtype=float).ravel()[0])
        except (AttributeError, TypeError, ValueError, IndexError):
            return  # not a FilterPy UKF after all: nothing to say of its consistency
        with self.lock:
            utime = next((u for u, value in reversed(self.readings) if value == z), None)
            if utime is None:
                self.waiting.append((z, prior_mean, prior_covariance, y, s))
                return
        self.publish(Innovation(utime, prior_mean, prior_covariance, y, s))
