"""Estimators under bad input: a clear log line, never a crash, never a NaN published."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pidrone.interfaces import Keys, ReplayNode, decode, encode, imu_t, range_t, state_t
from pidrone.services import ema
from pidrone.services.tools.scenario import build_replayable

from .conftest import DRONE, estimator_configs

KEYS = Keys(DRONE)


def rng_msg(utime: int, z: float, seq: int = 0, max_range: float = 3.0) -> tuple[int, str, bytes]:
    msg = range_t()
    msg.header.utime, msg.header.seq = utime, seq
    msg.range, msg.min_range, msg.max_range = z, 0.0, max_range
    return utime, KEYS.range, encode(msg)


def imu_msg(utime: int, a: float, seq: int = 0) -> tuple[int, str, bytes]:
    msg = imu_t()
    msg.header.utime, msg.header.seq = utime, seq
    msg.linear_acceleration = [0.0, 0.0, a]
    return utime, KEYS.imu, encode(msg)


def run(events: list, estimators: tuple[str, ...] = ("ukf2d", "ema")) -> tuple[ReplayNode, dict]:
    node = ReplayNode(events, drone=DRONE)
    services = {}
    for name in estimators:
        services[name] = build_replayable(node, name, estimator_configs())
    node.spin()
    return node, services


def states(node: ReplayNode, name: str = "ukf2d") -> list[state_t]:
    return [decode(o.payload, state_t) for o in node.outputs if o.key == KEYS.state(name)]


def assert_all_finite(node: ReplayNode) -> None:
    for name in ("ukf2d", "ema"):
        for s in states(node, name):
            assert all(math.isfinite(v) for v in s.mean), s.mean
            cov = np.asarray(s.covariance)
            assert np.all(np.isfinite(cov))
            assert np.allclose(cov, cov.T)
            assert np.all(np.linalg.eigvalsh(cov) >= -1e-12)


def steady(start: int, count: int, step: int = 20_000, z: float = 0.4) -> list:
    out = []
    for i in range(count):
        out.append(rng_msg(start + i * step, z, seq=start // step + i))
        out.append(imu_msg(start + i * step + step // 2, 0.0, seq=start // step + i))
    return out


def test_non_finite_readings_are_ignored_with_a_log_line(caplog: pytest.LogCaptureFixture) -> None:
    events = steady(0, 10)
    events += [
        rng_msg(210_000, math.nan, 100),
        rng_msg(220_000, math.inf, 101),
        imu_msg(230_000, math.nan, 102),
        imu_msg(240_000, -math.inf, 103),
    ]
    events += steady(300_000, 10)
    node, _ = run(events)
    assert_all_finite(node)
    assert "non-finite range" in caplog.text and "non-finite acceleration" in caplog.text
    assert len(states(node)) == 40  # one per valid input, none for the bad ones


def test_out_of_range_readings_are_not_heights(caplog: pytest.LogCaptureFixture) -> None:
    events = [*steady(0, 5), rng_msg(150000, 9.0, 50)]
    node, _ = run(events)
    assert "out-of-range reading" in caplog.text
    assert all(abs(s.mean[0] - 0.4) < 0.05 for s in states(node))


def test_a_range_far_below_zero_is_no_height_even_when_its_message_allows_it(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """A min_range far below zero (a hostile peer's, found by the fuzz test: -544 m within
    [-131072, 0]) does not let a reading beyond MAX_RANGE_M below zero through (a barometric
    altitude relative to its first sample may go a little below zero, and does)."""
    hostile = range_t()
    hostile.header.utime, hostile.header.seq = 110_000, 50
    hostile.range, hostile.min_range, hostile.max_range = -544.25, -131072.0, 0.0
    events = [*steady(0, 5), (110_000, KEYS.range, encode(hostile)), *steady(140_000, 5)]
    node, _ = run(events)
    assert "out-of-range reading" in caplog.text and "-544.250 m" in caplog.text
    assert len(states(node)) == 20
    assert all(abs(s.mean[0] - 0.4) < 0.05 for s in states(node))


def test_implausible_values_never_reach_the_filter(caplog: pytest.LogCaptureFixture) -> None:
    """A finite but absurd reading (beyond ±16 g, a range of kilometres that its own message
    calls valid) is refused at the door: fed to the UKF it would overflow the sigma points."""
    events = [*steady(0, 5), imu_msg(110_000, 1e300, 50), imu_msg(115_000, -200.0, 51)]
    events.append(rng_msg(120_000, 5e3, 52, max_range=1e308))
    events += steady(140_000, 5)
    node, _ = run(events)
    assert_all_finite(node)
    assert "saturated acceleration" in caplog.text and "out-of-range reading" in caplog.text
    assert "filter failed" not in caplog.text and "non-finite" not in caplog.text
    assert len(states(node)) == 20
    assert all(abs(s.mean[0] - 0.4) < 0.05 for s in states(node))


def test_duplicates_are_dropped(caplog: pytest.LogCaptureFixture) -> None:
    events = steady(0, 5)
    events.insert(3, events[2])  # the same range message twice
    node, _ = run(events, ("ukf2d",))
    assert "repeated message" in caplog.text
    assert len(states(node)) == 10


def test_time_going_back_a_little_is_clamped(caplog: pytest.LogCaptureFixture) -> None:
    events = steady(0, 5)
    # delivered in file order only if stamped later: give the stale one a later log time
    stale_range = rng_msg(40_000, 0.41, 77)
    events.append((200_000, stale_range[1], stale_range[2]))
    events += steady(220_000, 5)
    node, _ = run(events, ("ukf2d",))
    assert "went back" in caplog.text
    assert_all_finite(node)
    utimes = [s.header.utime for s in states(node)]
    assert utimes == sorted(utimes), "an estimate never moves back in time"


def test_a_clock_restart_starts_the_filter_over(caplog: pytest.LogCaptureFixture) -> None:
    events = steady(10_000_000, 10)
    late = [(11_000_000 + u, k, p) for u, k, p in steady(0, 10)]  # sensor clock restarted at 0
    node, _ = run(events + late, ("ukf2d",))
    assert "jumped back" in caplog.text
    assert_all_finite(node)
    after = [s for s in states(node) if s.header.utime < 1_000_000]
    assert after and after[0].mean[1] == 0.0  # re-initialised: velocity starts at 0 again


def test_a_long_dropout_starts_over_and_stays_finite(caplog: pytest.LogCaptureFixture) -> None:
    events = steady(0, 10) + steady(10_000_000, 10, z=0.8)
    node, _ = run(events)
    assert "no input for" in caplog.text
    assert_all_finite(node)
    assert abs(states(node)[-1].mean[0] - 0.8) < 0.02


def test_dropout_of_range_only_keeps_predicting_on_imu() -> None:
    events = steady(0, 10)
    events += [imu_msg(200_000 + i * 40_000, 0.0, 500 + i) for i in range(40)]  # 1.6 s, no IR
    node, _ = run(events, ("ukf2d",))
    var = [s.covariance[0][0] for s in states(node)]
    assert var[-1] > var[19], "uncertainty grows while there is no range reading"
    assert_all_finite(node)


def test_foreign_payloads_are_rejected_and_the_rest_continues() -> None:
    events = steady(0, 5)
    events += [
        (150_000, KEYS.range, encode(imu_t())),
        (151_000, KEYS.imu, b"\x00\x01"),
        (152_000, KEYS.range, b""),
    ]
    events += steady(200_000, 5)
    node, _ = run(events)
    # counted per subscriber: ukf2d and ema both refuse the two bad range payloads
    assert node.stats.rejected[KEYS.range] == 2 * 2 and node.stats.rejected[KEYS.imu] == 1
    assert len(states(node)) == 20


def test_ema_follows_the_handout_formula() -> None:
    f = ema.Ema(alpha=0.25)
    f.on_range(0, 1.0)
    f.on_range(1, 2.0)
    assert f.estimate()[0][0] == pytest.approx(0.25 * 2.0 + 0.75 * 1.0)
    with pytest.raises(ValueError):
        ema.Ema(alpha=0.0)


YEARS_31_US = round(31 * 365.25 * 86400 * 1e6)


@pytest.mark.parametrize("direction", [1, -1], ids=["ahead", "behind"])
def test_a_reading_stamped_31_years_off_makes_no_filter_start_over(
    direction: int, caplog: pytest.LogCaptureFixture
) -> None:
    """Without the clock check, ukf2d and ema started over twice on one such reading (the gap
    forward, then the jump back): now it is refused with one line and both go on."""
    stray = rng_msg(210_000 + direction * YEARS_31_US, 0.9, seq=100)
    events = [*steady(0, 10), (210_000, stray[1], stray[2]), *steady(220_000, 10)]
    node, _ = run(events)
    assert_all_finite(node)
    refused = [r for r in caplog.records if "refused a reading" in r.getMessage()]
    assert sorted(r.getMessage().split()[0] for r in refused) == ["ema", "ukf2d"], caplog.text
    for phrase in ("starting over", "no input for", "jumped back", "new clock"):
        assert phrase not in caplog.text
    assert len(states(node)) == 40 and len(states(node, "ema")) == 20
    assert all(abs(s.mean[0] - 0.4) < 0.05 for s in states(node) + states(node, "ema"))
    utimes = [s.header.utime for s in states(node)]
    assert utimes == sorted(utimes) and max(utimes) < 1_000_000


def test_a_recorded_scenario_replays_as_the_simulated_one(
    up_down_events: list, caplog: pytest.LogCaptureFixture
) -> None:
    """The same readings with log times on a recorder's wall clock (as ``pidrone record``
    writes them) and headers on the sensor's: no reading refused, the very same estimates."""
    wall_us = 1_700_000_000_000_000
    recorded = [(wall_us + u, k, p) for u, k, p in up_down_events]
    simulated_node, _ = run(list(up_down_events))
    recorded_node, _ = run(recorded)
    assert "refused a reading" not in caplog.text
    for name in ("ukf2d", "ema"):
        ours, theirs = states(recorded_node, name), states(simulated_node, name)
        assert len(ours) == len(theirs) > 500
        assert [(s.header.utime, s.mean, s.covariance) for s in ours] == [
            (s.header.utime, s.mean, s.covariance) for s in theirs
        ]
