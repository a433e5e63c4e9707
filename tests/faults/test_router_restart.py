"""The classroom router between drone and base station goes down and comes back.

A drone's simulator, ukf2d and ema, and a base station's recorder, all in client mode
(``--connect``), talk through ``pidrone router``. The router is killed with SIGKILL and started
again on the same endpoint 2 s later: every client keeps running, reconnects by itself, and the
estimates reach the base station again. The run ends with the rig's four promises (see
``rig.py``): only in the outage may the recorder's log lack messages, and each message it lacks
is counted lost by its seq, as the recorder itself reported when it stopped.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import pytest

from pidrone.interfaces import Keys
from tests.support.bus import Bus
from tests.support.processes import Processes

from .rig import Rig

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]

OUTAGE_S = 2.0
RECONNECT_SETTLE_S = 3.0  # the clients retry their router on their own back-off


def test_clients_outlive_a_router_restart(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys, tmp_path: Path, endpoint: str
) -> None:
    router = procs.cli("router", "--listen", endpoint, name="router")
    router.wait_for_stderr("listening on " + endpoint)
    rig = Rig.start(
        procs,
        open_bus,
        keys,
        tmp_path,
        services=("ukf2d", "ema", "simulator"),
        service_args=("--connect", endpoint),
    )
    rig.wait_for_states("ukf2d", count=30)

    router.kill()
    down_at = time.monotonic()
    time.sleep(OUTAGE_S)
    rig.assert_running()
    restarted = procs.cli("router", "--listen", endpoint, name="router-restarted")
    restarted.wait_for_stderr("listening on " + endpoint)

    fresh = rig.wait_for_states("ukf2d", count=30, timeout=30.0, since=time.monotonic())
    rig.outages.append((down_at, time.monotonic() + RECONNECT_SETTLE_S))
    assert fresh[-1].header.utime > fresh[0].header.utime
    time.sleep(RECONNECT_SETTLE_S + 2.0)  # a stretch after the outage the recorder must hold
    rig.wait_for_states("ema", count=30, timeout=10.0, since=time.monotonic() - 2.0)
    rig.assert_running()
    rig.finish()
    restarted.stop()
