"""The flight controller feed: one estimator's altitude sent to the flight controller as MAVLink
ODOMETRY, so that the FC holds altitude on it (the handout's "fly with your UKF providing the
altitude estimate").

It subscribes to pidrone/<drone>/state/<estimator> (``state_t``, x = [z, ż]: metres and m/s,
z up; of a 7-D state [x, y, z, ẋ, ẏ, ż, ψ] only z and ż, ``pidrone.interfaces.states``) and
sends the newest estimate, at most --rate times a second, as ODOMETRY (id 331, a MAVLink 2
message):

  time_usec            the estimate's header time on the FC's clock (µs since the FC booted):
                       the FC's SYSTEM_TIME is mapped onto this machine's clock the way
                       imu_bridge maps its IMU times, and the mapping is applied backwards
  frame_id             MAV_FRAME_LOCAL_FRD to ArduPilot (the only frame its handler takes),
                       MAV_FRAME_LOCAL_NED to PX4 and others (--frame to choose); z is down in
                       both, so z = -altitude
  child_frame_id       MAV_FRAME_BODY_FRD; vz = -ż
  pose_covariance      entry 11 (z–z) is P_zz in m²; velocity_covariance entry 11 is P_żż
  x, y, vx, vy, q      0, 0, 0, 0 and the null rotation (1, 0, 0, 0); every other covariance
                       entry 0. Nothing here is NaN: PX4 ignores a position or velocity with a NaN
                       in any axis, ArduPilot passes them to its EKF unchecked.
                       course_docs/drone.md says why, and which FC parameters make the FC take z
                       (and only z) from this message.
  reset_counter        one more each time the estimate starts over (its header time goes back,
                       or jumps by more than a second)
  estimator_type       MAV_ESTIMATOR_TYPE_VISION: PX4 hands only VISION, VIO or UNKNOWN to EKF2's
                       external-vision input

Nothing is sent while the estimate is older than --max-age s (0.2) on this machine's clock, has
a NaN or inf, lacks a velocity (an n = 1 state such as ema's), or before the FC's clock is
mapped: one rate-limited log line says which. The link is imu_bridge's (the same --mavlink
spellings, heartbeats both ways, reconnect with back-off); the device token
pidrone/<drone>/device/flight_controller_feed is held while the FC's heartbeats arrive.

A serial port has one reader: give fc_feed a link of its own (the FC's USB port, a second
UART), not the port imu_bridge reads. Bench first, propellers off: see course_docs/drone.md.

examples:
  pidrone run fc_feed --mavlink /dev/ttyACM0 --estimator ukf2d_student   # the FC's USB port
  pidrone run fc_feed --mavlink serial:/dev/ttyAMA1:921600 --estimator ukf2d --rate 20
  pidrone sim-fc --udp 127.0.0.1:14551 --record-odometry odometry.jsonl &  # no FC at hand
  pidrone run fc_feed --mavlink udpin:127.0.0.1:14551 --estimator ukf2d
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Self

from pidrone.interfaces import Node, state_t
from pidrone.interfaces.keys import sanitize_chunk
from pidrone.interfaces.states import altitude_index, vertical_velocity_index
from pidrone.services.estimator_base import state_is_finite
from pidrone.services.hardware import mavlink_keeper
from pidrone.services.hardware.mavlink_clock import FcClock
from pidrone.services.hardware.mavlink_imu import BOOT_MS_WRAP_US
from pidrone.services.hardware.mavlink_link import (
    DEFAULT_DIALECT,
    DEFAULT_SOURCE_SYSTEM,
    FlightControllerLink,
    LinkSpec,
    checked_source_system,
    dialect_module,
    parse_mavlink_url,
)

FEED_DEVICE = f"{mavlink_keeper.FC_DEVICE}_feed"
FRAMES = ("auto", "local_ned", "local_frd")
CLOCK_MESSAGE = "SYSTEM_TIME"
CLOCK_HZ = 10.0  # SYSTEM_TIME a second: the clock mapping is ready after 1 s
CLOCK_RETRY_S = 2.0  # ask again when no FC time came for this long (the FC rebooted)
CLOCK_WARN_S = 3.0
RESET_GAP_US = 1_000_000
POLL_S = 0.01  # longest wait for bytes: the send rate is checked at least 100 times a second
COVARIANCE_LEN = 21
ZZ = 11  # index of the z–z (vz–vz) entry in the 21-entry upper triangle of a 6x6 matrix


@dataclass(frozen=True)
class FcFeedConfig:
    """What ``fc_feed`` sends, where and how often (see the module's doc)."""

    link: LinkSpec
    estimator: str
    rate_hz: float = 30.0  # at most this many ODOMETRY a second
    max_age_s: float = 0.2  # an older estimate (node clock) is not sent
    # s without the FC's heartbeat: reconnect
    heartbeat_timeout: float = mavlink_keeper.DEFAULT_HEARTBEAT_TIMEOUT_S
    frame: str = "auto"
    dialect: str = DEFAULT_DIALECT
    source_system: int = DEFAULT_SOURCE_SYSTEM

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        """Check the flags; ``ValueError`` names the one that is wrong."""
        link = parse_mavlink_url(args.mavlink)
        if link.is_log:
            raise ValueError(f"--mavlink {args.mavlink!r} is a log: fc_feed needs a live link")
        dialect_module(args.dialect)
        if sanitize_chunk(args.estimator) != args.estimator:
            raise ValueError(
                f"--estimator {args.estimator!r} is not an estimator name (e.g. ukf2d_student)"
            )
        for flag, value in (
            ("--rate", args.rate),
            ("--max-age", args.max_age),
            ("--heartbeat-timeout", args.heartbeat_timeout),
        ):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{flag} must be a positive number, got {value}")
        return cls(
            link=link,
            estimator=args.estimator,
            rate_hz=args.rate,
            max_age_s=args.max_age,
            heartbeat_timeout=args.heartbeat_timeout,
            frame=args.frame,
            dialect=args.dialect,
            source_system=checked_source_system(args.source_system),
        )


config_from_args = FcFeedConfig.from_args  # what `pidrone up` checks before it starts anything


def vertical_indices(msg: state_t) -> tuple[int, int]:
    """Where z and ż are in the mean of ``msg``, a state that ``unusable`` passed."""
    i, j = altitude_index(msg.n), vertical_velocity_index(msg.n)
    assert i is not None and j is not None  # unusable() refuses a state without them
    return i, j


def odometry_fields(msg: state_t, time_usec: int, frame_id: int, mavlink: Any) -> dict[str, Any]:
    """The ODOMETRY fields for one estimate's z (up, m) and ż (m/s) in a z-down frame."""
    i, j = vertical_indices(msg)
    z, z_dot = msg.mean[i], msg.mean[j]
    pose_covariance = [0.0] * COVARIANCE_LEN
    velocity_covariance = [0.0] * COVARIANCE_LEN
    pose_covariance[ZZ] = msg.covariance[i][i]
    velocity_covariance[ZZ] = msg.covariance[j][j]
    return {
        "time_usec": time_usec,
        "frame_id": frame_id,
        "child_frame_id": mavlink.MAV_FRAME_BODY_FRD,
        "x": 0.0,
        "y": 0.0,
        "z": -z,
        "q": [1.0, 0.0, 0.0, 0.0],
        "vx": 0.0,
        "vy": 0.0,
        "vz": -z_dot,
        "rollspeed": 0.0,
        "pitchspeed": 0.0,
        "yawspeed": 0.0,
        "pose_covariance": pose_covariance,
        "velocity_covariance": velocity_covariance,
        "estimator_type": mavlink.MAV_ESTIMATOR_TYPE_VISION,
    }


def unusable(msg: state_t) -> str:
    """Why ``msg`` cannot be sent ("" if it can)."""
    if vertical_velocity_index(msg.n) is None:
        return f"{msg.estimator or 'this estimator'} has no velocity (n = {msg.n}): send a [z, ż]"
    if not state_is_finite(msg):
        return f"{msg.estimator} published a NaN or inf"
    i, j = vertical_indices(msg)
    if msg.covariance[i][i] < 0 or msg.covariance[j][j] < 0:
        return f"{msg.estimator} published a negative variance"
    return ""


class FlightControllerFeed:
    """Sends the newest ``state/<estimator>`` to the flight controller as ODOMETRY."""

    def __init__(self, node: Node, config: FcFeedConfig) -> None:
        self.node = node
        self.config = config
        self.log = node.log
        self.mavlink = dialect_module(config.dialect)
        self.clock = FcClock(wrap_us=BOOT_MS_WRAP_US)
        self.keeper = mavlink_keeper.LinkKeeper(node, config, self, FEED_DEVICE, POLL_S)
        self.sent = 0
        self.reset_counter = 0
        self._lock = threading.Lock()
        self._latest: state_t | None = None
        self._last_sent_utime: int | None = None
        self._frame_id = self.mavlink.MAV_FRAME_LOCAL_NED
        self._clock_ready = False
        self._online_since = 0.0
        # Monotonic times (s) on the link now open: of the next send, and of the FC's clock
        # last asked for and last heard.
        self._next_send = self._asked_clock = self._last_clock = 0.0
        node.subscribe(node.keys.state(config.estimator), state_t, self._on_state)

    def _on_state(self, msg: state_t) -> None:
        with self._lock:  # a Zenoh thread: only keep it, the link thread sends it
            self._latest = msg

    # -- the link (LinkClient: the keeper reconnects and watches heartbeats) -----------------
    def run(self) -> None:
        self.log.info(
            "sending state/%s to the flight controller on %s",
            self.config.estimator,
            self.config.link.url,
        )
        self.keeper.run()

    def on_open(self, link: FlightControllerLink) -> None:
        self.clock.reset()
        self._clock_ready = False
        self._next_send = self._asked_clock = self._last_clock = 0.0

    def on_online(self, link: FlightControllerLink, heartbeat: Any) -> None:
        self._online_since = time.monotonic()
        self._frame_id = self._frame_for(heartbeat.autopilot)
        frame = self.mavlink.enums["MAV_FRAME"][self._frame_id].name
        self.log.info("ODOMETRY in %s once its clock is mapped", frame)

    def on_message(self, link: FlightControllerLink, msg: Any, local_us: int, mono_us: int) -> None:
        if link.from_target(msg) and hasattr(msg, "time_boot_ms"):
            self._on_fc_time(msg.time_boot_ms * 1000, local_us, mono_us)
            self._last_clock = time.monotonic()

    def on_tick(self, link: FlightControllerLink) -> None:
        now = time.monotonic()
        if now - max(self._last_clock, self._asked_clock) > CLOCK_RETRY_S:
            link.request_interval(CLOCK_MESSAGE, CLOCK_HZ)
            self._asked_clock = now
        if now >= self._next_send and self._send_latest(link):
            self._next_send = now + 1.0 / self.config.rate_hz

    def _frame_for(self, autopilot: int) -> int:
        m = self.mavlink
        if self.config.frame == "local_frd":
            return m.MAV_FRAME_LOCAL_FRD
        if self.config.frame == "local_ned":
            return m.MAV_FRAME_LOCAL_NED
        if autopilot == m.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return m.MAV_FRAME_LOCAL_FRD  # its ODOMETRY handler drops every other frame_id
        return m.MAV_FRAME_LOCAL_NED

    def _on_fc_time(self, fc_us: int, local_us: int, mono_us: int) -> None:
        mapped = self.clock.map(fc_us, local_us, mono_us)
        self._clock_ready = mapped.utime is not None  # None while the mapping warms up
        if mapped.remapped:
            self.log.warning("re-mapping the flight controller's clock: %s", mapped.remapped)

    # -- sending ---------------------------------------------------------------------------
    def _send_latest(self, link: FlightControllerLink) -> bool:
        """Send the newest estimate if it is new, fresh and finite; True if one was sent."""
        with self._lock:
            msg, self._latest = self._latest, None
        if msg is None:
            return False
        warn = self.node.warn.warning
        why = unusable(msg)
        if why:
            warn(why, f"not sending state/{self.config.estimator}: {why}")  # one line per reason
            return False
        age_s = (self.node.now_utime() - msg.header.utime) / 1e6
        if abs(age_s) > self.config.max_age_s:
            warn(
                "stale",
                f"not sending state/{self.config.estimator}: the estimate is {age_s:+.3f} s "
                f"old, more than {self.config.max_age_s:g} s (is the estimator running?)",
            )
            return False
        offset = self.clock.offset_us
        if offset is None or not self._clock_ready:
            waited = time.monotonic() - self._online_since
            if waited > CLOCK_WARN_S:  # the first second or so is the mapping warming up
                warn(
                    "clock",
                    f"not sending: no SYSTEM_TIME from the flight controller for {waited:.0f} s "
                    "(it stamps ODOMETRY on the FC's clock); does the FC refuse "
                    "SET_MESSAGE_INTERVAL?",
                )
            return False
        time_usec = msg.header.utime - offset
        if time_usec <= 0:
            warn("clock", "not sending: the estimate predates the flight controller's boot")
            return False
        self._count_resets(msg.header.utime)
        fields = odometry_fields(msg, time_usec, self._frame_id, self.mavlink)
        fields["reset_counter"] = self.reset_counter
        # The link's own writer: it turns a failed write into LinkError (then we reconnect).
        link.send(lambda mav: mav.odometry_send(**fields))
        self.sent += 1
        return True

    def _count_resets(self, utime: int) -> None:
        last = self._last_sent_utime
        if last is not None and not 0 <= utime - last <= RESET_GAP_US:
            self.reset_counter = (self.reset_counter + 1) % 256
        self._last_sent_utime = utime


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--mavlink",
        required=True,
        metavar="URL",
        help="the flight controller's link, as for imu_bridge: serial:DEVICE:BAUD, /dev/ttyACM0 "
        "(USB), udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT; not the serial port "
        "imu_bridge reads (a port has one reader)",
    )
    parser.add_argument(
        "--estimator",
        required=True,
        metavar="NAME",
        help="whose estimate flies the drone: state/NAME (ukf2d_student, ukf2d)",
    )
    parser.add_argument(
        "--rate",
        type=float,
        default=30.0,
        metavar="HZ",
        help="at most this many ODOMETRY a second (default 30; ArduPilot wants 4 or more)",
    )
    parser.add_argument(
        "--max-age",
        type=float,
        default=0.2,
        metavar="S",
        help="send nothing while the newest estimate is older than S seconds (default 0.2)",
    )
    parser.add_argument(
        "--frame",
        choices=FRAMES,
        default="auto",
        help="ODOMETRY frame_id: auto (LOCAL_FRD to ArduPilot, LOCAL_NED to others; default)",
    )
    mavlink_keeper.add_heartbeat_timeout(parser)
    parser.add_argument(
        "--dialect",
        default=DEFAULT_DIALECT,
        help=f"MAVLink dialect of the FC (default {DEFAULT_DIALECT}; PX4: common)",
    )
    parser.add_argument(
        "--source-system",
        type=int,
        default=DEFAULT_SOURCE_SYSTEM,
        metavar="ID",
        help=f"our MAVLink system id (default {DEFAULT_SOURCE_SYSTEM})",
    )


def build(node: Node, config: FcFeedConfig) -> FlightControllerFeed:
    return FlightControllerFeed(node, config)
