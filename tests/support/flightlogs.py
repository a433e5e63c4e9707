"""Small flight logs with a known vertical motion, for the tests of ``pidrone log import`` and
of the grader's real flights.

* a ``.tlog`` as a ground station records one: the simulated flight controller's HEARTBEAT,
  ATTITUDE and IMU frames (``mavlink_tlog.simulated_frames``), with DISTANCE_SENSOR,
  SCALED_PRESSURE and GLOBAL_POSITION_INT (or LOCAL_POSITION_NED) frames packed here;
* an ArduPilot DataFlash ``.bin`` packed record by record as the flight controller writes one:
  FMT records first, then IMU, ATT, RFND, BARO, XKF1 or POS and PARM records.

Both hold the same flight (``Flight``), so a test knows every value the importer must produce.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm

from pidrone.services.hardware.mavlink_fc_model import Motion, pack
from pidrone.services.hardware.mavlink_tlog import simulated_frames, write_tlog

START_UNIX_US = 1_700_000_000_000_000  # when the ground station received the first frame
BOOT_MS_START = 10_000  # the flight controller's time at the log's start
REFERENCE_ZERO = 0.30  # m: the FC's altitude zero lies this far above the rangefinder's
FIELD_ELEVATION = 120.0  # m above sea level, for the barometer
DOWNWARD, FORWARD = 25, 0  # MAV_SENSOR_ROTATION_PITCH_270, MAV_SENSOR_ROTATION_NONE


@dataclass(frozen=True)
class Flight:
    """A drone bobbing about ``height`` m above the floor, tilted and turned by constant angles
    (MAVLink's: FRD body in NED world, radians). At boot time t (s) its vertical acceleration
    is a(t) = wobble · sin ωt with ω = 2π · wobble_hz (what ``Motion`` makes the accelerometer
    read), so ż(t) = −wobble/ω · cos ωt and z(t) = height − wobble/ω² · sin ωt. The angles are
    whole centidegrees, which DataFlash's ATT holds exactly."""

    height: float = 1.0
    wobble: float = 2.0
    wobble_hz: float = 0.5
    roll: float = math.radians(3.0)
    pitch: float = math.radians(-2.0)
    yaw: float = math.radians(75.0)
    accel_bias_frd: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def omega(self) -> float:
        return 2 * math.pi * self.wobble_hz

    def z(self, t: float | np.ndarray) -> Any:
        return self.height - self.wobble / self.omega**2 * np.sin(self.omega * t)

    def z_dot(self, t: float | np.ndarray) -> Any:
        return -self.wobble / self.omega * np.cos(self.omega * t)

    def accel(self, t: float | np.ndarray) -> Any:
        return self.wobble * np.sin(self.omega * t)

    def motion(self) -> Motion:
        return Motion(
            roll=self.roll,
            pitch=self.pitch,
            yaw=self.yaw,
            wobble=self.wobble,
            wobble_hz=self.wobble_hz,
            accel_bias_frd=self.accel_bias_frd,
        )


def isa_pressure_hpa(altitude_m: float) -> float:
    """Static pressure of the ISA troposphere: p0 (1 − L h / T0)^(g M / (R L))."""
    g, molar_mass, gas_constant, lapse, t0 = 9.80665, 0.0289644, 8.314462618, 0.0065, 288.15
    return 1013.25 * (1 - lapse * altitude_m / t0) ** (g * molar_mass / (gas_constant * lapse))


def _sample_times(seconds: float, hz: float, boot_ms_start: int) -> Iterable[int]:
    """Boot times (µs) of a stream at ``hz`` over ``seconds`` from ``boot_ms_start``."""
    start_us = boot_ms_start * 1000
    return (start_us + round(k * 1e6 / hz) for k in range(round(seconds * hz)))


# -- .tlog -----------------------------------------------------------------------------------
def flight_frames(
    flight: Flight | None = None,
    seconds: float = 6.0,
    *,
    imu: str = "HIGHRES_IMU",
    imu_hz: float = 50.0,
    rangefinder_hz: float | None = 20.0,
    no_return_every: int = 10,
    range_glitches: dict[int, float] | None = None,
    baro_hz: float | None = 10.0,
    baro_noise: float = 0.0,
    reference: str | None = "GLOBAL_POSITION_INT",
    reference_hz: float = 10.0,
    boot_ms_start: int = BOOT_MS_START,
    start_unix_us: int = START_UNIX_US,
    seed: int = 0,
) -> list[tuple[int, bytes]]:
    """A flight as (receive µs, frame) records in arrival order, each received 0.5-3 ms after
    the FC sent it. The downward rangefinder is id 1; every ``no_return_every``-th of its
    readings is 0 cm: no valid return. A forward-facing one, id 0 and sent first, always reads
    2.5 m: it must be ignored. ``range_glitches`` maps the index of a downward reading to a
    wrong value it reads instead (m). ``None`` leaves a stream out."""
    flight = flight or Flight()
    records = simulated_frames(
        flight.motion(),
        seconds,
        rate_hz=imu_hz,
        imu=imu,
        start_unix_us=start_unix_us,
        boot_ms_start=boot_ms_start,
        seed=seed,
    )
    mav = apm.MAVLink(None, 1, 1)
    rng = np.random.default_rng(seed + 7)

    def stream(hz: float | None, encode: Any) -> None:
        if hz is None:
            return
        for boot_us in _sample_times(seconds, hz, boot_ms_start):
            boot_ms = (boot_us // 1000) & 0xFFFFFFFF
            for msg in encode(boot_ms, boot_us / 1e6):
                delay = int(rng.integers(500, 3001))
                records.append((start_unix_us + boot_us + delay, pack(mav, msg)))

    counter = iter(range(1 << 30))

    def distance(boot_ms: int, t: float) -> list[Any]:
        k = next(counter)
        reading = 0 if k % no_return_every == no_return_every - 1 else flight.z(t)
        reading = (range_glitches or {}).get(k, reading)
        return [
            mav.distance_sensor_encode(boot_ms, 5, 800, 250, 0, 0, FORWARD, 0),
            mav.distance_sensor_encode(boot_ms, 5, 400, round(reading * 100), 0, 1, DOWNWARD, 0),
        ]

    def pressure(boot_ms: int, t: float) -> list[Any]:
        altitude = FIELD_ELEVATION + flight.z(t) + baro_noise * rng.normal()
        return [mav.scaled_pressure_encode(boot_ms, isa_pressure_hpa(altitude), 0.0, 2500)]

    def position(boot_ms: int, t: float) -> list[Any]:
        up, climb = flight.z(t) - REFERENCE_ZERO, flight.z_dot(t)
        if reference == "LOCAL_POSITION_NED":
            return [mav.local_position_ned_encode(boot_ms, 0.0, 0.0, -up, 0.0, 0.0, -climb)]
        lat, lon, msl = 473_977_420, 85_455_940, round((FIELD_ELEVATION + up) * 1000)
        return [
            mav.global_position_int_encode(
                boot_ms, lat, lon, msl, round(up * 1000), 0, 0, round(-climb * 100), 0
            )
        ]

    stream(rangefinder_hz, distance)
    stream(baro_hz, pressure)
    stream(reference_hz if reference else None, position)
    records.sort(key=lambda record: record[0])
    return records


def flight_tlog(
    path: Path, flight: Flight | None = None, seconds: float = 6.0, **options: Any
) -> Path:
    """Write ``flight_frames(flight, seconds, **options)`` to ``path``; returns ``path``."""
    write_tlog(path, flight_frames(flight, seconds, **options))
    return path


# -- .bin (DataFlash) --------------------------------------------------------------------------
# DataFlash format characters: their struct codes, and the scale of the fixed-point ones.
DATAFLASH_STRUCT = {"B": "B", "b": "b", "h": "h", "H": "H", "i": "i", "I": "I", "f": "f",
                    "d": "d", "q": "q", "Q": "Q", "n": "4s", "N": "16s", "Z": "64s", "c": "h",
                    "C": "H", "e": "i", "E": "I", "L": "i"}  # fmt: skip
DATAFLASH_SCALE = {"c": 100, "C": 100, "e": 100, "E": 100, "L": 1e7}


class DataFlashWriter:
    """Packs DataFlash records: 0xA3 0x95, the message type, then the fields little-endian as
    the type's FMT record says. ``write`` takes values in the units DFReader returns them in
    (degrees, metres) and scales the fixed-point formats (c, C: ×100; L: ×1e7) itself."""

    FMT_TYPE = 0x80

    def __init__(self) -> None:
        self.data = bytearray()
        self.types: dict[str, tuple[int, str]] = {}
        self.define("FMT", "BBnNZ", "Type,Length,Name,Format,Columns", type_id=self.FMT_TYPE)

    def define(self, name: str, fmt: str, columns: str, type_id: int | None = None) -> None:
        type_id = 0x81 + len(self.types) - 1 if type_id is None else type_id
        length = 3 + struct.calcsize("<" + "".join(DATAFLASH_STRUCT[c] for c in fmt))
        self.types[name] = (type_id, fmt)
        fields = (type_id, length, name.encode(), fmt.encode(), columns.encode())
        self.data += bytes([0xA3, 0x95, self.FMT_TYPE]) + struct.pack("<BB4s16s64s", *fields)

    def write(self, name: str, *values: Any) -> None:
        type_id, fmt = self.types[name]
        packed = []
        for char, value in zip(fmt, values, strict=True):
            if char in DATAFLASH_SCALE:
                value = round(value * DATAFLASH_SCALE[char])
            elif isinstance(value, str):
                value = value.encode()
            packed.append(value)
        layout = "<" + "".join(DATAFLASH_STRUCT[c] for c in fmt)
        self.data += bytes([0xA3, 0x95, type_id]) + struct.pack(layout, *packed)


# Recent ArduPilot's layouts (RFND in metres; RFND_CM the older one, distance in cm).
FORMATS = {
    "PARM": ("QNff", "TimeUS,Name,Value,Default"),
    "IMU": ("QBffffffIIfBBHH", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz"),
    "ATT": ("QccccCCCCB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF"),
    "RFND": ("QBfBBb", "TimeUS,Instance,Dist,Stat,Orient,Quality"),
    "RFND_CM": ("QBCBB", "TimeUS,Instance,Dist,Stat,Orient"),
    "BARO": ("QBffcfIffB", "TimeUS,I,Alt,Press,Temp,CRt,SMS,Offset,GndTemp,Health"),
    "XKF1": ("QBccCfffffffccce", "TimeUS,C,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ,OH"),
    "NKF1": ("QBccCfffffffccce", "TimeUS,C,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ,OH"),
    "POS": ("QLLfff", "TimeUS,Lat,Lng,Alt,RelHomeAlt,RelOriginAlt"),
}
BARO_ZERO = 0.7  # m: BARO.Alt is relative to the FC's ground calibration, not to the floor


def flight_dataflash(
    flight: Flight | None = None,
    seconds: float = 6.0,
    *,
    imu_hz: float = 100.0,
    att_hz: float = 25.0,
    rangefinder: str | None = "RFND",
    rangefinder_hz: float = 20.0,
    no_return_every: int = 10,
    baro_hz: float | None = 10.0,
    reference: str | tuple[str, ...] | None = "XKF1",
    reference_hz: float = 10.0,
    params: dict[str, float] | None = None,
    boot_ms_start: int = BOOT_MS_START,
    seed: int = 0,
) -> bytes:
    """The bytes of a DataFlash log of ``flight``. A second IMU (I = 1), a second EKF core
    (C = 1) and a forward rangefinder (instance 0, Orient 0) write nonsense, each just before
    the record it must not be taken for. The downward rangefinder is instance 1 (its band:
    RNGFND2_MIN/_MAX); every ``no_return_every``-th of its records has Stat NoData.
    ``reference`` names XKF1, NKF1 (the same layout and values) or POS, or a tuple of them."""
    flight = flight or Flight()
    if params is None:
        params = {"RNGFND1_MIN": 0.2, "RNGFND1_MAX": 12.0, "RNGFND2_MIN": 0.05, "RNGFND2_MAX": 4.0}
    writer = DataFlashWriter()
    kinds = ["PARM", "IMU", "ATT", *([rangefinder] if rangefinder else []), "BARO"]
    references = (reference,) if isinstance(reference, str) else reference or ()
    for name in (*kinds, *references):
        fmt, columns = FORMATS[name]
        writer.define(name.removesuffix("_CM"), fmt, columns)
    rng = np.random.default_rng(seed)
    motion = flight.motion()
    roll, pitch = math.degrees(flight.roll), math.degrees(flight.pitch)
    yaw = math.degrees(flight.yaw) % 360.0
    start_us = boot_ms_start * 1000
    rows: list[tuple[int, int, str, tuple[Any, ...]]] = []  # (time, order, type, values)
    for order, (name, value) in enumerate(params.items()):
        rows.append((start_us - 1000, order, "PARM", (start_us - 1000, name, value, value)))

    def add(hz: float | None, name: str, make: Any) -> None:
        if hz is not None:
            for boot_us in _sample_times(seconds, hz, boot_ms_start):
                for values in make(boot_us, boot_us / 1e6):
                    rows.append((boot_us, len(rows), name, (boot_us, *values)))

    def imu(boot_us: int, t: float) -> list[tuple[Any, ...]]:
        accel = motion.specific_force_frd(t, rng)
        health = (0, 0, 25.0, 1, 1, 400, 400)
        return [(1, 0.0, 0.0, 0.0, 0.0, 0.0, 9.0, *health), (0, 0.0, 0.0, 0.0, *accel, *health)]

    def att(boot_us: int, t: float) -> list[tuple[Any, ...]]:
        return [(roll, roll, pitch, pitch, yaw, yaw, 0.0, 0.0, 3)]

    counter = iter(range(1 << 30))

    def rfnd(boot_us: int, t: float) -> list[tuple[Any, ...]]:
        no_return = next(counter) % no_return_every == no_return_every - 1
        forward = (0, 5.0, 4, FORWARD)
        down = (1, 0.0 if no_return else flight.z(t), 1 if no_return else 4, DOWNWARD)
        if rangefinder == "RFND":
            return [(*forward, 100), (*down, 100)]
        return [forward, down]

    def baro(boot_us: int, t: float) -> list[tuple[Any, ...]]:
        altitude = flight.z(t) + BARO_ZERO
        return [(0, altitude, 100 * isa_pressure_hpa(FIELD_ELEVATION + altitude), 25.0, 0.0,
                 boot_us // 1000, 0.0, 25.0, 1)]  # fmt: skip

    def xkf1(boot_us: int, t: float) -> list[tuple[Any, ...]]:
        down, descent = -(flight.z(t) - REFERENCE_ZERO), -flight.z_dot(t)
        angles = (roll, pitch, yaw)
        rest = (0.0, 0.0, 0.0, 0)  # GX, GY, GZ, OH
        return [
            (1, *angles, 0.0, 0.0, 99.0, 0.0, 0.0, 0.0, -99.0, *rest),
            (0, *angles, 0.0, 0.0, descent, 0.0, 0.0, 0.0, down, *rest),
        ]

    def pos(boot_us: int, t: float) -> list[tuple[Any, ...]]:
        up = flight.z(t) - REFERENCE_ZERO
        return [(47.397742, 8.545594, FIELD_ELEVATION + up, up, up)]

    add(imu_hz, "IMU", imu)
    add(att_hz, "ATT", att)
    if rangefinder:
        add(rangefinder_hz, "RFND", rfnd)
    add(baro_hz, "BARO", baro)
    for name in references:
        add(reference_hz, name, pos if name == "POS" else xkf1)
    for _, _, name, values in sorted(rows):
        writer.write(name, *values)
    return bytes(writer.data)


def flight_bin(
    path: Path, flight: Flight | None = None, seconds: float = 6.0, **options: Any
) -> Path:
    """Write ``flight_dataflash(flight, seconds, **options)`` to ``path``; returns ``path``."""
    path.write_bytes(flight_dataflash(flight, seconds, **options))
    return path


def insert_garbage(path: Path, at: float = 0.5, garbage: bytes = bytes(range(7, 60))) -> None:
    """Put ``garbage`` into the file at ``at`` (a fraction of its length): corruption in the
    middle of a log, as a bad SD card or a dropped radio packet leaves."""
    data = path.read_bytes()
    cut = int(len(data) * at)
    path.write_bytes(data[:cut] + garbage + data[cut:])
