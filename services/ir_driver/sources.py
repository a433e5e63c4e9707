"""The range sensors ``ir_driver`` reads on an I2C bus: the VL53L0X time-of-flight chip, the
Sharp IR sensor behind an ADS1115 ADC, and the simulated VL53L0X of the ``sim`` backend. Each
opens its bus, brings its chip up, gives one ``RangeReading`` a call, and explains in one line
what went wrong when it does not answer.
"""

from __future__ import annotations

import contextlib
import errno
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any

import numpy as np
from smbus2 import SMBus

from pidrone.interfaces import Node
from pidrone.services import simulator
from pidrone.services.hardware import ads1115, vl53l0x
from pidrone.services.hardware.fake_i2c import SimulatedVL53L0X
from pidrone.services.hardware.vl53l0x import DeviceError
from pidrone.services.ir_driver.publisher import NO_RETURN_M, RangeReading

# The simulated chip ranges a little faster than the loop reads it, so that under virtual time
# (where polling cannot wait for a result) one is always ready at a tick.
SIM_MEASUREMENT_PERIOD_S = 0.030

# What a sensor that is absent, unplugged, stuck (TimeoutError) or not ours raises.
LINK_ERRORS = (OSError, DeviceError)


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
