"""What a flight log holds, whichever kind it is: the readings both readers fill in
(``FlightSeries``), what they skipped, the error a log that cannot be used raises, and which
kind of log a file is."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

from pidrone.services.hardware.mavlink_imu import BadSample, BodySample

TLOG, DATAFLASH = "tlog", "dataflash"
FORMAT_NAMES = {TLOG: "MAVLink telemetry log", DATAFLASH: "ArduPilot DataFlash log"}
DATAFLASH_HEAD = b"\xa3\x95"  # every DataFlash message starts with these two bytes
MAVLINK_MAGICS = (0xFE, 0xFD)  # MAVLink 1 and 2 frame starts, after a .tlog's 8-byte time
DOWNWARD = 25  # MAV_SENSOR_ROTATION_PITCH_270, also ArduPilot's ROTATION_PITCH_270 (RFND.Orient)
# What the FC's altitude estimate is read from, by message (both kinds of log).
REFERENCE_FIELDS = {
    "GLOBAL_POSITION_INT": "relative_alt, vz",
    "LOCAL_POSITION_NED": "z, vz",
    "XKF1": "EKF3: PD, VD",
    "NKF1": "EKF2: PD, VD",
    "POS": "RelHomeAlt",
    "CTUN": "Alt",
}


class LogImportError(ValueError):
    """A log that cannot become a scenario; the message says why, in one line."""


# -- what a log holds --------------------------------------------------------------------------
class RangeReading(NamedTuple):
    utime: int
    range: float  # m
    min_range: float
    max_range: float
    valid: bool  # the sensor saw a return inside its band


class Reference(NamedTuple):
    utime: int
    z: float  # m, up
    z_dot: float | None  # m/s, up; None: the message has none (derived later)


@dataclass
class ReadStats:
    """What reading a log skipped."""

    corrupt_frames: int = 0  # .tlog: frames with a bad checksum or cut short
    corrupt_bytes: int = 0  # .bin: bytes outside any message
    unknown_frames: int = 0  # .tlog: message ids unknown to the dialect
    bad_samples: int = 0  # non-finite, saturated or impossible values
    out_of_line: int = 0  # samples whose time stamp jumps away from the others, alone
    other_sources: int = 0  # messages from another MAVLink system or component


@dataclass
class FlightSeries:
    """What one flight controller's log holds, each reading stamped with ``FcTimeline``."""

    log_format: str
    imu: dict[str, list[tuple[int, BodySample]]] = field(default_factory=dict)  # by message
    attitude: list[tuple[int, tuple[float, float, float]]] = field(default_factory=list)
    rangefinders: dict[int, list[RangeReading]] = field(default_factory=dict)  # downward, by id
    rangefinder_message: str = ""
    baro: list[tuple[int, float]] = field(default_factory=list)  # altitude, m (any zero)
    baro_message: str = ""
    references: dict[str, list[Reference]] = field(default_factory=dict)
    reference_order: tuple[str, ...] = ()
    used: Counter[str] = field(default_factory=Counter)  # messages read, by type
    stats: ReadStats = field(default_factory=ReadStats)
    reboots: int = 0
    notes: list[str] = field(default_factory=list)


def check_finite(what: str, *values: float) -> None:
    """``BadSample`` when a value of the message ``what`` is NaN or infinite."""
    if not all(math.isfinite(v) for v in values):
        raise BadSample(f"{what} holds a non-finite value: {values}")


def detect_format(path: Path) -> str:
    """``TLOG`` or ``DATAFLASH`` from the first bytes (the suffix only breaks a tie)."""
    if not path.exists():
        raise LogImportError(f"no such flight log: {path}")
    if not path.is_file():
        raise LogImportError(f"{path} is not a file")
    with path.open("rb") as f:
        head = f.read(64)
    if not head:
        raise LogImportError(f"{path} is empty")
    if head.startswith(DATAFLASH_HEAD):
        return DATAFLASH
    if len(head) > 8 and head[8] in MAVLINK_MAGICS:
        return TLOG
    if head.startswith(b"FMT,"):
        raise LogImportError(f"{path} is a text DataFlash log: import the binary .bin instead")
    suffix = path.suffix.lower()
    if suffix in (".tlog", ".mavlink"):
        return TLOG  # its first record is damaged: read it and skip what is corrupt
    if suffix == ".bin":
        return DATAFLASH
    raise LogImportError(
        f"{path} is neither a MAVLink telemetry log (.tlog) nor an ArduPilot DataFlash log (.bin)"
    )
