"""Local discovery with no transport flags: the rendezvous, gossip, and losing the first peer."""

from __future__ import annotations

import time
from collections.abc import Callable

import pytest

from pidrone.interfaces import Keys, state_t
from tests.support.bus import Bus
from tests.support.processes import Processes
from tests.support.waiting import wait_until

pytestmark = pytest.mark.zenoh


def echoed_utimes(text: str) -> list[int]:
    return [int(line) for line in text.split()]


def test_peers_mesh_and_outlive_the_rendezvous_holder(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys
) -> None:
    """echo, ukf2d and simulator, started with no transport flags, find each other through
    the rendezvous (echo prints ukf2d's estimates of the simulator's readings). Once echo, the
    rendezvous listener, has exited, ukf2d keeps estimating from the simulator's readings, and
    a new process takes the rendezvous over and hears them."""
    state_key = keys.state("ukf2d")
    started_utime = time.time_ns() // 1000
    echo = procs.cli("echo", state_key, "--field", "header.utime", name="echo")
    echo.wait_running()
    ukf = procs.service("ukf2d")
    sim = procs.service("simulator")
    assert wait_until(lambda: len(echo.stdout().split()) >= 20, 20.0), echo.describe()
    bus = open_bus()
    states = bus.collect(state_key)
    bus.wait_alive(keys, {"echo", "ukf2d", "simulator"})
    states.wait_for(state_key, count=5)

    echo.stop()
    printed = echoed_utimes(echo.stdout())
    assert len(printed) >= 20
    assert len(set(printed)) >= 15  # distinct readings (two can share a time: dt clamped)
    assert all(started_utime < u < time.time_ns() // 1000 for u in printed)  # this run's
    gone_at = time.monotonic()
    gone_utime = time.time_ns() // 1000

    states.wait_for(state_key, count=60, timeout=10.0, since=gone_at)
    assert ukf.alive() and sim.alive()
    utimes = [m.header.utime for m in states.decoded(state_key, state_t, since=gone_at)]
    assert sum(u > gone_utime for u in utimes) >= 50  # new readings, estimated after the exit
    assert bus.alive(keys) == {"ukf2d", "simulator"}

    # The next process to start takes the rendezvous over; the survivors reconnect to it.
    newcomer = procs.cli("echo", state_key, "--field", "header.utime", "-n", "5", name="echo2")
    newcomer.finish(timeout=20.0)
    assert len(echoed_utimes(newcomer.stdout())) == 5
    assert min(echoed_utimes(newcomer.stdout())) > gone_utime

    ukf.stop()
    sim.stop()
