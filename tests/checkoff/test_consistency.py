"""NIS statistics: a consistent filter's innovations pass, over- and under-confident ones fail
on the side they err, with the bands χ² gives."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pidrone.grader.checkoff.consistency import (
    BOUND_1,
    least_share,
    mean_band,
    nis_values,
    summarize,
)


def gaussian_nis(count: int, scale: float, seed: int = 3) -> list[float]:
    """The NIS of ``count`` innovations whose true variance is ``scale`` times the S the filter
    reports (1: consistent)."""
    rng = np.random.default_rng(seed)
    s = np.full(count, 0.0009)
    y = rng.normal(0.0, np.sqrt(s * scale))
    return nis_values(y.tolist(), s.tolist())


def test_the_bands_are_chi_square_ones() -> None:
    assert pytest.approx(3.8415, abs=1e-4) == BOUND_1
    low, high = mean_band(1000)
    assert low == pytest.approx(0.9144, abs=1e-3) and high == pytest.approx(1.0898, abs=1e-3)
    assert least_share(1000) == pytest.approx(0.95 - 1.96 * math.sqrt(0.0475 / 1000) - 0.03)


@pytest.mark.parametrize("seed", range(5))
def test_a_consistent_filter_passes(seed: int) -> None:
    summary = summarize(gaussian_nis(1100, 1.0, seed))
    assert summary.mean_inside and summary.share_ok and summary.verdict == "consistent"


@pytest.mark.parametrize(
    ("scale", "verdict"),
    [(100.0, "overconfident"), (0.01, "underconfident"), (1.5, "overconfident")],
)
def test_a_filter_that_misjudges_its_noise_fails_on_its_side(scale: float, verdict: str) -> None:
    summary = summarize(gaussian_nis(1100, scale))
    assert not summary.mean_inside and summary.verdict == verdict


def test_updates_without_a_usable_variance_are_left_out() -> None:
    assert nis_values([0.1, 0.2, math.nan, 0.3], [0.01, 0.0, 0.01, -1.0]) == [pytest.approx(1.0)]
    empty = summarize([])
    assert empty.count == 0 and empty.verdict == "no updates"
