"""``pidrone router``: a classroom router in a zenoh-python session; services join as clients."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from pidrone.interfaces import Keys, codec, state_t

from .support import Bus, Processes, assert_sane_state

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
