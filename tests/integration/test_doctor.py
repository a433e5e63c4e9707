"""``pidrone doctor``: alive services, key rates, and silent sensors named."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from pidrone.interfaces import Keys
from tests.support.processes import Processes

pytestmark = pytest.mark.zenoh


def doctor(env: dict[str, str], seconds: float = 2.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "pidrone.services.tools.cli", "doctor", "--seconds", str(seconds)],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_doctor_names_silent_sensors_then_shows_rates(
    procs: Processes, env: dict[str, str], keys: Keys, drone: str
) -> None:
    """With only ukf2d running, the doctor lists it as alive and says the range and IMU keys
    are silent; with the simulator running too, it reports the range key at about 57 Hz."""
    ukf = procs.service("ukf2d")
    ukf.wait_running()
    quiet = doctor(env)
    assert quiet.returncode == 0, quiet.stderr
    assert "ukf2d" in quiet.stdout
    assert f"no range data on {keys.range}" in quiet.stdout.replace("\n", " ")
    sim = procs.service("simulator")
    sim.wait_running()
    busy = doctor(env, 3.0)
    line = next(row for row in busy.stdout.splitlines() if keys.range in row)
    rate = float(re.findall(r"\d+\.\d", line)[0])
    assert 45.0 < rate < 70.0, line
    assert "no range data" not in busy.stdout
    for proc in (sim, ukf):
        proc.stop()


def test_doctor_tells_a_driver_whose_sensor_does_not_answer(
    procs: Processes, env: dict[str, str], keys: Keys, drone: str
) -> None:
    """An IR driver for a VL53L0X on an I2C bus this machine does not have keeps running and
    retrying; the doctor names it as running without its device. The simulated chip answers,
    and the doctor lists it among the devices that answer."""
    missing = procs.service("ir_driver", "--backend", "vl53l0x", "--bus", "97", name="missing")
    missing.wait_running()
    missing.wait_for_stderr("offline")
    report = doctor(env).stdout.replace("\n", " ")
    assert f"{drone}: ir_driver runs but its device does not answer" in report, report
    missing.stop()
    sim = procs.service("ir_driver", "--backend", "sim", name="sim")
    sim.wait_for_stderr("answers")
    report = doctor(env).stdout
    assert "devices that answer" in report and "vl53l0x" in report, report
    assert "does not answer" not in report
    sim.stop()
