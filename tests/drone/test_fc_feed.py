"""fc_feed end to end: estimates published on a real Zenoh session reach the simulated flight
controller over UDP loopback as MAVLink ODOMETRY, which the simulated FC parses with pymavlink."""

from __future__ import annotations

import argparse
import contextlib
import itertools
import logging
import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm

from pidrone.interfaces import TransportOptions, state_t
from pidrone.interfaces.node import Publisher
from pidrone.interfaces.zenoh_node import ZenohNode
from pidrone.services import fc_feed
from pidrone.services.estimator_base import make_state
from pidrone.services.hardware.mavlink_sim_device import (
    OdometryRecord,
    SimFlightController,
    free_udp_port,
)
from tests.support.ports import free_port
from tests.support.waiting import wait_until

pytestmark = pytest.mark.zenoh

Z, Z_DOT = 0.42, 0.3  # m (up), m/s (up)
P = [[4e-4, 1e-5], [1e-5, 9e-3]]  # m², m²/s, (m/s)²
FEED = fc_feed.FEED_DEVICE


def feed_args(port: int, *flags: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    fc_feed.add_arguments(parser)
    mavlink = ["--mavlink", f"udpin:127.0.0.1:{port}", "--estimator", "ukf2d"]
    return parser.parse_args([*mavlink, *flags])


@dataclass
class FeedRun:
    node: ZenohNode
    feed: fc_feed.FlightControllerFeed
    fc: SimFlightController
    publisher: Publisher[state_t]

    def publish(self, age_s: float = 0.03, mean: list[float] | None = None) -> int:
        """An estimate stamped ``age_s`` ago; returns its header time (µs)."""
        utime = self.node.now_utime() - round(age_s * 1e6)
        mean = [Z, Z_DOT] if mean is None else mean
        cov = P if len(mean) == 2 else [[P[0][0]]]
        self.publisher.publish(make_state(utime, 0, "ukf2d", mean, cov))
        return utime

    @property
    def online(self) -> bool:
        return self.node.devices.get(FEED, False)

    def wait_ready(self) -> None:
        """Until the FC answers and its clock is mapped (the first estimate goes through)."""
        assert wait_until(lambda: self.online, 10.0), "the simulated FC never answered"
        deadline = time.monotonic() + 10.0
        while not self.fc.odometry:
            assert time.monotonic() < deadline, "no ODOMETRY reached the simulated FC"
            self.publish()
            time.sleep(0.05)

    def records_after(self, count: int) -> list[OdometryRecord]:
        return self.fc.odometry[count:]


@contextlib.contextmanager
def running_feed(autopilot: str = "ardupilot", *flags: str) -> Iterator[FeedRun]:
    """fc_feed on ``udpin:`` loopback in a thread, and a simulated FC sending to it."""
    port = free_udp_port()
    transport = TransportOptions(rendezvous=f"tcp/127.0.0.1:{free_port()}")
    node = ZenohNode("fc_feed", drone=f"feed_test_{port}", transport=transport)
    feed = fc_feed.build(node, fc_feed.FcFeedConfig.from_args(feed_args(port, *flags)))
    thread = threading.Thread(target=feed.run, name="fc-feed", daemon=True)
    thread.start()
    try:
        with SimFlightController(("127.0.0.1", port), autopilot=autopilot) as fc:
            yield FeedRun(node, feed, fc, node.publisher(node.keys.state("ukf2d"), state_t))
    finally:
        node.shutdown()
        thread.join(10.0)
        node.close()
    assert not thread.is_alive(), "fc_feed did not stop within 10 s of shutdown"


def one_by_one(
    run: FeedRun, count: int, spacing_s: float = 0.06
) -> list[tuple[int, OdometryRecord]]:
    """Publish ``count`` estimates one at a time, each once the previous one arrived; returns
    (header time, the ODOMETRY it became)."""
    pairs = []
    for _ in range(count):
        seen = len(run.fc.odometry)
        utime = run.publish()
        assert wait_until(lambda seen=seen: len(run.fc.odometry) > seen, 5.0)
        pairs.append((utime, run.fc.odometry[seen]))
        time.sleep(spacing_s)
    return pairs


@pytest.mark.parametrize(
    ("autopilot", "frame"),
    [("ardupilot", apm.MAV_FRAME_LOCAL_FRD), ("px4", apm.MAV_FRAME_LOCAL_NED)],
)
def test_altitude_and_velocity_go_down_with_their_variances_on_the_fc_clock(autopilot, frame):
    with running_feed(autopilot) as run:
        run.wait_ready()
        pairs = one_by_one(run, 8)
        online = run.node.online_devices(run.node.drone)
    assert online == [f"pidrone/{run.node.drone}/device/{FEED}"]
    for utime, record in pairs:
        odo = record.fields
        assert (odo["frame_id"], odo["child_frame_id"]) == (frame, apm.MAV_FRAME_BODY_FRD)
        assert odo["z"] == pytest.approx(-Z) and odo["vz"] == pytest.approx(-Z_DOT)  # NED: down
        assert (odo["x"], odo["y"], odo["vx"], odo["vy"]) == (0, 0, 0, 0)
        assert odo["q"] == [1, 0, 0, 0]
        assert odo["pose_covariance"][11] == pytest.approx(P[0][0])
        assert odo["velocity_covariance"][11] == pytest.approx(P[1][1])
        assert sum(map(abs, odo["pose_covariance"])) == pytest.approx(P[0][0])  # the rest is 0
        assert sum(map(abs, odo["velocity_covariance"])) == pytest.approx(P[1][1])
        assert all(math.isfinite(v) for v in (*odo["pose_covariance"], *odo["q"]))
        assert odo["estimator_type"] == apm.MAV_ESTIMATOR_TYPE_VISION
        assert odo["reset_counter"] == 0
        assert record.source == (255, 191)  # a companion computer
        # The FC's boot time at the estimate's header time: what it was when the ODOMETRY
        # arrived, less the time between the header and the arrival (same clock both).
        fc_time_at_header = record.boot_us - (record.unix_us - utime)
        assert abs(odo["time_usec"] - fc_time_at_header) < 3_000, (odo["time_usec"], utime)


def test_at_most_rate_messages_a_second():
    with running_feed("ardupilot", "--rate", "20") as run:
        run.wait_ready()
        start = len(run.fc.odometry)
        began = time.monotonic()
        while time.monotonic() - began < 2.0:  # estimates at ~200 Hz, far above the cap
            run.publish()
            time.sleep(0.005)
        elapsed = time.monotonic() - began
        time.sleep(0.1)
        sent = run.records_after(start)
    assert 0.7 * 20 * elapsed <= len(sent) <= 20 * elapsed + 2
    gaps = [b.unix_us - a.unix_us for a, b in itertools.pairwise(sent)]
    # never two at once: times are taken where they arrive, so a loaded machine's scheduling
    # is in them; half a period still tells a burst from the cap
    assert min(gaps) > 0.5 * 50_000


def test_stale_nonfinite_and_velocityless_estimates_are_not_sent(caplog):
    caplog.set_level(logging.INFO, logger="pidrone")
    with running_feed() as run:
        run.wait_ready()
        for mean, age in (
            ([Z, Z_DOT], 0.5),  # half a second old
            ([math.nan, Z_DOT], 0.03),
            ([Z, math.inf], 0.03),
            ([Z], 0.03),  # ema's 1-D state: no ż
        ):
            start = len(run.fc.odometry)
            for _ in range(15):
                run.publish(age_s=age, mean=mean)
                time.sleep(0.02)
            time.sleep(0.1)
            assert run.records_after(start) == [], (mean, age)
        start = len(run.fc.odometry)
        run.publish()
        assert wait_until(lambda: len(run.fc.odometry) > start, 5.0), "fresh estimates resume"
        # An estimate older than the last one sent: the estimator started over.
        resets = run.fc.odometry[-1].fields["reset_counter"]
        start = len(run.fc.odometry)
        run.publish(age_s=0.15)
        assert wait_until(lambda: len(run.fc.odometry) > start, 5.0)
        assert run.fc.odometry[-1].fields["reset_counter"] == resets + 1
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len([w for w in warnings if "old, more than 0.2 s" in w]) == 1  # rate-limited
    assert len([w for w in warnings if "NaN or inf" in w]) == 1
    assert len([w for w in warnings if "has no velocity" in w]) == 1


def test_a_silent_fc_drops_the_token_and_the_feed_resumes_when_it_answers():
    with running_feed("ardupilot", "--heartbeat-timeout", "1") as run:
        run.wait_ready()
        run.fc.go_silent()
        assert wait_until(lambda: not run.online, 5.0), "the token outlived the FC's silence"
        assert run.node.online_devices(run.node.drone) == []
        sent = run.feed.sent
        for _ in range(20):
            run.publish()
            time.sleep(0.02)
        assert run.feed.sent == sent, "sent ODOMETRY to an FC that does not answer"
        run.fc.resume()
        resumed_at = run.fc.boot_us()
        assert wait_until(lambda: run.online, 10.0), "the feed did not reconnect"
        deadline = time.monotonic() + 10.0
        while not any(r.boot_us > resumed_at for r in run.fc.odometry):
            assert time.monotonic() < deadline, "no ODOMETRY after the FC came back"
            run.publish()
            time.sleep(0.05)
        assert run.node.online_devices(run.node.drone) == [
            f"pidrone/{run.node.drone}/device/{FEED}"
        ]


@pytest.mark.parametrize(
    ("flags", "error"),
    [
        (["--mavlink", "flight.tlog"], "is a log: fc_feed needs a live link"),
        (["--mavlink", "serial:ttyACM0"], "cannot read serial port and baud"),
        (["--estimator", "ukf2d/student"], "is not an estimator name"),
        (["--rate", "0"], "--rate must be a positive number"),
        (["--max-age", "nan"], "--max-age must be a positive number"),
        (["--dialect", "klingon"], "unknown MAVLink dialect 'klingon'"),
    ],
)
def test_a_wrong_flag_is_named_before_the_link_opens(flags, error):
    args = feed_args(14550, *flags)
    with pytest.raises(ValueError, match=error):
        fc_feed.FcFeedConfig.from_args(args)
