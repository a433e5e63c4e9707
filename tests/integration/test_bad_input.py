"""Hostile and broken input on the live bus: the estimator services survive it and say so."""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable

import numpy as np
import pytest

from pidrone.interfaces import Keys, encode, state_t
from tests.support.bus import Bus, Collector
from tests.support.feed import ALTITUDE_M, STEP_US, Feed
from tests.support.processes import Processes

from .checks import assert_sane_state, is_finite_state

pytestmark = pytest.mark.zenoh


def test_services_survive_bad_input(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys
) -> None:
    """Random bytes, truncated and foreign payloads, empty payloads, NaN and inf readings,
    header time going back (a little and by more than 1 s), duplicates, reordering and a 3 s
    range dropout, published into running ukf2d and ema: both keep running, name the rejected
    payloads in their logs, never publish a non-finite state, keep estimating afterwards and
    exit cleanly."""
    ukf = procs.service("ukf2d")
    ema = procs.service("ema")
    ukf.wait_running()
    bus = open_bus()
    states: Collector = bus.collect(keys.state())
    bus.wait_alive(keys, {"ukf2d", "ema"})
    feed = Feed(bus, keys, random.Random(4))
    feed.until(lambda: bool(states.on(keys.state("ukf2d")) and states.on(keys.state("ema"))), 15.0)
    feed.steps(10)

    # Payloads that are not a valid message of the key's type. The first one on each key is
    # the foreign type, so the logged line (later ones within 5 s are counted, not logged)
    # names it.
    good_range = encode(feed.range_msg(feed.utime + 1))
    good_imu = encode(feed.imu_msg(feed.utime + 1))
    rng = np.random.default_rng(1)
    burst_at = time.monotonic()
    for key, foreign, own in ((keys.range, good_imu, good_range), (keys.imu, good_range, good_imu)):
        bus.put(key, foreign)
        bus.put(key, rng.bytes(64))
        bus.put(key, rng.bytes(3))
        bus.put(key, own[: len(own) // 2])
        bus.put(key, own + b"\x00")
        bus.put(key, own[:8])
        bus.put(key, b"")

    # Non-finite readings, each with a fresh header.
    for value in (math.nan, math.inf, -math.inf):
        feed.utime += STEP_US
        feed.put(feed.range_msg(feed.utime, value=value))
        feed.put(feed.imu_msg(feed.utime, accel_z=value))
    feed.steps(10)

    # Header time going back a little (reordering: dt clamped) ...
    feed.put(feed.range_msg(feed.utime - 50_000))
    feed.put(feed.imu_msg(feed.utime - 30_000))
    feed.steps(10)
    # ... and by more than a second (a restarted sensor clock: the filter starts over).
    feed.put(feed.range_msg(feed.utime - 1_500_000))
    feed.steps(10)

    # Duplicates: the same message twice in a row.
    feed.utime += STEP_US
    for msg in (feed.imu_msg(feed.utime), feed.range_msg(feed.utime + 5_000)):
        feed.put(msg)
        feed.put(msg)
    # Out of order: a later reading first, the earlier one after it.
    early_imu, early_range = feed.imu_msg(feed.utime + 10_000), feed.range_msg(feed.utime + 12_000)
    feed.utime += 2 * STEP_US
    feed.put(feed.imu_msg(feed.utime))
    feed.put(feed.range_msg(feed.utime + 5_000))
    feed.put(early_imu)
    feed.put(early_range)
    feed.steps(10)

    # A 3 s range dropout (the IMU keeps coming), then normal input again.
    before_dropout = feed.utime + STEP_US
    feed.steps(150, with_range=False)
    after_dropout = feed.utime + STEP_US
    feed.steps(50)
    # One more bad payload per key once the log throttle (one line per key per 5 s) has
    # expired: its line counts the six payloads after the first, so all seven were refused.
    time.sleep(max(0.0, burst_at + 5.5 - time.monotonic()))
    bus.put(keys.range, b"")
    bus.put(keys.imu, b"")
    counted = "got an empty payload (and 6 more like it)"
    ukf.wait_for_stderr(f"rejected payload on {keys.range!r}: expected range_t, {counted}", 3.0)
    ukf.wait_for_stderr(f"rejected payload on {keys.imu!r}: expected imu_t, {counted}", 3.0)
    ema.wait_for_stderr(f"rejected payload on {keys.range!r}: expected range_t, {counted}", 3.0)

    assert ukf.alive(), ukf.describe()
    assert ema.alive(), ema.describe()
    ukf_states = states.decoded(keys.state("ukf2d"), state_t)
    ema_states = states.decoded(keys.state("ema"), state_t)
    assert all(is_finite_state(m) for m in ukf_states + ema_states)
    for msg in ukf_states:
        assert_sane_state(msg, 2)
    for msg in ema_states:
        assert_sane_state(msg, 1)

    # During the dropout ukf2d predicts from the IMU alone: estimates keep coming and z's σ
    # grows; the EMA has nothing to publish.
    during = [m for m in ukf_states if before_dropout <= m.header.utime < after_dropout]
    assert len(during) > 100, len(during)
    assert during[-1].covariance[0][0] > 4 * during[0].covariance[0][0]
    assert not [m for m in ema_states if before_dropout <= m.header.utime < after_dropout]
    # After it both estimate again, and track the altitude.
    for name, msgs in (("ukf2d", ukf_states), ("ema", ema_states)):
        resumed = [m for m in msgs if m.header.utime > after_dropout]
        assert len(resumed) > 30, (name, len(resumed))
        assert abs(resumed[-1].mean[0] - ALTITUDE_M) < 0.05, (name, resumed[-1].mean)

    ukf_log, ema_log = ukf.stderr(), ema.stderr()
    for log in (ukf_log, ema_log):
        assert (
            f"rejected payload on {keys.range!r}: expected range_t, got a payload of type imu_t"
            in log
        ), log
        assert f"ignored a non-finite range on {keys.range!r}: nan" in log
        assert f"header time on {keys.range!r} went back" in log
        assert "jumped back 1.5" in log and "starting over" in log
        assert f"dropped a repeated message on {keys.range!r}" in log
    assert (
        f"rejected payload on {keys.imu!r}: expected imu_t, got a payload of type range_t"
        in ukf_log
    )
    assert f"ignored a non-finite acceleration on {keys.imu!r}" in ukf_log
    assert f"dropped a repeated message on {keys.imu!r}" in ukf_log
    assert "no input for 3.0" in ema_log  # the EMA saw only ranges: it starts over

    ukf.stop()
    ema.stop()
