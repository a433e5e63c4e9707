"""Each service's configuration: its defaults are its flags' defaults, and the runner's registry
names a configuration class that every service module has."""

from __future__ import annotations

import argparse
import dataclasses
import importlib
from collections.abc import Callable
from pathlib import Path

import pytest

from pidrone.services import (
    analytics,
    ema,
    fc_feed,
    imu_bridge,
    ir_driver,
    recorder,
    router,
    runner,
    simulator,
    student,
    ukf2d,
    ukf7d,
)
from pidrone.services.hardware.mavlink_link import parse_mavlink_url
from pidrone.services.tools import echo, scenario, topics

FC_URL = "udpin:127.0.0.1:14551"


def parsed(add_arguments: Callable[[argparse.ArgumentParser], None], *argv: str) -> object:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(list(argv))


# (configuration class, its flags' parser, the flags a command line must give, the same config
# built from its class's defaults)
CASES = [
    (ukf2d.Ukf2dConfig, ukf2d.add_arguments, (), ukf2d.Ukf2dConfig()),
    (ukf7d.Ukf7dConfig, ukf7d.add_arguments, (), ukf7d.Ukf7dConfig()),
    (ema.EmaConfig, ema.add_arguments, (), ema.EmaConfig()),
    (analytics.AnalyticsConfig, analytics.add_arguments, (), analytics.AnalyticsConfig()),
    (router.RouterConfig, router.add_arguments, (), router.RouterConfig()),
    (student.StudentConfig, student.add_arguments, (), student.StudentConfig()),
    (ir_driver.IrDriverConfig, ir_driver.add_arguments, (), ir_driver.IrDriverConfig()),
    # SimConfig's duration is that of `pidrone simulate` (a `run simulator` runs until stopped).
    (
        simulator.SimConfig,
        lambda p: simulator.add_arguments(p, duration_default=30.0),
        (),
        simulator.SimConfig(),
    ),
    (
        imu_bridge.ImuBridgeConfig,
        imu_bridge.add_arguments,
        (),
        imu_bridge.ImuBridgeConfig(link=parse_mavlink_url(imu_bridge.DEFAULT_URL)),
    ),
    (
        fc_feed.FcFeedConfig,
        fc_feed.add_arguments,
        ("--mavlink", FC_URL, "--estimator", "ukf2d"),
        fc_feed.FcFeedConfig(link=parse_mavlink_url(FC_URL), estimator="ukf2d"),
    ),
    (echo.EchoConfig, echo.add_arguments, ("sensor/range",), echo.EchoConfig(key="sensor/range")),
    (topics.HzConfig, topics.add_hz_arguments, ("sensor/imu",), topics.HzConfig(key="sensor/imu")),
    (
        recorder.RecordConfig,
        recorder.add_record_arguments,
        ("pidrone/**", "--out", "x.lcmlog"),
        recorder.RecordConfig(keys=("pidrone/**",), out=Path("x.lcmlog")),
    ),
    (
        recorder.PlayConfig,
        recorder.add_play_arguments,
        ("x.lcmlog",),
        recorder.PlayConfig(log=Path("x.lcmlog")),
    ),
]


@pytest.mark.parametrize(
    ("config_type", "add_arguments", "argv", "expected"),
    CASES,
    ids=[case[0].__name__ for case in CASES],
)
def test_defaults_are_the_flags_defaults(
    config_type: type, add_arguments: Callable, argv: tuple[str, ...], expected: object
) -> None:
    assert config_type.from_args(parsed(add_arguments, *argv)) == expected


@pytest.mark.parametrize("config_type", [case[0] for case in CASES], ids=lambda t: t.__name__)
def test_configurations_are_frozen(config_type: type) -> None:
    assert dataclasses.is_dataclass(config_type)
    assert config_type.__dataclass_params__.frozen  # type: ignore[attr-defined]


@pytest.mark.parametrize("name", sorted(runner.SERVICES))
def test_every_registered_service_names_its_configuration(name: str) -> None:
    entry = runner.SERVICES[name]
    config_type = getattr(importlib.import_module(entry.module), entry.config)
    assert any(config_type is case[0] for case in CASES), f"{entry.config} is not tested here"


def test_the_replay_flags_make_the_default_estimator_configs() -> None:
    args = parsed(scenario.add_replay_arguments, "s.lcmlog", "--student", "mine.py")
    assert scenario.EstimatorConfigs.from_args(args) == scenario.EstimatorConfigs()
    assert student.StudentConfig.from_args(args) == student.StudentConfig(path=Path("mine.py"))


def test_the_replay_flags_reach_the_estimators() -> None:
    args = parsed(
        scenario.add_replay_arguments, "s.lcmlog", "--ir-var", "0.002", "--alpha", "0.5", "-hz", "7"
    )
    configs = scenario.EstimatorConfigs.from_args(args)
    assert (configs.ukf2d.ir_var, configs.ema.alpha) == (0.002, 0.5)
    assert student.StudentConfig.from_args(args).loop_hz == 7.0


def test_an_ir_driver_setting_that_cannot_work_is_refused_however_it_is_made() -> None:
    with pytest.raises(ValueError, match="--rate must be"):
        ir_driver.IrDriverConfig(rate_hz=0.0)
    with pytest.raises(ValueError, match="needs --log"):
        ir_driver.IrDriverConfig.from_args(parsed(ir_driver.add_arguments, "--backend", "replay"))


def test_the_replay_configs_name_exactly_the_replayable_services() -> None:
    """One list of services (runner.SERVICES): a replay runs those marked replayable, each set
    up by the EstimatorConfigs field of its name."""
    from dataclasses import fields

    from pidrone.services.runner import REPLAYABLE, SERVICES
    from pidrone.services.tools.scenario import EstimatorConfigs

    assert REPLAYABLE == ("ukf2d", "ema", "ukf7d")
    assert {f.name for f in fields(EstimatorConfigs)} == set(REPLAYABLE)
    for name in REPLAYABLE:
        config = getattr(EstimatorConfigs(), name)
        assert type(config).__name__ == SERVICES[name].config


@pytest.mark.parametrize("value", ["0", "256", "-1"])
def test_both_mavlink_services_refuse_a_source_system_outside_1_to_255(value: str) -> None:
    bridge = parsed(imu_bridge.add_arguments, "--source-system", value)
    feed = parsed(
        fc_feed.add_arguments, "--mavlink", FC_URL, "--estimator", "ukf2d", "--source-system", value
    )
    for config, args in ((imu_bridge.ImuBridgeConfig, bridge), (fc_feed.FcFeedConfig, feed)):
        with pytest.raises(ValueError, match=rf"--source-system must be in 1\.\.255, got {value}"):
            config.from_args(args)
