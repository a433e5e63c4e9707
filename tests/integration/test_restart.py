"""A service killed mid-run and started again rejoins the bus and resumes publishing."""

from __future__ import annotations

import time
from collections.abc import Callable

import pytest

from pidrone.interfaces import Keys, state_t
from tests.support.bus import Bus
from tests.support.processes import Processes

from .checks import assert_sane_state

pytestmark = pytest.mark.zenoh


def test_ukf2d_killed_and_restarted_resumes(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys
) -> None:
    """SIGKILL ukf2d while the simulator runs, start it again: the new process's estimates
    arrive, are finite and have a sane covariance, and carry sensor times after the restart.

    ukf2d starts first, so it holds the rendezvous: its replacement has to take the rendezvous
    over and be found again by the simulator and by the test's session.
    """
    ukf = procs.service("ukf2d")
    ukf.wait_running()
    sim = procs.service("simulator")
    bus = open_bus()
    states = bus.collect(keys.state("ukf2d"))
    bus.collect(keys.truth)  # the simulator starts once all its keys have a subscriber
    sim.wait_running()
    states.wait_for(keys.state("ukf2d"), count=20)

    ukf.kill()
    killed_utime = time.time_ns() // 1000
    time.sleep(0.3)
    restarted_at = time.monotonic()  # what arrives from now on comes from the new process
    restarted = procs.service("ukf2d", name="ukf2d-restarted")
    restarted.wait_running()
    states.wait_for(keys.state("ukf2d"), count=30, timeout=20.0, since=restarted_at)
    assert sim.alive(), sim.describe()

    msgs = states.decoded(keys.state("ukf2d"), state_t, since=restarted_at)
    assert len(msgs) >= 30
    for msg in msgs:
        assert_sane_state(msg, 2)
        assert msg.header.utime > killed_utime
        assert 0.0 < msg.mean[0] < 1.0, msg.mean
    # Numbering restarts with the new process.
    assert min(m.header.seq for m in msgs) < 30

    restarted.stop()
    sim.stop()
