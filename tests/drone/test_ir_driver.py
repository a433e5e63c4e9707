"""The ir_driver service in-process on the replay backend (virtual time): rate, header, the
variance it adds, tilt compensation, out-of-range readings, and surviving a sensor that comes
and goes."""

from __future__ import annotations

import argparse
import errno
import logging
import math
import os
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import pytest

from pidrone.interfaces import Keys, ReplayNode, decode, encode, imu_t, range_t
from pidrone.interfaces.eventlog import EventLogWriter
from pidrone.services import ir_driver
from pidrone.services.hardware import ads1115, vl53l0x
from pidrone.services.hardware.fake_i2c import FakeI2CBus, SimulatedADS1115, SimulatedVL53L0X
from pidrone.services.ir_driver.loop import SensorLoop
from pidrone.services.ir_driver.publisher import (
    FRAME_SENSOR,
    FRAME_VERTICAL,
    NO_RETURN_M,
    ORIENTATION_MAX_AGE_S,
    RangePublisher,
    RangeReading,
    TiltCompensation,
)
from pidrone.services.ir_driver.sources import AnalogSource, Vl53l0xSource

DRONE = "unit"
KEYS = Keys(DRONE)
# An event nobody subscribes to, so that virtual time starts at t = 0.
CLOCK_START = (0, f"{KEYS.prefix}/test/start", b"")
STATIONARY_Z = 0.3  # the simulator's "stationary" profile: the drone propped up, no drift


def parse_args(*flags: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    ir_driver.add_arguments(parser)
    return parser.parse_args(list(flags))


def config(*flags: str) -> ir_driver.IrDriverConfig:
    """The driver's configuration from these flags, as `pidrone run ir_driver` makes it."""
    return ir_driver.IrDriverConfig.from_args(parse_args(*flags))


def replay_node(duration_s: float, events: Iterable[tuple[int, str, bytes]] = ()) -> ReplayNode:
    return ReplayNode([CLOCK_START, *events], drone=DRONE, end_utime=round(duration_s * 1e6))


def run_service(duration_s: float, *flags: str, events: Iterable = ()) -> list[range_t]:
    node = replay_node(duration_s, events)
    ir_driver.build(node, config(*flags)).run()
    return published(node)


def published(node: ReplayNode) -> list[range_t]:
    return [decode(o.payload, range_t) for o in node.outputs_on(KEYS.range)]


def orientation(roll: float, pitch: float) -> list[float]:
    """Unit quaternion (w, x, y, z), body to world, of a roll then pitch (yaw 0)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    return [cp * cr, cp * sr, sp * cr, -sp * sr]


def imu_events(start_s: float, end_s: float, quaternion: list[float], hz: float = 50.0) -> list:
    events = []
    for i, t in enumerate(np.arange(start_s, end_s, 1.0 / hz)):
        msg = imu_t()
        msg.header.utime, msg.header.seq = round(t * 1e6), i
        msg.orientation = list(quaternion)
        msg.angular_velocity = [0.0, 0.0, 0.0]
        msg.linear_acceleration = [0.0, 0.0, 0.0]
        events.append((msg.header.utime, KEYS.imu, encode(msg)))
    return events


def sim_loop(
    node: ReplayNode,
    chip: SimulatedVL53L0X,
    open_bus: Callable[[], object] | None = None,
    rate_hz: float = 30.0,
) -> SensorLoop:
    bus = FakeI2CBus([chip])
    source = Vl53l0xSource(open_bus or bus.open, "/dev/i2c-1", 0x29, "test: simulated VL53L0X")
    return SensorLoop(node, source, RangePublisher(node), rate_hz)


def warnings(caplog: pytest.LogCaptureFixture, text: str) -> list[logging.LogRecord]:
    return [r for r in caplog.records if r.levelno >= logging.WARNING and text in r.getMessage()]


# -- rate, header, band ---------------------------------------------------------------------
@pytest.mark.parametrize("rate_hz", [30.0, 50.0])
def test_publishes_at_the_set_rate_with_drone_clock_headers(rate_hz: float) -> None:
    msgs = run_service(10.0, "--backend", "sim", "--profile", "stationary", "--rate", str(rate_hz))
    assert abs(len(msgs) - 10.0 * rate_hz) <= 1
    utimes = np.array([m.header.utime for m in msgs])
    assert np.allclose(np.diff(utimes), 1e6 / rate_hz, atol=1.0)  # one reading per tick
    assert [m.header.seq for m in msgs] == list(range(len(msgs)))
    for msg in msgs:
        assert msg.range == pytest.approx(STATIONARY_Z, abs=1e-12)
        assert (msg.min_range, msg.max_range) == (vl53l0x.MIN_RANGE_M, vl53l0x.MAX_RANGE_M)
        assert msg.header.frame_id == FRAME_SENSOR  # no IMU: nothing to compensate with


def test_sim_follows_the_profile() -> None:
    msgs = run_service(12.0, "--backend", "sim", "--profile", "up-down", "--seed", "3")
    heights = np.array([m.range for m in msgs])
    # up-down: 0.4 ± 0.2 m over 6 s, plus a few mm of drift
    assert 0.17 < heights.min() < 0.23 and 0.57 < heights.max() < 0.63
    assert np.all(heights == np.round(heights, 3))  # the chip's 1 mm steps


def test_sim_ir_dropouts_are_published_out_of_range() -> None:
    msgs = run_service(10.0, "--backend", "sim", "--profile", "ir-dropout")
    in_dropout = [m for m in msgs if 6.05 <= m.header.utime / 1e6 < 8.0]  # results lag up to 30 ms
    outside = [m for m in msgs if not 5.9 <= m.header.utime / 1e6 < 8.1]
    assert in_dropout and all(m.range == NO_RETURN_M for m in in_dropout)
    assert all(m.range > m.max_range for m in in_dropout)
    assert outside and all(m.min_range <= m.range <= m.max_range for m in outside)


def test_start_line_names_backend_bus_and_address(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO)
    run_service(0.5, "--backend", "sim", "--address", "0x30", "--profile", "hover")
    assert any(
        "backend sim: simulated VL53L0X at 0x30" in r.getMessage()
        and KEYS.range in r.getMessage()
        and "30 Hz" in r.getMessage()
        for r in caplog.records
    ), caplog.text


# -- variance ---------------------------------------------------------------------------------
def test_variance_flag_gives_the_configured_variance() -> None:
    variance = 4e-4
    msgs = run_service(
        70.0,
        "--backend", "sim", "--profile", "stationary", "--variance", str(variance), "--seed", "7",
    )  # fmt: skip
    errors = np.array([m.range for m in msgs]) - STATIONARY_Z
    n = len(errors)
    assert n >= 2000
    # The sample variance of n normal draws has a relative standard error of sqrt(2 / (n - 1))
    # (3.2 % for n = 2000); 5 of them leaves a chance of about 1e-6 of a false failure.
    assert abs(errors.var(ddof=1) / variance - 1) < 5 * math.sqrt(2 / (n - 1))
    assert abs(errors.mean()) < 5 * math.sqrt(variance / n)  # zero-mean noise
    assert all(m.header.frame_id == FRAME_SENSOR for m in msgs)


def test_the_same_seed_gives_the_same_noise() -> None:
    flags = ("--backend", "sim", "--profile", "stationary", "--variance", "1e-4", "--seed", "5")
    first, second = run_service(2.0, *flags), run_service(2.0, *flags)
    assert [m.range for m in first] == [m.range for m in second]
    assert len({m.range for m in first}) > 10  # and it is noise


def test_no_noise_is_added_to_out_of_range_readings() -> None:
    node = replay_node(3.0)
    chip = SimulatedVL53L0X(target=None, clock=node.now, measurement_period_s=0.02)
    loop = SensorLoop(
        node,
        Vl53l0xSource(FakeI2CBus([chip]).open, "/dev/i2c-1", 0x29, "test"),
        RangePublisher(node, None, 0.01, np.random.default_rng(1)),
        30.0,
    )
    loop.run()
    msgs = published(node)
    assert len(msgs) > 50
    assert all(m.range == NO_RETURN_M and m.range > m.max_range for m in msgs)


# -- tilt compensation ------------------------------------------------------------------------
ROLL, PITCH = math.radians(20), math.radians(10)


def test_tilt_compensation_applies_once_with_a_fresh_orientation_and_not_with_a_stale_one() -> None:
    imu_from, imu_to = 1.0, 2.0
    events = imu_events(imu_from, imu_to, orientation(ROLL, PITCH))
    msgs = run_service(4.0, "--backend", "sim", "--profile", "stationary", events=events)
    last_imu = [u for u, _, _ in events]
    expected_factor = math.cos(ROLL) * math.cos(PITCH)
    compensated = stale = 0
    for msg in msgs:
        t = msg.header.utime
        previous = [u for u in last_imu if u <= t]
        age = (t - previous[-1]) / 1e6 if previous else math.inf
        if abs(age - ORIENTATION_MAX_AGE_S) < 1e-3:
            continue  # right on the freshness limit
        if age < ORIENTATION_MAX_AGE_S:
            compensated += 1
            assert msg.header.frame_id == FRAME_VERTICAL
            assert msg.range == pytest.approx(STATIONARY_Z * expected_factor, abs=1e-12)
        else:
            stale += 1
            assert msg.header.frame_id == FRAME_SENSOR
            assert msg.range == pytest.approx(STATIONARY_Z, abs=1e-12)
    assert compensated >= 30 and stale >= 60  # both cases really happened


def test_tilt_compensation_off_publishes_the_slant_range() -> None:
    events = imu_events(0.0, 2.0, orientation(ROLL, PITCH))
    msgs = run_service(
        2.0, "--backend", "sim", "--profile", "stationary", "--tilt-compensation", "off",
        events=events,
    )  # fmt: skip
    assert msgs and all(m.range == pytest.approx(STATIONARY_Z, abs=1e-12) for m in msgs)
    assert all(m.header.frame_id == FRAME_SENSOR for m in msgs)


def test_out_of_range_readings_are_never_compensated_into_range() -> None:
    # 1.25 m is a valid VL53L0X return but beyond its 1.2 m band; tilted by 20°, 10° it would
    # come to 1.16 m, inside the band, if it were compensated.
    events = imu_events(0.0, 2.0, orientation(ROLL, PITCH))
    node = replay_node(2.0, events)
    chip = SimulatedVL53L0X(target=1.25, clock=node.now, measurement_period_s=0.02)
    source = Vl53l0xSource(FakeI2CBus([chip]).open, "/dev/i2c-1", 0x29, "test")
    publisher = RangePublisher(node, TiltCompensation(node), 0.0)
    SensorLoop(node, source, publisher, 30.0).run()
    msgs = published(node)
    assert len(msgs) > 40
    assert all(m.range == pytest.approx(1.25) and m.header.frame_id == FRAME_SENSOR for m in msgs)


def test_a_sensor_facing_away_from_the_floor_gives_no_height() -> None:
    node = replay_node(1.0, imu_events(0.0, 1.0, orientation(math.radians(120), 0.0)))
    publisher = RangePublisher(node, TiltCompensation(node))
    node.run_until(0.5e6)
    msg = publisher.message(RangeReading(0.5, 0.05, 1.2), node.now_utime())
    assert msg.range > msg.max_range and msg.header.frame_id == FRAME_SENSOR


def test_an_orientation_that_is_not_a_rotation_is_ignored(
    caplog: pytest.LogCaptureFixture,
) -> None:
    node = replay_node(1.0, imu_events(0.0, 1.0, [0.0, 0.0, 0.0, 0.0]))
    publisher = RangePublisher(node, TiltCompensation(node))
    node.run_until(0.5e6)
    msg = publisher.message(RangeReading(0.5, 0.05, 1.2), node.now_utime())
    assert (msg.range, msg.header.frame_id) == (0.5, FRAME_SENSOR)
    assert warnings(caplog, "not a rotation")


def test_never_publishes_nan_or_inf() -> None:
    node = replay_node(1.0)
    publisher = RangePublisher(node, None, 1e-4)
    for value in (math.nan, math.inf, -math.inf):
        msg = publisher.message(RangeReading(value, 0.05, 1.2), 0)
        assert math.isfinite(msg.range) and msg.range > msg.max_range
    wide = publisher.message(RangeReading(math.nan, 0.0, 10.0), 0)  # a band wider than 8.19 m
    assert math.isfinite(wide.range) and wide.range > wide.max_range


# -- faults -----------------------------------------------------------------------------------
def test_an_unplugged_sensor_goes_offline_backs_off_and_comes_back(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO)
    node = replay_node(60.0)
    chip = SimulatedVL53L0X(target=0.5, clock=node.now, measurement_period_s=0.02)
    bus = FakeI2CBus([chip])
    attempts: list[float] = []

    def open_bus() -> FakeI2CBus:
        attempts.append(node.now())
        return bus.open()

    loop = sim_loop(node, chip, open_bus)
    loop.step()
    assert loop.online and node.devices == {"vl53l0x": True}
    for _ in range(10):
        loop.step()
    assert [m.range for m in published(node)] == [0.5] * 10

    chip.unplug()
    loop.step()  # the read NACKs
    lost_at = node.now()
    assert not loop.online and node.devices == {"vl53l0x": False}
    for _ in range(8):
        loop.step()  # each a reconnect attempt, after its back-off
    assert len(published(node)) == 10  # nothing published while offline
    gaps = np.diff([lost_at, *attempts[1:]])
    assert np.allclose(gaps, [0.1, 0.2, 0.4, 0.8, 1.6, 2.0, 2.0, 2.0], atol=1e-6)
    assert len(warnings(caplog, "vl53l0x stopped answering: nothing answers at 0x29")) == 1
    offline_lines = warnings(caplog, "vl53l0x offline")
    assert 1 <= len(offline_lines) < 8  # rate-limited, not one per attempt
    assert not any(r.exc_info for r in caplog.records)  # no traceback

    chip.plug()  # powered up again: the driver must initialise it anew
    loop.step()
    assert loop.online and node.devices == {"vl53l0x": True}
    assert chip.calibrations == ["vhv", "phase", "vhv", "phase"]
    assert any("vl53l0x answers" in r.getMessage() for r in caplog.records)
    for _ in range(5):
        loop.step()
    msgs = published(node)
    assert [m.range for m in msgs[10:]] == [0.5] * 5
    assert [m.header.seq for m in msgs] == list(range(15))
    assert all(m.header.utime / 1e6 > attempts[-1] for m in msgs[10:])


def test_transient_read_errors_are_survived_with_a_reinit(
    caplog: pytest.LogCaptureFixture,
) -> None:
    node = replay_node(30.0)
    chip = SimulatedVL53L0X(target=0.42, clock=node.now, measurement_period_s=0.02)
    loop = sim_loop(node, chip)
    for _ in range(4):
        loop.step()
    chip.fail_reads(3)  # EIO: the read, then the first two re-init attempts
    for _ in range(4):
        loop.step()
    assert loop.online
    assert chip.calibrations.count("phase") == 2  # initialised again
    for _ in range(3):
        loop.step()
    assert [m.range for m in published(node)] == [0.42] * 6
    assert warnings(caplog, "vl53l0x stopped answering: I2C error at 0x29 on /dev/i2c-1")


@pytest.mark.parametrize(
    ("error", "explained"),
    [
        (FileNotFoundError(errno.ENOENT, "No such file or directory", "/dev/i2c-1"), "no I2C bus"),
        (PermissionError(errno.EACCES, "Permission denied", "/dev/i2c-1"), "no permission"),
        (OSError(errno.EREMOTEIO, "Remote I/O error"), "nothing answers at 0x29 on /dev/i2c-1"),
    ],
)
def test_a_bus_that_cannot_be_opened_is_retried_with_one_clear_line(
    error: OSError, explained: str, caplog: pytest.LogCaptureFixture
) -> None:
    node = replay_node(30.0)
    chip = SimulatedVL53L0X(target=0.6, clock=node.now, measurement_period_s=0.02)
    bus = FakeI2CBus([chip])
    calls = 0

    def open_bus() -> FakeI2CBus:
        nonlocal calls
        calls += 1
        if calls <= 6:
            raise error
        return bus.open()

    loop = sim_loop(node, chip, open_bus)
    for _ in range(6):
        loop.step()
    assert not loop.online and node.devices == {}
    lines = warnings(caplog, "vl53l0x offline: " + explained)
    assert 1 <= len(lines) < 6, caplog.text
    assert not any(r.exc_info for r in caplog.records)
    loop.step()
    loop.step()
    assert loop.online and [m.range for m in published(node)] == [0.6]


def test_a_chip_with_the_wrong_id_is_reported_and_retried(caplog: pytest.LogCaptureFixture) -> None:
    node = replay_node(30.0)
    chip = SimulatedVL53L0X(target=0.6, clock=node.now, model_id=0xAB)
    loop = sim_loop(node, chip)
    loop.step()
    loop.step()
    assert not loop.online
    assert warnings(caplog, "is not a VL53L0X: model id 0xab, expected 0xEE")
    chip.model_id = vl53l0x.MODEL_ID
    chip.plug()  # the right sensor, plugged in
    loop.step()
    assert loop.online


@pytest.mark.skipif(os.path.exists("/dev/i2c-99"), reason="this machine has an I2C bus 99")
def test_the_real_smbus_backend_without_a_bus_stays_alive(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO)
    node = replay_node(20.0)
    ir_driver.build(node, config("--backend", "vl53l0x", "--bus", "99")).run()
    assert published(node) == []
    assert "backend vl53l0x: VL53L0X at 0x29 on /dev/i2c-99" in caplog.text
    assert warnings(caplog, "vl53l0x offline: no I2C bus /dev/i2c-99")
    assert not any(r.exc_info for r in caplog.records)


def test_analog_backend_publishes_the_sharp_distance() -> None:
    node = replay_node(1.0)
    adc = SimulatedADS1115()  # real-time clock: a conversion takes 1/128 s
    adc.set_voltage(1, ads1115.sharp_voltage(0.35))
    source = AnalogSource(FakeI2CBus([adc]).open, "/dev/i2c-1", 0x48, 1, "test: analog")
    loop = SensorLoop(node, source, RangePublisher(node), 30.0)
    for _ in range(4):
        loop.step()
    adc.set_voltage(1, 0.2)  # farther than 80 cm, or nothing in view
    for _ in range(2):
        loop.step()
    msgs = published(node)
    assert [m.range for m in msgs[:3]] == pytest.approx([0.35] * 3, abs=5e-4)
    assert msgs[-1].range == NO_RETURN_M
    assert (msgs[0].min_range, msgs[0].max_range) == (0.10, 0.80)
    assert node.devices == {"ads1115": True}


# -- the replay backend -----------------------------------------------------------------------
def write_log(path: Path, readings: list[tuple[int, float, str]], drone: str = "recorded") -> None:
    keys = Keys(drone)
    with EventLogWriter(path) as log:
        for i, (utime, value, frame) in enumerate(readings):
            msg = range_t()
            msg.header.utime, msg.header.seq, msg.header.frame_id = utime, i, frame
            msg.range, msg.min_range, msg.max_range = value, 0.05, 1.2
            log.write(utime, keys.range, encode(msg))
            log.write(utime + 5_000, keys.imu, encode(imu_t()))  # not a range: ignored
        log.write(readings[-1][0] + 1, keys.range, b"not a range_t")


def test_replay_backend_republishes_a_log_at_its_pace(tmp_path: Path) -> None:
    log = tmp_path / "flight.lcmlog"
    recorded = [(5_000_000 + 20_000 * i, 0.3 + 0.001 * i, FRAME_SENSOR) for i in range(100)]
    write_log(log, recorded)
    msgs = run_service(5.0, "--backend", "replay", "--log", str(log))
    assert [m.range for m in msgs] == pytest.approx([value for _, value, _ in recorded])
    utimes = np.array([m.header.utime for m in msgs])
    assert utimes[0] == 0 and np.allclose(np.diff(utimes), 20_000, atol=1.0)  # recorded pace
    assert [m.header.seq for m in msgs] == list(range(100))


def test_replay_does_not_compensate_a_vertical_reading_again(tmp_path: Path) -> None:
    log = tmp_path / "vertical.lcmlog"
    write_log(log, [(20_000 * i, 0.5, FRAME_VERTICAL) for i in range(50)])
    events = imu_events(0.0, 1.0, orientation(ROLL, PITCH))
    msgs = run_service(2.0, "--backend", "replay", "--log", str(log), events=events)
    assert len(msgs) == 50
    assert all(m.range == 0.5 and m.header.frame_id == FRAME_VERTICAL for m in msgs)


def test_replay_refuses_a_missing_or_empty_log(tmp_path: Path) -> None:
    node = replay_node(1.0)
    with pytest.raises(FileNotFoundError, match="no such log"):
        ir_driver.build(node, config("--backend", "replay", "--log", str(tmp_path / "x")))
    empty = tmp_path / "empty.lcmlog"
    with EventLogWriter(empty) as writer:
        writer.write(0, KEYS.imu, encode(imu_t()))
    with pytest.raises(ValueError, match="holds no range_t messages"):
        ir_driver.build(node, config("--backend", "replay", "--log", str(empty)))


# -- flags ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (("--variance", "-1"), "--variance must be"),
        (("--variance", "nan"), "--variance must be"),
        (("--rate", "0"), "--rate must be"),
        (("--address", "0x80"), "--address must be a 7-bit I2C address"),
        (("--backend", "replay"), "needs --log"),
        (("--log", "x.lcmlog"), "--log is for --backend replay"),
    ],
)
def test_bad_settings_are_refused_with_a_reason(flags: tuple[str, ...], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ir_driver.build(replay_node(1.0), config(*flags))


def test_addresses_take_hex_and_help_teaches(capsys: pytest.CaptureFixture[str]) -> None:
    assert parse_args("--address", "0x30", "--adc-address", "73").address == 0x30
    assert parse_args("--adc-address", "73").adc_address == 73
    with pytest.raises(SystemExit):
        parse_args("--address", "twelve")
    assert "not an integer: 'twelve'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        ir_driver.main(["--help"])
    help_text = capsys.readouterr().out
    for expected in ("--backend replay --log", "range_vertical", "--variance", "examples:"):
        assert expected in help_text
