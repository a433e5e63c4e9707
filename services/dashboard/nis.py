"""The UKF Analysis view without ground truth: each update's normalised innovation squared
(NIS = y² / S) and its running mean, and which of the two analysis views a drone's page shows.

For a consistent filter NIS is χ²(1): its mean is 1 and 95 % of values lie under
``NIS_BOUND_95``; the mean of ``NIS_WINDOW`` values lies inside ``NIS_MEAN_BAND`` 95 % of the
time. A mean above the band says the filter is overconfident (its S too small), below it too
cautious. Rows, by series::

    "nis/<estimator>"   [t, nis, mean]   mean of the last NIS_WINDOW values, this one included
"""

from __future__ import annotations

from collections import deque

from pidrone.interfaces import innovation_t
from pidrone.interfaces.keys import Kind

NIS_WINDOW = 50
# scipy.stats.chi2.ppf(0.95, 1), and chi2.ppf((0.025, 0.975), NIS_WINDOW) / NIS_WINDOW: the
# 95 % point of one NIS and the 95 % band of the mean of NIS_WINDOW of them (hard-coded: the
# dashboard does not import scipy; tests/dashboard/test_nis.py checks them against it).
NIS_BOUND_95 = 3.841459
NIS_MEAN_BAND = (0.647147, 1.428404)

NIS_MAX = 1e9  # a diverged filter's NIS is shown as this: its running sum stays finite JSON
ANALYSIS, NIS = str(Kind.ANALYSIS), "nis"  # what the UKF Analysis view shows


def nis_of(msg: innovation_t) -> float | None:
    """The first measurement's NIS, None when the update has no innovation or no variance."""
    if msg.m < 1:
        return None
    y, s = msg.innovation[0], msg.innovation_covariance[0][0]
    return min(y * y / s, NIS_MAX) if s > 0 else None  # y * y: inf, where y**2 would raise


class NisMean:
    """The running mean of one estimator's last ``NIS_WINDOW`` NIS values, and how many of
    its updates fell under ``NIS_BOUND_95`` since the dashboard started."""

    __slots__ = ("count", "inside", "total", "values")

    def __init__(self) -> None:
        self.values: deque[float] = deque(maxlen=NIS_WINDOW)
        self.total = 0.0
        self.count = 0
        self.inside = 0

    def add(self, nis: float) -> float:
        if len(self.values) == NIS_WINDOW:
            self.total -= self.values[0]
        self.values.append(nis)
        self.total += nis
        self.count += 1
        self.inside += nis <= NIS_BOUND_95
        if len(self.values) == NIS_WINDOW and self.count % NIS_WINDOW == 0:
            self.total = sum(self.values)  # the running sum's rounding does not pile up
        return self.total / len(self.values)

    def tally(self) -> NisMean:
        """A copy of its counts (not its window), for a snapshot."""
        copy = NisMean()
        copy.count, copy.inside = self.count, self.inside
        return copy


def view_mode(ages: dict[str, float], stale_after_s: float) -> str:
    """What one drone's UKF Analysis view shows, by what is on the bus: ``ages`` are the
    silences (s) of its keys by kind (``analysis``, ``innovation``: the freshest of each).

    Analysis against ground truth while it comes (the simulator and analytics run); NIS while
    innovations come without it (a real drone); when both are silent, the one heard last."""
    analysis, innovation = ages.get(ANALYSIS), ages.get(Kind.INNOVATION)
    if innovation is None or (analysis is not None and analysis <= stale_after_s):
        return ANALYSIS
    return NIS if analysis is None or innovation < analysis else ANALYSIS
