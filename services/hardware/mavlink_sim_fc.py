"""``pidrone sim-fc`` (and ``python -m pidrone.services.hardware.mavlink_sim_fc``): the simulated
flight controller of :mod:`pidrone.services.hardware.mavlink_sim_device` on UDP, beside the
services, or the sample flight's logs written at once. For manual use::

    python -m pidrone.services.hardware.mavlink_sim_fc --udp 127.0.0.1:14550 --pitch 10
    pidrone run imu_bridge --mavlink udpin:127.0.0.1:14550
    pidrone sim-fc --udp 127.0.0.1:14551 --record-odometry odometry.jsonl
    pidrone run fc_feed --mavlink udpin:127.0.0.1:14551 --estimator ukf2d
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pidrone.services.hardware.mavlink_fc_model import AUTOPILOTS, STREAMABLE, Motion
from pidrone.services.hardware.mavlink_sim_device import (
    IntervalRequest,
    OdometryRecord,
    SimFlightController,
)
from pidrone.services.hardware.sample_flight import write_sample_bin, write_sample_tlog

# What `pidrone sim-fc --help` tells a user (the docstring above is for this code's readers).
CLI_DESCRIPTION = """\
A simulated flight controller on UDP: try imu_bridge, `pidrone calibrate imu` and fc_feed
without a drone. Like ArduPilot or PX4 it sends a HEARTBEAT every second and streams the IMU
messages a companion computer asks for (HIGHRES_IMU, SCALED_IMU, RAW_IMU, ATTITUDE), here from
a drone held at the attitude given, with the vertical acceleration, shake, accelerometer bias
and noise given. It prints each request it gets; Ctrl-C (or --seconds) stops it and prints
what it sent.

Two terminals:
  pidrone sim-fc --udp 127.0.0.1:14550 --pitch 10
  pidrone run imu_bridge --mavlink udpin:127.0.0.1:14550     # then: pidrone echo sensor/imu

What `pidrone calibrate imu` should find, and what your filter would tell the FC:
  pidrone sim-fc --bias 0.2,-0.1,0.05
  pidrone calibrate imu --mavlink udpin:127.0.0.1:14550
  pidrone sim-fc --udp 127.0.0.1:14551 --record-odometry odometry.jsonl
  pidrone run fc_feed --mavlink udpin:127.0.0.1:14551 --estimator ukf2d

A flight's logs, as a ground station and the FC's SD card keep them, to import and replay:
  pidrone sim-fc --write-tlog hover.tlog --write-bin hover.bin --wobble 1 --wobble-hz 0.5
  pidrone log import hover.tlog --out hover.lcmlog && pidrone replay hover.lcmlog
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--udp",
        default="127.0.0.1:14550",
        metavar="HOST:PORT",
        help="where to send (the bridge's udpin: address; default 127.0.0.1:14550)",
    )
    parser.add_argument("--roll", type=float, default=0.0, metavar="DEG", help="right side down")
    parser.add_argument("--pitch", type=float, default=0.0, metavar="DEG", help="nose up")
    parser.add_argument("--yaw", type=float, default=0.0, metavar="DEG", help="clockwise from N")
    parser.add_argument(
        "--accel-up", type=float, default=0.0, metavar="MS2", help="true vertical acceleration"
    )
    parser.add_argument(
        "--wobble", type=float, default=0.0, metavar="MS2", help="amplitude of a vertical shake"
    )
    parser.add_argument(
        "--wobble-hz", type=float, default=2.0, metavar="HZ", help="its frequency (default 2)"
    )
    parser.add_argument(
        "--bias",
        default="0,0,0",
        metavar="X,Y,Z",
        help="accelerometer bias, m/s² in FRD (what `pidrone calibrate imu` should find)",
    )
    parser.add_argument("--noise", type=float, default=0.02, metavar="MS2", help="accel noise σ")
    parser.add_argument("--mavlink1", action="store_true", help="MAVLink 1 framing")
    parser.add_argument(
        "--refuse",
        action="append",
        default=[],
        choices=STREAMABLE,
        help="a message it refuses to stream (repeatable), to see the bridge fall back",
    )
    parser.add_argument("--seconds", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument(
        "--autopilot",
        choices=sorted(AUTOPILOTS),
        default="ardupilot",
        help="which autopilot its HEARTBEAT claims to be (default ardupilot)",
    )
    parser.add_argument(
        "--record-odometry",
        type=Path,
        metavar="FILE.jsonl",
        help="write every ODOMETRY it receives (fc_feed's) to FILE, one JSON object a line",
    )
    logs = parser.add_argument_group(
        "flight logs (written at once, no UDP): a hover at 0.6 m with the motion above, for "
        "`pidrone log import`"
    )
    logs.add_argument(
        "--write-tlog",
        type=Path,
        metavar="FLIGHT.tlog",
        help="write the flight (--seconds, default 20) as a ground station's telemetry log",
    )
    logs.add_argument(
        "--write-bin",
        type=Path,
        metavar="FLIGHT.bin",
        help="write it as the flight controller's DataFlash log",
    )
    logs.add_argument(
        "--range-noise",
        type=float,
        default=0.01,
        metavar="M",
        help="σ of the logged rangefinder's noise (default 0.01 m)",
    )


def motion_from_args(args: argparse.Namespace) -> Motion:
    try:
        bias = tuple(float(v) for v in args.bias.split(","))
    except ValueError:
        bias = ()
    if len(bias) != 3:
        raise ValueError(f"--bias wants X,Y,Z in m/s², got {args.bias!r}")
    return Motion(
        roll=math.radians(args.roll),
        pitch=math.radians(args.pitch),
        yaw=math.radians(args.yaw),
        accel_up=args.accel_up,
        wobble=args.wobble,
        wobble_hz=args.wobble_hz,
        accel_bias_frd=bias,
        accel_noise=args.noise,
    )


def write_logs(args: argparse.Namespace, motion: Motion) -> int:
    """``--write-tlog`` / ``--write-bin``: the sample flight's logs, then exit."""
    seconds = 20.0 if args.seconds is None else args.seconds
    if not (0 < seconds <= 3600 and math.isfinite(args.range_noise) and args.range_noise >= 0):
        print("--seconds must be in (0, 3600] and --range-noise >= 0", file=sys.stderr)
        return 2
    for path, write, what in (
        (args.write_tlog, write_sample_tlog, "frames"),
        (args.write_bin, write_sample_bin, "bytes"),
    ):
        if path is None:
            continue
        try:
            count = write(path, motion, seconds, range_noise_m=args.range_noise)
        except OSError as exc:
            print(f"cannot write {path}: {exc.strerror or exc}", file=sys.stderr)
            return 2
        print(f"wrote {path}: {seconds:g} s of flight, {count} {what}")
    print("import it: pidrone log import FLIGHT --out flight.lcmlog")
    return 0


def sim_fc_main(args: argparse.Namespace) -> int:
    if args.write_tlog is not None or args.write_bin is not None:
        try:
            return write_logs(args, motion_from_args(args))
        except ValueError as exc:
            print(exc, file=sys.stderr)
            return 2
    host, _, port = args.udp.rpartition(":")
    if not host or not port.isdigit():
        print(f"--udp wants HOST:PORT, got {args.udp!r}", file=sys.stderr)
        return 2
    try:
        motion = motion_from_args(args)
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 2

    def show(request: IntervalRequest) -> None:
        hz = f"{1e6 / request.interval_us:g} Hz" if request.interval_us > 0 else "default/off"
        print(f"asked for {request.message} at {hz} by {request.source}", flush=True)

    with contextlib.ExitStack() as stack:
        record = None
        if args.record_odometry is not None:
            try:
                record = _jsonl_writer(stack.enter_context(open(args.record_odometry, "w")))
            except OSError as exc:
                print(f"cannot write {args.record_odometry}: {exc.strerror}", file=sys.stderr)
                return 2
        fc = SimFlightController(
            (host, int(port)),
            motion,
            mavlink1=args.mavlink1,
            refuse=args.refuse,
            on_request=show,
            autopilot=args.autopilot,
            on_odometry=record,
        )
        return _serve_until_stopped(fc, host, port, args.seconds)


def _jsonl_writer(out: Any) -> Callable[[OdometryRecord], None]:
    def write(odometry: OdometryRecord) -> None:
        out.write(odometry.to_json() + "\n")
        out.flush()  # a reader (tail -f, a test) sees each line as it comes

    return write


def _serve_until_stopped(
    fc: SimFlightController, host: str, port: str, seconds: float | None
) -> int:
    stop = threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        # Explicit handlers: a background job of a script starts with SIGINT ignored.
        for signum in (signal.SIGINT, signal.SIGTERM):
            # stop.set() in a thread: the handler may run while this thread holds stop's lock
            # inside stop.wait() below (see pidrone.services.runner.install_stop_signals)
            previous[signum] = signal.signal(
                signum, lambda *_: threading.Thread(target=stop.set, daemon=True).start()
            )
    print(f"simulated flight controller at {fc.address} sending to {host}:{port}; Ctrl-C stops")
    try:
        with fc:
            stop.wait(seconds)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    print(f"sent {sum(fc.sent.values())} messages: {dict(fc.sent)}")
    if fc.odometry:
        print(f"received {len(fc.odometry)} ODOMETRY")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m pidrone.services.hardware.mavlink_sim_fc",
        description=CLI_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(parser)
    return sim_fc_main(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
