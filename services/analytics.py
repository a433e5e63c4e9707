"""Analytics: how far each estimator is from ground truth, and whether its σ is honest.

The service publishes the handout's "UKF Analysis" samples (``ukf_stats_t``: error = estimate −
truth, stddev = √P_zz) for every estimator it hears. z is where ``pidrone.interfaces.states``
says it is: ``mean[0]`` of a 1- or 2-D state, ``mean[2]`` of a 7-D one (``[x, y, z, ẋ, ẏ, ż,
ψ]``), so a 7-D filter is scored on its altitude. ``RunCollector`` computes the run summary
(the JSON that ``pidrone demo`` and ``pidrone replay`` write)::

    {"estimators": {"ukf2d": {"rmse": m, "coverage_1sigma": f, "count": n}, "ema": {...},
                    "ir_raw": {...}},
     "rates_hz": {"<key>": hz, ...}}

``coverage_1sigma`` is the share of estimates whose error lies inside ±1σ; it is null for an
estimator that reports no uncertainty (EMA, raw IR).
"""

from __future__ import annotations

import argparse
import bisect
import math
import threading
from collections import defaultdict, deque
from dataclasses import dataclass, field
from typing import Self

import numpy as np

from pidrone.interfaces import (
    DecodeError,
    Node,
    camera_pose_t,
    decode,
    flow_t,
    ground_truth_7d_t,
    ground_truth_t,
    imu_t,
    innovation_t,
    range_t,
    state_t,
    ukf_stats_t,
)
from pidrone.interfaces.keys import message_type_for, parse, sanitize_chunk
from pidrone.interfaces.node import Publisher
from pidrone.interfaces.states import altitude

TRUTH_HISTORY_S = 10.0


class TruthTrack:
    """Ground-truth altitude over time, looked up at any estimate's header time."""

    def __init__(self) -> None:
        self.utimes: list[int] = []
        self.z: list[float] = []

    def add(self, utime: int, z: float) -> None:
        if self.utimes and utime <= self.utimes[-1]:
            if utime == self.utimes[-1]:
                return
            i = bisect.bisect_left(self.utimes, utime)
            self.utimes.insert(i, utime)
            self.z.insert(i, z)
            return
        self.utimes.append(utime)
        self.z.append(z)

    def at(self, utime: int) -> float | None:
        """Truth at ``utime``: exact, else linear between neighbours; None outside the track."""
        i = bisect.bisect_left(self.utimes, utime)
        if i < len(self.utimes) and self.utimes[i] == utime:
            return self.z[i]
        if i == 0 or i == len(self.utimes):
            return None
        t0, t1 = self.utimes[i - 1], self.utimes[i]
        w = (utime - t0) / (t1 - t0)
        return self.z[i - 1] + w * (self.z[i] - self.z[i - 1])

    def forget_before(self, utime: int) -> None:
        i = bisect.bisect_left(self.utimes, utime)
        if i > 1000:
            del self.utimes[:i], self.z[:i]


@dataclass
class Track:
    """One estimator's estimates: header time (µs), z (m), variance of z (m²)."""

    utime: list[int] = field(default_factory=list)
    z: list[float] = field(default_factory=list)
    var: list[float] = field(default_factory=list)


def score(track: Track, truth: TruthTrack) -> dict[str, float | int | None]:
    """RMSE against truth, share inside ±1σ (None when σ is 0) and count of matched estimates."""
    errors, sigmas = [], []
    for utime, z, var in zip(track.utime, track.z, track.var, strict=True):
        true_z = truth.at(utime)
        if true_z is None:
            continue
        errors.append(z - true_z)
        sigmas.append(math.sqrt(var) if var > 0 else 0.0)
    if not errors:
        return {"rmse": None, "coverage_1sigma": None, "count": 0}
    err = np.asarray(errors)
    sig = np.asarray(sigmas)
    coverage = float(np.mean(np.abs(err) <= sig)) if np.all(sig > 0) else None
    return {
        "rmse": float(np.sqrt(np.mean(err**2))),
        "coverage_1sigma": coverage,
        "count": len(errors),
    }


# Messages whose content a run's summary does not read (only how often they came).
_COUNTED_ONLY = frozenset(
    {imu_t, ukf_stats_t, innovation_t, flow_t, camera_pose_t, ground_truth_7d_t}
)


class RunCollector:
    """Collects a run's messages (live or replayed) and summarises them."""

    def __init__(self) -> None:
        self.truth = TruthTrack()
        self.ir_raw = Track()
        self.estimators: dict[str, Track] = defaultdict(Track)
        self._first: dict[str, float] = {}
        self._last: dict[str, float] = {}
        self._count: dict[str, int] = defaultdict(int)
        self.rejected = 0

    def add(self, key: str, payload: bytes, received_s: float) -> None:
        """Take one raw message; ``received_s`` is its arrival time (for rates)."""
        msg_type = message_type_for(key)
        if msg_type is None:
            return
        if msg_type in _COUNTED_ONLY:  # its rate is all the summary says of it: no decoding
            self._counted(key, received_s)
            return
        try:
            msg: object = decode(payload, msg_type, key)  # an instance of msg_type
        except DecodeError:
            self.rejected += 1
            return
        self._counted(key, received_s)
        if isinstance(msg, ground_truth_t):
            self.truth.add(msg.header.utime, msg.z)
        elif isinstance(msg, range_t):
            if msg.min_range <= msg.range <= msg.max_range:
                self._append(self.ir_raw, msg.header.utime, msg.range, 0.0)
        elif isinstance(msg, state_t) and (found := altitude(msg)) is not None:
            parsed = parse(key)
            assert parsed is not None  # message_type_for parsed it
            self._append(self.estimators[parsed.name], msg.header.utime, *found)

    def _counted(self, key: str, received_s: float) -> None:
        self._count[key] += 1
        self._first.setdefault(key, received_s)
        self._last[key] = received_s

    @staticmethod
    def _append(track: Track, utime: int, z: float, var: float) -> None:
        if math.isfinite(z) and math.isfinite(var):
            track.utime.append(utime)
            track.z.append(z)
            track.var.append(var)

    def rates_hz(self) -> dict[str, float]:
        rates = {}
        for key, n in sorted(self._count.items()):
            span = self._last[key] - self._first[key]
            rates[key] = (n - 1) / span if n > 1 and span > 0 else 0.0
        return rates

    def summary(self) -> dict:
        estimators = {
            name: score(track, self.truth) for name, track in sorted(self.estimators.items())
        }
        estimators["ir_raw"] = score(self.ir_raw, self.truth)
        return {"estimators": estimators, "rates_hz": self.rates_hz()}


class AnalyticsService:
    """Publishes ``ukf_stats_t`` on ``analysis/<estimator>`` for every estimate that has truth.

    An estimate can arrive before the truth sample of its own time (they come over different
    links), so estimates wait in ``_pending`` until truth has caught up with them.
    """

    MAX_PENDING = 2000

    def __init__(self, node: Node) -> None:
        self.node = node
        self.truth = TruthTrack()
        self._publishers: dict[str, Publisher] = {}
        self._pending: deque[state_t] = deque(maxlen=self.MAX_PENDING)
        self._lock = threading.Lock()
        self._seq: dict[str, int] = {}  # per analysis key: each key's seq counts its own messages
        node.subscribe(node.keys.truth, ground_truth_t, self._on_truth)
        node.subscribe(node.keys.state(), state_t, self._on_state)

    def run(self) -> None:
        """Driven by callbacks: serve them until the node is told to stop."""
        self.node.spin()

    def _on_truth(self, msg: ground_truth_t) -> None:
        if not math.isfinite(msg.z):
            self.node.warn.warning("nan:truth", "ignored a non-finite ground truth sample")
            return
        with self._lock:
            self.truth.add(msg.header.utime, msg.z)
            self.truth.forget_before(msg.header.utime - round(TRUTH_HISTORY_S * 1e6))
            latest = self.truth.utimes[-1]
            while self._pending and self._pending[0].header.utime <= latest:
                self._score(self._pending.popleft())

    def _on_state(self, msg: state_t) -> None:
        if altitude(msg) is None:
            return
        with self._lock:
            if self.truth.utimes and msg.header.utime <= self.truth.utimes[-1]:
                self._score(msg)
            else:
                self._pending.append(msg)

    def _score(self, msg: state_t) -> None:
        true_z = self.truth.at(msg.header.utime)
        found = altitude(msg)  # not None: _on_state took only such states
        if true_z is None or found is None:
            return
        z, var = found
        error = z - true_z
        if not (math.isfinite(error) and math.isfinite(var) and var >= 0):
            self.node.warn.warning(
                f"nan:{msg.estimator}", f"ignored a non-finite estimate from {msg.estimator!r}"
            )
            return
        key = self.node.keys.analysis(sanitize_chunk(msg.estimator))
        seq = self._seq.get(key, 0)
        stats = ukf_stats_t()
        stats.header.utime = msg.header.utime
        stats.header.seq = seq
        stats.header.frame_id = msg.header.frame_id
        stats.estimator = msg.estimator
        stats.error = error
        stats.stddev = math.sqrt(var)
        self._seq[key] = (seq + 1) & 0x7FFFFFFF
        if key not in self._publishers:
            self._publishers[key] = self.node.publisher(key, ukf_stats_t)
        self._publishers[key].publish(stats)


@dataclass(frozen=True)
class AnalyticsConfig:
    """Analytics has no options of its own."""

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        return cls()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Analytics has no options of its own."""


def build(node: Node, config: AnalyticsConfig) -> AnalyticsService:
    return AnalyticsService(node)
