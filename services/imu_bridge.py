"""The IMU bridge: the flight controller's IMU, read over MAVLink, as ``imu_t`` on sensor/imu.

It waits for the FC's HEARTBEAT, asks it (COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL) for ATTITUDE
and one IMU message at --rate Hz (HIGHRES_IMU, else SCALED_IMU, else RAW_IMU: whichever comes),
and publishes each sample:

  orientation          unit quaternion (w, x, y, z) from body FLU to world ENU (z up)
  angular_velocity     gyro, rad/s, body FLU (x forward, y left, z up)
  linear_acceleration  m/s² in world ENU with gravity removed: a drone hovering at any tilt reads
                       ~0 on z, one accelerating upward reads positive z (the handout's u = z̈)

MAVLink's frames are FRD (body) and NED (world); see course_docs/imu_bridge.md for the signs.
The accelerometer zero comes from `pidrone calibrate imu` (--calibration). Header times are the
FC's sample times mapped onto this machine's clock; they never go backwards, also across an FC
reboot or the 49.7-day wrap of time_boot_ms. When heartbeats stop for --heartbeat-timeout s
the link is closed and opened again, with back-off; the device token
pidrone/<drone>/device/flight_controller is held while the FC answers.

examples:
  pidrone run imu_bridge --mavlink serial:/dev/ttyAMA0:115200     # the Pi's UART to the FC
  pidrone run imu_bridge --mavlink /dev/ttyACM0                   # USB (pymavlink's spelling)
  pidrone run imu_bridge --mavlink udpin:0.0.0.0:14550            # SITL or a MAVLink router
  pidrone run imu_bridge --mavlink tcp:127.0.0.1:5760             # SITL's TCP port
  pidrone run imu_bridge --mavlink flight.tlog --speed 0          # a telemetry log, at full speed
  python -m pidrone.services.hardware.mavlink_sim_fc --udp 127.0.0.1:14550   # no FC at hand
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self

from pidrone.interfaces import Node, imu_t
from pidrone.services.hardware import mavlink_keeper
from pidrone.services.hardware.mavlink_imu import (
    DEFAULT_RAW_SCALE,
    NO_CALIBRATION,
    ImuCalibration,
    MavlinkImuStream,
    RawImuScale,
    default_calibration_path,
)
from pidrone.services.hardware.mavlink_link import (
    DEFAULT_DIALECT,
    DEFAULT_SOURCE_SYSTEM,
    FlightControllerLink,
    LinkError,
    LinkSpec,
    StreamRequester,
    checked_source_system,
    dialect_module,
    parse_mavlink_url,
    serial_capacity,
    stream_load,
)

FC_DEVICE = mavlink_keeper.FC_DEVICE  # the device token held while the FC answers
DEFAULT_URL = "serial:/dev/ttyAMA0:115200"
POLL_S = 0.05  # longest wait for bytes: keeps heartbeats, timeouts and Ctrl-C responsive


@dataclass(frozen=True)
class ImuBridgeConfig:
    """What the bridge reads, how, and with which accelerometer calibration file."""

    link: LinkSpec
    dialect: str = DEFAULT_DIALECT
    rate_hz: float = 0.0  # 0: the default for the link (default_rate)
    heartbeat_timeout: float = mavlink_keeper.DEFAULT_HEARTBEAT_TIMEOUT_S
    speed: float = 1.0  # .tlog only: 1 the recorded pace, 0 as fast as possible
    source_system: int = DEFAULT_SOURCE_SYSTEM
    raw_scale: RawImuScale = DEFAULT_RAW_SCALE
    # Read in build, not here: a missing file means zero offsets, and is logged on the node.
    calibration: Path = field(default_factory=default_calibration_path)

    def __post_init__(self) -> None:
        if self.rate_hz == 0.0:
            object.__setattr__(self, "rate_hz", default_rate(self.link, self.dialect))

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        """Check the flags; ``ValueError``/``FileNotFoundError`` name the one that is wrong."""
        link = parse_mavlink_url(args.mavlink)
        dialect_module(args.dialect)
        if link.is_log and not Path(link.device).is_file():
            raise FileNotFoundError(f"no such telemetry log: {link.device}")
        rate = default_rate(link, args.dialect) if args.rate is None else args.rate
        for flag, value in (("--rate", rate), ("--heartbeat-timeout", args.heartbeat_timeout)):
            if not value > 0:
                raise ValueError(f"{flag} must be positive, got {value}")
        if not args.speed >= 0:
            raise ValueError(f"--speed must be >= 0, got {args.speed}")
        if not (args.raw_accel_scale > 0 and args.raw_gyro_scale > 0):
            raise ValueError("--raw-accel-scale and --raw-gyro-scale must be positive")
        return cls(
            link=link,
            dialect=args.dialect,
            rate_hz=rate,
            heartbeat_timeout=args.heartbeat_timeout,
            speed=args.speed,
            source_system=checked_source_system(args.source_system),
            raw_scale=RawImuScale(args.raw_accel_scale, args.raw_gyro_scale),
            calibration=args.calibration,
        )


def load_calibration(path: Path, log: logging.Logger) -> ImuCalibration:
    """The calibration at ``path``; zero offsets (one log line) when there is none. An
    unusable file raises ``CalibrationError`` (a ValueError: the service exits with 2)."""
    try:
        calibration = ImuCalibration.load(path)
    except FileNotFoundError:
        log.info(
            "no IMU calibration at %s: accelerometer offsets are zero "
            "(write one with `pidrone calibrate imu`)",
            path,
        )
        return NO_CALIBRATION
    x, y, z = calibration.offset_frd
    log.info(
        "IMU calibration %s: accelerometer offsets (FRD) %+.3f %+.3f %+.3f m/s²", path, x, y, z
    )
    return calibration


class ImuBridge:
    """Reads one MAVLink link (or a ``.tlog``) and publishes ``imu_t`` on ``sensor/imu``."""

    def __init__(self, node: Node, config: ImuBridgeConfig, calibration: ImuCalibration) -> None:
        self.node = node
        self.config = config
        self.log = node.log
        self.pub = node.publisher(node.keys.imu, imu_t)
        self.stream = MavlinkImuStream(
            calibration, config.raw_scale, node.warn.warning, self._on_remap, config.dialect
        )
        self.keeper = mavlink_keeper.LinkKeeper(node, config, self, FC_DEVICE, POLL_S)
        self._requester: StreamRequester | None = None  # one for each link the keeper opens
        self._announced_wait = False

    def _on_remap(self, why: str) -> None:
        self.log.warning("re-mapping the flight controller's clock onto ours: %s", why)

    @property
    def published(self) -> int:
        return self.stream.counts.published

    @property
    def connections(self) -> int:
        """Times a heartbeat brought the FC online."""
        return self.keeper.connections

    def run(self) -> None:
        if self.config.link.is_log:
            self._play_log()
        else:
            self.keeper.run()

    # -- a live link (LinkClient: the keeper reconnects and watches heartbeats) ----------------
    def on_open(self, link: FlightControllerLink) -> None:
        if not self._announced_wait:
            self.log.info("waiting for the flight controller's heartbeat on %s", link.spec.url)
            self._announced_wait = True
        self._requester = StreamRequester(
            link, self.config.rate_hz, self.log, self.node.warn.warning
        )
        self.stream.restart_clocks()

    def on_online(self, link: FlightControllerLink, heartbeat: Any) -> None:
        self.requester.start(time.monotonic())

    def on_message(self, link: FlightControllerLink, msg: Any, local_us: int, mono_us: int) -> None:
        if link.from_target(msg) or self.stream.is_frame_error(msg):
            self.requester.on_message(msg, time.monotonic())
            self._publish(self.stream.feed(msg, local_us, mono_us))

    def on_tick(self, link: FlightControllerLink) -> None:
        self.requester.tick(time.monotonic())

    @property
    def requester(self) -> StreamRequester:
        assert self._requester is not None, "on_open makes one for each link"
        return self._requester

    def _publish(self, imu: imu_t | None) -> None:
        if imu is not None:
            self.pub.publish(imu)

    # -- a telemetry log -----------------------------------------------------------------------
    def _play_log(self) -> None:
        """Publish a ``.tlog``'s IMU at its recorded pace × ``speed`` (0: at once); header times
        come from the FC times mapped onto the recorded receive times."""
        link = FlightControllerLink(self.config.link, self.config.dialect)
        path = self.config.link.device
        try:
            link.open()
        except LinkError as exc:
            self.log.error("cannot read %s: %s", path, exc)
            return
        speed = self.config.speed
        first_us: int | None = None
        started = time.monotonic()
        try:
            while self.node.ok():
                msg = link.next_log_message()
                if msg is None:
                    break
                received_us = round(msg._timestamp * 1e6)
                if speed > 0:
                    first_us = received_us if first_us is None else first_us
                    due = started + (received_us - first_us) / 1e6 / speed
                    delay = due - time.monotonic()
                    if delay > 0 and self.node.wait(delay):
                        break
                self._publish(self.stream.feed(msg, received_us))
        except LinkError as exc:
            self.log.error("stopped reading %s: %s", path, exc)
        finally:
            link.close()
        counts = self.stream.counts
        self.log.info(
            "published %d IMU samples from %s (%d corrupt frames, %d bad samples skipped)",
            counts.published,
            path,
            counts.bad_frames + counts.unknown_frames,
            counts.bad_samples,
        )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--mavlink",
        default=DEFAULT_URL,
        metavar="URL",
        help=(
            f"the flight controller's link (default {DEFAULT_URL}): serial:DEVICE:BAUD, "
            "udpin:HOST:PORT (listen), udpout:HOST:PORT (send first), tcp:HOST:PORT, "
            "tcpin:HOST:PORT, or a FILE.tlog; pymavlink's own spellings work too "
            "(/dev/ttyACM0, /dev/ttyACM0,57600, udp:0.0.0.0:14550)"
        ),
    )
    parser.add_argument(
        "--dialect",
        default=DEFAULT_DIALECT,
        help=f"MAVLink dialect of the FC (default {DEFAULT_DIALECT}; PX4: common)",
    )
    parser.add_argument(
        "--rate",
        type=float,
        default=None,
        metavar="HZ",
        help="IMU rate to ask for (default 100 Hz, or on a serial link the most of 50, 25, 10 Hz "
        "that fits its baud: 50 at 115200)",
    )
    mavlink_keeper.add_heartbeat_timeout(parser)
    parser.add_argument(
        "--calibration",
        type=Path,
        default=default_calibration_path(),
        metavar="FILE",
        help="accelerometer offsets written by `pidrone calibrate imu` "
        "(default ~/.config/pidrone/imu_calibration.json; none: zero offsets)",
    )
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="for a .tlog: 1 its recorded pace, 2 twice as fast, 0 as fast as possible",
    )
    parser.add_argument(
        "--source-system",
        type=int,
        default=DEFAULT_SOURCE_SYSTEM,
        metavar="ID",
        help=f"our MAVLink system id (default {DEFAULT_SOURCE_SYSTEM}, a ground station's)",
    )
    parser.add_argument(
        "--raw-accel-scale",
        type=float,
        default=DEFAULT_RAW_SCALE.accel_mps2_per_lsb,
        metavar="MS2",
        help="m/s² per RAW_IMU accelerometer count (default: 1 mG, as ArduPilot sends)",
    )
    parser.add_argument(
        "--raw-gyro-scale",
        type=float,
        default=DEFAULT_RAW_SCALE.gyro_rads_per_lsb,
        metavar="RADS",
        help="rad/s per RAW_IMU gyro count (default: 0.001, as ArduPilot sends)",
    )


config_from_args = ImuBridgeConfig.from_args  # what `pidrone up` checks before it starts anything


# The streams asked for, and the share of a serial line they may take (the FC sends other
# messages too). A frame is MAVLink 2's 12 bytes around its payload at full length: HIGHRES_IMU
# (63 bytes) and ATTITUDE (28) take 115 bytes a sample, so 100 Hz needs 11500 B/s, all of the
# 11520 B/s that 115200 baud (8N1) carries, and 921600 baud carries it with room to spare.
STREAMS = ("HIGHRES_IMU", "ATTITUDE")
LINK_SHARE = 0.8
DEFAULT_RATES_HZ = (100.0, 50.0, 25.0, 10.0)  # the default: the first that fits the link


def fits(link: LinkSpec, dialect: str, rate_hz: float) -> bool:
    if link.kind != "serial":
        return True
    need = stream_load(dialect_module(dialect), STREAMS, rate_hz)
    return need <= LINK_SHARE * serial_capacity(link.baud)


def default_rate(link: LinkSpec, dialect: str) -> float:
    """100 Hz, or on a serial link too slow for it the first of 50, 25, 10 Hz that fits."""
    return next((hz for hz in DEFAULT_RATES_HZ if fits(link, dialect, hz)), DEFAULT_RATES_HZ[-1])


def warn_if_the_baud_is_too_low(config: ImuBridgeConfig, log: logging.Logger) -> None:
    """The streams asked for must fit the serial line, with room for the FC's other traffic."""
    if fits(config.link, config.dialect, config.rate_hz):
        return
    need = stream_load(dialect_module(config.dialect), STREAMS, config.rate_hz)
    capacity = serial_capacity(config.link.baud)
    log.warning(
        "HIGHRES_IMU and ATTITUDE at %g Hz need about %.0f B/s, %.0f%% of the %.0f B/s that %d "
        "baud carries: expect lost frames; raise the FC's baud (921600) or lower --rate "
        "(%g Hz fits)",
        config.rate_hz,
        need,
        100 * need / capacity,
        capacity,
        config.link.baud,
        default_rate(config.link, config.dialect),
    )


def build(node: Node, config: ImuBridgeConfig) -> ImuBridge:
    warn_if_the_baud_is_too_low(config, node.log)
    return ImuBridge(node, config, load_calibration(config.calibration, node.log))
