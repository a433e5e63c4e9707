"""Consistency without ground truth: the normalised innovation squared (NIS) of each update.

A filter's innovation y = z - h(x⁻) with its predicted variance S = H P⁻ Hᵀ + R is, for a
consistent filter, zero-mean with variance S, so NIS = y²/S is χ²(1) distributed whatever the
true altitude was. Over N updates, N·mean(NIS) is χ²(N) (the innovations of a consistent filter
are white), which gives a two-sided band for the mean; and about 95 % of single NIS values lie
under χ²(1)'s 95 % point. A filter that trusts its model too much (R or Q too small) has a mean
above the band and too few values under the bound; one that trusts it too little (R too large)
a mean below the band (Bar-Shalom, Li and Kirubarajan, *Estimation with Applications to Tracking
and Navigation*, §5.4).

Measured on the canned flights (1,100 updates each): the reference's mean NIS is 0.97-1.03
inside bands of about ±8 %, with 94-96 % of values under the bound; R 100x too large gives a
mean of 0.01-0.02, R 100x too small 91-97, Q zero 2-138, R given as σ (33x too large)
0.02-0.03.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from scipy.stats import chi2

CONFIDENCE = 0.95  # of each band: a consistent filter falls outside it once in twenty
BOUND_1 = float(chi2.ppf(CONFIDENCE, 1))  # 3.84: a single NIS above it is "outside"
# The share under the bound a consistent filter keeps: 95 %, less what N updates leave to chance
# (the binomial's two-sided 95 % margin), and less a margin for innovations that are not quite
# white on a real flight (a slow bias, a vibration) that the mean's band also forgives.
SHARE_SLACK = 0.03


@dataclass(frozen=True)
class NisSummary:
    """What the NIS of a run says: its count, mean and the mean's χ² band, and the share of
    single values under :data:`BOUND_1` with the least share a consistent filter keeps."""

    count: int
    mean: float
    band: tuple[float, float]
    share_inside: float
    least_share: float

    @property
    def mean_inside(self) -> bool:
        return self.band[0] <= self.mean <= self.band[1]

    @property
    def share_ok(self) -> bool:
        return self.share_inside >= self.least_share

    @property
    def verdict(self) -> str:
        """One word for how the filter's confidence compares with its errors."""
        if self.count == 0:
            return "no updates"
        if self.mean > self.band[1]:
            return "overconfident"  # its innovations are larger than it believes
        if self.mean < self.band[0]:
            return "underconfident"
        return "consistent" if self.share_ok else "overconfident at times"


def mean_band(count: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The two-sided band of the mean of ``count`` χ²(1) values."""
    tail = (1.0 - confidence) / 2.0
    return (
        float(chi2.ppf(tail, count)) / count,
        float(chi2.ppf(1.0 - tail, count)) / count,
    )


def least_share(count: int) -> float:
    """The least share of values under :data:`BOUND_1` that ``count`` updates of a consistent
    filter keep (95 % less the binomial margin and :data:`SHARE_SLACK`)."""
    margin = 1.96 * math.sqrt(CONFIDENCE * (1.0 - CONFIDENCE) / count)
    return CONFIDENCE - margin - SHARE_SLACK


def nis_values(innovations: Sequence[float], variances: Sequence[float]) -> list[float]:
    """y²/S of each update; an update with no positive finite S is left out (it says nothing
    of consistency, and a filter that publishes one is told so elsewhere)."""
    return [
        y * y / s
        for y, s in zip(innovations, variances, strict=True)
        if math.isfinite(y) and math.isfinite(s) and s > 0.0
    ]


def summarize(nis: Sequence[float]) -> NisSummary:
    count = len(nis)
    if count == 0:
        return NisSummary(0, math.nan, (math.nan, math.nan), math.nan, math.nan)
    inside = sum(1 for value in nis if value <= BOUND_1) / count
    return NisSummary(count, sum(nis) / count, mean_band(count), inside, least_share(count))
