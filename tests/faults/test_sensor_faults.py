"""Faults in the sensor streams, fed into running ukf2d and ema with a recorder on the bus: a
burst of ten times the sensor rate, the sensor clock jumping forward and back, a 5 s IR dropout.
Each case ends with the rig's four promises (see ``rig.py``)."""

from __future__ import annotations

import itertools
import random
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from pidrone.interfaces import Keys
from pidrone.services.simulator import SimConfig
from tests.support.bus import Bus
from tests.support.feed import ALTITUDE_M, STEP_US, Feed
from tests.support.processes import Processes
from tests.support.waiting import wait_until

from .rig import Rig, sleep_until

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]


def started_feed(rig: Rig, seed: int) -> Feed:
    """A feed whose readings ukf2d and ema already answer."""
    feed = Feed(rig.bus, rig.keys, random.Random(seed))
    feed.until(lambda: bool(rig.states("ukf2d") and rig.states("ema")), timeout=15.0)
    return feed


def burst(feed: Feed, seconds: float, range_hz: float, imu_hz: float) -> None:
    """Range and IMU readings at ``range_hz`` and ``imu_hz`` for ``seconds``, on the feed's
    sensor clock, paced in real time."""
    ticks = sorted(
        [(i / range_hz, "range") for i in range(int(seconds * range_hz))]
        + [(i / imu_hz, "imu") for i in range(int(seconds * imu_hz))]
    )
    base = feed.utime
    started = time.monotonic()
    for offset, stream in ticks:
        sleep_until(started, offset)
        utime = base + int(offset * 1e6) + 1
        feed.put(feed.range_msg(utime) if stream == "range" else feed.imu_msg(utime))
    feed.utime = base + int(seconds * 1e6)


def test_a_burst_of_ten_times_the_sensor_rate(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys, tmp_path: Path
) -> None:
    """10 s of range at 570 Hz and IMU at 260 Hz (ten times the simulator's rates): ukf2d keeps
    up to the last reading, and the recorder logs every one of the burst's readings."""
    rig = Rig.start(procs, open_bus, keys, tmp_path)
    feed = started_feed(rig, seed=7)
    config = SimConfig()
    before = len(feed.published)
    burst(feed, 10.0, 10 * config.ir_hz, 10 * config.imu_hz)
    burst_readings = len(feed.published) - before
    assert burst_readings == 10 * 10 * (int(config.ir_hz) + int(config.imu_hz)), burst_readings
    feed.steps(25)

    # ukf2d has answered the very last reading: it did not fall behind during the burst.
    last_utime = feed.utime + STEP_US // 4
    rig.witness.wait_for(rig.keys.state("ukf2d"))  # type: ignore[union-attr]
    assert wait_until(lambda: rig.states("ukf2d")[-1].header.utime == last_utime, 5.0), (
        rig.states("ukf2d")[-1].header.utime,
        last_utime,
    )
    assert abs(rig.states("ukf2d")[-1].mean[0] - ALTITUDE_M) < 0.05
    rig.finish(feed.published)


def test_the_sensor_clock_jumps_forward_and_back(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys, tmp_path: Path
) -> None:
    """The sensors' clock jumps +5 s, +1 h, -0.3 s, -2 s and -1 h (a flight controller that
    reboots, an NTP step): after each jump both estimators publish again, on the new clock, and
    ukf2d tracks the altitude."""
    rig = Rig.start(procs, open_bus, keys, tmp_path)
    feed = started_feed(rig, seed=8)
    for jump_s in (5.0, 3600.0, -0.3, -2.0, -3600.0):
        feed.utime += int(jump_s * 1e6)
        first_after = feed.utime + STEP_US
        jumped_at = time.monotonic()
        feed.steps(40)
        for estimator in ("ukf2d", "ema"):
            after = [
                m for m in rig.states(estimator, since=jumped_at) if m.header.utime >= first_after
            ]
            assert len(after) >= 20, (jump_s, estimator, len(after))
        assert abs(rig.states("ukf2d")[-1].mean[0] - ALTITUDE_M) < 0.05, jump_s
    rig.finish(feed.published)


def test_a_five_second_ir_dropout(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys, tmp_path: Path
) -> None:
    """No range for 5 s while the IMU goes on: ukf2d predicts from the IMU alone with a
    variance that grows and stays positive definite, the EMA waits, and both are back on the
    altitude once ranges return."""
    rig = Rig.start(procs, open_bus, keys, tmp_path)
    feed = started_feed(rig, seed=9)
    feed.steps(25)
    dropout_start = feed.utime + STEP_US
    feed.steps(int(5.0e6 / STEP_US), with_range=False)
    dropout_end = feed.utime + STEP_US
    feed.steps(100)

    during = [m for m in rig.states("ukf2d") if dropout_start <= m.header.utime < dropout_end]
    assert len(during) > 200, len(during)
    variances = [m.covariance[0][0] for m in during]
    assert all(b >= a for a, b in itertools.pairwise(variances)), "σ shrank"
    assert variances[-1] > 10 * variances[0], (variances[0], variances[-1])
    assert not [m for m in rig.states("ema") if dropout_start <= m.header.utime < dropout_end]
    for estimator in ("ukf2d", "ema"):
        resumed = [m for m in rig.states(estimator) if m.header.utime > dropout_end]
        assert len(resumed) > 50, (estimator, len(resumed))
        assert abs(resumed[-1].mean[0] - ALTITUDE_M) < 0.05, (estimator, resumed[-1].mean)
    assert rig.states("ukf2d")[-1].covariance[0][0] < variances[0] * 2
    rig.finish(feed.published)
