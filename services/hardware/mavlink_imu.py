"""MAVLink IMU and ATTITUDE messages to ``imu_t``: frames, signs, gravity and calibration.

Frames and signs
----------------
MAVLink (the flight controller):
    body  FRD: x forward, y right, z down
    world NED: x north, y east, z down
    ATTITUDE's roll, pitch, yaw are the Z-Y-X Euler angles of body FRD in world NED (radians):
    +roll = right side down, +pitch = nose up, +yaw = turned clockwise from north, seen from above.
pidrone (the handout's z-up convention, the same as ROS REP-103):
    body  FLU: x forward, y left, z up
    world ENU: x east, y north, z up

    v_flu = M v_frd,  M = diag(1, -1, -1)                      (half a turn about x)
    v_enu = P v_ned,  P = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]
    R_enu<-flu = P · R_ned<-frd(roll, pitch, yaw) · M = Rz(π/2 − yaw) · Ry(−pitch) · Rx(roll)

What ``imu_t`` holds (``frame_id = "body_flu_world_enu"``)
------------------------------------------------------------
orientation
    The unit quaternion (w, x, y, z) of R_enu<-flu, with w >= 0: it turns a vector in the body
    frame into the world frame. A level drone facing north is (cos 45°, 0, 0, sin 45°), since
    north is ENU's +y; facing east, (1, 0, 0, 0).
angular_velocity
    The gyro in body FLU, rad/s: (p, −q, −r) of the FC's FRD rates.
linear_acceleration
    In **world ENU**, m/s², gravity removed, so ``[2]`` is the vertical acceleration the 2D UKF
    takes as its control input u = z̈:

        a_enu = R_enu<-flu · M · (f_frd − offset_frd) − (0, 0, g)

    An accelerometer measures specific force f = a − g⃗: at rest it reads 1 g *upward*, which is
    (0, 0, −g) in FRD. So a drone hovering (at any tilt) reads a ≈ (0, 0, 0), one accelerating
    upward at 2 m/s² reads z = +2, one in free fall z = −g.
``offset_frd`` is the accelerometer zero from ``pidrone calibrate imu`` (see ``ImuCalibration``).

Messages and units
------------------
HIGHRES_IMU  time_usec (µs), acceleration m/s², gyro rad/s             (preferred: already SI)
SCALED_IMU   time_boot_ms (ms, uint32), acceleration mG, gyro mrad/s (int16 each)
RAW_IMU      time_usec (µs), raw int16 counts. The scale is the sensor's and MAVLink does not
             carry it; we assume ArduPilot's, which fills RAW_IMU like SCALED_IMU (1 LSB = 1 mG,
             1 mrad/s). Another autopilot needs ``RawImuScale`` set to its counts.
ATTITUDE     time_boot_ms, roll/pitch/yaw (rad), rates (rad/s)

A sample is refused (``BadSample``) when any value is NaN or infinite, when the acceleration's
magnitude exceeds 16 g (no 2D-UKF flight does that: it is a sensor or link fault), or when an
integer message sits on the int16 rail (the ADC saturated, so the true value is unknown).

Everything here is pure: the ``pidrone log import`` of a ``.tlog`` calls the same functions
(``imu_from_mavlink``, or ``MavlinkImuStream`` for a whole stream with clock mapping).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from pidrone.interfaces import imu_t
from pidrone.interfaces.frames import quaternion_from_euler, rotation_from_quaternion
from pidrone.services.hardware.mavlink_clock import FcClock

GRAVITY = 9.80665  # m/s², standard gravity (what ArduPilot's GRAVITY_MSS is)
ACCEL_LIMIT = 16.0 * GRAVITY  # m/s²: above it a reading is a fault, not a flight
INT16_MIN, INT16_MAX = -32768, 32767
FRAME_ID = "body_flu_world_enu"

# The IMU messages we read, most preferred first.
IMU_TYPES = ("HIGHRES_IMU", "SCALED_IMU", "RAW_IMU")
ATTITUDE = "ATTITUDE"

FLU_FROM_FRD = np.diag([1.0, -1.0, -1.0])  # M, its own inverse
ENU_FROM_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # P
UP = np.array([0.0, 0.0, 1.0])


class BadSample(ValueError):
    """A MAVLink sample that must not be published (non-finite, saturated, unknown type)."""


@dataclass(frozen=True)
class RawImuScale:
    """What one RAW_IMU count is worth. Default: ArduPilot's (mG and mrad/s)."""

    accel_mps2_per_lsb: float = GRAVITY / 1000.0
    gyro_rads_per_lsb: float = 1e-3


DEFAULT_RAW_SCALE = RawImuScale()


@dataclass(frozen=True)
class BodySample:
    """One IMU reading in the FC's body frame (FRD), SI units, before calibration.

    ``fc_time_us`` is the FC's own time field as sent, in µs (``time_boot_ms`` × 1000 for
    SCALED_IMU: it still wraps with the uint32, see ``wrap_us``)."""

    kind: str
    fc_time_us: int
    wrap_us: int | None
    accel_frd: np.ndarray  # specific force, m/s²
    gyro_frd: np.ndarray  # rad/s


BOOT_MS_WRAP_US = (1 << 32) * 1000  # time_boot_ms is a uint32 of ms: wraps after ~49.7 days


def body_sample(msg: Any, raw_scale: RawImuScale = DEFAULT_RAW_SCALE) -> BodySample:
    """The SI body-frame reading of a HIGHRES_IMU, SCALED_IMU or RAW_IMU message.

    Raises ``BadSample`` for another message type, a non-finite value, an int16 value on the
    rail or an acceleration above 16 g.
    """
    kind = msg.get_type()
    accel_fields = (msg.xacc, msg.yacc, msg.zacc) if kind in IMU_TYPES else ()
    gyro_fields = (msg.xgyro, msg.ygyro, msg.zgyro) if kind in IMU_TYPES else ()
    if kind == "HIGHRES_IMU":
        accel = np.array(accel_fields, dtype=float)
        gyro = np.array(gyro_fields, dtype=float)
        time_us, wrap = int(msg.time_usec), None
    elif kind in ("SCALED_IMU", "RAW_IMU"):
        if any(v <= INT16_MIN or v >= INT16_MAX for v in (*accel_fields, *gyro_fields)):
            raise BadSample(f"{kind} sits on the int16 rail (saturated): {accel_fields}")
        if kind == "SCALED_IMU":
            accel = np.array(accel_fields, dtype=float) * (GRAVITY / 1000.0)
            gyro = np.array(gyro_fields, dtype=float) * 1e-3
            time_us, wrap = int(msg.time_boot_ms) * 1000, BOOT_MS_WRAP_US
        else:
            accel = np.array(accel_fields, dtype=float) * raw_scale.accel_mps2_per_lsb
            gyro = np.array(gyro_fields, dtype=float) * raw_scale.gyro_rads_per_lsb
            time_us, wrap = int(msg.time_usec), None
    else:
        raise BadSample(f"{kind} is not an IMU message (expected one of {', '.join(IMU_TYPES)})")
    if not (np.all(np.isfinite(accel)) and np.all(np.isfinite(gyro))):
        raise BadSample(f"{kind} holds a non-finite value: accel {accel}, gyro {gyro}")
    magnitude = float(np.linalg.norm(accel))
    if magnitude > ACCEL_LIMIT:
        raise BadSample(f"{kind} acceleration {magnitude:.1f} m/s² is above 16 g (saturated)")
    return BodySample(kind, time_us, wrap, accel, gyro)


def imu_instance(msg: Any) -> int:
    """Which IMU a HIGHRES_IMU or RAW_IMU comes from (its ``id`` field, 0 for the first); 0 for
    SCALED_IMU, whose second and third IMUs are other messages (the class's ``id`` attribute is
    the message id, so only the field counts)."""
    return int(msg.id) if "id" in msg.get_fieldnames() else 0


def attitude_angles(msg: Any) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in radians of an ATTITUDE message; ``BadSample`` if not finite."""
    angles = (float(msg.roll), float(msg.pitch), float(msg.yaw))
    if not all(map(math.isfinite, angles)):
        raise BadSample(f"ATTITUDE holds a non-finite angle: {angles}")
    return angles


def rotation_ned_frd(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R_ned<-frd = Rz(yaw) · Ry(pitch) · Rx(roll): MAVLink's attitude as a rotation matrix."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def quaternion_enu_flu(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The unit quaternion (w, x, y, z), w >= 0, of R_enu<-flu for MAVLink's FRD/NED angles.

    It is the Z-Y-X Euler quaternion of (yaw' = π/2 − yaw, pitch' = −pitch, roll' = roll).
    """
    q = quaternion_from_euler(roll, -pitch, math.pi / 2.0 - yaw)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def world_acceleration(
    accel_frd: np.ndarray, orientation: np.ndarray, offset_frd: np.ndarray
) -> np.ndarray:
    """a_enu = R_enu<-flu · M · (f_frd − offset) − g·ẑ: m/s² in world ENU, gravity removed."""
    specific_force_flu = FLU_FROM_FRD @ (np.asarray(accel_frd) - offset_frd)
    return rotation_from_quaternion(orientation) @ specific_force_flu - GRAVITY * UP


# -- calibration -----------------------------------------------------------------------------
CALIBRATION_FORMAT = "pidrone-imu-calibration"
CALIBRATION_VERSION = 1
MAX_OFFSET = 0.5 * GRAVITY  # m/s²: a larger "zero" is a wrong file or a broken sensor


class CalibrationError(ValueError):
    """A calibration file that exists but cannot be used."""


def default_calibration_path() -> Path:
    """``$XDG_CONFIG_HOME/pidrone/imu_calibration.json``, i.e. ``~/.config/pidrone/...``."""
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "pidrone" / "imu_calibration.json"


@dataclass(frozen=True)
class ImuCalibration:
    """The accelerometer zero: ``offset_frd`` (m/s², FC body frame FRD) is subtracted from each
    reading, so that the level, still drone reads exactly (0, 0, −g) in FRD (+g up)."""

    offset_frd: tuple[float, float, float] = (0.0, 0.0, 0.0)
    source: str = "none"

    @property
    def offset(self) -> np.ndarray:
        return np.array(self.offset_frd, dtype=float)

    @classmethod
    def load(cls, path: Path) -> ImuCalibration:
        """Read a file ``pidrone calibrate imu`` wrote. ``FileNotFoundError`` when there is none;
        ``CalibrationError`` (naming the file and the problem) when it is unusable."""
        try:
            data = json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CalibrationError(f"IMU calibration {path} is not readable JSON: {exc}") from None
        if not isinstance(data, dict) or data.get("format") != CALIBRATION_FORMAT:
            raise CalibrationError(
                f"IMU calibration {path} is not a {CALIBRATION_FORMAT} file; "
                "write one with `pidrone calibrate imu`"
            )
        offset = data.get("accel_offset_frd_mps2")
        if (
            not isinstance(offset, list)
            or len(offset) != 3
            or not all(isinstance(v, int | float) and math.isfinite(v) for v in offset)
        ):
            raise CalibrationError(
                f"IMU calibration {path}: accel_offset_frd_mps2 must be 3 finite numbers, "
                f"got {offset!r}"
            )
        if max(abs(v) for v in offset) > MAX_OFFSET:
            raise CalibrationError(
                f"IMU calibration {path}: offsets {offset} m/s² exceed {MAX_OFFSET:.1f} m/s² "
                "(half a g): recalibrate with the drone level and still"
            )
        x, y, z = (float(v) for v in offset)
        return cls((x, y, z), str(path))

    def save(self, path: Path, **details: object) -> None:
        """Write the JSON file the bridge loads; ``details`` (samples, std, ...) go with it."""
        record: dict[str, object] = {
            "format": CALIBRATION_FORMAT,
            "version": CALIBRATION_VERSION,
            "accel_offset_frd_mps2": [round(v, 6) for v in self.offset_frd],
            "frame": "FRD: the flight controller's body frame (x forward, y right, z down)",
            "meaning": "subtracted from each accelerometer reading before gravity is removed",
            "gravity_mps2": GRAVITY,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            **details,
        }
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(record, indent=2) + "\n")
        tmp.replace(path)  # never leave a half-written file for the bridge to refuse


NO_CALIBRATION = ImuCalibration()


# -- one message to imu_t --------------------------------------------------------------------
def imu_from_sample(
    sample: BodySample,
    attitude: tuple[float, float, float],
    calibration: ImuCalibration = NO_CALIBRATION,
    utime: int = 0,
    seq: int = 0,
) -> imu_t:
    """An ``imu_t`` from a body-frame sample and the (roll, pitch, yaw) of ATTITUDE."""
    orientation = quaternion_enu_flu(*attitude)
    accel = world_acceleration(sample.accel_frd, orientation, calibration.offset)
    gyro = FLU_FROM_FRD @ sample.gyro_frd
    msg = imu_t()
    msg.header.utime = int(utime)
    msg.header.seq = int(seq) & 0x7FFFFFFF
    msg.header.frame_id = FRAME_ID
    msg.orientation = [float(v) for v in orientation]
    msg.angular_velocity = [float(v) for v in gyro]
    msg.linear_acceleration = [float(v) for v in accel]
    if not imu_is_finite(msg):  # cannot happen from checked inputs; never publish one anyway
        raise BadSample(f"conversion produced a non-finite imu_t from {sample.kind}")
    return msg


def imu_from_mavlink(
    imu_msg: Any,
    attitude_msg: Any,
    calibration: ImuCalibration = NO_CALIBRATION,
    utime: int = 0,
    seq: int = 0,
    raw_scale: RawImuScale = DEFAULT_RAW_SCALE,
) -> imu_t:
    """An ``imu_t`` from a HIGHRES_IMU / SCALED_IMU / RAW_IMU message and an ATTITUDE message.

    ``utime`` is the header time to stamp (µs on the drone's clock; see ``MavlinkImuStream`` to
    map the FC's time). Raises ``BadSample`` for a reading that must not be published.
    For example, with messages read from a ``.tlog``::

        imu = imu_from_mavlink(highres_imu, attitude, ImuCalibration.load(path), utime=t)
        imu.linear_acceleration[2]  # the vertical acceleration, m/s², gravity removed
    """
    return imu_from_sample(
        body_sample(imu_msg, raw_scale), attitude_angles(attitude_msg), calibration, utime, seq
    )


def imu_is_finite(msg: imu_t) -> bool:
    values = (*msg.orientation, *msg.angular_velocity, *msg.linear_acceleration)
    return all(map(math.isfinite, values))


# -- a whole stream --------------------------------------------------------------------------
Warn = Callable[[str, str], None]  # ThrottledLog.warning(topic, message)

SOURCE_HOLD_US = 1_000_000  # a preferred IMU message not seen for 1 s gives way to the next
ATTITUDE_MAX_AGE_US = 500_000  # an IMU sample needs an ATTITUDE received at most 0.5 s before


@dataclass
class StreamCounts:
    """What a ``MavlinkImuStream`` did with the messages it was fed."""

    published: int = 0
    bad_frames: int = 0  # corrupt bytes, CRC errors (also frames of another dialect)
    unknown_frames: int = 0  # message ids this dialect does not know
    bad_samples: int = 0  # NaN, inf, saturated
    no_attitude: int = 0
    out_of_order: int = 0
    warming_up: int = 0
    remaps: int = 0
    by_type: dict[str, int] = field(default_factory=dict)


class MavlinkImuStream:
    """Turns MAVLink messages, as they arrive, into ``imu_t`` stamped on the drone's clock.

    * pairs each IMU sample with the latest ATTITUDE (refuses one older than 0.5 s);
    * reads the most preferred IMU message that is arriving (HIGHRES_IMU, then SCALED_IMU,
      then RAW_IMU), ignoring the others, so an FC that sends two does not double the rate;
    * maps the FC's time onto the local clock (``FcClock``, one per message type) and never
      returns a header time at or before the previous one;
    * refuses corrupt frames, unknown message ids and bad samples with a rate-limited line.

    ``feed(msg, local_us)`` returns the ``imu_t`` to publish, or None. ``local_us`` is when the
    message arrived on the drone's clock (or the receive time a ``.tlog`` recorded).
    """

    def __init__(
        self,
        calibration: ImuCalibration = NO_CALIBRATION,
        raw_scale: RawImuScale = DEFAULT_RAW_SCALE,
        warn: Warn | None = None,
        on_remap: Callable[[str], None] | None = None,
        dialect: str = "ardupilotmega",
    ) -> None:
        self.calibration = calibration
        self.raw_scale = raw_scale
        self._warn = warn or (lambda topic, message: None)
        self._on_remap = on_remap or (lambda message: None)
        self.dialect = dialect
        self.counts = StreamCounts()
        self._attitude: tuple[float, float, float] | None = None
        self._attitude_us: int | None = None
        self._last_seen: dict[str, int] = {}
        self._clocks: dict[str, FcClock] = {}
        self._last_utime: int | None = None
        self._seq = 0

    @property
    def active_type(self) -> str | None:
        """The IMU message being read: the most preferred one seen in the last second."""
        latest = max(self._last_seen.values(), default=None)
        if latest is None:
            return None
        for kind in IMU_TYPES:
            seen = self._last_seen.get(kind)
            if seen is not None and latest - seen <= SOURCE_HOLD_US:
                return kind
        return None

    @staticmethod
    def is_frame_error(msg: Any) -> bool:
        """Corrupt bytes or a frame this dialect cannot read (they carry no valid source)."""
        kind = msg.get_type()
        return kind == "BAD_DATA" or kind.startswith("UNKNOWN_")

    def restart_clocks(self) -> None:
        """A new link: map the FC's time afresh (it may have rebooted while we were away)."""
        for clock in self._clocks.values():
            clock.reset()

    def feed(self, msg: Any, local_us: int, mono_us: int | None = None) -> imu_t | None:
        """Take one message received at ``local_us`` (µs, drone clock); ``mono_us`` is the same
        instant on a clock that never jumps (default ``local_us``)."""
        mono_us = local_us if mono_us is None else mono_us
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counts.bad_frames += 1
            self._warn("bad-data", f"skipped corrupt MAVLink bytes: {msg.reason}")
            return None
        if kind.startswith("UNKNOWN_"):
            self.counts.unknown_frames += 1
            self._warn(
                "unknown-frame",
                f"skipped a MAVLink frame of message id {kind[8:]}, unknown to dialect "
                f"{self.dialect} (another dialect? see --dialect)",
            )
            return None
        if kind == ATTITUDE:
            try:
                self._attitude = attitude_angles(msg)
            except BadSample as exc:
                self.counts.bad_samples += 1
                self._warn("bad-attitude", f"dropped an ATTITUDE: {exc}")
                return None
            self._attitude_us = mono_us
            return None
        if kind not in IMU_TYPES or imu_instance(msg) != 0:
            return None  # not an IMU message, or a second IMU's
        self._last_seen[kind] = mono_us
        if kind != self.active_type:
            return None
        return self._convert(msg, kind, local_us, mono_us)

    def _convert(self, msg: Any, kind: str, local_us: int, mono_us: int) -> imu_t | None:
        try:
            sample = body_sample(msg, self.raw_scale)
        except BadSample as exc:
            self.counts.bad_samples += 1
            self._warn("bad-sample", f"dropped an IMU sample: {exc}")
            return None
        clock = self._clocks.get(kind)
        if clock is None:
            clock = self._clocks[kind] = FcClock(wrap_us=sample.wrap_us)
        mapped = clock.map(sample.fc_time_us, local_us, mono_us)
        if mapped.remapped:
            self.counts.remaps += 1
            self._on_remap(f"{kind}: {mapped.remapped}")
        if mapped.utime is None:
            self.counts.warming_up += 1
            return None
        if self._attitude is None or mono_us - (self._attitude_us or 0) > ATTITUDE_MAX_AGE_US:
            self.counts.no_attitude += 1
            self._warn("no-attitude", f"dropped {kind}: no ATTITUDE in the last 0.5 s")
            return None
        if self._last_utime is not None and mapped.utime <= self._last_utime:
            self.counts.out_of_order += 1
            self._warn(
                "out-of-order",
                f"dropped {kind} stamped {(self._last_utime - mapped.utime) / 1e3:.1f} ms "
                "before the previous sample (header times never go backwards)",
            )
            return None
        imu = imu_from_sample(sample, self._attitude, self.calibration, mapped.utime, self._seq)
        self._last_utime = mapped.utime
        self._seq += 1
        self.counts.published += 1
        self.counts.by_type[kind] = self.counts.by_type.get(kind, 0) + 1
        return imu
