"""``pidrone router``: a classroom router in a zenoh-python session; services join as clients."""

from __future__ import annotations

import time
from collections.abc import Callable

import pytest

from pidrone.interfaces import Keys, codec, state_t
from tests.support.bus import Bus
from tests.support.processes import Processes

from .checks import assert_sane_state

pytestmark = pytest.mark.zenoh


def test_clients_talk_through_the_router(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys, endpoint: str
) -> None:
    """A router listening on the test's endpoint; a simulator and ukf2d in client mode
    (``--connect``) exchange sensor readings and estimates through it, and all three stop
    cleanly on SIGINT."""
    router = procs.cli("router", "--listen", endpoint, name="router")
    router.wait_for_stderr("listening on " + endpoint)
    ukf = procs.service("ukf2d", "--connect", endpoint)
    ukf.wait_running()
    bus = open_bus()
    states = bus.collect(keys.state("ukf2d"))
    bus.wait_alive(keys, {"ukf2d", "router"})
    sim = procs.service("simulator", "--connect", endpoint, "--seed", "3")
    got = states.wait_for(keys.state("ukf2d"), count=50, timeout=20.0)
    for sample in got:
        assert_sane_state(codec.decode(sample.payload, state_t, sample.key), 2)
    for proc in (sim, ukf, router):
        proc.stop()


def test_a_client_started_before_the_router_waits_for_it(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys, endpoint: str
) -> None:
    """A drone may boot before the classroom router: a client service waits for the router
    (up to its connect timeout) instead of failing at once, then works normally."""
    ukf = procs.service("ukf2d", "--connect", endpoint)
    time.sleep(2.0)
    assert ukf.alive(), ukf.describe()
    router = procs.cli("router", "--listen", endpoint, name="router")
    ukf.wait_running(timeout=20.0)
    bus = open_bus()
    states = bus.collect(keys.state("ukf2d"))
    bus.wait_alive(keys, {"ukf2d", "router"})
    sim = procs.service("simulator", "--connect", endpoint, "--seed", "4")
    states.wait_for(keys.state("ukf2d"), count=20, timeout=20.0)
    for proc in (sim, ukf, router):
        proc.stop()
