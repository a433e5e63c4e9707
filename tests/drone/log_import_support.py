"""What the tests of ``pidrone log import`` share: the flight every log holds, converting one, its
messages decoded, and the command run as a user runs it."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm

from pidrone.interfaces import codec
from pidrone.interfaces.eventlog import read_events
from pidrone.services.hardware.mavlink_tlog import write_tlog
from pidrone.services.tools import log_import
from pidrone.services.tools.flightlog.scenario import ImportOptions, ImportResult, import_log
from tests.support.flightlogs import BOOT_MS_START, Flight, flight_frames

FLIGHT = Flight()
BOOT_US = BOOT_MS_START * 1000


def convert(path: Path, **options: object) -> ImportResult:
    return import_log(path, ImportOptions(drone="test", **options))  # type: ignore[arg-type]


def decoded(result: ImportResult, suffix: str, msg_type: type) -> list:
    return [codec.decode(p, msg_type, k) for _, k, p in result.events if k.endswith(suffix)]


def header_seconds(messages: list) -> np.ndarray:
    """Header times as the flight controller's boot time in seconds (what ``Flight`` takes)."""
    return np.array([m.header.utime for m in messages]) / 1e6


def import_args(log: Path, out: Path, *flags: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    log_import.add_arguments(parser)
    return parser.parse_args([str(log), "--out", str(out), *flags])


def run_import(capsys: pytest.CaptureFixture[str], log: Path, out: Path, *flags: str):
    code = log_import.import_main(import_args(log, out, *flags))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def without(records: list[tuple[int, bytes]], *names: str) -> list[tuple[int, bytes]]:
    """The .tlog records whose frame is none of the message types ``names``."""
    parser = apm.MAVLink(None)
    return [(t, f) for t, f in records if parser.parse_char(f).get_type() not in names]


def payloads(path: Path, suffix: str) -> list[bytes]:
    return [p for _, k, p in read_events(path) if k.endswith(suffix)]


def written(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def tlog_without(path: Path, *names: str) -> Path:
    write_tlog(path, without(flight_frames(), *names))
    return path
