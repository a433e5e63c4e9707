"""The reader of an ArduPilot DataFlash log (``.bin``: what the flight controller writes to
its SD card): its records as a ``FlightSeries``, each stamped on the FC's clock, the bytes
outside any message skipped and counted."""

from __future__ import annotations

import contextlib
import io
import math
import os
import struct
import sys
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any, ClassVar

from pidrone.services.estimator_base import MAX_RANGE_M
from pidrone.services.hardware.mavlink_imu import BadSample, attitude_angles, body_sample
from pidrone.services.tools.flightlog.series import (
    DATAFLASH,
    DOWNWARD,
    FlightSeries,
    LogImportError,
    RangeReading,
    Reference,
    check_finite,
)
from pidrone.services.tools.flightlog.timeline import FcTimeline, TimeOutOfLine

RFND_GOOD = 4  # ArduPilot's RangeFinder::Status::Good (RFND.Stat)
DEFAULT_RANGEFINDER_BAND_M = (0.0, MAX_RANGE_M)  # a DataFlash log without its RNGFND params
DATAFLASH_TYPES = ["IMU", "ATT", "RFND", "BARO", "XKF1", "NKF1", "POS", "CTUN", "PARM"]


def _dataflash_imu_as_highres(record: Any) -> SimpleNamespace:
    """A DataFlash IMU record as the HIGHRES_IMU it amounts to (both: body FRD, m/s², rad/s,
    µs since boot), so that ``body_sample`` checks and converts it as it does the message."""
    return SimpleNamespace(
        get_type=lambda: "HIGHRES_IMU",
        time_usec=record.TimeUS,
        xacc=record.AccX,
        yacc=record.AccY,
        zacc=record.AccZ,
        xgyro=record.GyrX,
        ygyro=record.GyrY,
        zgyro=record.GyrZ,
    )


def _dataflash_att_as_attitude(record: Any) -> SimpleNamespace:
    """ATT's Roll, Pitch, Yaw are degrees; ATTITUDE's the same angles in radians (Z-Y-X Euler
    angles of body FRD in world NED, for both)."""
    return SimpleNamespace(
        roll=math.radians(record.Roll),
        pitch=math.radians(record.Pitch),
        yaw=math.radians(record.Yaw),
    )


class _DataflashReader:
    """Reads the records of one DataFlash log into a ``FlightSeries``."""

    def __init__(self) -> None:
        self.timeline = FcTimeline()
        self.series = FlightSeries(DATAFLASH)
        self.params: dict[str, float] = {}
        self._rfnd: dict[int, list[tuple[int, float, bool]]] = {}

    def take(self, record: Any) -> None:
        kind = record.get_type()
        handler = self._handlers.get(kind)
        if handler is None:
            return
        try:
            used = handler(self, record)
        except TimeOutOfLine:
            return  # counted by the time line
        except (ValueError, AttributeError, TypeError):
            # BadSample, or a record whose FMT was damaged: a field missing, or text in it.
            self.series.stats.bad_samples += 1
            return
        if used:
            self.series.used[kind] += 1

    def parm(self, record: Any) -> bool:
        # Parameters are float32: 7 significant digits, not the float64 noise beyond them.
        self.params[str(record.Name)] = float(f"{float(record.Value):.7g}")
        return False

    def _stamp(self, record: Any) -> int:
        return self.timeline.stamp(int(record.TimeUS))

    def imu(self, record: Any) -> bool:
        if getattr(record, "I", 0) != 0:
            return False  # a second IMU (older logs name it IMU2 instead)
        sample = replace(body_sample(_dataflash_imu_as_highres(record)), kind="IMU")
        self.series.imu.setdefault("IMU", []).append((self._stamp(record), sample))
        return True

    def att(self, record: Any) -> bool:
        angles = attitude_angles(_dataflash_att_as_attitude(record))
        self.series.attitude.append((self._stamp(record), angles))
        return True

    def rfnd(self, record: Any) -> bool:
        if getattr(record, "Orient", DOWNWARD) != DOWNWARD:
            return False
        # Dist is metres: a float in recent ArduPilot, cm × 0.01 (applied by DFReader) before.
        distance = float(getattr(record, "Dist", getattr(record, "Dist1", math.nan)))
        check_finite("RFND", distance)
        good = getattr(record, "Stat", RFND_GOOD) == RFND_GOOD
        instance = int(getattr(record, "Instance", 0))
        self._rfnd.setdefault(instance, []).append((self._stamp(record), distance, good))
        return True

    def baro(self, record: Any) -> bool:
        if getattr(record, "I", 0) != 0:
            return False
        if getattr(record, "Health", 1) == 0:
            raise BadSample("BARO says the barometer is unhealthy")
        altitude = float(record.Alt)
        check_finite("BARO", altitude)
        self.series.baro.append((self._stamp(record), altitude))
        return True

    def ekf(self, record: Any) -> bool:
        if getattr(record, "C", 0) != 0:
            return False  # another EKF core than the first
        z, z_dot = -float(record.PD), -float(record.VD)  # NED: down
        check_finite(record.get_type(), z, z_dot)
        self._reference(record, z, z_dot)
        return True

    def pos(self, record: Any) -> bool:
        z = float(record.RelHomeAlt)
        check_finite("POS", z)
        self._reference(record, z, None)
        return True

    def ctun(self, record: Any) -> bool:
        z = float(record.Alt)
        check_finite("CTUN", z)
        self._reference(record, z, None)
        return True

    def _reference(self, record: Any, z: float, z_dot: float | None) -> None:
        name = record.get_type()
        self.series.references.setdefault(name, []).append(Reference(self._stamp(record), z, z_dot))

    _handlers: ClassVar[dict[str, Callable[[_DataflashReader, Any], bool]]] = {
        "IMU": imu,
        "ATT": att,
        "RFND": rfnd,
        "BARO": baro,
        "XKF1": ekf,
        "NKF1": ekf,
        "POS": pos,
        "CTUN": ctun,
        "PARM": parm,
    }

    def finish(self) -> FlightSeries:
        series = self.series
        for instance, rows in sorted(self._rfnd.items()):
            low, high = self._rangefinder_band(instance)
            series.rangefinders[instance] = [
                RangeReading(utime, d, low, high, good and low <= d <= high)
                for utime, d, good in rows
            ]
        if self._rfnd:
            series.rangefinder_message = "RFND"
        if series.baro:
            series.baro_message = "BARO (Alt)"
        ekf2_first = self.params.get("AHRS_EKF_TYPE") == 2  # the EKF the vehicle flew on
        series.reference_order = (
            ("NKF1", "XKF1", "POS", "CTUN") if ekf2_first else ("XKF1", "NKF1", "POS", "CTUN")
        )
        series.reboots = self.timeline.reboots
        series.stats.out_of_line = self.timeline.out_of_line
        return series

    def _rangefinder_band(self, instance: int) -> tuple[float, float]:
        """RNGFNDn_MIN/_MAX (m, ArduPilot 4.6+) or _MIN_CM/_MAX_CM (cm) of that instance."""
        prefix = f"RNGFND{instance + 1}"
        params = self.params
        if f"{prefix}_MIN" in params and f"{prefix}_MAX" in params:
            return params[f"{prefix}_MIN"], params[f"{prefix}_MAX"]
        if f"{prefix}_MIN_CM" in params and f"{prefix}_MAX_CM" in params:
            return params[f"{prefix}_MIN_CM"] / 100.0, params[f"{prefix}_MAX_CM"] / 100.0
        self.series.notes.append(
            f"no {prefix}_MIN/_MAX parameters in the log: the rangefinder's band is taken as "
            f"{DEFAULT_RANGEFINDER_BAND_M[0]:g}-{DEFAULT_RANGEFINDER_BAND_M[1]:g} m"
        )
        return DEFAULT_RANGEFINDER_BAND_M


def _bytes_outside_messages(reader: Any) -> int:
    """Bytes of the file that belong to no message DFReader indexed (corruption, padding)."""
    accounted = sum(
        count * reader.formats[mtype].len
        for mtype, count in enumerate(reader.counts)
        if count > 0 and mtype in reader.formats
    )
    return max(int(reader.data_len) - accounted, 0)


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Keep pymavlink's DataFlash reader quiet: it prints a line for every bad byte it skips,
    from Python and, in its compiled indexer, from C straight to file descriptor 2."""
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    chatter = io.StringIO()
    try:
        os.dup2(devnull, 2)
        with contextlib.redirect_stdout(chatter), contextlib.redirect_stderr(chatter):
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def read_dataflash(path: Path) -> FlightSeries:
    """A DataFlash log's readings; what DFReader skips is counted (``corrupt_bytes``)."""
    # Lazy: DFReader loads mavutil, ~0.5 s that `pidrone log import --help` need not wait.
    from pymavlink import DFReader

    reader = _DataflashReader()
    with _quiet():
        try:
            log = DFReader.DFReader_binary(str(path))
        except Exception as exc:  # DFReader raises bare Exceptions for an unusable FMT
            raise LogImportError(f"cannot read {path} as a DataFlash log: {exc}") from None
        try:
            messages = sum(log.counts)
            while (record := log.recv_match(type=DATAFLASH_TYPES)) is not None:
                reader.take(record)
            corrupt = _bytes_outside_messages(log)
        except (struct.error, ValueError, RecursionError) as exc:
            raise LogImportError(f"{path} is corrupt beyond repair: {exc}") from None
        finally:
            log.close()
    if not messages:
        raise LogImportError(f"{path} holds no DataFlash messages: is it a DataFlash log?")
    series = reader.finish()
    series.stats.corrupt_bytes = corrupt
    return series
