"""Shared fixtures for unit tests: scenarios made by the simulator, replayed in virtual time."""

from __future__ import annotations

import argparse

import pytest

from pidrone.interfaces.eventlog import Event
from pidrone.services import simulator
from pidrone.services.scenario import simulated_events

DRONE = "unit"


def estimator_args(**overrides: object) -> argparse.Namespace:
    """The flags of `pidrone replay`, with the services' defaults."""
    values = {
        "ir_var": simulator.SimConfig.ir_var,
        "accel_var": 0.05,
        "ir_throttled": False,
        "imu_throttled": False,
        "alpha": 0.2,
    }
    values.update(overrides)
    return argparse.Namespace(**values)


def scenario(profile: str = "up-down", duration: float = 20.0, seed: int = 0) -> list[Event]:
    return simulated_events(
        simulator.SimConfig(profile=profile, duration=duration, seed=seed), DRONE
    )


@pytest.fixture(scope="session")
def up_down_events() -> list[Event]:
    return scenario("up-down", 20.0, 0)
