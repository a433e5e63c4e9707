"""Random bytes, truncated and corrupted LCM payloads, and well-formed messages with hostile
values, on every key the services read. Two rounds:

* **in virtual time** (many examples, fast): hypothesis mixes hostile payloads into a simulated
  flight replayed into ukf2d, ema and analytics on one ``ReplayNode``;
* **on the live bus**: the same strategies published into running ukf2d, ema and analytics
  processes with a recorder, ending with the rig's four promises (see ``rig.py``).
"""

from __future__ import annotations

import logging
import math
import random
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pidrone.interfaces import (
    Keys,
    ReplayNode,
    decode,
    encode,
    ground_truth_t,
    imu_t,
    range_t,
    state_t,
    ukf_stats_t,
)
from pidrone.services import analytics, ema, simulator, ukf2d
from pidrone.services.tools.scenario import simulated_events
from tests.support.bus import Bus
from tests.support.feed import Feed
from tests.support.processes import Processes

from .rig import Rig, assert_positive_definite

DRONE = "fuzz"
KEYS = Keys(DRONE)

# Values a broken sensor or a hostile peer might send, besides ordinary ones.
hostile_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-320, 1e308, -1e308, 3.0, 3.0000001, -1.0]),
    st.floats(-5.0, 5.0),
)
hostile_utimes = st.one_of(
    st.integers(-(2**63), 2**63 - 1), st.integers(0, 2**40), st.sampled_from([0, -1, 2**62])
)


@st.composite
def structured(draw: st.DrawFn, key: str) -> bytes:
    """A well-formed message of the key's type with hostile field values."""
    if key.endswith("/sensor/range"):
        msg = range_t()
        msg.range, msg.min_range, msg.max_range = (draw(hostile_floats) for _ in range(3))
    elif key.endswith("/sensor/imu"):
        msg = imu_t()
        msg.orientation = [draw(hostile_floats) for _ in range(4)]
        msg.angular_velocity = [draw(hostile_floats) for _ in range(3)]
        msg.linear_acceleration = [draw(hostile_floats) for _ in range(3)]
    elif key.endswith("/truth/state"):
        msg = ground_truth_t()
        msg.z, msg.z_dot, msg.z_ddot = (draw(hostile_floats) for _ in range(3))
    else:
        msg = state_t()
        msg.estimator = draw(st.sampled_from(["ukf2d", "ema", "", "x" * 300]))
        msg.n = draw(st.integers(0, 3))
        msg.mean = [draw(hostile_floats) for _ in range(msg.n)]
        msg.covariance = [[draw(hostile_floats) for _ in range(msg.n)] for _ in range(msg.n)]
    msg.header.utime = draw(hostile_utimes)
    msg.header.seq = draw(st.integers(-(2**31), 2**31 - 1))
    msg.header.frame_id = draw(st.text(max_size=20))
    return encode(msg)


@st.composite
def mangled(draw: st.DrawFn, key: str) -> bytes:
    """A valid message of the key's type, truncated, extended or with bytes flipped."""
    valid = draw(structured(key))
    how = draw(st.sampled_from(["truncate", "extend", "flip"]))
    if how == "truncate":
        return valid[: draw(st.integers(0, len(valid) - 1))]
    if how == "extend":
        return valid + draw(st.binary(min_size=1, max_size=16))
    data = bytearray(valid)
    for _ in range(draw(st.integers(1, 4))):
        data[draw(st.integers(0, len(data) - 1))] ^= draw(st.integers(1, 255))
    return bytes(data)


def hostile_payloads(keys: Keys) -> st.SearchStrategy[list[tuple[str, bytes]]]:
    """Lists of (key, payload) over every key the services read."""
    targets = [keys.range, keys.imu, keys.truth, keys.state("ukf2d"), keys.state("ema")]
    one = st.sampled_from(targets).flatmap(
        lambda key: st.tuples(
            st.just(key),
            st.one_of(st.binary(max_size=200), mangled(key), structured(key)),
        )
    )
    return st.lists(one, min_size=1, max_size=30)


# What the estimators and the node log when an input got through and broke something (refusing
# a hostile input is logged too, in other words: "ignored ...", "rejected ...").
DIVERGED = ("produced a non-finite estimate", "filter failed", "raised")


class LogRecords(logging.Handler):
    """The messages logged under ``name`` while in the ``with`` block."""

    def __init__(self, name: str) -> None:
        super().__init__(logging.WARNING)
        self.logger = logging.getLogger(name)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())

    def __enter__(self) -> list[str]:
        self.logger.addHandler(self)
        return self.messages

    def __exit__(self, *exc: object) -> None:
        self.logger.removeHandler(self)


FLIGHT = simulated_events(simulator.SimConfig(profile="up-down", duration=3.0, seed=5), DRONE)
FINAL_Z = decode([p for _, k, p in FLIGHT if k == KEYS.truth][-1], ground_truth_t).z


@settings(max_examples=120, deadline=None, derandomize=True)
@given(hostile=hostile_payloads(KEYS), at=st.lists(st.floats(0.0, 1.0), min_size=30, max_size=30))
def test_hostile_payloads_in_virtual_time(
    hostile: list[tuple[str, bytes]], at: list[float]
) -> None:
    """Whatever is mixed into a flight, no service raises, nothing non-finite is published,
    ukf2d's covariance stays positive definite, and the estimators still follow the flight."""
    start, end = FLIGHT[0][0], FLIGHT[-1][0]
    events = list(FLIGHT)
    for (key, payload), where in zip(hostile, at, strict=False):
        events.append((start + int(where * (end - start)), key, payload))
    events.sort(key=lambda event: event[0])
    node = ReplayNode(events, drone=DRONE)
    # The configurations' defaults are the flags' (tests/unit/test_configs.py holds them to it).
    ukf2d.build(node, ukf2d.Ukf2dConfig())
    ema.build(node, ema.EmaConfig())
    analytics.build(node, analytics.AnalyticsConfig())
    with LogRecords("pidrone") as records:
        node.spin()
    # Every hostile input is refused at the door: none reaches a filter and makes it diverge
    # (a diverged filter is caught and restarted, but it should never get that far), and no
    # callback raised.
    diverged = [r for r in records if any(s in r for s in DIVERGED)]
    assert not diverged, diverged

    ukf_states = [decode(o.payload, state_t) for o in node.outputs_on(KEYS.state("ukf2d"))]
    ema_states = [decode(o.payload, state_t) for o in node.outputs_on(KEYS.state("ema"))]
    assert len(ukf_states) > 100 and len(ema_states) > 50, (len(ukf_states), len(ema_states))
    for msg in ukf_states:
        assert_positive_definite(msg)
    for msg in ema_states:
        assert all(map(math.isfinite, msg.mean))
    for output in node.outputs_on(KEYS.analysis("ukf2d")):
        stats = decode(output.payload, ukf_stats_t)
        assert math.isfinite(stats.error) and math.isfinite(stats.stddev)
    # Still on the flight at its end: no hostile input was taken for a reading.
    assert abs(ukf_states[-1].mean[0] - FINAL_Z) < 0.1, (ukf_states[-1].mean, FINAL_Z)


@pytest.mark.zenoh
@pytest.mark.slow
def test_hostile_payloads_on_the_live_bus(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys, tmp_path: Path
) -> None:
    """Hostile payloads drawn from the same strategies, published on every key into running
    services between good readings: they keep estimating, and the recorder, which logs raw
    bytes, keeps every payload, hostile ones included."""
    rig = Rig.start(procs, open_bus, keys, tmp_path, services=("ukf2d", "ema", "analytics"))
    feed = Feed(rig.bus, keys, random.Random(11))
    feed.until(lambda: bool(rig.states("ukf2d") and rig.states("ema")), timeout=15.0)

    @settings(
        max_examples=40,
        deadline=None,
        derandomize=True,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    )
    @given(hostile=hostile_payloads(keys))
    def publish(hostile: list[tuple[str, bytes]]) -> None:
        for key, payload in hostile:
            rig.inject(key, payload)
        feed.steps(2)

    publish()
    feed.steps(50)
    assert len(rig.injected) >= 40, len(rig.injected)  # at least one a hypothesis example
    last = rig.states("ukf2d")[-1]
    assert abs(last.mean[0] - 0.5) < 0.05, last.mean
    assert np.isfinite(last.covariance).all()
    rig.finish(feed.published)
