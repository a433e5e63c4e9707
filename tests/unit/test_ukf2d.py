"""The reference UKF: exact on its linear model, deterministic under replay, honest σ."""

from __future__ import annotations

import numpy as np
import pytest

from pidrone.interfaces import decode, imu_t, range_t, state_t
from pidrone.services import ukf2d
from pidrone.services.linear_kf import LinearKalman2D
from pidrone.services.tools.scenario import replay_events

from .conftest import estimator_configs, scenario


def test_ukf_equals_a_linear_kalman_filter() -> None:
    events = scenario("up-down", 30.0, 4)
    node, _ = replay_events(events, ["ukf2d"], estimator_configs())
    estimates = [decode(o.payload, state_t) for o in node.outputs_on(node.keys.state("ukf2d"))]
    kf = LinearKalman2D(
        ir_var=estimator_configs().ukf2d.ir_var,
        accel_var=estimator_configs().ukf2d.accel_var,
        initial_velocity_var=ukf2d.INITIAL_VELOCITY_VAR,
    )
    compared = 0
    outputs = iter(estimates)
    for _, key, payload in events:
        if key.endswith("sensor/range"):
            msg = decode(payload, range_t)
            kf.on_range(msg.header.utime, msg.range)
        elif key.endswith("sensor/imu"):
            msg = decode(payload, imu_t)
            had_state = kf.x is not None
            kf.on_imu(msg.header.utime, msg.linear_acceleration[2])
            if not had_state:
                continue
        else:
            continue
        est = next(outputs)
        assert est.header.utime == msg.header.utime
        np.testing.assert_allclose(est.mean, kf.x, atol=1e-6, rtol=0)
        np.testing.assert_allclose(est.covariance, kf.P, atol=1e-6, rtol=0)
        compared += 1
    assert compared > 2000


def test_replay_is_bit_identical_twice(up_down_events: list) -> None:
    first, _ = replay_events(up_down_events, ["ukf2d", "ema"], estimator_configs())
    second, _ = replay_events(up_down_events, ["ukf2d", "ema"], estimator_configs())
    assert len(first.outputs) > 1000
    assert [(o.utime, o.key, o.payload) for o in first.outputs] == [
        (o.utime, o.key, o.payload) for o in second.outputs
    ]


@pytest.mark.parametrize("profile", ["hover", "up-down"])
def test_one_sigma_coverage_is_about_68_percent(profile: str) -> None:
    """Pooled over seeds so the figure is not one run's luck: 68 ± 5 % of ≥ 2,000 estimates."""
    total = inside = 0
    for seed in range(4):
        events = scenario(profile, 30.0, seed)
        _, collector = replay_events(events, ["ukf2d"], estimator_configs())
        row = collector.summary()["estimators"]["ukf2d"]
        total += row["count"]
        inside += round(row["coverage_1sigma"] * row["count"])
    assert total >= 2000
    assert 0.63 <= inside / total <= 0.73, f"coverage {inside / total:.3f}"


def test_ukf_beats_raw_ir_and_ema(up_down_events: list) -> None:
    _, collector = replay_events(up_down_events, ["ukf2d", "ema"], estimator_configs())
    rows = collector.summary()["estimators"]
    assert rows["ukf2d"]["rmse"] < rows["ema"]["rmse"] < rows["ir_raw"]["rmse"]


def test_transition_and_measurement_shapes() -> None:
    x = np.array([1.0, 0.5])
    assert ukf2d.transition(x, 2.0, np.array([0.25])).tolist() == [2.5, 1.0]
    assert ukf2d.transition(x, 0.0, np.array([9.0])).tolist() == [1.0, 0.5]
    assert ukf2d.measurement(x).shape == (1,)
    q = ukf2d.process_noise(0.1, 2.0)
    assert np.allclose(q, q.T) and np.all(np.linalg.eigvalsh(q) >= -1e-15)
    assert not ukf2d.process_noise(0.0, 2.0).any()


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="IR variance"):
        ukf2d.Ukf2d(ir_var=0.0)
    with pytest.raises(ValueError, match="acceleration variance"):
        ukf2d.Ukf2d(accel_var=-1.0)


def test_first_range_initialises_the_state() -> None:
    f = ukf2d.Ukf2d(ir_var=0.001)
    assert not f.on_imu(0, 1.0)  # nothing to predict from yet
    assert f.on_range(10, 0.37)
    mean, cov = f.estimate()
    assert mean.tolist() == [0.37, 0.0]
    assert cov[0, 0] == 0.001
    assert f.last_utime == 10


def test_replaying_a_recording_counts_only_the_fresh_estimates(up_down_events: list) -> None:
    first, _ = replay_events(up_down_events, ["ukf2d"], estimator_configs())
    recording = sorted(
        [*up_down_events, *((o.utime, o.key, o.payload) for o in first.outputs)],
        key=lambda e: e[0],
    )
    again, collector = replay_events(recording, ["ukf2d"], estimator_configs())
    assert len(again.outputs) == len(first.outputs)
    states = first.outputs_on(first.keys.state("ukf2d"))
    assert collector.summary()["estimators"]["ukf2d"]["count"] == len(states)
