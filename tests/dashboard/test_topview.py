"""The top view's series, in the hub without a network: the ±1σ ellipse of a 7-D state's x, y
block, its yaw, the 7-D truth and the valid camera poses, decimated to TOP_HZ by header time;
a drone with 2-D states only has none."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pidrone.interfaces import Keys
from pidrone.interfaces.keys import Kind
from pidrone.services.dashboard.hub import Hub
from pidrone.services.dashboard.topview import CAMERA, TOP_HZ, TRUTH, ellipse, top_row
from tests.dashboard.support import (
    FakeClock,
    camera_msg,
    frames,
    series_rows,
    state_7d_msg,
    state_msg,
    truth_7d_msg,
)

A = Keys("alpha")
TOP = "top/state/ukf7d"


def rotated(major: float, minor: float, angle: float) -> list[list[float]]:
    """The covariance whose ±1σ ellipse has these semi-axes, the major one at ``angle``."""
    c, s = math.cos(angle), math.sin(angle)
    turn = np.array([[c, -s], [s, c]])
    return (turn @ np.diag([major**2, minor**2]) @ turn.T).tolist()


def test_the_ellipse_of_a_covariance_with_a_known_answer() -> None:
    # 2 m × 1 m turned by 30°: Σ = [[3.25, 3√3/4], [3√3/4, 1.75]]
    sxy = 3 * math.sqrt(3) / 4
    assert np.array(rotated(2.0, 1.0, math.pi / 6)) == pytest.approx(
        np.array([[3.25, sxy], [sxy, 1.75]])
    )
    assert ellipse(3.25, sxy, 1.75) == pytest.approx((2.0, 1.0, math.pi / 6))
    assert ellipse(4.0, 0.0, 1.0) == (2.0, 1.0, 0.0)
    assert ellipse(1.0, 0.0, 4.0) == pytest.approx((2.0, 1.0, math.pi / 2)), "major along y"
    assert ellipse(1.0, -0.0, 4.0)[2] == pytest.approx(math.pi / 2), "never -π/2"
    assert ellipse(2.0, -1.0, 2.0) == pytest.approx((math.sqrt(3), 1.0, -math.pi / 4))
    assert ellipse(0.25, 0.0, 0.25) == (0.5, 0.5, 0.0), "a circle"
    assert ellipse(1.0, 1.0 + 1e-12, 1.0)[1] == 0.0, "an eigenvalue rounded below 0 is 0"


def test_the_ellipse_is_numpys_eigen_decomposition() -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        root = rng.normal(size=(2, 2))
        cov = root @ root.T
        values, vectors = np.linalg.eigh(cov)  # ascending
        major, minor, angle = ellipse(cov[0, 0], cov[0, 1], cov[1, 1])
        assert (major, minor) == pytest.approx(np.sqrt(values[::-1]), rel=1e-9, abs=1e-12)
        assert -math.pi / 2 < angle <= math.pi / 2
        along = np.array([math.cos(angle), math.sin(angle)])
        assert abs(along @ vectors[:, 1]) == pytest.approx(1.0), "the major eigenvector"


def test_a_7d_states_row_its_yaw_wrapped_and_its_block_symmetrised() -> None:
    cov = rotated(0.2, 0.1, -0.5)
    series, row = top_row(Kind.STATE, "ukf7d", state_7d_msg(12.5, "ukf7d", 1.5, -0.5, 0.3, cov))
    assert series == TOP and row == pytest.approx((12.5, 1.5, -0.5, 0.3, 0.2, 0.1, -0.5))
    # a yaw past π, as a filter's unwrapped yaw, points the same way inside [-π, π)
    _, row = top_row(Kind.STATE, "ukf7d", state_7d_msg(1.0, "ukf7d", 0, 0, 3 * math.pi / 2, cov))
    assert row[3] == pytest.approx(-math.pi / 2)
    lopsided = state_7d_msg(1.0, "ukf7d", 0, 0, 0, [[4.0, 0.2], [-0.2, 1.0]])
    assert top_row(Kind.STATE, "ukf7d", lopsided)[1][4:] == (2.0, 1.0, 0.0)


def test_what_makes_no_row_of_the_top_view() -> None:
    assert top_row(Kind.STATE, "ukf2d", state_msg(1.0, "ukf2d", 0.4, 1e-4)) is None
    short = state_7d_msg(1.0, "ukf7d", 0, 0, 0, [[1, 0], [0, 1]])
    short.covariance = short.covariance[:1]
    assert top_row(Kind.STATE, "ukf7d", short) is None
    assert top_row(Kind.CAMERA_POSE, "", camera_msg(1.0, 0.5, 0.5, 0.1, valid=False)) is None
    assert top_row(Kind.CAMERA_POSE, "", camera_msg(2.0, 0.5, -0.2, 4.0, valid=True)) == (
        CAMERA,
        pytest.approx((2.0, 0.5, -0.2, 4.0 - 2 * math.pi)),
    )
    assert top_row(Kind.TRUTH_7D, "", truth_7d_msg(3.0, 1.0, 2.0, -0.1)) == (
        TRUTH,
        (3.0, 1.0, 2.0, pytest.approx(-0.1)),
    )


def fly_7d(hub: Hub, clock: FakeClock, start: float, seconds: float) -> None:
    """A simulated drone's 7-D keys as they come: the truth before each input and the
    filter's state after it (at ~125 Hz, the same header times), a camera pose at 8 Hz of
    which every other one is invalid, and a 2-D filter beside."""
    cov = rotated(0.02, 0.01, 0.3)
    for i in range(round(seconds * 125)):
        t = start + i * 0.008
        clock.now += 0.008
        x, y, yaw = math.cos(0.2 * t), math.sin(0.2 * t), 0.2 * t + math.pi / 2
        hub.ingest(A.truth_7d, truth_7d_msg(t, x, y, yaw, i))
        hub.ingest(A.state("ukf7d"), state_7d_msg(t, "ukf7d", x + 0.01, y, yaw, cov, i))
        hub.ingest(A.state("ukf2d"), state_msg(t, "ukf2d", 0.4, 1e-4, i))
        if i % 16 == 0:
            hub.ingest(A.camera_pose, camera_msg(t, x, y, yaw, valid=i % 32 == 0, seq=i // 16))


def test_the_top_view_is_decimated_by_header_time_and_its_truth_kept_beside(
    hub: Hub, clock: FakeClock
) -> None:
    page = hub.connect()
    hub.watch(page, "alpha")
    fly_7d(hub, clock, 100.0, 3.0)
    hub.pump()
    got = frames(page)
    states, truth = series_rows(got, TOP), series_rows(got, TRUTH)
    assert len(states) == 3 * TOP_HZ
    slots = [math.floor(row[0] * TOP_HZ) for row in states]
    assert slots == list(range(slots[0], slots[0] + len(slots))), "the first row of each slot"
    assert [row[0] for row in truth] == [row[0] for row in states], "kept at the same instants"
    assert states[0][4:] == pytest.approx([0.02, 0.01, 0.3])
    x, y = math.cos(0.2 * states[-1][0]) + 0.01, math.sin(0.2 * states[-1][0])
    assert states[-1][1:3] == [round(x, 4), round(y, 4)], "sent to 0.1 mm"
    assert truth[-1][3] == round(truth[-1][3], 4) and truth[-1][0] == states[-1][0]
    assert len(series_rows(got, CAMERA)) == 12, "the valid half of 8 Hz, none decimated"
    assert len(series_rows(got, "state/ukf7d")) == 375, "its height in full, as any state's"
    status = hub.status()["drones"]["alpha"]
    assert status["estimators_7d"] == ["ukf7d"]
    assert status["estimators"] == ["ukf2d", "ukf7d"]
    assert hub.health()["keys"][A.state("ukf7d")]["count"] == 375

    fly_7d(hub, clock, 2.0, 0.5)  # the log played again from its start: the path starts over
    hub.pump()
    kept = hub.histories["alpha"].series[TOP]
    assert kept[0][0] == 2.0 and len(kept) == 5


def test_a_2d_drone_has_no_top_view_and_a_bad_7d_state_is_refused(
    hub: Hub, clock: FakeClock
) -> None:
    page = hub.connect()
    hub.watch(page, "alpha")
    for i in range(100):
        clock.now += 0.01
        hub.ingest(A.state("ukf2d"), state_msg(clock.now, "ukf2d", 0.4, 1e-4, i))
    nan_x = state_7d_msg(clock.now, "ukf7d_student", math.nan, 0.0, 0.0, [[1, 0], [0, 1]])
    hub.ingest(A.state("ukf7d_student"), nan_x)
    hub.pump()
    series = {name for frame in frames(page) for name in frame.get("series", {})}
    assert series == {"state/ukf2d", "state/ukf7d_student"}, "its z is still drawn"
    assert hub.non_finite == 1
    assert hub.status()["drones"]["alpha"]["estimators_7d"] == []
