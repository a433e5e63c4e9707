"""A sample flight from the simulated flight controller, as the two logs a real one leaves: a
telemetry log (``.tlog``, what a ground station records over MAVLink) and a DataFlash log
(``.bin``, what ArduPilot writes to its SD card), for trying ``pidrone log import`` without a
drone (``pidrone sim-fc --write-tlog F.tlog``, ``--write-bin F.bin``;
``course_docs/samples/`` holds a pair).

The drone hovers ``HOVER_M`` above the floor with the simulated FC's ``Motion``: a vertical
acceleration a(t) = a₀ + A sin ωt (``accel_up``, ``wobble`` at ``wobble_hz``) makes its height
z(t) = HOVER_M + a₀t²/2 − A/ω² sin ωt. The logs hold what ``log import`` reads: the IMU and attitude
(HIGHRES_IMU and ATTITUDE from the simulated FC; IMU and ATT), a downward rangefinder with a
reading in ten that has no return (DISTANCE_SENSOR; RFND), the barometer (SCALED_PRESSURE;
BARO) and the flight controller's own altitude estimate (GLOBAL_POSITION_INT; XKF1). The same
arguments give the same bytes.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm

from pidrone.services.hardware.mavlink_fc_model import Motion, pack
from pidrone.services.hardware.mavlink_tlog import simulated_frames, write_tlog

HOVER_M = 0.6  # height above the floor
START_UNIX_US = 1_700_000_000_000_000  # when the ground station received the first frame
BOOT_MS_START = 10_000  # the flight controller's clock at the log's start
FIELD_ELEVATION_M = 120.0  # above sea level, for the barometer
REFERENCE_ZERO_M = 0.3  # the FC's altitude zero lies this far above the rangefinder's
DOWNWARD = 25  # MAV_SENSOR_ROTATION_PITCH_270
NO_RETURN_EVERY = 10
IMU_HZ, RANGE_HZ, SLOW_HZ = 30.0, 20.0, 10.0  # IMU and attitude; rangefinder; baro, estimate


def height(motion: Motion, t: float) -> float:
    omega = 2 * math.pi * motion.wobble_hz
    return HOVER_M - motion.wobble / omega**2 * math.sin(omega * t) + motion.accel_up * t * t / 2


def climb(motion: Motion, t: float) -> float:
    omega = 2 * math.pi * motion.wobble_hz
    return -motion.wobble / omega * math.cos(omega * t) + motion.accel_up * t


def isa_pressure_hpa(altitude_m: float) -> float:
    """Static pressure of the ISA troposphere: p0 (1 − L h / T0)^(g M / (R L))."""
    g, molar_mass, gas_constant, lapse, t0 = 9.80665, 0.0289644, 8.314462618, 0.0065, 288.15
    return 1013.25 * (1 - lapse * altitude_m / t0) ** (g * molar_mass / (gas_constant * lapse))


def _times(seconds: float, hz: float) -> Iterable[int]:
    """Boot times (µs) of a stream at ``hz``."""
    return (BOOT_MS_START * 1000 + round(k * 1e6 / hz) for k in range(round(seconds * hz)))


# -- .tlog -----------------------------------------------------------------------------------
def tlog_records(
    motion: Motion, seconds: float, seed: int = 0, range_noise_m: float = 0.0
) -> list[tuple[int, bytes]]:
    """(receive µs, frame) in arrival order, each received 0.5-3 ms after it was sent."""
    records = simulated_frames(
        motion,
        seconds,
        rate_hz=IMU_HZ,
        start_unix_us=START_UNIX_US,
        boot_ms_start=BOOT_MS_START,
        seed=seed,
    )
    mav = apm.MAVLink(None, 1, 1)
    rng = np.random.default_rng(seed + 7)

    def stream(hz: float, make: Callable[[int, float, int], Any]) -> None:
        for k, boot_us in enumerate(_times(seconds, hz)):
            msg = make((boot_us // 1000) & 0xFFFFFFFF, boot_us / 1e6, k)
            delay = int(rng.integers(500, 3001))
            records.append((START_UNIX_US + boot_us + delay, pack(mav, msg)))

    noise = np.random.default_rng(seed + 11)

    def distance(boot_ms: int, t: float, k: int) -> Any:
        reading = height(motion, t) + range_noise_m * noise.normal()
        cm = 0 if k % NO_RETURN_EVERY == NO_RETURN_EVERY - 1 else max(1, round(reading * 100))
        return mav.distance_sensor_encode(boot_ms, 5, 400, cm, 0, 1, DOWNWARD, 0)

    def pressure(boot_ms: int, t: float, _k: int) -> Any:
        hpa = isa_pressure_hpa(FIELD_ELEVATION_M + height(motion, t))
        return mav.scaled_pressure_encode(boot_ms, hpa, 0.0, 2500)

    def position(boot_ms: int, t: float, _k: int) -> Any:
        up = height(motion, t) - REFERENCE_ZERO_M
        msl = round((FIELD_ELEVATION_M + up) * 1000)
        vz = round(-climb(motion, t) * 100)
        return mav.global_position_int_encode(
            boot_ms, 473_977_420, 85_455_940, msl, round(up * 1000), 0, 0, vz, 0
        )

    stream(RANGE_HZ, distance)
    stream(SLOW_HZ, pressure)
    stream(SLOW_HZ, position)
    records.sort(key=lambda record: record[0])
    return records


def write_sample_tlog(
    path: Path, motion: Motion, seconds: float, seed: int = 0, range_noise_m: float = 0.0
) -> int:
    """The sample flight as a ``.tlog``; returns its frames."""
    return write_tlog(path, tlog_records(motion, seconds, seed, range_noise_m))


# -- .bin (DataFlash) ------------------------------------------------------------------------
# DataFlash format characters: their struct codes, and the scale of the fixed-point ones.
DATAFLASH_STRUCT = {"B": "B", "b": "b", "H": "H", "I": "I", "f": "f", "Q": "Q", "n": "4s",
                    "N": "16s", "Z": "64s", "c": "h", "C": "H", "e": "i"}  # fmt: skip
DATAFLASH_SCALE = {"c": 100, "C": 100, "e": 100}
FORMATS = {  # ArduPilot's own layouts
    "PARM": ("QNff", "TimeUS,Name,Value,Default"),
    "IMU": ("QBffffffIIfBBHH", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz"),
    "ATT": ("QccccCCCCB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF"),
    "RFND": ("QBfBBb", "TimeUS,Instance,Dist,Stat,Orient,Quality"),
    "BARO": ("QBffcfIffB", "TimeUS,I,Alt,Press,Temp,CRt,SMS,Offset,GndTemp,Health"),
    "XKF1": ("QBccCfffffffccce", "TimeUS,C,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ,OH"),
}
FMT_TYPE = 0x80
BARO_ZERO_M = 0.2  # BARO.Alt is relative to the FC's ground calibration, not to the floor


class DataFlash:
    """Packs DataFlash records: 0xA3 0x95, the message type, the fields little-endian as the
    type's FMT record says; values in DFReader's units, fixed-point ones scaled here."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.types: dict[str, tuple[int, str]] = {}
        self.define("FMT", "BBnNZ", "Type,Length,Name,Format,Columns", FMT_TYPE)

    def define(self, name: str, fmt: str, columns: str, type_id: int | None = None) -> None:
        type_id = 0x81 + len(self.types) - 1 if type_id is None else type_id
        length = 3 + struct.calcsize("<" + "".join(DATAFLASH_STRUCT[c] for c in fmt))
        self.types[name] = (type_id, fmt)
        fields = (type_id, length, name.encode(), fmt.encode(), columns.encode())
        self.data += bytes([0xA3, 0x95, FMT_TYPE]) + struct.pack("<BB4s16s64s", *fields)

    def write(self, name: str, *values: Any) -> None:
        type_id, fmt = self.types[name]
        packed = [
            round(v * DATAFLASH_SCALE[c])
            if c in DATAFLASH_SCALE
            else (v.encode() if isinstance(v, str) else v)
            for c, v in zip(fmt, values, strict=True)
        ]
        layout = "<" + "".join(DATAFLASH_STRUCT[c] for c in fmt)
        self.data += bytes([0xA3, 0x95, type_id]) + struct.pack(layout, *packed)


def dataflash_bytes(
    motion: Motion, seconds: float, seed: int = 0, range_noise_m: float = 0.0
) -> bytes:
    """The sample flight as the bytes of a DataFlash log."""
    writer = DataFlash()
    for name, (fmt, columns) in FORMATS.items():
        writer.define(name, fmt, columns)
    rng = np.random.default_rng(seed)
    roll, pitch = math.degrees(motion.roll), math.degrees(motion.pitch)
    yaw = math.degrees(motion.yaw) % 360.0
    start_us = BOOT_MS_START * 1000
    rows: list[tuple[int, int, str, tuple[Any, ...]]] = []
    params = {"RNGFND1_MIN": 0.05, "RNGFND1_MAX": 4.0}
    for order, (name, value) in enumerate(params.items()):
        rows.append((start_us - 1000, order, "PARM", (start_us - 1000, name, value, value)))

    def add(hz: float, name: str, make: Callable[[int, float, int], tuple[Any, ...]]) -> None:
        for k, boot_us in enumerate(_times(seconds, hz)):
            rows.append((boot_us, len(rows), name, (boot_us, *make(boot_us, boot_us / 1e6, k))))

    def imu(_us: int, t: float, _k: int) -> tuple[Any, ...]:
        accel = motion.specific_force_frd(t, rng)
        return (0, 0.0, 0.0, 0.0, *accel, 0, 0, 25.0, 1, 1, 400, 400)

    noise = np.random.default_rng(seed + 11)

    def rfnd(_us: int, t: float, k: int) -> tuple[Any, ...]:
        no_return = k % NO_RETURN_EVERY == NO_RETURN_EVERY - 1
        reading = max(0.01, height(motion, t) + range_noise_m * noise.normal())
        return (0, 0.0 if no_return else reading, 1 if no_return else 4, DOWNWARD, 100)

    def baro(us: int, t: float, _k: int) -> tuple[Any, ...]:
        altitude = height(motion, t) + BARO_ZERO_M
        pascal = 100 * isa_pressure_hpa(FIELD_ELEVATION_M + altitude)
        return (0, altitude, pascal, 25.0, 0.0, us // 1000, 0.0, 25.0, 1)

    def xkf1(_us: int, t: float, _k: int) -> tuple[Any, ...]:
        down, descent = -(height(motion, t) - REFERENCE_ZERO_M), -climb(motion, t)
        return (0, roll, pitch, yaw, 0.0, 0.0, descent, 0.0, 0.0, 0.0, down, 0.0, 0.0, 0.0, 0)

    add(2 * IMU_HZ, "IMU", imu)
    add(IMU_HZ, "ATT", lambda *_: (roll, roll, pitch, pitch, yaw, yaw, 0.0, 0.0, 3))
    add(RANGE_HZ, "RFND", rfnd)
    add(SLOW_HZ, "BARO", baro)
    add(SLOW_HZ, "XKF1", xkf1)
    for _, _, name, values in sorted(rows):
        writer.write(name, *values)
    return bytes(writer.data)


def write_sample_bin(
    path: Path, motion: Motion, seconds: float, seed: int = 0, range_noise_m: float = 0.0
) -> int:
    """The sample flight as a ``.bin``; returns its size in bytes."""
    data = dataflash_bytes(motion, seconds, seed, range_noise_m)
    path.write_bytes(data)
    return len(data)
