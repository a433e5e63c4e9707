"""``pidrone doctor`` on a classroom's base station: the router's own liveliness token
(``pidrone/<base>/alive/router``) is no drone's service, so the base station is not named as a
drone with silent sensors; a drone whose service runs without sensors still is."""

from __future__ import annotations

import subprocess
import sys

import pytest

from pidrone.interfaces import Keys
from tests.support.processes import Processes

pytestmark = pytest.mark.zenoh


def doctor(env: dict[str, str], *flags: str) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "pidrone.services.tools.cli", "doctor", "--seconds", "2", *flags],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.replace("\n", " ")


def test_the_router_is_not_a_drone_without_sensors(
    procs: Processes, env: dict[str, str], endpoint: str, drone: str
) -> None:
    base = f"{drone}_base"
    router = procs.cli("router", "--listen", endpoint, "--drone", base, name="router")
    router.wait_for_stderr("listening on " + endpoint)
    alone = doctor(env, "--connect", endpoint, "--drone", base)
    assert "router" in alone  # listed among the services alive
    assert "services are alive but no" not in alone, alone
    ukf = procs.service("ukf2d", "--connect", endpoint)
    ukf.wait_running()
    with_drone = doctor(env, "--connect", endpoint, "--drone", base)
    assert f"no range data on {Keys(drone).range}" in with_drone, with_drone
    assert f"{base}: services are alive" not in with_drone, with_drone
    for proc in (ukf, router):
        proc.stop()
