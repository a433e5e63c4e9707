"""ir_driver as a real process over real Zenoh, on the ``sim`` backend: it publishes finite
range readings, holds its device token while the simulated chip answers, and stops cleanly."""

from __future__ import annotations

import math
import os
import sys
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from pidrone.interfaces import Keys, decode, range_t
from pidrone.services import runner
from tests.support.bus import Bus
from tests.support.ports import free_port
from tests.support.processes import Proc, Processes
from tests.support.waiting import wait_until

pytestmark = pytest.mark.zenoh

# Until `ir_driver` is in runner.SERVICES, the module runs itself: its main() parses the same
# flags as `pidrone run ir_driver` and calls runner.run_service with its build and config.
MODULE = [sys.executable, "-m", "pidrone.services.ir_driver"]


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def keys() -> Keys:
    return Keys(f"it_ir_{uuid.uuid4().hex[:8]}")


@pytest.fixture
def procs(tmp_path: Path, endpoint: str, keys: Keys) -> Iterator[Processes]:
    env = dict(os.environ, PIDRONE_RENDEZVOUS=endpoint, PIDRONE_DRONE=keys.drone)
    env["PYTHONUNBUFFERED"] = "1"
    processes = Processes(tmp_path / "procs", env, keys.drone)
    try:
        yield processes
    finally:
        processes.cleanup()


@pytest.fixture
def bus(endpoint: str) -> Iterator[Callable[[], Bus]]:
    """Opens plain Zenoh sessions on the endpoint, once the service listens there."""
    opened: list[Bus] = []

    def factory() -> Bus:
        opened.append(Bus(endpoint))
        return opened[-1]

    yield factory
    for session in opened:
        session.close()


def check_readings(proc: Proc, session: Bus, keys: Keys) -> None:
    """Finite, in-band sim readings with increasing seq; the device token while it answers;
    then a clean stop on SIGINT."""
    readings = session.collect(keys.range)
    samples = readings.wait_for(keys.range, count=30, timeout=20.0)
    msgs = [decode(sample.payload, range_t, keys.range) for sample in samples]
    for msg in msgs:
        assert math.isfinite(msg.range) and math.isfinite(msg.min_range)
        assert msg.min_range <= msg.range <= msg.max_range, (msg.range, msg.max_range)
        assert msg.header.frame_id == "range_sensor"  # no IMU on this bus
    seqs = [msg.header.seq for msg in msgs]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)

    device = keys.device("vl53l0x")

    def token_held() -> bool:
        replies = session.session.liveliness().get(keys.device(), timeout=1.0)
        return device in {str(r.ok.key_expr) for r in replies if r.ok is not None}

    assert wait_until(token_held, 10.0, 0.2), f"no liveliness token {device}"
    proc.stop()
    assert "backend sim: simulated VL53L0X at 0x29" in proc.stderr()


def test_sim_backend_publishes_over_zenoh(
    procs: Processes, bus: Callable[[], Bus], keys: Keys
) -> None:
    proc = procs.start(
        [*MODULE, "--drone", keys.drone, "--backend", "sim", "--profile", "up-down", "--seed", "2"],
        "ir_driver",
    )
    proc.wait_running()
    check_readings(proc, bus(), keys)


@pytest.mark.skipif(
    "ir_driver" not in runner.SERVICES,
    reason="`pidrone run ir_driver` is not wired into runner.SERVICES yet",
)
def test_pidrone_run_ir_driver_sim(procs: Processes, bus: Callable[[], Bus], keys: Keys) -> None:
    proc = procs.service("ir_driver", "--backend", "sim", "--profile", "hover")
    proc.wait_running()
    check_readings(proc, bus(), keys)
