"""Shared fixtures for unit tests: scenarios made by the simulator, replayed in virtual time."""

from __future__ import annotations

import pytest

from pidrone.interfaces.eventlog import Event
from pidrone.services import simulator
from pidrone.services.ema import EmaConfig
from pidrone.services.tools.scenario import EstimatorConfigs, simulated_events
from pidrone.services.ukf2d import Ukf2dConfig

DRONE = "unit"


def estimator_configs() -> EstimatorConfigs:
    """The estimators as `pidrone replay` sets them up by default (R: the simulator's noise)."""
    return EstimatorConfigs(
        ukf2d=Ukf2dConfig(
            ir_var=simulator.SimConfig.ir_var,
            accel_var=0.05,
            ir_throttled=False,
            imu_throttled=False,
            innovations=True,
        ),
        ema=EmaConfig(alpha=0.2),
    )


def scenario(profile: str = "up-down", duration: float = 20.0, seed: int = 0) -> list[Event]:
    return simulated_events(
        simulator.SimConfig(profile=profile, duration=duration, seed=seed), DRONE
    )


@pytest.fixture(scope="session")
def up_down_events() -> list[Event]:
    return scenario("up-down", 20.0, 0)
