"""The reader of a MAVLink telemetry log (``.tlog``: what QGroundControl and MAVProxy
record): the flight controller's readings as a ``FlightSeries``, each stamped on its own
clock, corrupt frames skipped and counted."""

from __future__ import annotations

import os
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pidrone.services.hardware.mavlink_imu import (
    ATTITUDE,
    BOOT_MS_WRAP_US,
    IMU_TYPES,
    BadSample,
    attitude_angles,
    body_sample,
    imu_instance,
)
from pidrone.services.hardware.mavlink_link import DEFAULT_DIALECT
from pidrone.services.tools.flightlog.series import (
    DOWNWARD,
    TLOG,
    FlightSeries,
    LogImportError,
    RangeReading,
    Reference,
    check_finite,
)
from pidrone.services.tools.flightlog.timeline import FcTimeline, TimeOutOfLine

MAVLINK_INVALID_SIGNAL = 1  # DISTANCE_SENSOR.signal_quality: 0 unknown, 1 invalid, 100 perfect
TLOG_REFERENCES = ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED")

# The ISA troposphere: h = T0/L · (1 − (p/p0)^(R·L/(g·M))).
ISA_SEA_LEVEL_HPA = 1013.25
ISA_T0_K = 288.15
ISA_LAPSE_K_PER_M = 0.0065
ISA_EXPONENT = 8.314462618 * ISA_LAPSE_K_PER_M / (9.80665 * 0.0289644)
PRESSURE_BAND_HPA = (100.0, 1200.0)  # outside it a reading is a fault


def pressure_altitude(press_hpa: float) -> float:
    """Altitude (m) of a static pressure (hPa) in the ISA troposphere (15 °C at sea level)."""
    return ISA_T0_K / ISA_LAPSE_K_PER_M * (1.0 - (press_hpa / ISA_SEA_LEVEL_HPA) ** ISA_EXPONENT)


class _TlogSource:
    """The messages of one MAVLink system and component, on that sender's own clock."""

    def __init__(self) -> None:
        self.timeline = FcTimeline()
        self.series = FlightSeries(TLOG, reference_order=TLOG_REFERENCES)

    @property
    def imu_count(self) -> int:
        return sum(map(len, self.series.imu.values()))

    def take(self, msg: Any, arrival_us: int) -> None:
        """Read one message (``used`` counts those taken, not a second IMU's or sensor's)."""
        kind = msg.get_type()
        handler = _TLOG_HANDLERS.get(kind)
        if handler is None:
            return
        try:
            used = handler(self, msg, arrival_us)
        except TimeOutOfLine:
            return  # counted by the time line
        except BadSample:
            self.series.stats.bad_samples += 1
            return
        if used:
            self.series.used[kind] += 1

    def _boot_time(self, msg: Any, arrival_us: int) -> int:
        return self.timeline.stamp(int(msg.time_boot_ms) * 1000, BOOT_MS_WRAP_US, arrival_us)

    def imu(self, msg: Any, arrival_us: int) -> bool:
        if imu_instance(msg) != 0:
            return False  # a second IMU
        sample = body_sample(msg)
        utime = self.timeline.stamp(sample.fc_time_us, sample.wrap_us, arrival_us)
        self.series.imu.setdefault(sample.kind, []).append((utime, sample))
        return True

    def attitude(self, msg: Any, arrival_us: int) -> bool:
        angles = attitude_angles(msg)
        self.series.attitude.append((self._boot_time(msg, arrival_us), angles))
        return True

    def distance_sensor(self, msg: Any, arrival_us: int) -> bool:
        if msg.orientation != DOWNWARD:
            return False
        distance = msg.current_distance / 100.0  # cm
        low, high = msg.min_distance / 100.0, msg.max_distance / 100.0
        quality = getattr(msg, "signal_quality", 0)  # a MAVLink 2 extension
        valid = low <= distance <= high and quality != MAVLINK_INVALID_SIGNAL
        reading = RangeReading(self._boot_time(msg, arrival_us), distance, low, high, valid)
        self.series.rangefinders.setdefault(int(msg.id), []).append(reading)
        self.series.rangefinder_message = "DISTANCE_SENSOR"
        return True

    def scaled_pressure(self, msg: Any, arrival_us: int) -> bool:
        press = float(msg.press_abs)
        check_finite("SCALED_PRESSURE", press)
        if not PRESSURE_BAND_HPA[0] < press < PRESSURE_BAND_HPA[1]:
            raise BadSample(f"SCALED_PRESSURE press_abs {press} hPa is not an air pressure")
        self.series.baro.append((self._boot_time(msg, arrival_us), pressure_altitude(press)))
        self.series.baro_message = "SCALED_PRESSURE (press_abs, standard atmosphere)"
        return True

    def global_position(self, msg: Any, arrival_us: int) -> bool:
        z, z_dot = msg.relative_alt / 1000.0, -msg.vz / 100.0  # mm up; cm/s down
        self._reference("GLOBAL_POSITION_INT", self._boot_time(msg, arrival_us), z, z_dot)
        return True

    def local_position(self, msg: Any, arrival_us: int) -> bool:
        z, z_dot = -float(msg.z), -float(msg.vz)  # NED: m and m/s down
        check_finite("LOCAL_POSITION_NED", z, z_dot)
        self._reference("LOCAL_POSITION_NED", self._boot_time(msg, arrival_us), z, z_dot)
        return True

    def _reference(self, name: str, utime: int, z: float, z_dot: float | None) -> None:
        self.series.references.setdefault(name, []).append(Reference(utime, z, z_dot))


_TLOG_HANDLERS: dict[str, Callable[[_TlogSource, Any, int], bool]] = {
    **dict.fromkeys(IMU_TYPES, _TlogSource.imu),
    ATTITUDE: _TlogSource.attitude,
    "DISTANCE_SENSOR": _TlogSource.distance_sensor,
    "SCALED_PRESSURE": _TlogSource.scaled_pressure,
    "GLOBAL_POSITION_INT": _TlogSource.global_position,
    "LOCAL_POSITION_NED": _TlogSource.local_position,
}


def _open_tlog(path: Path) -> Any:
    """pymavlink's reader of a ``.tlog``, taken directly: ``mavlink_connection`` picks a reader
    by the file's name (and executes files under a folder called ``bin``)."""
    os.environ["MAVLINK20"] = "1"  # parse MAVLink 2 and 1 frames alike
    # Lazy: mavutil picks MAVLink 1 or 2 from $MAVLINK20 as it loads, and takes ~0.5 s.
    from pymavlink import mavutil

    mavutil.set_dialect(DEFAULT_DIALECT)
    try:
        return mavutil.mavlogfile(str(path), robust_parsing=True)
    except OSError as exc:
        raise LogImportError(f"cannot read {path}: {exc.strerror or exc}") from None


def read_tlog(path: Path) -> FlightSeries:
    """A ``.tlog``'s readings from the flight controller: the MAVLink system and component that
    sends the most IMU messages (a ground station's or a companion's messages are not its)."""
    conn = _open_tlog(path)
    sources: dict[tuple[int, int], _TlogSource] = {}
    frames = corrupt = unknown = 0
    try:
        while True:
            try:
                msg = conn.recv_msg()
            except (OSError, struct.error) as exc:
                raise LogImportError(f"cannot read {path}: {exc}") from None
            if msg is None:
                break
            frames += 1
            kind = msg.get_type()
            if kind == "BAD_DATA":
                corrupt += 1
                continue
            if kind.startswith("UNKNOWN_"):
                unknown += 1
                continue
            if kind in _TLOG_HANDLERS:
                sender = (msg.get_srcSystem(), msg.get_srcComponent())
                source = sources.setdefault(sender, _TlogSource())
                source.take(msg, round(msg._timestamp * 1e6))
    finally:
        conn.close()
    if frames == corrupt:
        raise LogImportError(
            f"{path} holds no MAVLink frames ({corrupt} corrupt): is it a telemetry log?"
        )
    if not sources:
        return FlightSeries(TLOG)  # frames, but none of ours: the IMU check says what lacks
    sender, chosen = max(
        sources.items(), key=lambda item: (item[1].imu_count, -item[0][0], -item[0][1])
    )
    series = chosen.series
    series.stats.corrupt_frames, series.stats.unknown_frames = corrupt, unknown
    series.stats.other_sources = sum(
        sum(source.series.used.values()) for source in sources.values() if source is not chosen
    )
    series.reboots = chosen.timeline.reboots
    series.stats.out_of_line = chosen.timeline.out_of_line
    if len(sources) > 1:
        series.notes.append(f"read MAVLink system {sender[0]}, component {sender[1]}")
    return series
