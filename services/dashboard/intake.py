"""What the dashboard's hub keeps of each key and each drone as messages come in: a key's
traffic (count, last arrival, the recent arrivals its rate is taken over), what the hub looks
up once per key rather than once per message, and what it knows of a drone beyond its rows."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from pidrone.interfaces.keys import Kind, ParsedKey
from pidrone.services.dashboard.nis import NisMean
from pidrone.services.dashboard.series import CLOCK_RESTART_S, RateCap
from pidrone.services.dashboard.topview import TOP_KINDS, Decimator

RATE_WINDOW_S = 5.0  # message rates are averaged over this


class KeyTraffic:
    """Count, last arrival and recent arrivals (for the rate) of one key."""

    __slots__ = ("count", "last", "recent")

    def __init__(self) -> None:
        self.count = 0
        self.last = 0.0
        self.recent: deque[float] = deque()

    def add(self, now: float) -> None:
        self.count += 1
        self.last = now
        self.recent.append(now)
        self._forget(now)

    def _forget(self, now: float) -> None:
        cutoff = now - RATE_WINDOW_S
        while self.recent and self.recent[0] < cutoff:
            self.recent.popleft()

    def summary(self, now: float) -> dict[str, float | int]:
        self._forget(now)
        n = len(self.recent)
        span = now - self.recent[0] if n else 0.0
        hz = (n - 1) / span if n > 1 and span > 0 else 0.0
        return {"hz": round(hz, 2), "age_s": round(now - self.last, 2), "count": self.count}


class KeyIntake:
    """What ``Hub.ingest`` looks up once per key rather than once per message: its parts, its
    traffic, its drone, and the rate cap of the one series its rows go to (from its first row)."""

    __slots__ = ("cap", "info", "nis", "parsed", "top", "traffic")

    def __init__(self, parsed: ParsedKey, info: DroneInfo) -> None:
        self.parsed = parsed
        self.traffic = KeyTraffic()
        self.info = info
        self.cap: RateCap | None = None
        # the top view's rows of a 7-D state, the 7-D truth or the camera pose, at TOP_HZ
        self.top = Decimator(CLOCK_RESTART_S) if parsed.kind in TOP_KINDS else None
        # an innovation key's running NIS mean, every update in it (the rows may be thinned)
        self.nis = (
            info.nis.setdefault(parsed.name, NisMean()) if parsed.kind == Kind.INNOVATION else None
        )


@dataclass
class DroneInfo:
    """What the hub knows of one drone beyond its rows."""

    estimators: set[str] = field(default_factory=set)
    estimators_7d: set[str] = field(default_factory=set)  # those whose states are 7-D
    # estimator -> [errors inside ±1σ, errors with a σ], since the dashboard started
    coverage: dict[str, list[int]] = field(default_factory=dict)
    nis: dict[str, NisMean] = field(default_factory=dict)  # estimator -> its NIS so far

    def copy(self) -> DroneInfo:
        coverage = {k: list(v) for k, v in self.coverage.items()}
        return DroneInfo(
            set(self.estimators),
            set(self.estimators_7d),
            coverage,
            {k: v.tally() for k, v in self.nis.items()},
        )
