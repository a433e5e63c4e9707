"""Shared fixtures for unit tests: scenarios made by the simulator, replayed in virtual time."""

from __future__ import annotations

from pathlib import Path

import pytest

from pidrone.interfaces.eventlog import Event, read_events
from pidrone.services import simulator
from pidrone.services.ema import EmaConfig
from pidrone.services.tools.scenario import EstimatorConfigs, replay_events, simulated_events
from pidrone.services.ukf2d import Ukf2dConfig

DRONE = "unit"
WIRE_LOG = Path(__file__).resolve().parents[1] / "fixtures" / "wire.lcmlog"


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


@pytest.fixture(scope="session")
def demo_like_events() -> list[Event]:
    """What a recording of `pidrone demo` holds, short: 3 s of sensors and truth with the
    estimates and innovations of ukf2d and ema replayed over them, and the recorded flight of
    tests/fixtures/wire.lcmlog (drone `wire`: its analyses too), in time order."""
    events = scenario("up-down", 3.0)
    node, _ = replay_events(events, ["ukf2d", "ema"], estimator_configs())
    events += [(out.utime, out.key, out.payload) for out in node.outputs]
    events += read_events(WIRE_LOG)
    return sorted(events, key=lambda event: event[0])
