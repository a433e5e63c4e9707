"""Each update's innovation on the bus: ukf2d says what it folded in, a student's filter is
watched from outside with no change to its code, and both give the same numbers when the
filters are the same."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pidrone.grader.checkoff.consistency import nis_values, summarize
from pidrone.interfaces import ReplayNode, decode, innovation_t, range_t, state_t
from pidrone.interfaces.keys import STUDENT_ESTIMATOR, message_type_for
from pidrone.services.innovations import Innovation, UpdateWatcher, innovation_msg
from pidrone.services.student import StudentConfig
from pidrone.services.tools.classroom import REPO_ROOT
from pidrone.services.tools.scenario import replay_events

from .conftest import estimator_configs

SOLUTION = REPO_ROOT / "solutions" / "state_estimators" / "student_state_estimator_ukf_2d.py"


def innovations(node: ReplayNode, estimator: str) -> list[innovation_t]:
    return [
        decode(o.payload, innovation_t, o.key)
        for o in node.outputs_on(node.keys.innovation(estimator))
    ]


def test_ukf2d_publishes_one_innovation_per_range_update(up_down_events: list) -> None:
    node, _ = replay_events(up_down_events, ["ukf2d"], estimator_configs())
    found = innovations(node, "ukf2d")
    ranges = [e for e in up_down_events if e[1].endswith("sensor/range")]
    assert len(found) == len(ranges) - 1  # the first reading initialises, it updates nothing
    r = estimator_configs().ukf2d.ir_var
    readings = {decode(p, range_t).header.utime: decode(p, range_t).range for _, _, p in ranges}
    for msg in found:
        # h(x) = z of the state: y = z - prior z and S = prior var(z) + R, exactly
        assert msg.n == 2 and msg.m == 1 and msg.sensor == "range" and msg.estimator == "ukf2d"
        assert msg.innovation[0] == pytest.approx(readings[msg.header.utime] - msg.prior_mean[0])
        assert msg.innovation_covariance[0][0] == pytest.approx(msg.prior_covariance[0][0] + r)
    nis = summarize(
        nis_values([m.innovation[0] for m in found], [m.innovation_covariance[0][0] for m in found])
    )
    assert nis.verdict == "consistent", nis


def test_a_students_filter_is_watched_without_changing_it(up_down_events: list) -> None:
    """The reference solution run as a student's file publishes the innovations ukf2d does."""
    student = StudentConfig(path=SOLUTION)
    node, _ = replay_events(up_down_events, ["ukf2d"], estimator_configs(), student)
    theirs, ours = innovations(node, STUDENT_ESTIMATOR), innovations(node, "ukf2d")
    assert len(theirs) == len(ours) > 500
    for a, b in zip(theirs, ours, strict=True):
        assert a.header.utime == b.header.utime
        np.testing.assert_allclose(a.innovation, b.innovation, atol=1e-9)
        np.testing.assert_allclose(a.innovation_covariance, b.innovation_covariance, atol=1e-9)
        np.testing.assert_allclose(a.prior_mean, b.prior_mean, atol=1e-9)
    assert node.outputs_on(node.keys.state(STUDENT_ESTIMATOR))  # its estimates go on as before
    assert decode(node.outputs_on(node.keys.state(STUDENT_ESTIMATOR))[0].payload, state_t).n == 2


def test_an_update_that_is_not_finite_is_not_a_message() -> None:
    good = Innovation(5, np.zeros(2), np.eye(2), np.array([0.1]), np.array([[0.01]]))
    assert innovation_msg("ukf2d", 0, good) is not None
    for bad in (
        Innovation(5, np.zeros(2), np.eye(2), np.array([math.nan]), np.array([[0.01]])),
        Innovation(5, np.array([0.0, math.inf]), np.eye(2), np.array([0.1]), np.array([[0.01]])),
    ):
        assert innovation_msg("ukf2d", 0, bad) is None


def test_the_key_scheme_knows_the_stream() -> None:
    key = ReplayNode([]).keys.innovation("ukf2d")
    assert key.endswith("/innovation/ukf2d") and message_type_for(key) is innovation_t


class FakeUkf:
    """What the watcher reads of a FilterPy UKF: x and P before update, y, S and z after."""

    def __init__(self) -> None:
        self.x, self.P = np.array([1.0, 0.0]), np.eye(2)

    def update(self, z: np.ndarray) -> None:
        self.z = np.asarray(z, dtype=float)
        self.y, self.S = self.z - self.x[:1], self.P[:1, :1] + 0.01


def reading(utime: int, value: float) -> range_t:
    msg = range_t()
    msg.header.utime, msg.range = utime, value
    return msg


def test_an_update_heard_before_its_reading_waits_for_it() -> None:
    """Live, the student's callback may run before the watcher hears the same reading."""
    heard: list[Innovation] = []
    watcher = UpdateWatcher(ReplayNode([]), heard.append)
    ukf = FakeUkf()
    watcher.watch(ukf)
    watcher._on_range(reading(1_000, 1.10))
    ukf.update(np.array([1.25]))  # a reading not heard yet
    assert heard == []
    watcher._on_range(reading(2_000, 1.25))
    ukf.update(np.array([1.10]))  # an earlier reading, fused late by a loop
    assert [u.utime for u in heard] == [2_000, 1_000]
    assert heard[0].innovation == pytest.approx([0.25])
    assert heard[0].prior_mean.tolist() == [1.0, 0.0]
