"""``pidrone calibrate imu``: the accelerometer zero, measured with the drone level and still.

Put the drone on a level surface, disarmed, and do not touch it. The command reads the flight
controller's IMU over MAVLink for --seconds, averages the accelerometer (in the FC's body frame
FRD: x forward, y right, z down) and saves the offsets that make that average read exactly
(0, 0, −g), i.e. +g straight up, the reading of a level, still accelerometer:

    offset_frd = mean(f_frd) − (0, 0, −g)        g = 9.80665 m/s²

to the JSON file `pidrone run imu_bridge` loads (--calibration there, --out here; the same
default). The bridge subtracts it from every reading before it removes gravity, so a hovering
drone then reads 0 on z. It refuses (exit 1) when the drone moves (the std of a reading axis
above --max-std), when it is not level (more than 10° off), or when no IMU data comes.

Stop the bridge first: both need the flight controller's port.

examples:
  pidrone calibrate imu --mavlink serial:/dev/ttyAMA0:115200
  pidrone calibrate imu --mavlink udpin:0.0.0.0:14550 --seconds 10 --out bench.json
"""

# The original PiDrone (pidrone_pkg) did this in two places: scripts/calibrateAcc.py asked the
# MultiWii/Cleanflight board to zero its own accelerometer (MSP_ACC_CALIBRATION, "make sure we
# are level and still"), and the flight controller node loaded the level, still means of the raw
# readings from params/multiwii.yaml and subtracted them (accZero = mean × 9.8 / mean_z), adding
# gravity back with roll and pitch. Here the zero is measured on the companion computer and kept
# in a file instead, so the FC's own calibration is left alone and the offsets can be read.

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np

from pidrone.interfaces.node import ThrottledLog
from pidrone.services.hardware.mavlink_imu import (
    GRAVITY,
    IMU_TYPES,
    BadSample,
    ImuCalibration,
    body_sample,
    default_calibration_path,
    imu_instance,
)
from pidrone.services.hardware.mavlink_link import (
    DEFAULT_DIALECT,
    FlightControllerLink,
    LinkError,
    StreamRequester,
    dialect_module,
    parse_mavlink_url,
)
from pidrone.services.runner import setup_logging

DEFAULT_MAX_STD = 0.2  # m/s²: a still, disarmed drone reads a few hundredths
MAX_TILT_DEG = 10.0  # more and the "zero" would absorb the tilt
MIN_SAMPLES = 20
LEVEL_FRD = np.array([0.0, 0.0, -GRAVITY])  # what a level, still accelerometer reads (FRD)


class CalibrationRefused(Exception):
    """The drone or the link does not allow a calibration now; the message says why."""


def collect(
    link: FlightControllerLink,
    seconds: float,
    timeout: float,
    rate_hz: float,
    log: logging.Logger,
) -> tuple[str, np.ndarray]:
    """Wait for a heartbeat, ask for an IMU stream and gather ``seconds`` of accelerometer
    readings (FRD, m/s²) from the first one; returns (message type, samples of shape (n, 3))."""
    warn = ThrottledLog(log).warning
    requester = StreamRequester(link, rate_hz, log, warn, want_attitude=False)
    deadline = time.monotonic() + timeout
    online = False
    samples: dict[str, list[np.ndarray]] = {kind: [] for kind in IMU_TYPES}
    first_sample: float | None = None
    bad = 0
    while True:
        now = time.monotonic()
        if first_sample is None and now > deadline:
            what = "IMU data" if online else "heartbeat"
            raise CalibrationRefused(
                f"no {what} from the flight controller on {link.spec.url} within {timeout:g} s"
            )
        if first_sample is not None and now - first_sample >= seconds:
            break
        for msg in link.poll(0.05):
            if link.is_vehicle_heartbeat(msg):
                if not online:
                    online = True
                    requester.start(time.monotonic())
                continue
            if not online or not link.from_target(msg):
                continue
            requester.on_message(msg, time.monotonic())
            if msg.get_type() not in IMU_TYPES or imu_instance(msg) != 0:
                continue
            try:
                sample = body_sample(msg)
            except BadSample as exc:
                bad += 1
                warn("bad-sample", f"skipped an IMU sample: {exc}")
                continue
            first_sample = first_sample or time.monotonic()
            samples[sample.kind].append(sample.accel_frd)
        if online:
            requester.tick(time.monotonic())
    for kind in IMU_TYPES:
        if len(samples[kind]) >= MIN_SAMPLES:
            if bad:
                log.info("skipped %d bad IMU samples", bad)
            return kind, np.array(samples[kind])
    got = sum(map(len, samples.values()))
    raise CalibrationRefused(f"only {got} IMU samples in {seconds:g} s; need {MIN_SAMPLES}")


def offsets_from(samples: np.ndarray, max_std: float) -> tuple[np.ndarray, np.ndarray, float]:
    """(offset, std, tilt in degrees) of level, still readings; ``CalibrationRefused`` when the
    drone moved or is not level."""
    mean = samples.mean(axis=0)
    std = samples.std(axis=0)
    if np.any(std > max_std):
        raise CalibrationRefused(
            "the drone is not still: accelerometer std (x, y, z) = "
            f"({std[0]:.3f}, {std[1]:.3f}, {std[2]:.3f}) m/s², above --max-std {max_std:g}; "
            "put it on a steady, level surface, disarmed, and do not touch it"
        )
    norm = float(np.linalg.norm(mean))
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, -mean[2] / norm)))) if norm > 0 else 180.0
    if tilt > MAX_TILT_DEG:
        raise CalibrationRefused(
            f"the drone is not level: gravity reads {tilt:.1f}° off its z axis "
            f"(more than {MAX_TILT_DEG:g}°); level it and try again"
        )
    return mean - LEVEL_FRD, std, tilt


def calibrate_main(args: argparse.Namespace) -> int:
    setup_logging(getattr(args, "verbose", False))
    log = logging.getLogger("pidrone.calibrate")
    try:
        spec = parse_mavlink_url(args.mavlink)
        dialect_module(args.dialect)
        for flag in ("seconds", "timeout", "max_std", "rate"):
            if not getattr(args, flag) > 0:
                raise ValueError(f"--{flag.replace('_', '-')} must be positive")
    except ValueError as exc:
        print(f"pidrone calibrate imu: {exc}", file=sys.stderr)
        return 2
    if spec.is_log:
        print("pidrone calibrate imu: needs a live flight controller, not a log", file=sys.stderr)
        return 2
    link = FlightControllerLink(spec, args.dialect)
    try:
        link.open()
        print(f"calibrating: keep the drone level and still for {args.seconds:g} s ...")
        kind, samples = collect(link, args.seconds, args.timeout, args.rate, log)
        offset, std, tilt = offsets_from(samples, args.max_std)
    except (LinkError, CalibrationRefused) as exc:
        print(f"pidrone calibrate imu: {exc}", file=sys.stderr)
        return 1
    finally:
        link.close()
    x, y, z = (float(v) for v in offset)
    calibration = ImuCalibration((x, y, z))
    try:
        calibration.save(
            args.out,
            message=kind,
            samples=len(samples),
            seconds=args.seconds,
            accel_mean_frd_mps2=[round(float(v), 6) for v in samples.mean(axis=0)],
            accel_std_frd_mps2=[round(float(v), 6) for v in std],
            tilt_deg=round(tilt, 3),
            mavlink=spec.url,
        )
    except OSError as exc:
        print(f"pidrone calibrate imu: cannot write {args.out}: {exc}", file=sys.stderr)
        return 1
    x, y, z = calibration.offset_frd
    print(
        f"accelerometer offsets (FRD) x {x:+.4f}, y {y:+.4f}, z {z:+.4f} m/s² "
        f"from {len(samples)} {kind} samples (std ≤ {float(std.max()):.3f} m/s², "
        f"tilt {tilt:.1f}°)\nsaved to {args.out}; restart the imu_bridge to use it"
    )
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--mavlink",
        default="serial:/dev/ttyAMA0:115200",
        metavar="URL",
        help="the flight controller's link, as for the imu_bridge "
        "(default serial:/dev/ttyAMA0:115200; also udpin:HOST:PORT, tcp:HOST:PORT, /dev/ttyACM0)",
    )
    parser.add_argument(
        "--seconds", type=float, default=5.0, metavar="S", help="how long to average (default 5)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=default_calibration_path(),
        metavar="FILE",
        help="where to save (default ~/.config/pidrone/imu_calibration.json, "
        "which the bridge loads)",
    )
    parser.add_argument(
        "--max-std",
        type=float,
        default=DEFAULT_MAX_STD,
        metavar="MS2",
        help=f"refuse when a reading axis varies more than this (default {DEFAULT_MAX_STD} m/s²)",
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="give up when no IMU data comes within S seconds (default 10)",
    )
    parser.add_argument(
        "--rate", type=float, default=100.0, metavar="HZ", help="IMU rate to ask for (default 100)"
    )
    parser.add_argument(
        "--dialect", default=DEFAULT_DIALECT, help=f"MAVLink dialect (default {DEFAULT_DIALECT})"
    )
