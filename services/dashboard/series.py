"""The dashboard's series: the row a message makes, the rate cap on each series, and the last
``HISTORY_S`` seconds of a drone's rows that a page is given when it starts watching.

Rows, by series (times are header times in seconds, values in metres)::

    "range"               [t, z]             readings inside [min_range, max_range]
    "truth"               [t, z]
    "state/<estimator>"   [t, z, sigma]      sigma = sqrt(P_zz), 0 when the estimator has none;
                                             z is mean[2] of a 7-D state (interfaces.states)
    "analysis/<estimator>" [t, error, stddev]
    "nis/<estimator>"     [t, nis, mean]     from innovation/<estimator>: NIS of each update,
                                             the hub adds the running mean (:mod:`.nis`)

A 7-D state, the 7-D truth and a valid camera pose also make a row of the top view, at 10 Hz
(:mod:`.topview`); IMU readings and the optical flow make none: no view draws them. A series
faster than ``MAX_SERIES_HZ`` (a 1 kHz IMU makes the UKF's states and analysis that fast) is
thinned to that rate for the pages.
The hub (:mod:`pidrone.services.dashboard.hub`) counts every message and batches the rows.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable

from pidrone.interfaces import ground_truth_t, innovation_t, range_t, state_t, ukf_stats_t
from pidrone.interfaces.keys import Kind
from pidrone.interfaces.states import altitude
from pidrone.services.dashboard.nis import nis_of

HISTORY_S = 60.0  # what a page gets when it starts watching a drone (the longest window)
CLOCK_RESTART_S = 1.0  # a series whose header time goes back more than this starts over
MAX_SERIES_HZ = 250.0  # rows per second per series forwarded to pages (token bucket)
SERIES_BURST = 50

Row = tuple[float, ...]
Columns = list[list[float]]


def series_row(kind: str, name: str, msg: object) -> tuple[str, Row | None]:
    """The series a message belongs to and its row, None for what no view draws (the key's
    kind names the message's type)."""
    if kind == Kind.RANGE and isinstance(msg, range_t):
        ok = msg.min_range <= msg.range <= msg.max_range
        return "range", (msg.header.utime / 1e6, msg.range) if ok else None
    if kind == Kind.TRUTH and isinstance(msg, ground_truth_t):
        return "truth", (msg.header.utime / 1e6, msg.z)
    if kind == Kind.STATE and isinstance(msg, state_t):
        found = altitude(msg)
        if found is None:
            return f"state/{name}", None
        z, var = found
        sigma = math.sqrt(var) if var > 0 else 0.0
        return f"state/{name}", (msg.header.utime / 1e6, z, sigma)
    if kind == Kind.ANALYSIS and isinstance(msg, ukf_stats_t):
        return f"analysis/{name}", (msg.header.utime / 1e6, msg.error, msg.stddev)
    if kind == Kind.INNOVATION and isinstance(msg, innovation_t):
        nis = nis_of(msg)
        return f"nis/{name}", None if nis is None else (msg.header.utime / 1e6, nis)
    return kind, None  # sensor/imu, sensor/flow, ...: counted, not drawn


class RateCap:
    """Token bucket: lets ``MAX_SERIES_HZ`` rows a second through, bursts of ``SERIES_BURST``.
    A stream at the real sensor rates is never thinned; a 1 kHz one is."""

    __slots__ = ("last", "tokens")

    def __init__(self, now: float) -> None:
        self.tokens = float(SERIES_BURST)
        self.last = now

    def allow(self, now: float) -> bool:
        self.tokens = min(float(SERIES_BURST), self.tokens + (now - self.last) * MAX_SERIES_HZ)
        self.last = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


class History:
    """The last ``HISTORY_S`` seconds of one drone's series (event loop only)."""

    def __init__(self) -> None:
        self.series: dict[str, deque[Row]] = {}
        self.newest = -math.inf

    def add(self, series: str, row: Row) -> None:
        rows = self.series.get(series)
        if rows is None:
            rows = self.series[series] = deque(maxlen=int(HISTORY_S * MAX_SERIES_HZ) + SERIES_BURST)
        elif rows and row[0] < rows[-1][0] - CLOCK_RESTART_S:
            # The drone's clock started over (a log played again, a restarted simulator with
            # an offline clock): what came before no longer lines up with the new rows.
            self.series = {series: rows}
            rows.clear()
            self.newest = -math.inf
        rows.append(row)
        self.newest = max(self.newest, row[0])

    def trim(self) -> None:
        cutoff = self.newest - HISTORY_S
        for rows in self.series.values():
            while rows and rows[0][0] < cutoff:
                rows.popleft()

    def columns(self) -> dict[str, Columns]:
        return {name: to_columns(rows) for name, rows in self.series.items() if rows}


def to_columns(rows: Iterable[Row]) -> Columns:
    return [list(column) for column in zip(*rows, strict=True)]


def finite(row: Row) -> bool:
    return all(map(math.isfinite, row))
