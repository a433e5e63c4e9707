"""Each long-running service starts as a real process, joins the bus and stops cleanly."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import pytest

from pidrone.interfaces import Keys, encode, imu_t, range_t
from tests.support.bus import Bus
from tests.support.processes import Processes
from tests.support.waiting import wait_until

pytestmark = pytest.mark.zenoh


@pytest.mark.parametrize("service", ["simulator", "ukf2d", "ema", "analytics"])
def test_service_starts_and_stops_cleanly(
    service: str, procs: Processes, open_bus: Callable[[], Bus], keys: Keys
) -> None:
    """The service comes up, declares its liveliness token on the test's rendezvous, exits 0
    within 5 s of SIGINT with no error or traceback logged, and its token goes away."""
    proc = procs.service(service)
    proc.wait_running()
    bus = open_bus()
    bus.wait_alive(keys, {service})
    assert proc.alive()

    proc.stop()
    assert f"{service} stopped" in proc.stderr()
    assert wait_until(lambda: service not in bus.alive(keys), 5.0), "token outlived the process"


def test_services_stop_cleanly_while_busy(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys
) -> None:
    """SIGINT while readings pour in faster than ukf2d and ema handle them (so their callback
    threads are still publishing while the node closes): both exit 0 within 5 s with nothing
    logged at ERROR. Undeclaring a publisher while another thread is inside its put() raises
    "RuntimeError: Already borrowed" (ZenohNode serialises put and close against it; without
    that, this test failed about one run in three)."""
    services = [procs.service("ukf2d"), procs.service("ema")]
    services[0].wait_running()
    bus = open_bus()
    states = bus.collect(keys.state())
    bus.wait_subscribed(keys.range)
    bus.wait_subscribed(keys.imu)
    stop = threading.Event()

    def feed() -> None:
        utime = time.time_ns() // 1000
        seq = 0
        while not stop.is_set():
            for _ in range(20):  # faster than the services keep up with: a backlog builds
                utime += 5_000
                seq += 1
                reading = range_t()
                reading.header.utime, reading.header.seq = utime, seq
                reading.range, reading.min_range, reading.max_range = 0.5, 0.0, 3.0
                imu = imu_t()
                imu.header.utime, imu.header.seq = utime + 2_000, seq
                bus.put(keys.range, encode(reading))
                bus.put(keys.imu, encode(imu))
            time.sleep(0.001)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    try:
        states.wait_for(keys.state("ukf2d"), count=200)
        states.wait_for(keys.state("ema"), count=100)
        for proc in services:
            proc.stop()
    finally:
        stop.set()
        feeder.join(5)
