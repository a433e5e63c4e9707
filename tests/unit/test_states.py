"""State layouts: a 7-D state ([x, y, z, ẋ, ẏ, ż, ψ]) is read by its z wherever an altitude is
shown, scored or sent (analytics, the run summary, the dashboard's series, fc_feed), and the
1- and 2-D states as before."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm

from pidrone.interfaces import (
    Keys,
    ReplayNode,
    decode,
    encode,
    ground_truth_7d_t,
    ground_truth_t,
    state_t,
    ukf_stats_t,
)
from pidrone.interfaces.keys import Kind
from pidrone.interfaces.states import (
    STATE_7D,
    YAW,
    Z_DOT,
    Z,
    altitude,
    altitude_index,
    truth_7d_vector,
    vertical_velocity_index,
)
from pidrone.services import analytics, fc_feed
from pidrone.services.analytics import RunCollector
from pidrone.services.dashboard.series import series_row
from pidrone.services.estimator_base import make_state
from pidrone.services.tools.echo import field_value, format_message, to_plain

KEYS = Keys("unit")
# x, y far from z, so reading the wrong entry shows
MEAN_7D = [3.0, -2.0, 0.4, 0.5, -0.5, 0.1, 1.2]
COV_7D = [[0.01 * (i + 1) if i == j else 0.0 for j in range(7)] for i in range(7)]


def a_7d_state(utime: int = 1_000_000, z: float = 0.4) -> state_t:
    mean = list(MEAN_7D)
    mean[Z] = z
    return make_state(utime, 0, "ukf7d", mean, COV_7D)


def a_truth(utime: int, z: float) -> ground_truth_t:
    msg = ground_truth_t()
    msg.header.utime, msg.z = utime, z
    return msg


def test_the_layouts() -> None:
    assert STATE_7D[Z] == "z" and STATE_7D[Z_DOT] == "z_dot" and STATE_7D[YAW] == "yaw"
    assert [altitude_index(n) for n in (0, 1, 2, 3, 7)] == [None, 0, 0, 0, 2]
    assert [vertical_velocity_index(n) for n in (0, 1, 2, 3, 7)] == [None, None, 1, 1, 5]
    assert altitude(a_7d_state()) == (0.4, pytest.approx(0.03))
    assert altitude(make_state(0, 0, "ukf2d", [0.3, 0.1], [[0.02, 0], [0, 1]])) == (0.3, 0.02)
    assert altitude(make_state(0, 0, "none", [], [])) is None


def test_truth_7d_vector_is_the_state_in_its_order() -> None:
    msg = ground_truth_7d_t()
    for i, name in enumerate(STATE_7D):
        setattr(msg, name, float(i))
    assert truth_7d_vector(msg).tolist() == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]


def test_the_run_summary_scores_a_7d_state_on_its_z() -> None:
    collector = RunCollector()
    for utime, z in ((1_000_000, 0.40), (2_000_000, 0.50)):
        collector.add(KEYS.truth, encode(a_truth(utime, z)), utime / 1e6)
        collector.add(KEYS.state("ukf7d"), encode(a_7d_state(utime, z + 0.01)), utime / 1e6)
    scored = collector.summary()["estimators"]["ukf7d"]
    assert scored["count"] == 2 and scored["rmse"] == pytest.approx(0.01)
    assert scored["coverage_1sigma"] == 1.0, "σ_z = √0.03 = 0.17 m, not P[0][0]'s"


def test_the_analytics_service_publishes_a_7d_estimates_z_error() -> None:
    events = [
        (1_000_000, KEYS.truth, encode(a_truth(1_000_000, 0.40))),
        (1_500_000, KEYS.state("ukf7d"), encode(a_7d_state(1_500_000, 0.43))),
        (2_000_000, KEYS.truth, encode(a_truth(2_000_000, 0.40))),
    ]
    node = ReplayNode(events)
    analytics.build(node, analytics.AnalyticsConfig())
    node.spin()
    stats = [
        decode(o.payload, ukf_stats_t) for o in node.outputs if o.key == KEYS.analysis("ukf7d")
    ]
    assert len(stats) == 1
    assert stats[0].error == pytest.approx(0.03) and stats[0].stddev == pytest.approx(0.03**0.5)


def test_the_dashboard_draws_a_7d_states_z() -> None:
    series, row = series_row(Kind.STATE, "ukf7d", a_7d_state(2_000_000, 0.45))
    assert series == "state/ukf7d" and row == (2.0, 0.45, pytest.approx(0.03**0.5))
    assert series_row(Kind.STATE, "x", make_state(0, 0, "x", [], []))[1] is None


def test_fc_feed_sends_a_7d_states_z_and_z_dot() -> None:
    msg = a_7d_state(z=0.6)
    assert fc_feed.unusable(msg) == ""
    odo = fc_feed.odometry_fields(msg, 123, apm.MAV_FRAME_LOCAL_NED, apm)
    assert odo["z"] == -0.6 and odo["vz"] == -MEAN_7D[Z_DOT]
    assert odo["pose_covariance"][fc_feed.ZZ] == COV_7D[Z][Z]
    assert odo["velocity_covariance"][fc_feed.ZZ] == COV_7D[Z_DOT][Z_DOT]
    negative = a_7d_state()
    negative.covariance[Z_DOT][Z_DOT] = -1.0
    assert "negative variance" in fc_feed.unusable(negative)


def test_echo_prints_a_7d_state_whole_and_its_z_by_field() -> None:
    plain = to_plain(decode(encode(a_7d_state(z=0.45)), state_t))
    assert field_value(plain, "mean.2") == 0.45 and field_value(plain, "n") == 7
    text = format_message(KEYS.state("ukf7d"), plain, "state_t")
    assert "n: 7" in text and "mean: [3.0, -2.0, 0.45, 0.5, -0.5, 0.1, 1.2]" in text
