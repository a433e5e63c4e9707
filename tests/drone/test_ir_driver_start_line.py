"""The IR driver's start line says what ``--variance`` is: noise it adds to the readings (none
by default, as on a real sensor), not the sensor's variance, which the handout measures and
the filter's R comes from. It said "variance 0 m²" under ``pidrone up --ir-var 0.0005``."""

from __future__ import annotations

import argparse
import logging

import pytest

from pidrone.interfaces import ReplayNode
from pidrone.services import ir_driver

DRONE = "unit"


def start_line(caplog: pytest.LogCaptureFixture, *flags: str) -> str:
    parser = argparse.ArgumentParser()
    ir_driver.add_arguments(parser)
    config = ir_driver.IrDriverConfig.from_args(parser.parse_args(["--backend", "sim", *flags]))
    node = ReplayNode([(0, f"pidrone/{DRONE}/test/start", b"")], drone=DRONE, end_utime=200_000)
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="pidrone"):  # whatever an earlier test left
        ir_driver.build(node, config).run()
    return next(r.getMessage() for r in caplog.records if "publishing" in r.getMessage())


def test_the_start_line_says_the_noise_is_added(caplog: pytest.LogCaptureFixture) -> None:
    plain = start_line(caplog)
    assert "no noise added (--variance 0)" in plain, plain
    assert "variance 0 m²" not in plain
    noisy = start_line(caplog, "--variance", "0.0005")
    assert "adding Gaussian noise of variance 0.0005 m² (--variance)" in noisy, noisy
