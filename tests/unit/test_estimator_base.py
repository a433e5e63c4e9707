"""``EstimatorService``'s contract, with a scripted filter in place of a real one: what reaches
the filter, at which header time, when it starts over, and that NaN and inf are never published.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pidrone.interfaces import Keys, ReplayNode, decode, encode, imu_t, range_t, state_t
from pidrone.services.estimator_base import (
    CLOCK_CHANGE_READINGS,
    MAX_ACCEL,
    MAX_GAP_S,
    RESTART_BACKWARDS_S,
    AltitudeEstimator,
    EstimatorService,
    make_state,
    state_is_finite,
)

KEYS = Keys("unit")
NAME = "scripted"
Event = tuple[int, str, bytes]


class ScriptedFilter(AltitudeEstimator):
    """Records every input; its estimate and failures are whatever the test sets."""

    def __init__(self) -> None:
        self.inputs: list[tuple[str, int, float]] = []
        self.resets = 0
        self.mean = np.array([0.5, 0.0])
        self.cov = np.diag([0.01, 0.04])
        self.fail_with: Exception | None = None
        self._utime: int | None = None

    @property
    def initialized(self) -> bool:
        return self._utime is not None

    def reset(self) -> None:
        self.resets += 1
        self._utime = None

    def on_range(self, utime: int, z: float) -> bool:
        self.inputs.append(("range", utime, z))
        if self.fail_with is not None:
            raise self.fail_with
        self._utime = utime
        return True

    def on_imu(self, utime: int, accel_z: float) -> bool:
        self.inputs.append(("imu", utime, accel_z))
        if self._utime is None:
            return False  # like the real filters: nothing before the first range
        self._utime = utime
        return True

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        return self.mean, self.cov

    @property
    def last_utime(self) -> int | None:
        return self._utime


def rng(utime: int, z: float = 0.5, seq: int | None = None, at: int | None = None) -> Event:
    """A range reading stamped ``utime``, delivered at ``at`` (default: its stamp)."""
    msg = range_t()
    msg.header.utime, msg.header.seq = utime, utime // 1000 if seq is None else seq
    msg.range, msg.min_range, msg.max_range = z, 0.05, 3.0
    return (utime if at is None else at), KEYS.range, encode(msg)


def imu(utime: int, a: float = 0.0, seq: int | None = None) -> Event:
    msg = imu_t()
    msg.header.utime, msg.header.seq = utime, utime // 1000 if seq is None else seq
    msg.linear_acceleration = [0.0, 0.0, a]
    return utime, KEYS.imu, encode(msg)


def run(
    events: list[Event], scripted: ScriptedFilter | None = None, use_imu: bool = True
) -> tuple[ReplayNode, EstimatorService, ScriptedFilter]:
    scripted = scripted or ScriptedFilter()
    node = ReplayNode(events, drone="unit")
    service = EstimatorService(node, NAME, scripted, use_imu=use_imu)
    node.spin()
    return node, service, scripted


def published(node: ReplayNode) -> list[state_t]:
    return [decode(o.payload, state_t, o.key) for o in node.outputs_on(KEYS.state(NAME))]


# -- the message it publishes ------------------------------------------------------------------
def test_make_state_fills_every_field() -> None:
    msg = make_state(1_500, 2**31 + 5, "ukf2d", np.array([0.3, -0.1]), np.eye(2) * 0.02)
    assert (msg.header.utime, msg.header.seq, msg.header.frame_id) == (1_500, 5, "world_z_up")
    assert msg.estimator == "ukf2d" and msg.n == 2
    assert list(msg.mean) == [0.3, -0.1]
    assert [list(r) for r in msg.covariance] == [[0.02, 0.0], [0.0, 0.02]]
    one = make_state(0, 0, "ema", np.array([0.4]), np.array([[0.1]]))
    assert one.n == 1 and [list(r) for r in one.covariance] == [[0.1]]


@pytest.mark.parametrize(
    ("mean", "cov", "finite"),
    [
        ([0.3, 0.0], [[1.0, 0.0], [0.0, 1.0]], True),
        ([math.nan, 0.0], [[1.0, 0.0], [0.0, 1.0]], False),
        ([0.3, -math.inf], [[1.0, 0.0], [0.0, 1.0]], False),
        ([0.3, 0.0], [[1.0, math.nan], [0.0, 1.0]], False),
        ([0.3, 0.0], [[1.0, 0.0], [0.0, math.inf]], False),
    ],
)
def test_state_is_finite_looks_at_mean_and_covariance(
    mean: list[float], cov: list[list[float]], finite: bool
) -> None:
    msg = make_state(0, 0, NAME, np.array(mean), np.array(cov))
    assert state_is_finite(msg) is finite


def test_each_estimate_is_published_on_the_estimators_key_in_sequence() -> None:
    node, service, scripted = run([rng(10_000), imu(20_000), rng(30_000)])
    states = published(node)
    assert [s.header.utime for s in states] == [10_000, 20_000, 30_000]
    assert [s.header.seq for s in states] == [0, 1, 2]
    assert all(s.estimator == NAME and list(s.mean) == [0.5, 0.0] for s in states)
    assert service.published == 3
    assert [kind for kind, _, _ in scripted.inputs] == ["range", "imu", "range"]


# -- NaN and inf are never published -----------------------------------------------------------
@pytest.mark.parametrize("where", ["mean", "covariance"])
def test_a_non_finite_estimate_is_not_published_and_the_filter_starts_over(
    where: str, caplog: pytest.LogCaptureFixture
) -> None:
    scripted = ScriptedFilter()
    node = ReplayNode([rng(10_000), rng(20_000), rng(30_000)], drone="unit")
    EstimatorService(node, NAME, scripted)
    node.run_until(10_000)
    if where == "mean":
        scripted.mean = np.array([math.nan, 0.0])
    else:
        scripted.cov = np.array([[0.01, 0.0], [0.0, math.inf]])
    node.run_until(20_000)
    scripted.mean, scripted.cov = np.array([0.5, 0.0]), np.diag([0.01, 0.04])
    node.spin()
    states = published(node)
    assert [s.header.utime for s in states] == [10_000, 30_000]
    assert [s.header.seq for s in states] == [0, 1]  # no gap for the one refused
    assert all(state_is_finite(s) for s in states)
    assert scripted.resets == 1
    assert "non-finite estimate" in caplog.text


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_readings_never_reach_the_filter(
    value: float, caplog: pytest.LogCaptureFixture
) -> None:
    node, _, scripted = run([rng(10_000), rng(20_000, value), imu(30_000, value), rng(40_000)])
    assert scripted.inputs == [("range", 10_000, 0.5), ("range", 40_000, 0.5)]
    assert "non-finite range" in caplog.text and "non-finite acceleration" in caplog.text
    assert len(published(node)) == 2


def test_implausible_readings_never_reach_the_filter(caplog: pytest.LogCaptureFixture) -> None:
    events = [rng(10_000), rng(20_000, 0.01), rng(30_000, 3.5), imu(40_000, MAX_ACCEL * 1.01)]
    events.append(imu(50_000, -MAX_ACCEL))  # at full scale: still a reading
    _, _, scripted = run(events)
    assert scripted.inputs == [("range", 10_000, 0.5), ("imu", 50_000, -MAX_ACCEL)]
    assert "out-of-range reading" in caplog.text and "saturated acceleration" in caplog.text


def test_a_filter_failure_starts_it_over_and_the_service_goes_on(
    caplog: pytest.LogCaptureFixture,
) -> None:
    scripted = ScriptedFilter()
    node = ReplayNode([rng(10_000), rng(20_000), rng(30_000)], drone="unit")
    EstimatorService(node, NAME, scripted)
    node.run_until(10_000)
    scripted.fail_with = np.linalg.LinAlgError("not positive definite")
    node.run_until(20_000)
    scripted.fail_with = None
    node.spin()
    assert [s.header.utime for s in published(node)] == [10_000, 30_000]
    assert scripted.resets == 1 and "filter failed" in caplog.text
    assert node.stats.failed[KEYS.range] == 0


def test_a_bug_in_the_filter_is_the_nodes_to_report() -> None:
    """Only numerical failures are the base's to absorb; any other exception reaches the node,
    which logs it with its line and keeps delivering."""
    scripted = ScriptedFilter()
    scripted.fail_with = AttributeError("typo")
    node, _, _ = run([rng(10_000), rng(20_000)], scripted)
    assert node.stats.failed[KEYS.range] == 2 and scripted.resets == 0
    assert published(node) == []


# -- header times ------------------------------------------------------------------------------
def test_time_going_back_a_little_is_clamped_to_the_current_estimate(
    caplog: pytest.LogCaptureFixture,
) -> None:
    stale = rng(15_000, 0.45, seq=99, at=25_000)  # stamped before the estimate, heard after
    node, _, scripted = run([rng(10_000), imu(20_000), stale, rng(30_000)])
    assert scripted.inputs[2] == ("range", 20_000, 0.45), "dt = 0: folded in at 20 ms"
    assert scripted.resets == 0 and "went back 5.0 ms" in caplog.text
    utimes = [s.header.utime for s in published(node)]
    assert utimes == sorted(utimes) == [10_000, 20_000, 20_000, 30_000]


def test_a_jump_back_beyond_the_restart_threshold_starts_over(
    caplog: pytest.LogCaptureFixture,
) -> None:
    late = int((RESTART_BACKWARDS_S + 0.5) * 1e6)
    restarted = rng(1_000, 0.6, seq=1, at=late + 1)  # the sensor's clock restarted
    node, _, scripted = run([rng(late), restarted])
    assert scripted.resets == 1 and "jumped back" in caplog.text
    assert scripted.inputs[-1] == ("range", 1_000, 0.6)  # its own time, not clamped
    assert [s.header.utime for s in published(node)] == [late, 1_000]


def test_a_silence_longer_than_the_gap_starts_over(caplog: pytest.LogCaptureFixture) -> None:
    last = int(MAX_GAP_S * 1e6) - 1  # just within the gap
    _, _, scripted = run([rng(0), rng(last), rng(last + int((MAX_GAP_S + 0.1) * 1e6))])
    assert scripted.resets == 1 and "no input for" in caplog.text
    assert len(scripted.inputs) == 3


def test_a_gap_within_the_limit_is_no_restart() -> None:
    _, _, scripted = run([rng(0), rng(int(MAX_GAP_S * 1e6))])
    assert scripted.resets == 0


def test_a_repeated_message_is_dropped_but_a_new_one_at_the_same_time_is_not(
    caplog: pytest.LogCaptureFixture,
) -> None:
    first = rng(10_000, seq=1)
    events = [first, first, rng(10_000, 0.55, seq=2), imu(20_000, seq=1), imu(20_000, seq=1)]
    _, _, scripted = run(events)
    assert scripted.inputs == [
        ("range", 10_000, 0.5),
        ("range", 10_000, 0.55),
        ("imu", 20_000, 0.0),
    ]
    assert "repeated message" in caplog.text


def test_without_imu_only_ranges_reach_the_filter() -> None:
    node, _, scripted = run([rng(10_000), imu(20_000), rng(30_000)], use_imu=False)
    assert [kind for kind, _, _ in scripted.inputs] == ["range", "range"]
    assert node.stats.received[KEYS.imu] == 0


# -- clock sanity: header time against the node's clock ----------------------------------------
YEARS_31_US = round(31 * 365.25 * 86400 * 1e6)


def refusals(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if "refused a reading" in r.getMessage()]


@pytest.mark.parametrize("direction", [1, -1], ids=["ahead", "behind"])
def test_a_reading_stamped_31_years_off_is_refused_once_and_the_filter_goes_on(
    direction: int, caplog: pytest.LogCaptureFixture
) -> None:
    stray = rng(30_000 + direction * YEARS_31_US, 0.9, seq=3, at=30_000)
    events = [rng(10_000), imu(20_000), stray, imu(35_000, seq=4), rng(40_000)]
    node, _, scripted = run(events)
    assert [(kind, utime) for kind, utime, _ in scripted.inputs] == [
        ("range", 10_000),
        ("imu", 20_000),
        ("imu", 35_000),
        ("range", 40_000),
    ]
    assert scripted.resets == 0
    assert "starting over" not in caplog.text and "no input for" not in caplog.text
    (line,) = refusals(caplog)
    side = "ahead of" if direction > 0 else "behind"
    assert f"stamped {YEARS_31_US // 10**6} s (31.0 years) {side} the sensor clock" in line
    assert [s.header.utime for s in published(node)] == [10_000, 20_000, 35_000, 40_000]
    assert all(state_is_finite(s) for s in published(node))


def test_stray_stamps_that_disagree_are_each_refused_under_one_line(
    caplog: pytest.LogCaptureFixture,
) -> None:
    strays = [rng(20_000 + k * YEARS_31_US, seq=k, at=20_000 + k) for k in (1, -1, 2, -2, 3, -3)]
    node, _, scripted = run([rng(10_000), *strays, rng(30_000)])
    assert [utime for _, utime, _ in scripted.inputs] == [10_000, 30_000]
    assert scripted.resets == 0 and len(refusals(caplog)) == 1  # the others: rate-limited
    assert len(published(node)) == 2


def test_a_sensor_clock_that_really_changed_is_taken_after_a_few_readings(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """A flight controller that rebooted after an hour: its stamps stay an hour behind, and
    after CLOCK_CHANGE_READINGS of them the filter takes the new clock (and starts over)."""
    hour_us = 3_600_000_000
    before = [rng(hour_us + u) for u in range(0, 200_000, 20_000)]
    after = [rng(u, seq=u // 1000, at=hour_us + 200_000 + u) for u in range(0, 200_000, 20_000)]
    node, _, scripted = run([*before, *after])
    taken = [utime for _, utime, _ in scripted.inputs if utime < hour_us]
    assert taken == list(range(0, 200_000, 20_000))[CLOCK_CHANGE_READINGS - 1 :]
    assert scripted.resets == 1 and "jumped back" in caplog.text
    assert "taking it as the sensor's new clock" in caplog.text
    assert len(refusals(caplog)) == 1
    assert all(state_is_finite(s) for s in published(node))


def test_a_recordings_arrival_times_on_another_clock_refuse_nothing(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """A recording's events are stamped with the recorder's wall clock, its headers with the
    sensor's (since boot here): the filter sees exactly what it sees when both are one clock."""
    stamps = list(range(10_000, 5_000_000, 10_000))
    own = [rng(u) if i % 2 else imu(u) for i, u in enumerate(stamps)]
    wall_us = 1_700_000_000_000_000  # 2023, on the recorder's clock
    recorded = [(wall_us + u + (u * 7919) % 3000, k, p) for u, k, p in own]  # ms of latency
    _, _, on_one_clock = run(own)
    _, _, on_two_clocks = run(recorded)
    assert on_two_clocks.inputs == on_one_clock.inputs
    assert not refusals(caplog) and on_two_clocks.resets == 0
