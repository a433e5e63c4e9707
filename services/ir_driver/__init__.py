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
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Self

import numpy as np

from pidrone.interfaces import Node
from pidrone.services import runner, simulator
from pidrone.services.hardware import ads1115, vl53l0x
from pidrone.services.hardware.fake_i2c import FakeI2CBus
from pidrone.services.ir_driver.loop import SensorLoop
from pidrone.services.ir_driver.publisher import RangePublisher, TiltCompensation
from pidrone.services.ir_driver.replay import LogReplay
from pidrone.services.ir_driver.sources import (
    AnalogSource,
    I2CSource,
    Vl53l0xSource,
    simulated_chip,
    smbus_opener,
)

SERVICE_NAME = "ir_driver"
BACKENDS = ("vl53l0x", "analog", "sim", "replay")
DEFAULT_RATE_HZ = 30.0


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
