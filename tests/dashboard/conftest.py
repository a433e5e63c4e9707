"""Fixtures of the dashboard suite. ``rig`` is one dashboard for a whole test module, on a
rendezvous of its own, with a plain Zenoh session beside it; each test uses drone names of its
own (``fresh_keys``), so the tests of a module never see each other's data."""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Iterator

import pytest

from pidrone.interfaces import Keys
from pidrone.services.dashboard.hub import Hub
from tests.dashboard.support import Dashboard, FakeClock, start_dashboard
from tests.support.bus import Bus
from tests.support.ports import free_port
from tests.support.processes import Processes


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Dashboard]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ)
    env.update(PIDRONE_RENDEZVOUS=endpoint, PIDRONE_DRONE="dashtest", PYTHONUNBUFFERED="1")
    procs = Processes(tmp_path_factory.mktemp("dashboard"), env, "dashtest")
    bus: Bus | None = None
    dashboard: Dashboard | None = None
    try:
        proc, port = start_dashboard(procs)
        bus = Bus(endpoint)
        dashboard = Dashboard(proc, port, bus)
        yield dashboard
    finally:
        if dashboard is not None:
            dashboard.close()
        if bus is not None:
            bus.close()
        procs.cleanup()


@pytest.fixture
def fresh_keys() -> Callable[[str], Keys]:
    """``fresh_keys("a")``: the keys of a drone name no other test uses."""
    tag = uuid.uuid4().hex[:6]
    return lambda name: Keys(f"d{tag}_{name}")


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def hub(clock: FakeClock) -> Hub:
    """A hub on a fake clock: every rate and silence is exact."""
    return Hub(preferred_drone="bravo", clock=clock, wall_clock=lambda: 1.7e9)
