"""The whole live pipeline: simulator, ukf2d, ema and analytics as separate processes."""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable

import numpy as np
import pytest

from pidrone.interfaces import Keys, ground_truth_t, state_t, ukf_stats_t
from tests.support.bus import Bus
from tests.support.processes import Processes

from .checks import assert_sane_state, state_arrays

pytestmark = pytest.mark.zenoh

WARM_UP_S = 1.0  # header time after the first estimate before ukf2d must track truth
TRACKING_TOLERANCE_M = 0.05  # the IR noise σ is 2.2 cm; the UKF's own σ is about 1 cm
RUN_S = 4.0


def test_pipeline_publishes_sane_estimates(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys
) -> None:
    """A plain session on the test's rendezvous receives state/ukf2d, state/ema and
    analysis/ukf2d; every estimate is finite with a symmetric PSD covariance, ukf2d stays
    within a few cm of truth after warm-up, and analytics' error is ukf2d's z minus truth."""
    estimators = [procs.service(name) for name in ("ukf2d", "ema", "analytics")]
    estimators[0].wait_running()
    bus = open_bus()
    seen = bus.collect(keys.everything)
    bus.wait_alive(keys, {"ukf2d", "ema", "analytics"})
    sim = procs.service("simulator", "--seed", "7")
    seen.wait_for(keys.state("ukf2d"), count=1, timeout=15.0)
    time.sleep(RUN_S)
    for proc in [sim, *estimators]:
        assert proc.alive(), proc.describe()
        proc.stop()

    truth = {m.header.utime: m.z for m in seen.decoded(keys.truth, ground_truth_t)}
    ukf = seen.decoded(keys.state("ukf2d"), state_t)
    ema = seen.decoded(keys.state("ema"), state_t)
    analysis = seen.decoded(keys.analysis("ukf2d"), ukf_stats_t)
    # ~57 Hz range and ~26 Hz IMU: ukf2d publishes on both, ema on range only.
    assert len(ukf) > 50 * RUN_S, len(ukf)
    assert len(ema) > 30 * RUN_S, len(ema)
    assert len(analysis) > 50 * RUN_S, len(analysis)
    assert len(truth) > 70 * RUN_S, len(truth)

    for msg in ukf:
        assert_sane_state(msg, 2)
        assert msg.estimator == "ukf2d"
    for msg in ema:
        assert_sane_state(msg, 1)
        assert msg.estimator == "ema"
        assert state_arrays(msg)[1].tolist() == [[0.0]]  # the EMA reports no uncertainty

    # Every estimate carries the header time of the sensor reading that produced it, and the
    # simulator publishes truth at exactly that time. Two estimates can share a header time:
    # a reading that reaches the filter after a later one of the other sensor is fused at the
    # later time (dt clamped to 0).
    start = ukf[0].header.utime + round(WARM_UP_S * 1e6)
    errors: dict[int, list[float]] = defaultdict(list)
    for m in ukf:
        errors[m.header.utime].append(m.mean[0] - truth[m.header.utime])
    tracked = [e for u, es in errors.items() if u >= start for e in es]
    assert len(tracked) > 50
    assert np.max(np.abs(tracked)) < TRACKING_TOLERANCE_M, np.max(np.abs(tracked))
    ema_errors = [m.mean[0] - truth[m.header.utime] for m in ema if m.header.utime >= start]
    assert np.sqrt(np.mean(np.square(ema_errors))) < 0.1

    for stats in analysis:
        assert stats.estimator == "ukf2d"
        assert np.isfinite(stats.error) and stats.stddev > 0
        assert min(abs(stats.error - e) for e in errors[stats.header.utime]) < 1e-12
    stddev = np.array([s.stddev for s in analysis if s.header.utime >= start])
    assert np.all((stddev > 1e-3) & (stddev < TRACKING_TOLERANCE_M)), stddev
