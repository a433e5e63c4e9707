"""``pidrone log import``: a real flight's log as a scenario that ``pidrone replay`` and the
grader run estimators on, like a simulated one.

It reads a MAVLink telemetry log (``.tlog``: what QGroundControl and MAVProxy record) or an
ArduPilot DataFlash log (``.bin``: what the flight controller writes to its SD card) and writes
an LCM log with three streams of drone NAME:

  sensor/imu   imu_t           the IMU: HIGHRES_IMU (or SCALED_IMU, RAW_IMU) with ATTITUDE, or
                               DataFlash IMU with ATT; world ENU, z up, gravity removed
  sensor/range range_t         the downward rangefinder (DISTANCE_SENSOR, RFND); where the log
                               has none, the barometric altitude relative to the first sample
                               (SCALED_PRESSURE, BARO), frame_id "baro_relative"
  truth/state  ground_truth_t  the flight controller's own altitude estimate (GLOBAL_POSITION_INT
                               or LOCAL_POSITION_NED; XKF1, NKF1, POS or CTUN), z up, moved to
                               the range's zero, frame_id "fc_estimate". It is what estimates are
                               compared against, but it is an estimate, not ground truth

Header times are the flight controller's own clock (µs since it booted), kept monotonic across
the 49.7-day wrap of time_boot_ms and across a reboot; every event's time is its header time.
Corrupt frames are skipped and counted. The output is written to a temporary file and renamed,
so a failed import leaves nothing behind. See course_docs/flight_logs.md.

examples:
  pidrone log import flight.tlog --out flight.lcmlog
  pidrone replay flight.lcmlog --summary flight.json --plot flight.png
  pidrone log import 00000042.BIN --out hover.lcmlog --start 20 --end 80
  pidrone log import flight.tlog --out baro.lcmlog --range-source baro --force
  pidrone replay baro.lcmlog --ir-var 0.01       # a barometer is noisier than a rangefinder
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from rich.console import Console
from rich.markup import escape

from pidrone.interfaces import Keys
from pidrone.services.hardware.mavlink_imu import NO_CALIBRATION, CalibrationError, ImuCalibration
from pidrone.services.tools.flightlog.scenario import (
    BARO,
    RANGE_SOURCES,
    ImportOptions,
    ImportResult,
    check_out,
    default_drone,
    import_log,
    write_scenario,
)
from pidrone.services.tools.flightlog.series import LogImportError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "log",
        type=Path,
        metavar="FLIGHT.tlog|FLIGHT.bin",
        help="a MAVLink telemetry log or an ArduPilot DataFlash log (told apart by content)",
    )
    parser.add_argument(
        "--out", type=Path, required=True, metavar="SCENARIO.lcmlog", help="the scenario to write"
    )
    parser.add_argument(
        "--drone",
        metavar="NAME",
        help="drone name in the keys pidrone/NAME/... (default: the log's file name, "
        "e.g. flight for flight.tlog)",
    )
    parser.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    parser.add_argument(
        "--range-source",
        choices=RANGE_SOURCES,
        default="auto",
        help="what becomes sensor/range: the downward rangefinder, the barometric altitude "
        "relative to the first sample, or auto (the rangefinder when the log has one; default)",
    )
    parser.add_argument(
        "--start",
        type=float,
        metavar="S",
        help="leave out the first S seconds of the log (a long wait on the ground)",
    )
    parser.add_argument(
        "--end", type=float, metavar="S", help="stop S seconds after the log's start"
    )
    parser.add_argument(
        "--calibration",
        type=Path,
        metavar="FILE",
        help="accelerometer offsets from `pidrone calibrate imu` to subtract (default: none; "
        "the flight controller's own calibration is already applied in its log)",
    )


def options_from_args(args: argparse.Namespace) -> ImportOptions:
    """Check the flags; ``LogImportError`` names the one that is wrong."""
    drone = args.drone if args.drone is not None else default_drone(args.log)
    try:
        Keys(drone)
    except ValueError:
        raise LogImportError(
            f"--drone {drone!r} cannot be a key chunk: use letters, digits, '_', '-', '.'"
        ) from None
    for flag, value in (("--start", args.start), ("--end", args.end)):
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise LogImportError(f"{flag} must be a number of seconds >= 0, got {value}")
    if args.start is not None and args.end is not None and args.end <= args.start:
        raise LogImportError(f"--end ({args.end:g} s) must come after --start ({args.start:g} s)")
    calibration = NO_CALIBRATION
    if args.calibration is not None:
        try:
            calibration = ImuCalibration.load(args.calibration)
        except FileNotFoundError:
            raise LogImportError(f"no IMU calibration at {args.calibration}") from None
        except CalibrationError as exc:
            raise LogImportError(str(exc)) from None
    return ImportOptions(drone, args.range_source, args.start, args.end, calibration)


def baro_ir_var(result: ImportResult) -> float:
    """A first guess of R (m²) for a barometric range: the variance of range − reference,
    at least (1 cm)²; (10 cm)² when the log has no reference to compare with."""
    sigma = result.residual_m[1] if result.residual_m is not None else 0.1
    return max(sigma * sigma, 1e-4)


def import_main(args: argparse.Namespace) -> int:
    """``pidrone log import``: 0 when the scenario is written, 2 (one line why) when not."""
    err = Console(stderr=True, highlight=False, soft_wrap=True)  # one line, unwrapped
    try:
        options = options_from_args(args)
        check_out(Path(args.out), args.force)  # before the work, not only after it
        if Path(args.out).resolve() == Path(args.log).resolve():
            raise LogImportError("--out is the flight log itself: write the scenario elsewhere")
        result = import_log(args.log, options)
        write_scenario(result.events, args.out, overwrite=args.force)
    except LogImportError as exc:
        err.print(f"[red]error:[/] {escape(str(exc))}")
        return 2
    out = Console(highlight=False, soft_wrap=True)
    for line in result.summary_lines(args.out):
        out.print(escape(line))
    hint = ""
    if result.range_kind == BARO:  # far noisier than the rangefinder the default R is for
        hint = f" --ir-var {baro_ir_var(result):.2g}"
    out.print(escape(f"  replay it: pidrone replay {args.out}{hint}"))
    return 0
