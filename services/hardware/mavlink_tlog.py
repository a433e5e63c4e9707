"""Telemetry logs (``.tlog``) as QGroundControl and MAVProxy record them, written from frames or
from a whole simulated flight, for the tests of the IMU bridge and of ``pidrone log import``.

A ``.tlog`` is a sequence of records, each an 8-byte big-endian receive time in µs since the
Unix epoch followed by one MAVLink frame; pymavlink's ``mavlink_connection("x.tlog")`` reads it
back, with ``msg._timestamp`` the receive time in seconds. ``write_tlog`` writes one from
frames, ``simulated_tlog`` a whole flight.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm

from pidrone.services.hardware.mavlink_fc_model import FcModel, Motion, pack


def write_tlog(path: Path, records: Iterable[tuple[int, bytes]]) -> int:
    """Write a ``.tlog``: each record is (receive time, µs since the epoch; one MAVLink frame).
    Like pymavlink's logger, the two low bits of the time are cleared (they carry a link id).
    Returns the number of records."""
    count = 0
    with open(path, "wb") as out:
        for usec, frame in records:
            out.write(struct.pack(">Q", int(usec) & ~3) + bytes(frame))
            count += 1
    return count


def simulated_frames(
    motion: Motion,
    seconds: float,
    rate_hz: float = 100.0,
    imu: str = "HIGHRES_IMU",
    start_unix_us: int = 1_700_000_000_000_000,
    boot_ms_start: int = 10_000,
    delay_us: tuple[int, int] = (500, 3000),
    seed: int = 0,
    mavlink1: bool = False,
) -> list[tuple[int, bytes]]:
    """A flight as (receive µs, frame) in arrival order: a HEARTBEAT each second, ATTITUDE and
    ``imu`` at ``rate_hz``, each received a random ``delay_us`` after the FC sampled it."""
    model = FcModel(motion, seed)
    mav = apm.MAVLink(None, 1, 1)
    delays = np.random.default_rng(seed + 1)
    records: list[tuple[int, bytes]] = []

    def add(boot_us: int, msg: Any) -> None:
        receive = start_unix_us + boot_us + int(delays.integers(delay_us[0], delay_us[1] + 1))
        records.append((receive, pack(mav, msg, mavlink1)))

    start_us = boot_ms_start * 1000
    for k in range(int(seconds)):
        add(start_us + k * 1_000_000, model.heartbeat())
    period_us = 1e6 / rate_hz
    for k in range(round(seconds * rate_hz)):
        boot_us = start_us + round(k * period_us)
        add(boot_us, model.message("ATTITUDE", boot_us))
        add(boot_us, model.message(imu, boot_us))
    records.sort(key=lambda record: record[0])
    return records


def simulated_tlog(path: Path, motion: Motion, seconds: float, **options: Any) -> int:
    """Write a simulated flight (see ``simulated_frames``) to a ``.tlog``; returns its records."""
    return write_tlog(path, simulated_frames(motion, seconds, **options))
