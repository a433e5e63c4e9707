"""A fake ``smbus2`` bus with simulated chips that answer register by register as the real ones do.

Tests and the ``sim`` backend of ``ir_driver`` run the real drivers against it::

    chip = SimulatedVL53L0X(target=0.42)          # metres; None means "no target"
    bus = FakeI2CBus([chip, SimulatedADS1115()])
    sensor = VL53L0X(bus); sensor.init(); sensor.read().distance_mm   # -> 420

Like the Linux bus, an address where no chip answers raises ``OSError(EREMOTEIO)`` (the NACK
that ``smbus2`` reports as "Remote I/O error"). Faults are injected per chip:

* ``chip.fail_reads(n)`` makes the next ``n`` reads raise ``OSError(EIO)``;
  ``chip.fail_reads(None)`` makes every read fail until the chip is plugged back in;
* ``chip.unplug()``: every access NACKs; ``chip.plug()`` reconnects it, and as with a real
  re-plug the chip powers up again with its registers at their reset values.

Chips take a ``clock`` (seconds, default ``time.monotonic``) that times their measurements, so a
test can drive them with a ``ManualClock`` and the ``sim`` backend with the node's clock.
"""

from __future__ import annotations

import errno
import math
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import ClassVar

from pidrone.services.hardware import ads1115, vl53l0x
from pidrone.services.hardware.vl53l0x import Register

Clock = Callable[[], float]
Target = float | None | Callable[[float], float | None]


class ManualClock:
    """A clock that moves only when slept on: drivers poll it without waiting for real."""

    def __init__(self, start: float = 0.0) -> None:
        self.now = start

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(0.0, seconds)


def _nack(address: int) -> OSError:
    return OSError(errno.EREMOTEIO, os.strerror(errno.EREMOTEIO), f"I2C address 0x{address:02x}")


class SimulatedI2CDevice:
    """What every simulated chip shares: an address, being plugged in, and injected faults.

    Subclasses answer ``read(register, length)`` and ``write(register, data)``; the bus checks
    the chip can be reached first.
    """

    def __init__(self, address: int) -> None:
        self.address = address
        self.plugged = True
        self._failing_reads: int | None = 0  # None: until plugged back in
        self._read_errno = errno.EIO
        self.reads = 0
        self.power_on_reset()

    # -- fault injection ---------------------------------------------------------------------
    def fail_reads(self, count: int | None = 1, error: int = errno.EIO) -> None:
        """Make the next ``count`` reads raise ``OSError(error)``; None: until ``plug()``."""
        if count is not None and count < 0:
            raise ValueError(f"count must be >= 0 or None, got {count}")
        self._failing_reads = count
        self._read_errno = error

    def unplug(self) -> None:
        """Every access NACKs (``OSError(EREMOTEIO)``), as when the chip is disconnected."""
        self.plugged = False

    def plug(self) -> None:
        """Reconnect the chip: faults end and it powers up with its reset register values."""
        self.plugged = True
        self._failing_reads = 0
        self.power_on_reset()

    def check_access(self, reading: bool) -> None:
        """Raise the ``OSError`` the bus would see for this access, if any."""
        if not self.plugged:
            raise _nack(self.address)
        if reading:
            self.reads += 1
            if self._failing_reads is None or self._failing_reads > 0:
                if self._failing_reads is not None:
                    self._failing_reads -= 1
                raise OSError(self._read_errno, os.strerror(self._read_errno))

    # -- the chip ----------------------------------------------------------------------------
    def power_on_reset(self) -> None:
        """Put every register at its reset value."""

    def read(self, register: int, length: int) -> list[int]:
        raise NotImplementedError

    def write(self, register: int, data: list[int]) -> None:
        raise NotImplementedError


class FakeI2CBus:
    """An ``smbus2.SMBus`` stand-in holding simulated chips by address."""

    def __init__(self, devices: Iterable[SimulatedI2CDevice] = (), bus_number: int = 1) -> None:
        self.bus_number = bus_number
        self.devices: dict[int, SimulatedI2CDevice] = {}
        self.closed = False
        self.opened = 0
        for device in devices:
            self.attach(device)

    def attach(self, device: SimulatedI2CDevice) -> None:
        if device.address in self.devices:
            raise ValueError(f"address 0x{device.address:02x} already holds a device")
        self.devices[device.address] = device

    def open(self) -> FakeI2CBus:
        """Open (or re-open) the bus, like ``SMBus(bus_number)``; returns the bus."""
        self.closed = False
        self.opened += 1
        return self

    def close(self) -> None:
        self.closed = True

    def __enter__(self) -> FakeI2CBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _device(self, address: int, reading: bool) -> SimulatedI2CDevice:
        if self.closed:
            raise OSError(errno.EBADF, f"/dev/i2c-{self.bus_number} is closed")
        device = self.devices.get(address)
        if device is None:
            raise _nack(address)
        device.check_access(reading)
        return device

    # -- the smbus2 calls the drivers use ----------------------------------------------------
    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        return self._device(i2c_addr, reading=True).read(register, 1)[0]

    def write_byte_data(
        self, i2c_addr: int, register: int, value: int, force: bool | None = None
    ) -> None:
        self._device(i2c_addr, reading=False).write(register, [value & 0xFF])

    def read_word_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        """SMBus word: low byte first (the reason drivers of big-endian chips avoid it)."""
        low, high = self._device(i2c_addr, reading=True).read(register, 2)
        return low | high << 8

    def write_word_data(
        self, i2c_addr: int, register: int, value: int, force: bool | None = None
    ) -> None:
        self._device(i2c_addr, reading=False).write(register, [value & 0xFF, value >> 8 & 0xFF])

    def read_i2c_block_data(
        self, i2c_addr: int, register: int, length: int, force: bool | None = None
    ) -> list[int]:
        if not 1 <= length <= 32:
            raise ValueError(f"I2C block length must be 1..32, got {length}")
        return self._device(i2c_addr, reading=True).read(register, length)

    def write_i2c_block_data(
        self, i2c_addr: int, register: int, data: list[int], force: bool | None = None
    ) -> None:
        if not 1 <= len(data) <= 32:
            raise ValueError(f"I2C block length must be 1..32, got {len(data)}")
        self._device(i2c_addr, reading=False).write(register, [b & 0xFF for b in data])


# -- VL53L0X -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class RegisterWrite:
    """One byte written to the VL53L0X: ``page`` is what register 0xFF held at the time."""

    page: int
    register: int
    value: int


PAGE_SELECT = 0xFF
SPAD_INFO_PAGE = 7  # where the reference-SPAD handshake (0x94, 0x83, 0x92) happens
STOP_VARIABLE_PAGE = 1
NO_TARGET_STATUS = vl53l0x.DeviceStatus.RANGE_PHASE_CHECK
CALIBRATION_STEPS = {0x01: "vhv", 0x02: "phase"}  # SYSTEM_SEQUENCE_CONFIG during a calibration


class SimulatedVL53L0X(SimulatedI2CDevice):
    """A VL53L0X time-of-flight sensor: registers in pages (0xFF selects one), software reset,
    the reference-SPAD handshake, reference calibrations, single-shot and continuous ranging
    with an interrupt that a new result raises and ``SYSTEM_INTERRUPT_CLEAR`` lowers.

    ``target`` is the distance in metres the sensor looks at: a number, None (nothing in view)
    or a function of the chip's clock. Beyond ``max_target_m`` or with no target a result reads
    8190 mm with a range-phase error status, as the chip reports when nothing returns.
    """

    def __init__(
        self,
        target: Target = 0.5,
        address: int = vl53l0x.ADDRESS,
        clock: Clock = time.monotonic,
        measurement_period_s: float = 0.033,
        model_id: int = vl53l0x.MODEL_ID,
        spad_count: int = 5,
        spad_is_aperture: bool = True,
        stop_variable: int = 0x3C,
        max_target_m: float = 2.0,
    ) -> None:
        if not measurement_period_s > 0:
            raise ValueError(f"measurement period must be positive, got {measurement_period_s}")
        self.target = target
        self.clock = clock
        self.measurement_period_s = measurement_period_s
        self.model_id = model_id
        self.spad_info = (0x80 if spad_is_aperture else 0x00) | (spad_count & 0x7F)
        self.stop_variable = stop_variable
        self.max_target_m = max_target_m
        self.writes: list[RegisterWrite] = []
        self.measurements = 0
        self.calibrations: list[str] = []
        self.interrupt_clears = 0
        super().__init__(address)

    def power_on_reset(self) -> None:
        self._pages: dict[int, dict[int, int]] = {
            0: {
                Register.IDENTIFICATION_MODEL_ID: self.model_id,
                0xC1: 0xAA,
                Register.IDENTIFICATION_REVISION_ID: 0x10,
                Register.GPIO_HV_MUX_ACTIVE_HIGH: 0x11,
                **{Register.GLOBAL_CONFIG_SPAD_ENABLES_REF_0 + i: 0xFF for i in range(6)},
            },
            STOP_VARIABLE_PAGE: {0x91: self.stop_variable},
        }
        self._page = 0
        self._in_reset = False
        self._continuous = False
        self._next_result_at = math.inf
        self._interrupt = False

    def set_target(self, target: Target) -> None:
        self.target = target

    # -- bus side ----------------------------------------------------------------------------
    def read(self, register: int, length: int) -> list[int]:
        self._complete_measurements()
        return [self._read_byte((register + i) & 0xFF) for i in range(length)]

    def write(self, register: int, data: list[int]) -> None:
        self._complete_measurements()
        for i, value in enumerate(data):
            self._write_byte((register + i) & 0xFF, value)

    def register(self, register: int, page: int = 0) -> int:
        """A register's current value (for tests), without side effects."""
        return self._pages.get(page, {}).get(register, 0)

    @property
    def ranging(self) -> bool:
        return self._continuous

    # -- registers ---------------------------------------------------------------------------
    def _read_byte(self, register: int) -> int:
        if self._in_reset:
            return 0x00
        if register == PAGE_SELECT:
            return self._page
        page = self._page
        if page == 0 and register == Register.RESULT_INTERRUPT_STATUS:
            # The interrupt shows as the GPIO function configured for it (4: new sample ready).
            gpio_function = self.register(Register.SYSTEM_INTERRUPT_CONFIG_GPIO) & 0x07
            return gpio_function if self._interrupt else 0
        if page == 0 and register == Register.SYSRANGE_START:
            return self.register(register) & ~0x01  # the start bit clears once started
        return self.register(register, page)

    def _write_byte(self, register: int, value: int) -> None:
        self.writes.append(RegisterWrite(self._page, register, value))
        if register == PAGE_SELECT:
            self._page = value
            return
        page = self._page
        self._pages.setdefault(page, {})[register] = value
        spad_info_request = page == SPAD_INFO_PAGE and register == 0x83 and value == 0x00
        if spad_info_request and self.register(0x94, page) == 0x6B:
            # 0x83 turns non-zero once 0x92 holds the reference SPAD count and type.
            self._pages[page].update({0x83: 0x10, 0x92: self.spad_info})
        if page != 0:
            return
        if register == Register.SOFT_RESET_GO2_SOFT_RESET_N:
            if value & 0x01:
                self.power_on_reset()  # out of reset: boots with its reset values
            else:
                self._in_reset = True  # held in reset: no ranging, registers read 0
                self._continuous, self._next_result_at = False, math.inf
        elif register == Register.SYSRANGE_START:
            self._start(value)
        elif register == Register.SYSTEM_INTERRUPT_CLEAR and value & 0x01:
            self._interrupt = False
            self.interrupt_clears += 1

    def _start(self, value: int) -> None:
        now = self.clock()
        if value & 0x06:  # 0x02 back-to-back, 0x04 timed: continuous ranging
            self._continuous = True
            self._next_result_at = now + self.measurement_period_s
        elif value & 0x01:
            if self._continuous:  # a start/stop write ends continuous ranging
                self._continuous = False
                self._next_result_at = math.inf
                return
            step = CALIBRATION_STEPS.get(self.register(Register.SYSTEM_SEQUENCE_CONFIG))
            if step is not None:  # a reference calibration finishes at once
                self.calibrations.append(step)
                self._interrupt = True
            else:
                self._next_result_at = now + self.measurement_period_s

    # -- ranging -----------------------------------------------------------------------------
    def _complete_measurements(self) -> None:
        """Latch the newest result finished by now (the chip overwrites unread results)."""
        now = self.clock()
        if now < self._next_result_at:
            return
        periods = math.floor((now - self._next_result_at) / self.measurement_period_s)
        finished_at = self._next_result_at + periods * self.measurement_period_s
        self._latch_result(finished_at)
        self._next_result_at = (
            finished_at + self.measurement_period_s if self._continuous else math.inf
        )

    def _latch_result(self, at: float) -> None:
        target = self.target(at) if callable(self.target) else self.target
        if target is None or not math.isfinite(target) or target > self.max_target_m:
            status, distance_mm = NO_TARGET_STATUS, vl53l0x.OUT_OF_RANGE_MM
        else:
            status, distance_mm = vl53l0x.DeviceStatus.RANGE_COMPLETE, round(max(target, 0) * 1e3)
        result = [0] * 12
        result[0] = status << 3 | 0x01  # bits 6..3 device range status, bit 0 data ready
        result[2:4] = [0x0A, 0x00]  # effective SPAD return count, 8.8 fixed point
        result[6:8] = [0x02, 0x80]  # return signal rate, MCPS in 9.7 fixed point
        result[10:12] = [distance_mm >> 8 & 0xFF, distance_mm & 0xFF]
        for i, value in enumerate(result):
            self._pages[0][Register.RESULT_RANGE_STATUS + i] = value
        self._interrupt = True
        self.measurements += 1


# -- ADS1115 -----------------------------------------------------------------------------------
class SimulatedADS1115(SimulatedI2CDevice):
    """An ADS1115 ADC: a pointer selects one of four 16-bit big-endian registers; a config
    write with OS = 1 in single-shot mode starts a conversion that takes 1/data rate, during
    which the config register reads OS = 0. Inputs are voltages set per pin (``set_voltage``),
    measured single-ended against GND or differentially, as the MUX field chooses."""

    MUX_INPUTS: ClassVar[dict[int, tuple[int, int | None]]] = {
        0b000: (0, 1),
        0b001: (0, 3),
        0b010: (1, 3),
        0b011: (2, 3),
        0b100: (0, None),
        0b101: (1, None),
        0b110: (2, None),
        0b111: (3, None),
    }
    RESET_CONFIG = 0x8583

    def __init__(self, address: int = ads1115.ADDRESS, clock: Clock = time.monotonic) -> None:
        self.clock = clock
        self.inputs = [0.0, 0.0, 0.0, 0.0]
        self.writes: list[tuple[int, int]] = []  # (register, 16-bit value)
        self.conversions = 0
        super().__init__(address)

    def power_on_reset(self) -> None:
        self._registers: dict[int, int] = {
            ads1115.Register.CONVERSION: 0x0000,
            ads1115.Register.CONFIG: self.RESET_CONFIG,
            ads1115.Register.LO_THRESH: 0x8000,
            ads1115.Register.HI_THRESH: 0x7FFF,
        }
        self._pointer: int = ads1115.Register.CONVERSION
        self._done_at: float | None = None

    def set_voltage(self, channel: int, volts: float) -> None:
        if channel not in range(4):
            raise ValueError(f"ADS1115 inputs are AIN0..AIN3, got {channel}")
        self.inputs[channel] = float(volts)

    def _code(self, config: int) -> int:
        positive, negative = self.MUX_INPUTS[config >> 12 & 0x7]
        volts = self.inputs[positive] - (self.inputs[negative] if negative is not None else 0.0)
        lsb = ads1115.FULL_SCALE_V[min(config >> 9 & 0x7, 0b101)] / 32768
        return max(-32768, min(32767, round(volts / lsb)))

    def _finish_conversion(self) -> None:
        if self._done_at is not None and self.clock() >= self._done_at:
            config = self._registers[ads1115.Register.CONFIG]
            self._registers[ads1115.Register.CONVERSION] = self._code(config) & 0xFFFF
            self._registers[ads1115.Register.CONFIG] = config | 0x8000
            self._done_at = None
            self.conversions += 1

    def read(self, register: int, length: int) -> list[int]:
        # A read sets the pointer first (SMBus sends the register byte), then reads MSB, LSB.
        self._pointer = register & 0x03
        self._finish_conversion()
        config = self._registers[ads1115.Register.CONFIG]
        if self._pointer == ads1115.Register.CONVERSION and not config & 0x0100:
            value = self._code(config) & 0xFFFF  # continuous mode: always the latest input
        else:
            value = self._registers[self._pointer]
        data = [value >> 8, value & 0xFF]
        return (data * length)[:length]

    def write(self, register: int, data: list[int]) -> None:
        self._pointer = register & 0x03
        if len(data) < 2:  # a pointer-only write
            return
        value = data[0] << 8 | data[1]
        self.writes.append((self._pointer, value))
        if self._pointer == ads1115.Register.CONVERSION:
            return  # read-only
        if self._pointer != ads1115.Register.CONFIG:
            self._registers[self._pointer] = value
            return
        self._finish_conversion()
        converting = self._done_at is not None  # a start during a conversion is ignored
        starting = bool(value & 0x8000 and value & 0x0100) and not converting
        # OS reads back 0 while converting, 1 when idle; writing 0 to it changes nothing.
        busy = starting or converting
        self._registers[ads1115.Register.CONFIG] = value & 0x7FFF | (0 if busy else 0x8000)
        if starting:
            rate = ads1115.DATA_RATES_SPS[value >> 5 & 0x7]
            self._done_at = self.clock() + 1.0 / rate
