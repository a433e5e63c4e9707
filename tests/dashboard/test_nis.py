"""The UKF Analysis view without ground truth, in the hub: each innovation's NIS and its
running mean as a series, the NIS tally in the status frame, and which view a drone's page is
told to show (against truth while analysis comes, NIS while only innovations come)."""

from __future__ import annotations

import pytest
from scipy.stats import chi2

from pidrone.interfaces import Keys
from pidrone.services.dashboard.hub import STALE_AFTER_S, Hub
from pidrone.services.dashboard.nis import (
    NIS_BOUND_95,
    NIS_MAX,
    NIS_MEAN_BAND,
    NIS_WINDOW,
    view_mode,
)
from tests.dashboard.support import (
    FakeClock,
    analysis_msg,
    frames,
    innovation_msg,
    range_msg,
    series_rows,
)

A = Keys("alpha")


def test_the_bounds_are_the_chi_square_ones() -> None:
    assert pytest.approx(chi2.ppf(0.95, 1), abs=1e-6) == NIS_BOUND_95
    low, high = chi2.ppf([0.025, 0.975], NIS_WINDOW) / NIS_WINDOW
    assert pytest.approx((low, high), abs=1e-6) == NIS_MEAN_BAND


def feed_updates(hub: Hub, clock: FakeClock, keys: Keys, ys: list[float], s: float = 4.0) -> None:
    """One range reading and each estimator's update of it, 30 ms apart (a 33 Hz sensor)."""
    for y in ys:
        clock.now += 0.03
        hub.ingest(keys.range, range_msg(clock.now, 0.4))
        hub.ingest(keys.innovation("ukf2d"), innovation_msg(clock.now, "ukf2d", y, s))


def test_innovations_make_a_nis_series_with_its_running_mean(hub: Hub, clock: FakeClock) -> None:
    page = hub.connect()
    hub.watch(page, "alpha")
    ys = [2.0 * (i % 3) for i in range(80)]  # NIS 0, 1, 4 (S = 4) over and over
    feed_updates(hub, clock, A, ys)
    hub.pump()
    got = frames(page)
    assert got[0]["nis"] == {
        "window": NIS_WINDOW,
        "band": list(NIS_MEAN_BAND),
        "bound": NIS_BOUND_95,
    }
    rows = series_rows(got, "nis/ukf2d")
    assert [row[1] for row in rows] == pytest.approx([y * y / 4.0 for y in ys])
    nis = [row[1] for row in rows]
    for i, row in enumerate(rows):
        window = nis[max(0, i + 1 - NIS_WINDOW) : i + 1]
        assert row[2] == pytest.approx(sum(window) / len(window))
    assert "innovation/ukf2d" not in got[-1]["series"], "the page is given NIS, not y and S"
    tally = hub.status()["drones"]["alpha"]["nis"]
    assert tally == {"ukf2d": {"inside": len([n for n in nis if n <= NIS_BOUND_95]), "count": 80}}


def test_an_update_without_a_variance_is_counted_not_drawn(hub: Hub, clock: FakeClock) -> None:
    page = hub.connect()
    hub.watch(page, "alpha")
    hub.ingest(A.innovation("ukf2d"), innovation_msg(1.0, "ukf2d", 0.1, 0.0))
    diverged = innovation_msg(1.1, "ukf2d", 1e200, 1e-200)
    hub.ingest(A.innovation("ukf2d"), diverged)
    hub.pump()
    rows = series_rows(frames(page), "nis/ukf2d")
    assert rows == [[1.1, NIS_MAX, NIS_MAX]], "a diverged filter is drawn at the top, as JSON"
    assert hub.health()["keys"][A.innovation("ukf2d")]["count"] == 2


def view(hub: Hub) -> str:
    return hub.status()["drones"]["alpha"]["view"]


def test_the_view_follows_what_is_on_the_bus(hub: Hub, clock: FakeClock) -> None:
    feed_updates(hub, clock, A, [0.1] * 10)
    assert view(hub) == "nis", "a real drone: innovations, no truth"
    for _ in range(10):  # the simulator and analytics start on that drone
        clock.now += 0.03
        hub.ingest(A.analysis("ukf2d"), analysis_msg(clock.now, "ukf2d", 0.001, 0.003))
        hub.ingest(A.innovation("ukf2d"), innovation_msg(clock.now, "ukf2d", 0.1, 4.0))
    assert view(hub) == "analysis", "truth wins while it comes"
    clock.now += STALE_AFTER_S + 1.0  # everything stops: the last view stays
    assert view(hub) == "analysis"
    feed_updates(hub, clock, A, [0.1] * 3)  # the drone flies again, without the simulator
    assert view(hub) == "nis"


def test_a_drone_with_neither_shows_the_analysis_view() -> None:
    assert view_mode({}, STALE_AFTER_S) == "analysis"
    assert view_mode({"sensor/range": 0.1}, STALE_AFTER_S) == "analysis"
    assert view_mode({"analysis": 9.0, "innovation": 5.0}, STALE_AFTER_S) == "nis"
    assert view_mode({"analysis": 5.0, "innovation": 9.0}, STALE_AFTER_S) == "analysis"
