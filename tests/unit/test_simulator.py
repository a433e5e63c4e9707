"""The simulator: deterministic for a seed, the handout's rates, profiles that mean something."""

from __future__ import annotations

import numpy as np
import pytest

from pidrone.interfaces import Keys, decode, ground_truth_t, range_t
from pidrone.services import simulator

from .conftest import DRONE, scenario

KEYS = Keys(DRONE)


def test_same_seed_same_flight_other_seed_other_flight() -> None:
    assert scenario("hover", 5.0, 3) == scenario("hover", 5.0, 3)
    assert scenario("hover", 5.0, 3) != scenario("hover", 5.0, 4)


def test_rates_and_order(up_down_events: list) -> None:
    times = {"range": [], "imu": []}
    previous_key = None
    for utime, key, _ in up_down_events:
        if key.endswith("sensor/range"):
            times["range"].append(utime)
        elif key.endswith("sensor/imu"):
            times["imu"].append(utime)
        if key != KEYS.truth:
            assert previous_key == KEYS.truth, "every reading follows its truth sample"
        previous_key = key
    assert np.all(np.diff([u for u, _, _ in up_down_events]) >= 0)
    ir_hz = 1e6 / np.mean(np.diff(times["range"]))
    imu_hz = 1e6 / np.mean(np.diff(times["imu"]))
    assert ir_hz == pytest.approx(57.0, rel=0.03)
    assert imu_hz == pytest.approx(26.0, rel=0.03)
    assert np.std(np.diff(times["range"])) > 500, "sample times jitter"


def test_ir_noise_has_the_requested_variance() -> None:
    events = simulator.generate(simulator.SimConfig("hover", 60.0, seed=1, ir_var=1e-3), KEYS)
    truth: dict[int, float] = {}
    residuals = []
    for utime, key, msg in events:
        if key == KEYS.truth:
            truth[utime] = msg.z
        elif key == KEYS.range:
            residuals.append(msg.range - truth[utime])
    assert np.var(residuals) == pytest.approx(1e-3, rel=0.1)


def test_ir_dropout_profile_has_gaps_of_seconds() -> None:
    events = scenario("ir-dropout", 20.0, 0)
    ranges = [u for u, k, _ in events if k == KEYS.range]
    assert max(np.diff(ranges)) > 1.9e6
    imus = [u for u, k, _ in events if k == KEYS.imu]
    assert max(np.diff(imus)) < 0.1e6, "the IMU keeps going"


def test_takeoff_land_starts_and_ends_on_the_floor() -> None:
    events = scenario("takeoff-land", 20.0, 0)
    truth = [decode(p, ground_truth_t) for _, k, p in events if k == KEYS.truth]
    ranges = [decode(p, range_t) for _, k, p in events if k == KEYS.range]
    assert truth[0].z == 0.0 and truth[-1].z == 0.0
    assert max(t.z for t in truth) == pytest.approx(0.5, abs=0.03)
    assert min(t.z for t in truth) >= 0.0
    assert all(r.min_range <= r.range <= r.max_range for r in ranges)


def test_step_profile_steps() -> None:
    events = scenario("step", 12.0, 0)
    truth = [decode(p, ground_truth_t) for _, k, p in events if k == KEYS.truth]
    assert min(t.z for t in truth) < 0.32 and max(t.z for t in truth) > 0.58


def test_bad_configs_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown profile"):
        simulator.SimConfig(profile="loop")
    with pytest.raises(ValueError):
        simulator.SimConfig(duration=-1.0)
