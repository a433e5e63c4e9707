"""The drone's downward range sensor, published as range_t on pidrone/<drone>/sensor/range at
--rate Hz (default 30, as the original PiDrone ToF node).

Backends (--backend):
  vl53l0x  ST VL53L0X time-of-flight sensor on I2C bus --bus (1: /dev/i2c-1) at --address
           (0x29); valid 0.05-1.2 m
  analog   Sharp GP2Y0A21YK0F IR sensor through an ADS1115 ADC at --adc-address (0x48), input
           --adc-channel (0: AIN0); valid 0.10-0.80 m
  sim      the vl53l0x driver talking to a simulated chip on a fake I2C bus, its target
           following a simulator --profile; no hardware, and no ground truth published
  replay   the range_t messages of a recorded log (--log, from `pidrone record`), published
           again at their recorded pace

What it publishes:
  header   utime is the drone clock when the reading was taken; seq counts readings
  band     min_range / max_range are the sensor's valid band. A reading with no valid return
           (nothing in view, too far, a sensor error, an ambiguous IR voltage) is published as
           8.19 m, outside the band, so that consumers drop it instead of taking it for a height
  tilt     with --tilt-compensation auto, while the IMU orientation is known (an imu_t on
           sensor/imu at most 0.2 s old) a valid reading becomes a height,
           range * cos(roll) * cos(pitch), marked frame_id "range_vertical"; otherwise it stays
           the slant range, "range_sensor". Only this driver compensates: estimators never do
  noise    --variance V adds N(0, V) m² to every valid reading (after tilt compensation), as
           the original ToF node's option did, to give the filter a harder job; --seed repeats it

A sensor that does not answer (no /dev/i2c-N, no permission, unplugged, I/O errors) gets one
rate-limited log line and is retried with back-off (0.1 s doubling to 2 s), then initialised
again when it answers. While it answers, the service holds the liveliness token
pidrone/<drone>/device/vl53l0x (or .../ads1115), so a sensor lost mid-flight shows on the bus.

examples:
  pidrone run ir_driver                                   # the VL53L0X on /dev/i2c-1
  pidrone run ir_driver --backend analog --adc-channel 0
  pidrone run ir_driver --backend sim --profile up-down --variance 0.0005 --seed 1
  pidrone run ir_driver --backend replay --log flight.lcmlog --tilt-compensation off
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import math
import sys
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import numpy as np
from smbus2 import SMBus

from pidrone.interfaces import Node, codec, imu_t, range_t
from pidrone.interfaces.eventlog import EventLogError, read_events
from pidrone.interfaces.keys import parse
from pidrone.services import runner, simulator
from pidrone.services.hardware import ads1115, vl53l0x
from pidrone.services.hardware.fake_i2c import FakeI2CBus, SimulatedVL53L0X
from pidrone.services.hardware.vl53l0x import DeviceError

SERVICE_NAME = "ir_driver"
BACKENDS = ("vl53l0x", "analog", "sim", "replay")
DEFAULT_RATE_HZ = 30.0

# What the original PiDrone ToF node (pidrone_pkg, scripts/tof_node.py) did with readings that
# have no return: nothing special. It published every reading as distance_mm / 1000 with
# min_range 0.05 and max_range 1.2 m, so "no target" went out as the chip's 8190 mm code, i.e.
# 8.19 m (its docstring quotes 8.0 for the library it used), leaving it to consumers to drop
# values outside [min_range, max_range], as ROS's Range message asks. Its --variance noise was
# added to every reading, out-of-range ones included. This driver keeps that convention (an
# out-of-band value, 8.19 m for every backend) but adds noise and tilt compensation to valid
# readings only, so nothing can turn "no return" into a plausible height.
NO_RETURN_M = vl53l0x.OUT_OF_RANGE_MM / 1000
FRAME_SENSOR = "range_sensor"  # the slant range along the sensor's axis
FRAME_VERTICAL = "range_vertical"  # tilt-compensated: height above the floor
ORIENTATION_MAX_AGE_S = 0.2
BACKOFF_FIRST_S = 0.1
BACKOFF_MAX_S = 2.0
# The simulated chip ranges a little faster than the loop reads it, so that under virtual time
# (where polling cannot wait for a result) one is always ready at a tick.
SIM_MEASUREMENT_PERIOD_S = 0.030

# What a sensor that is absent, unplugged, stuck (TimeoutError) or not ours raises.
LINK_ERRORS = (OSError, DeviceError)


def sleep_on_node_clock(node: Node, seconds: float) -> None:
    """Sleep on the node's clock: wall time when live, virtual time in a replay (where it also
    delivers whatever falls due meanwhile). Returns early when the node shuts down."""
    if seconds > 0:
        node.rate(1.0 / seconds).sleep()


@dataclass(frozen=True)
class RangeReading:
    """One reading as a source produced it: metres, with the sensor's valid band."""

    range_m: float
    min_range: float
    max_range: float
    vertical: bool = False  # already tilt-compensated (a replayed "range_vertical" reading)

    @property
    def in_band(self) -> bool:
        return math.isfinite(self.range_m) and self.min_range <= self.range_m <= self.max_range

    def out_of_band_value(self) -> float:
        """What to publish for "no valid return": 8.19 m, or above the band if that is wider."""
        return NO_RETURN_M if self.max_range < NO_RETURN_M else self.max_range + 1.0


# -- tilt compensation and publishing --------------------------------------------------------
class TiltCompensation:
    """The latest attitude from the IMU, as the factor cos(roll)·cos(pitch).

    ``imu_t.orientation`` is a unit quaternion (w, x, y, z), body to world. The sensor looks
    along the body's -z axis, so the height is the range times the world-z component of the
    body z axis, R[2][2] = w² - x² - y² + z² = cos(roll)·cos(pitch). Freshness is judged by when
    the IMU message arrived on this node's clock, so an IMU stamped on another clock (the
    flight controller's) still works.
    """

    def __init__(self, node: Node, max_age_s: float = ORIENTATION_MAX_AGE_S) -> None:
        self.node = node
        self.max_age_s = max_age_s
        # (factor, arrival time): one tuple, replaced whole, so the reader never sees a mix.
        self._latest: tuple[float, float] | None = None
        node.subscribe(node.keys.imu, imu_t, self._on_imu)

    def _on_imu(self, msg: imu_t) -> None:
        w, x, y, z = msg.orientation
        norm2 = w * w + x * x + y * y + z * z
        if not (math.isfinite(norm2) and norm2 > 1e-6):
            self.node.warn.warning(
                "tilt:orientation",
                f"ignored an IMU orientation that is not a rotation: {list(msg.orientation)}",
            )
            return
        self._latest = ((w * w - x * x - y * y + z * z) / norm2, self.node.now())

    def factor(self, now: float) -> float | None:
        """cos(roll)·cos(pitch) if an orientation at most ``max_age_s`` old is known."""
        latest = self._latest
        if latest is None or now - latest[1] > self.max_age_s:
            return None
        return latest[0]


class RangePublisher:
    """Turns readings into ``range_t``: header, tilt compensation, noise; never NaN or inf."""

    def __init__(
        self,
        node: Node,
        tilt: TiltCompensation | None = None,
        variance_m2: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.node = node
        self.tilt = tilt
        self.variance_m2 = variance_m2
        self._noise_std = math.sqrt(variance_m2)
        self._rng = rng if rng is not None else np.random.default_rng()
        self._pub = node.publisher(node.keys.range, range_t)
        self.published = 0

    def describe(self) -> str:
        tilt = "tilt compensation auto" if self.tilt is not None else "tilt compensation off"
        return f"{tilt}, variance {self.variance_m2:g} m²"

    def message(self, reading: RangeReading, utime: int) -> range_t:
        msg = range_t()
        msg.header.utime = int(utime)
        msg.header.seq = self.published & 0x7FFFFFFF
        msg.min_range, msg.max_range = reading.min_range, reading.max_range
        value, frame = reading.range_m, FRAME_SENSOR
        if reading.in_band:
            valid = True
            if reading.vertical:
                frame = FRAME_VERTICAL
            elif self.tilt is not None and (factor := self.tilt.factor(utime / 1e6)) is not None:
                if factor > 0.0:
                    value, frame = value * factor, FRAME_VERTICAL
                else:  # the sensor faces away from the floor: what it sees is no height
                    value, valid = reading.out_of_band_value(), False
            if valid and self._noise_std:
                value += self._noise_std * float(self._rng.standard_normal())
        if not math.isfinite(value):
            value, frame = reading.out_of_band_value(), FRAME_SENSOR
        msg.range, msg.header.frame_id = value, frame
        return msg

    def publish(self, reading: RangeReading, utime: int) -> range_t:
        msg = self.message(reading, utime)
        self._pub.publish(msg)
        self.published += 1
        return msg


# -- I2C sources ------------------------------------------------------------------------------
BusOpener = Callable[[], Any]  # returns an smbus2.SMBus-like object


def smbus_opener(bus_number: int) -> BusOpener:
    return lambda: SMBus(bus_number)


class I2CSource(ABC):
    """A sensor on an I2C bus: ``open()`` opens the bus and brings the chip up, ``read()``
    gives one reading, ``close()`` lets the bus go. Errors are ``OSError`` or ``DeviceError``."""

    device: str  # the name in pidrone/<drone>/device/<device>
    min_range: float
    max_range: float

    def __init__(self, open_bus: BusOpener, bus_label: str, address: int, label: str) -> None:
        self._open_bus = open_bus
        self.bus_label = bus_label
        self.address = address
        self.label = label
        self._bus: Any = None

    def open(self) -> None:
        bus = self._open_bus()
        try:
            self._start(bus)
        except BaseException:
            self._close_quietly(bus)
            raise
        self._bus = bus

    def close(self) -> None:
        if self._bus is not None:
            self._close_quietly(self._bus)
            self._bus = None

    @staticmethod
    def _close_quietly(bus: Any) -> None:
        with contextlib.suppress(OSError):  # a bus that is gone cannot be closed any further
            bus.close()

    def explain(self, exc: BaseException) -> str:
        """One line on what went wrong and what to check."""
        if isinstance(exc, FileNotFoundError):
            return f"no I2C bus {self.bus_label} (is I2C enabled? raspi-config > Interfaces)"
        if isinstance(exc, PermissionError):
            return f"no permission to open {self.bus_label} (add the user to the 'i2c' group)"
        if isinstance(exc, OSError) and exc.errno in (errno.EREMOTEIO, errno.ENXIO):
            return (
                f"nothing answers at 0x{self.address:02x} on {self.bus_label} "
                "(is the sensor wired and powered?)"
            )
        if isinstance(exc, OSError) and exc.strerror:
            return f"I2C error at 0x{self.address:02x} on {self.bus_label}: {exc.strerror}"
        return str(exc)

    @abstractmethod
    def _start(self, bus: Any) -> None: ...

    @abstractmethod
    def read(self) -> RangeReading: ...


class Vl53l0xSource(I2CSource):
    device = "vl53l0x"
    min_range = vl53l0x.MIN_RANGE_M
    max_range = vl53l0x.MAX_RANGE_M

    def _start(self, bus: Any) -> None:
        self._sensor = vl53l0x.VL53L0X(bus, self.address)
        self._sensor.init()

    def read(self) -> RangeReading:
        sample = self._sensor.read()
        value = sample.distance_m if sample.valid else NO_RETURN_M
        return RangeReading(value, self.min_range, self.max_range)


class AnalogSource(I2CSource):
    device = "ads1115"
    min_range = ads1115.SHARP_MIN_RANGE_M
    max_range = ads1115.SHARP_MAX_RANGE_M

    def __init__(
        self, open_bus: BusOpener, bus_label: str, address: int, channel: int, label: str
    ) -> None:
        super().__init__(open_bus, bus_label, address, label)
        self.channel = channel

    def _start(self, bus: Any) -> None:
        self._adc = ads1115.ADS1115(bus, self.address)
        self._adc.read_config()  # the ADS1115 has no id register: that it answers is the check

    def read(self) -> RangeReading:
        distance = ads1115.sharp_distance_m(self._adc.read_voltage(self.channel))
        value = distance if distance is not None else NO_RETURN_M
        return RangeReading(value, self.min_range, self.max_range)


def simulated_chip(
    node: Node, profile: str, rng: np.random.Generator, rate_hz: float, address: int
) -> SimulatedVL53L0X:
    """A VL53L0X looking at the floor from the height of a simulator profile (IR dropouts of
    the ``ir-dropout`` profile read as "no target"), on the node's clock."""
    config = simulator.SimConfig(profile=profile, duration=None)
    trajectory = simulator.Trajectory(config, rng)
    dropouts = config.dropout_windows()
    start = node.now()

    def height(t: float) -> float | None:
        elapsed = t - start
        if any(begin <= elapsed < end for begin, end in dropouts):
            return None
        return trajectory(elapsed)[0]

    period = min(SIM_MEASUREMENT_PERIOD_S, 0.9 / rate_hz)
    return SimulatedVL53L0X(height, address, clock=node.now, measurement_period_s=period)


# -- the loops --------------------------------------------------------------------------------
class SensorLoop:
    """Reads a source at a fixed rate and publishes; survives the sensor coming and going."""

    def __init__(
        self, node: Node, source: I2CSource, publisher: RangePublisher, rate_hz: float
    ) -> None:
        self.node = node
        self.source = source
        self.publisher = publisher
        self.rate_hz = rate_hz
        self.online = False
        self._backoff_s = BACKOFF_FIRST_S
        self._retry_at = node.now()
        self._rate = node.rate(rate_hz)

    def run(self) -> None:
        self.node.log.info(
            "%s; publishing %s at %g Hz, %s",
            self.source.label,
            self.node.keys.range,
            self.rate_hz,
            self.publisher.describe(),
        )
        try:
            while self.node.ok():
                self.step()
        finally:
            self._go_offline()
        self.node.log.info("published %d readings", self.publisher.published)

    def step(self) -> None:
        """Publish one reading, or make one attempt to bring the sensor (back) up."""
        if not self.online:
            self._try_connect()
            return
        self._rate.sleep()
        if not self.node.ok():
            return
        try:
            reading = self.source.read()
        except LINK_ERRORS as exc:
            self.node.warn.warning(
                f"lost:{self.source.device}",
                f"{self.source.device} stopped answering: {self.source.explain(exc)}; "
                "retrying with back-off",
            )
            self._go_offline()
            self._schedule_retry()
            return
        self.publisher.publish(reading, self.node.now_utime())

    def _try_connect(self) -> None:
        sleep_on_node_clock(self.node, self._retry_at - self.node.now())
        if not self.node.ok():
            return
        try:
            self.source.open()
        except LINK_ERRORS as exc:
            self.node.warn.warning(
                f"offline:{self.source.device}:{type(exc).__name__}",
                f"{self.source.device} offline: {self.source.explain(exc)}; "
                f"retrying, at most every {BACKOFF_MAX_S:g} s",
            )
            self._schedule_retry()
            return
        self.online = True
        self._backoff_s = BACKOFF_FIRST_S
        self.node.device_online(self.source.device, True)
        self.node.log.info("%s answers: initialised and ranging", self.source.device)
        self._rate = self.node.rate(self.rate_hz)  # a fresh tick, not a burst to catch up

    def _schedule_retry(self) -> None:
        self._retry_at = self.node.now() + self._backoff_s
        self._backoff_s = min(2 * self._backoff_s, BACKOFF_MAX_S)

    def _go_offline(self) -> None:
        self.source.close()
        if self.online:
            self.online = False
            self.node.device_online(self.source.device, False)


def load_range_log(path: Path, node: Node) -> list[tuple[int, RangeReading]]:
    """The range_t readings of an LCM log (any drone's sensor/range), with their log times."""
    try:
        events = read_events(path)
    except EventLogError as exc:
        raise FileNotFoundError(str(exc)) from None
    readings: list[tuple[int, RangeReading]] = []
    skipped = 0
    for utime, key, payload in events:
        parsed = parse(key)
        if parsed is None or parsed.kind != "sensor/range":
            continue
        try:
            msg = codec.decode(payload, range_t, key)
        except codec.DecodeError:
            skipped += 1
            continue
        band = (msg.min_range, msg.max_range)
        if not all(map(math.isfinite, band)) or msg.min_range > msg.max_range:
            skipped += 1
            continue
        vertical = msg.header.frame_id == FRAME_VERTICAL
        readings.append((utime, RangeReading(msg.range, *band, vertical=vertical)))
    if skipped:
        node.log.warning("%s: skipped %d range payloads that are not valid range_t", path, skipped)
    if not readings:
        raise ValueError(f"{path} holds no range_t messages on pidrone/<drone>/sensor/range")
    return readings


class LogReplay:
    """Publishes the readings of a recorded log again, at the pace they were recorded."""

    def __init__(self, node: Node, path: Path, publisher: RangePublisher) -> None:
        self.node = node
        self.path = path
        self.publisher = publisher
        self.readings = load_range_log(path, node)

    def run(self) -> None:
        first = self.readings[0][0]
        span = (self.readings[-1][0] - first) / 1e6
        self.node.log.info(
            "backend replay: %d readings over %.1f s from %s; publishing %s, %s",
            len(self.readings),
            span,
            self.path,
            self.node.keys.range,
            self.publisher.describe(),
        )
        start = self.node.now()
        for utime, reading in self.readings:
            sleep_on_node_clock(self.node, start + (utime - first) / 1e6 - self.node.now())
            if not self.node.ok():
                break
            self.publisher.publish(reading, self.node.now_utime())
        self.node.log.info(
            "replayed %d of %d readings", self.publisher.published, len(self.readings)
        )


# -- the service ------------------------------------------------------------------------------
def _integer(text: str) -> int:
    """An integer in any base Python reads: 41, 0x29, 0o51."""
    try:
        return int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r} (e.g. 41 or 0x29)") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--backend", choices=BACKENDS, default="vl53l0x", help="where readings come from"
    )
    parser.add_argument(
        "--rate",
        type=float,
        default=DEFAULT_RATE_HZ,
        metavar="HZ",
        help=f"readings a second (default {DEFAULT_RATE_HZ:g}; a VL53L0X gives at most ~30)",
    )
    parser.add_argument(
        "--bus", type=_integer, default=1, metavar="N", help="I2C bus number, /dev/i2c-N (1)"
    )
    parser.add_argument(
        "--address",
        type=_integer,
        default=vl53l0x.ADDRESS,
        metavar="ADDR",
        help=f"VL53L0X I2C address (default 0x{vl53l0x.ADDRESS:02x})",
    )
    parser.add_argument(
        "--adc-address",
        type=_integer,
        default=ads1115.ADDRESS,
        metavar="ADDR",
        help=f"analog: ADS1115 I2C address (default 0x{ads1115.ADDRESS:02x})",
    )
    parser.add_argument(
        "--adc-channel",
        type=int,
        choices=range(4),
        default=0,
        metavar="{0..3}",
        help="analog: ADS1115 input the Sharp sensor is wired to (default 0, AIN0)",
    )
    parser.add_argument(
        "--variance",
        type=float,
        default=0.0,
        metavar="M2",
        help="add Gaussian noise of this variance (m²) to every valid reading (default 0)",
    )
    parser.add_argument("--seed", type=int, help="random seed of that noise (and of sim drift)")
    parser.add_argument(
        "--tilt-compensation",
        choices=("auto", "off"),
        default="auto",
        help="auto: correct for roll and pitch while the IMU orientation is known (default)",
    )
    parser.add_argument(
        "--profile",
        choices=simulator.PROFILES,
        default="hover",
        help="sim: the motion the simulated sensor sees (default hover)",
    )
    parser.add_argument(
        "--log", type=Path, metavar="LOG.lcmlog", help="replay: the recorded log to publish"
    )


@dataclass(frozen=True)
class IrDriverConfig:
    """The driver's settings; one that cannot work is refused with a message that says why
    (naming the flag that sets it)."""

    backend: str = "vl53l0x"
    rate_hz: float = DEFAULT_RATE_HZ
    bus: int = 1  # /dev/i2c-N
    address: int = vl53l0x.ADDRESS
    adc_address: int = ads1115.ADDRESS
    adc_channel: int = 0  # AIN0..AIN3
    variance: float = 0.0  # m² of noise added to valid readings
    seed: int | None = None  # None: fresh noise (and sim drift) every run
    tilt_compensation: str = "auto"
    profile: str = "hover"  # sim only
    log: Path | None = None  # replay only

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"--rate must be a positive number of Hz, got {self.rate_hz}")
        if not (math.isfinite(self.variance) and self.variance >= 0):
            raise ValueError(
                f"--variance must be a finite variance >= 0 in m², got {self.variance}"
            )
        if self.bus < 0:
            raise ValueError(f"--bus must be a bus number >= 0, got {self.bus}")
        for flag, address in (("--address", self.address), ("--adc-address", self.adc_address)):
            if not 0x03 <= address <= 0x77:
                raise ValueError(f"{flag} must be a 7-bit I2C address 0x03..0x77, got {address:#x}")
        if self.backend == "replay" and self.log is None:
            raise ValueError("--backend replay needs --log LOG.lcmlog (a `pidrone record` log)")
        if self.backend != "replay" and self.log is not None:
            raise ValueError(f"--log is for --backend replay, not {self.backend}")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        return cls(
            backend=args.backend,
            rate_hz=args.rate,
            bus=args.bus,
            address=args.address,
            adc_address=args.adc_address,
            adc_channel=args.adc_channel,
            variance=args.variance,
            seed=args.seed,
            tilt_compensation=args.tilt_compensation,
            profile=args.profile,
            log=args.log,
        )


config_from_args = IrDriverConfig.from_args  # what `pidrone up` checks before it starts anything


def build(node: Node, config: IrDriverConfig) -> SensorLoop | LogReplay:
    noise_rng, motion_rng = np.random.default_rng(config.seed).spawn(2)
    tilt = TiltCompensation(node) if config.tilt_compensation == "auto" else None
    publisher = RangePublisher(node, tilt, config.variance, noise_rng)
    if config.backend == "replay":
        assert config.log is not None  # __post_init__ refuses replay without a log
        return LogReplay(node, config.log, publisher)
    bus_label = f"/dev/i2c-{config.bus}"
    source: I2CSource
    if config.backend == "vl53l0x":
        source = Vl53l0xSource(
            smbus_opener(config.bus),
            bus_label,
            config.address,
            f"backend vl53l0x: VL53L0X at 0x{config.address:02x} on {bus_label}",
        )
    elif config.backend == "analog":
        source = AnalogSource(
            smbus_opener(config.bus),
            bus_label,
            config.adc_address,
            config.adc_channel,
            f"backend analog: Sharp GP2Y0A21YK0F on AIN{config.adc_channel} of the ADS1115 "
            f"at 0x{config.adc_address:02x} on {bus_label}",
        )
    else:
        chip = simulated_chip(node, config.profile, motion_rng, config.rate_hz, config.address)
        source = Vl53l0xSource(
            FakeI2CBus([chip], config.bus).open,
            "the simulated I2C bus",
            config.address,
            f"backend sim: simulated VL53L0X at 0x{config.address:02x} on a fake I2C bus, "
            f"profile {config.profile}",
        )
    return SensorLoop(node, source, publisher, config.rate_hz)


def main(argv: list[str] | None = None) -> int:
    """``python -m pidrone.services.ir_driver``: this service alone, with the runner's flags."""
    parser = argparse.ArgumentParser(
        prog=SERVICE_NAME, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_arguments(parser)
    runner.add_common_arguments(parser)
    return runner.run_service(
        SERVICE_NAME, build, IrDriverConfig.from_args, parser.parse_args(argv)
    )


if __name__ == "__main__":
    sys.exit(main())
