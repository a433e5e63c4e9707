"""What a simulated flight controller sends, free of any link: the drone's known motion and what
its accelerometer reads (``Motion``), the HEARTBEAT and the messages it streams at a given boot
time (``FcModel``: HIGHRES_IMU, SCALED_IMU, RAW_IMU, ATTITUDE, SYSTEM_TIME, with bad samples on
demand), packed into frames (``pack``), and frames of other dialects (``foreign_frames``).

The simulated FC on UDP (:mod:`pidrone.services.hardware.mavlink_sim_fc`) and the ``.tlog``
writer (:mod:`pidrone.services.hardware.mavlink_tlog`) both send these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import matrixpilot, test

from pidrone.services.hardware.mavlink_imu import (
    DEFAULT_RAW_SCALE,
    GRAVITY,
    INT16_MAX,
    INT16_MIN,
    RawImuScale,
    rotation_ned_frd,
)

STREAMABLE = ("HIGHRES_IMU", "SCALED_IMU", "RAW_IMU", "ATTITUDE", "SYSTEM_TIME")
AUTOPILOTS = {"ardupilot": apm.MAV_AUTOPILOT_ARDUPILOTMEGA, "px4": apm.MAV_AUTOPILOT_PX4}
HIGHRES_FIELDS_UPDATED = 0b111111  # accelerometer and gyro, x/y/z


@dataclass(frozen=True)
class Motion:
    """The simulated drone's motion and its accelerometer's errors.

    Angles are MAVLink's (FRD body in NED world, radians). ``accel_up`` is the true vertical
    acceleration (m/s², up positive): what the bridge must publish on z. ``wobble`` adds a
    ``wobble_hz`` vertical shake of that amplitude (a drone that is not still).
    ``accel_bias_frd`` is added to every accelerometer reading (what calibration removes).
    """

    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    accel_up: float = 0.0
    wobble: float = 0.0
    wobble_hz: float = 2.0
    accel_bias_frd: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_noise: float = 0.0  # m/s², σ per axis
    gyro_frd: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad/s

    def vertical_accel(self, t: float) -> float:
        return self.accel_up + self.wobble * math.sin(2 * math.pi * self.wobble_hz * t)

    def specific_force_frd(self, t: float, rng: np.random.Generator) -> np.ndarray:
        """What the accelerometer reads at boot time ``t`` s: Rᵀ (a − g⃗) in FRD, plus errors."""
        rotation = rotation_ned_frd(self.roll, self.pitch, self.yaw)
        accel_minus_gravity_ned = np.array([0.0, 0.0, -self.vertical_accel(t) - GRAVITY])
        reading = rotation.T @ accel_minus_gravity_ned + np.asarray(self.accel_bias_frd)
        if self.accel_noise > 0:
            reading = reading + rng.normal(0.0, self.accel_noise, 3)
        return reading


def _int16(value: float) -> int:
    return int(min(max(round(value), INT16_MIN), INT16_MAX))


class FcModel:
    """Builds the messages a simulated FC sends at a given boot time (µs)."""

    def __init__(
        self,
        motion: Motion,
        seed: int = 0,
        raw_scale: RawImuScale = DEFAULT_RAW_SCALE,
        autopilot: str = "ardupilot",
    ) -> None:
        if autopilot not in AUTOPILOTS:
            choices = ", ".join(AUTOPILOTS)
            raise ValueError(f"unknown autopilot {autopilot!r}; choose from {choices}")
        self.motion = motion
        self.rng = np.random.default_rng(seed)
        self.raw_scale = raw_scale
        self.autopilot = AUTOPILOTS[autopilot]
        self.mav = apm.MAVLink(None)  # an encoder only: *_encode() builds message objects

    def heartbeat(self) -> Any:
        return self.mav.heartbeat_encode(
            apm.MAV_TYPE_QUADROTOR,
            self.autopilot,
            apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            0,
            apm.MAV_STATE_STANDBY,
        )

    def message(self, name: str, boot_us: int, fault: str | None = None) -> Any:
        """``name`` at ``boot_us``; ``fault`` "nan" or "saturated" spoils an IMU sample."""
        boot_ms = (boot_us // 1000) & 0xFFFFFFFF
        motion = self.motion
        if name == "SYSTEM_TIME":
            return self.mav.system_time_encode(0, boot_ms)  # 0: no GPS, no Unix time
        if name == "ATTITUDE":
            return self.mav.attitude_encode(
                boot_ms, motion.roll, motion.pitch, motion.yaw, *motion.gyro_frd
            )
        accel = motion.specific_force_frd(boot_us / 1e6, self.rng)
        gyro = np.asarray(motion.gyro_frd, dtype=float)
        if name == "HIGHRES_IMU":
            if fault == "nan":
                accel = np.array([math.nan, accel[1], accel[2]])
            elif fault == "saturated":
                accel = np.array([accel[0], accel[1], -30.0 * GRAVITY])
            return self.mav.highres_imu_encode(
                boot_us, *accel, *gyro, *[0.0] * 3, 1013.25, 0.0, 0.0, 25.0, HIGHRES_FIELDS_UPDATED
            )
        if name == "SCALED_IMU":
            counts = [_int16(v * 1000.0 / GRAVITY) for v in accel]
            rates = [_int16(v * 1000.0) for v in gyro]
        elif name == "RAW_IMU":
            counts = [_int16(v / self.raw_scale.accel_mps2_per_lsb) for v in accel]
            rates = [_int16(v / self.raw_scale.gyro_rads_per_lsb) for v in gyro]
        else:
            raise ValueError(f"the simulated FC cannot stream {name}; it streams {STREAMABLE}")
        if fault is not None:  # integers hold no NaN: both faults sit on the ADC rail
            counts[2] = INT16_MAX
        if name == "SCALED_IMU":
            return self.mav.scaled_imu_encode(boot_ms, *counts, *rates, 0, 0, 0, 2500)
        return self.mav.raw_imu_encode(boot_us, *counts, *rates, 0, 0, 0, 0, 2500)


def pack(mav: Any, msg: Any, mavlink1: bool = False) -> bytes:
    """One frame of ``msg`` with ``mav``'s ids and sequence number (then advanced)."""
    frame = msg.pack(mav, force_mavlink1=mavlink1)
    mav.seq = (mav.seq + 1) % 256
    return frame


def foreign_frames() -> list[bytes]:
    """Frames the ardupilotmega dialect cannot read: matrixpilot's FLEXIFUNCTION_SET reuses id
    150 (SENSOR_OFFSETS there) with another CRC, and test's TEST_TYPES (id 17000) is unknown."""
    mp = matrixpilot.MAVLink(None, 1, 1)
    tt = test.MAVLink(None, 1, 1)
    scalars = dict.fromkeys(("u8", "u16", "u32", "u64", "s8", "s16", "s32", "s64", "f", "d"), 1)
    arrays = {f"{name}_array": [0, 0, 0] for name in ("u8", "u16", "u32", "u64")}
    arrays |= {f"{name}_array": [0, 0, 0] for name in ("s8", "s16", "s32", "s64", "f", "d")}
    return [
        pack(mp, mp.flexifunction_set_encode(1, 1)),
        pack(tt, tt.test_types_encode(c=b"c", s=b"text", **scalars, **arrays)),
    ]
