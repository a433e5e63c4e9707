"""The IMU bridge against the simulated flight controller on UDP loopback, publishing on a real
Zenoh session with a private rendezvous; and against .tlog files in virtual time."""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import logging
import math
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from pidrone.interfaces import ReplayNode, TransportOptions, codec, imu_t
from pidrone.interfaces.zenoh_node import ZenohNode
from pidrone.services import imu_bridge
from pidrone.services.hardware.mavlink_fc_model import Motion
from pidrone.services.hardware.mavlink_imu import (
    BOOT_MS_WRAP_US,
    FRAME_ID,
    ImuCalibration,
    imu_is_finite,
    quaternion_enu_flu,
)
from pidrone.services.hardware.mavlink_sim_device import SimFlightController, free_udp_port
from pidrone.services.hardware.mavlink_tlog import simulated_tlog
from tests.support.ports import free_port
from tests.support.waiting import wait_until

pytestmark = pytest.mark.zenoh

NOISE = 0.02  # m/s², the simulated accelerometer's σ
FC = imu_bridge.FC_DEVICE


def bridge_args(*flags: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    imu_bridge.add_arguments(parser)
    return parser.parse_args(list(flags))


def bridge_config(*flags: str) -> imu_bridge.ImuBridgeConfig:
    """The bridge's configuration from these flags, as `pidrone run imu_bridge` makes it."""
    return imu_bridge.ImuBridgeConfig.from_args(bridge_args(*flags))


@dataclass
class BridgeRun:
    """A bridge running in a thread over a ZenohNode, and the imu_t it published."""

    node: ZenohNode
    bridge: imu_bridge.ImuBridge
    received: list[imu_t]

    @property
    def online(self) -> bool:
        return self.node.devices.get(FC, False)

    def wait_for(self, count: int, since: int = 0, timeout: float = 15.0) -> list[imu_t]:
        """Wait until ``count`` messages arrived after the first ``since``; return them."""
        ok = wait_until(lambda: len(self.received) - since >= count, timeout)
        assert ok, (
            f"{len(self.received) - since} of {count} imu_t in {timeout:g} s; "
            f"bridge counts {self.bridge.stream.counts}"
        )
        return self.received[since : since + count]

    def wait_online(self, online: bool, timeout: float = 15.0) -> None:
        assert wait_until(lambda: self.online == online, timeout), f"online != {online}"


@contextlib.contextmanager
def running_bridge(port: int, calibration: Path, *flags: str) -> Iterator[BridgeRun]:
    """The bridge listening on ``udpin:127.0.0.1:port``, stopped (and checked) on exit."""
    transport = TransportOptions(rendezvous=f"tcp/127.0.0.1:{free_port()}")
    node = ZenohNode("imu_bridge", drone=f"imu_test_{port}", transport=transport)
    received: list[imu_t] = []
    node.subscribe(node.keys.imu, imu_t, received.append)
    args = bridge_args(
        "--mavlink", f"udpin:127.0.0.1:{port}", "--calibration", str(calibration), *flags
    )
    bridge = imu_bridge.build(node, imu_bridge.ImuBridgeConfig.from_args(args))
    thread = threading.Thread(target=bridge.run, name="imu-bridge", daemon=True)
    thread.start()
    try:
        yield BridgeRun(node, bridge, received)
    finally:
        node.shutdown()
        thread.join(10.0)
        node.close()
    assert not thread.is_alive(), "the bridge did not stop within 10 s of shutdown"


@pytest.fixture
def port() -> int:
    return free_udp_port()


@pytest.fixture
def no_calibration(tmp_path: Path) -> Path:
    return tmp_path / "no_calibration.json"


def accelerations(msgs: list[imu_t]) -> np.ndarray:
    return np.array([m.linear_acceleration for m in msgs])


def assert_increasing(msgs: list[imu_t]) -> None:
    times = [m.header.utime for m in msgs]
    assert all(b > a for a, b in itertools.pairwise(times)), "header time went backwards"


# -- connecting and converting ---------------------------------------------------------------
def test_connects_requests_intervals_and_publishes_a_level_hover(port, no_calibration):
    with (
        running_bridge(port, no_calibration) as run,
        SimFlightController(("127.0.0.1", port), Motion(yaw=0.7, accel_noise=NOISE)) as fc,
    ):
        msgs = run.wait_for(100)
        run.wait_online(True)
        assert [(r.message, r.interval_us, r.source) for r in fc.requests[:2]] == [
            ("ATTITUDE", 10_000, (255, 191)),
            ("HIGHRES_IMU", 10_000, (255, 191)),
        ]
        online = run.node.online_devices(run.node.drone)
    assert online == [f"pidrone/{run.node.drone}/device/{FC}"]
    accel = accelerations(msgs)
    np.testing.assert_allclose(accel.mean(axis=0), [0, 0, 0], atol=4 * NOISE / math.sqrt(100))
    assert accel[:, 2].std() == pytest.approx(NOISE, rel=0.4)
    expected_q = quaternion_enu_flu(0.0, 0.0, 0.7)
    for msg in msgs:
        np.testing.assert_allclose(msg.orientation, expected_q, atol=1e-6)
        assert msg.header.frame_id == FRAME_ID
    assert_increasing(msgs)
    now_us = time.time() * 1e6
    assert now_us - 30e6 < msgs[-1].header.utime < now_us  # on this machine's clock


@pytest.mark.parametrize(
    ("refuse", "used"),
    [
        ((), "HIGHRES_IMU"),
        (("HIGHRES_IMU",), "SCALED_IMU"),
        (("HIGHRES_IMU", "SCALED_IMU"), "RAW_IMU"),
    ],
)
def test_tilted_hover_then_upward_acceleration(port, no_calibration, refuse, used):
    tilted = Motion(roll=0.25, pitch=-0.3, yaw=2.5, accel_noise=NOISE)
    tolerance = 0.03 if used == "HIGHRES_IMU" else 0.05  # mG integers quantise a little
    with (
        running_bridge(port, no_calibration) as run,
        SimFlightController(("127.0.0.1", port), tilted, refuse=refuse) as fc,
    ):
        hover = run.wait_for(50)
        fc.set_motion(Motion(roll=0.25, pitch=-0.3, yaw=2.5, accel_up=2.0, accel_noise=NOISE))
        # The first messages after the change may have been in flight: wait for a settled run.
        start = len(run.received) + 10
        climbing = run.wait_for(50, since=start)
    np.testing.assert_allclose(accelerations(hover).mean(axis=0), [0, 0, 0], atol=tolerance)
    np.testing.assert_allclose(accelerations(climbing).mean(axis=0), [0, 0, 2.0], atol=tolerance)
    assert set(run.bridge.stream.counts.by_type) == {used}
    assert [r.message for r in fc.requests if r.message != "ATTITUDE"][-1] == used


# -- link loss, reboots, clocks --------------------------------------------------------------
@pytest.mark.parametrize("fault", ["silent", "no-heartbeats"])
def test_link_loss_goes_offline_and_reconnects(port, no_calibration, caplog, fault):
    caplog.set_level(logging.INFO, logger="pidrone")
    with (
        running_bridge(port, no_calibration, "--heartbeat-timeout", "1") as run,
        SimFlightController(("127.0.0.1", port), Motion(accel_noise=NOISE)) as fc,
    ):
        run.wait_for(20)
        run.wait_online(True)
        fc.go_silent() if fault == "silent" else fc.stop_heartbeats()
        run.wait_online(False)
        offline_at = len(run.received)
        fc.resume()
        run.wait_online(True)
        after = run.wait_for(30, since=offline_at + 1)
        assert run.bridge.connections == 2
        streams_asked = [r.message for r in fc.requests].count("HIGHRES_IMU")
    assert streams_asked == 2  # asked again after reconnecting
    lost = [r for r in caplog.records if "lost the flight controller" in r.getMessage()]
    assert len(lost) == 1 and "no heartbeat for 1 s" in lost[0].getMessage()
    assert_increasing(run.received)
    assert all(imu_is_finite(m) for m in after)


def test_fc_reboot_keeps_header_times_increasing(port, no_calibration, caplog):
    caplog.set_level(logging.INFO, logger="pidrone")
    with (
        running_bridge(port, no_calibration, "--heartbeat-timeout", "2") as run,
        SimFlightController(("127.0.0.1", port), Motion(accel_noise=NOISE)) as fc,
    ):
        run.wait_for(150)  # 1.5 s of uptime and more
        before = len(run.received)
        fc.reboot(downtime_s=0.3)  # time restarts from 0, streams forgotten
        after = run.wait_for(30, since=before + 5)
        assert run.bridge.connections == 1  # heartbeats came back in time: no reconnect
    assert run.bridge.stream.counts.remaps >= 1
    remaps = [r for r in caplog.records if "re-mapping the flight controller's clock" in r.message]
    assert remaps and "rebooted?" in remaps[0].getMessage()
    assert_increasing(run.received)
    assert after[-1].header.utime > run.received[before - 1].header.utime


def test_time_boot_ms_wrap_is_seamless(port, no_calibration):
    start = (1 << 32) - 2_500  # ms: the uint32 wraps 2.5 s after the FC boots
    with (
        running_bridge(port, no_calibration) as run,
        SimFlightController(
            ("127.0.0.1", port), Motion(), boot_ms_start=start, refuse=["HIGHRES_IMU"]
        ) as fc,
    ):
        assert wait_until(lambda: fc.boot_us() > BOOT_MS_WRAP_US + 500_000, 15)
        count = len(run.received)
        run.wait_for(10, since=count)
    msgs = run.received
    assert run.bridge.stream.counts.by_type.keys() == {"SCALED_IMU"}  # time_boot_ms stamps
    assert run.bridge.stream.counts.remaps == 0
    assert_increasing(msgs)
    gaps = np.diff([m.header.utime for m in msgs])
    # No leap of 49.7 days (nor of seconds) at the wrap; below a second, since a loaded machine
    # can stall the simulated FC's sender for a while, which its clock then shows.
    assert gaps.max() < 1_000_000


# -- bad input -------------------------------------------------------------------------------
@pytest.mark.parametrize("mavlink1", [False, True], ids=["mavlink2", "mavlink1"])
def test_corrupt_bytes_and_foreign_frames_are_skipped(port, no_calibration, mavlink1):
    with (
        running_bridge(port, no_calibration) as run,
        SimFlightController(("127.0.0.1", port), Motion(), mavlink1=mavlink1) as fc,
    ):
        run.wait_for(10)
        for _ in range(5):
            fc.send_corrupt_bytes()
            fc.send_foreign_frames()
        assert wait_until(lambda: run.bridge.stream.counts.unknown_frames >= 5)
        run.wait_for(30, since=len(run.received))
    counts = run.bridge.stream.counts
    assert counts.bad_frames >= 10  # noise, cut frames, bad CRCs, matrixpilot's id 150
    assert all(imu_is_finite(m) for m in run.received)


def test_nan_and_saturated_samples_are_never_published(port, no_calibration):
    with (
        running_bridge(port, no_calibration) as run,
        SimFlightController(("127.0.0.1", port), Motion(accel_noise=NOISE)) as fc,
    ):
        run.wait_for(10)
        fc.inject_bad_samples("nan", 10)
        fc.inject_bad_samples("saturated", 10)
        assert wait_until(lambda: run.bridge.stream.counts.bad_samples >= 20)
        run.wait_for(20, since=len(run.received))
    assert all(imu_is_finite(m) for m in run.received)
    assert np.abs(accelerations(run.received)).max() < 1.0


def test_a_serial_port_that_does_not_exist_logs_clearly_and_retries(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="pidrone")
    transport = TransportOptions(rendezvous=f"tcp/127.0.0.1:{free_port()}")
    with ZenohNode("imu_bridge", drone="imu_test_serial", transport=transport) as node:
        args = bridge_args(
            "--mavlink", f"serial:{tmp_path}/ttyNOPE0:115200", "--calibration", str(tmp_path / "c")
        )
        bridge = imu_bridge.build(node, imu_bridge.ImuBridgeConfig.from_args(args))
        thread = threading.Thread(target=bridge.run, daemon=True)
        thread.start()
        assert wait_until(lambda: "does not exist" in caplog.text)
        node.shutdown()
        thread.join(10.0)
    assert not thread.is_alive()
    lines = [r.getMessage() for r in caplog.records if "does not exist" in r.getMessage()]
    assert f"cannot open the flight controller link serial:{tmp_path}/ttyNOPE0" in lines[0]
    assert "Traceback" not in caplog.text


def test_an_fc_that_never_sends_a_heartbeat(port, no_calibration, caplog):
    caplog.set_level(logging.INFO, logger="pidrone")
    with (
        running_bridge(port, no_calibration, "--heartbeat-timeout", "0.3") as run,
        SimFlightController(("127.0.0.1", port), heartbeats=False),
    ):
        assert wait_until(lambda: "no heartbeat from the flight controller" in caplog.text)
        assert not run.online and run.received == []
    waiting = [r for r in caplog.records if "waiting for the flight controller's" in r.message]
    assert len(waiting) == 1


def test_missing_and_malformed_calibration_files(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="pidrone")
    node = ReplayNode([], drone="cal")
    url = f"udpin:127.0.0.1:{free_udp_port()}"
    bridge = imu_bridge.build(node, bridge_config("--mavlink", url, "--calibration", "/nonexist"))
    assert bridge.stream.calibration.offset_frd == (0.0, 0.0, 0.0)
    assert "no IMU calibration at /nonexist: accelerometer offsets are zero" in caplog.text
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "pidrone-imu-calibration", "accel_offset_frd_mps2": "zero"}')
    with pytest.raises(ValueError, match="accel_offset_frd_mps2 must be 3 finite numbers"):
        imu_bridge.build(node, bridge_config("--mavlink", url, "--calibration", str(bad)))


# `pidrone run imu_bridge` until the runner lists it: the same run_service, in a process.
SERVICE_SCRIPT = """\
import argparse, sys
from pidrone.services import imu_bridge, runner
parser = argparse.ArgumentParser()
imu_bridge.add_arguments(parser)
runner.add_common_arguments(parser)
args = parser.parse_args(sys.argv[1:])
from_args = imu_bridge.ImuBridgeConfig.from_args
sys.exit(runner.run_service("imu_bridge", imu_bridge.build, from_args, args))
"""


def service_argv(*flags: str) -> list[str]:
    return [sys.executable, "-c", SERVICE_SCRIPT, *flags]


def test_runs_as_a_process_and_stops_cleanly_on_sigint(port, no_calibration, tmp_path):
    rendezvous = f"tcp/127.0.0.1:{free_port()}"
    drone = f"imu_test_proc_{port}"
    stderr_path = tmp_path / "bridge.err"
    flags = ("--mavlink", f"udpin:127.0.0.1:{port}", "--calibration", str(no_calibration))
    with open(stderr_path, "wb") as stderr:
        proc = subprocess.Popen(
            service_argv(*flags, "--rendezvous", rendezvous, "--drone", drone),
            stdout=subprocess.DEVNULL,
            stderr=stderr,
        )
    try:
        assert wait_until(lambda: "waiting for the flight controller" in stderr_path.read_text())
        received: list[imu_t] = []
        transport = TransportOptions(rendezvous=rendezvous)
        with (
            ZenohNode("listener", drone=drone, transport=transport) as node,
            SimFlightController(("127.0.0.1", port), Motion(accel_up=1.0)),
        ):
            node.subscribe(node.keys.imu, imu_t, received.append)
            assert wait_until(lambda: len(received) >= 20), stderr_path.read_text()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    log = stderr_path.read_text()
    assert "ERROR" not in log and "Traceback" not in log, log
    assert "imu_bridge stopped" in log
    assert accelerations(received)[:, 2].mean() == pytest.approx(1.0, abs=1e-3)


def test_a_malformed_calibration_exits_2_without_a_traceback(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{broken")
    argv = ["--mavlink", f"udpin:127.0.0.1:{free_udp_port()}", "--calibration", str(bad)]
    argv += ["--rendezvous", f"tcp/127.0.0.1:{free_port()}", "--drone", "imu_test_exit2"]
    done = subprocess.run(service_argv(*argv), capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert f"IMU calibration {bad} is not readable JSON" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.parametrize(
    ("flags", "complaint"),
    [
        (("--mavlink", "serial:ttyAMA0"), "e.g. serial:/dev/ttyAMA0:115200"),
        (("--dialect", "nope"), "unknown MAVLink dialect"),
        (("--rate", "0"), "--rate must be positive"),
        (("--mavlink", "missing.tlog"), "no such telemetry log"),
    ],
)
def test_bad_flags_are_refused_clearly(flags, complaint):
    with pytest.raises((ValueError, FileNotFoundError), match=complaint):
        imu_bridge.config_from_args(bridge_args(*flags))


def test_warns_when_the_serial_baud_cannot_carry_the_rate(caplog):
    caplog.set_level(logging.INFO, logger="pidrone")
    node = ReplayNode([], drone="baud")
    for url, rate in (("serial:/dev/ttyAMA0:921600", "100"), ("/dev/ttyACM0", "50")):
        config = bridge_config("--mavlink", url, "--rate", rate, "--calibration", "x")
        imu_bridge.build(node, config)
    assert "expect lost frames" not in caplog.text
    # The documented default link asks for what it carries: HIGHRES_IMU (63 bytes) and
    # ATTITUDE (28) in MAVLink 2 frames (12 bytes more each) are 115 B a sample, 11500 B/s at
    # 100 Hz, all of the 11520 B/s of 115200 baud; 50 Hz is half of it.
    default = bridge_config("--mavlink", imu_bridge.DEFAULT_URL, "--calibration", "x")
    assert imu_bridge.DEFAULT_URL == "serial:/dev/ttyAMA0:115200" and default.rate_hz == 50.0
    imu_bridge.build(node, default)
    assert "expect lost frames" not in caplog.text
    assert bridge_config("--mavlink", "serial:/dev/ttyAMA0:921600").rate_hz == 100.0
    assert bridge_config("--mavlink", "udpin:0.0.0.0:14550").rate_hz == 100.0
    assert bridge_config("--mavlink", "serial:/dev/ttyAMA0:57600").rate_hz == 25.0
    asked = bridge_config(
        "--mavlink", imu_bridge.DEFAULT_URL, "--rate", "100", "--calibration", "x"
    )
    imu_bridge.build(node, asked)
    assert (
        "at 100 Hz need about 11500 B/s, 100% of the 11520 B/s that 115200 baud carries"
        in caplog.text
    )
    assert "lower --rate (50 Hz fits)" in caplog.text


# -- telemetry logs --------------------------------------------------------------------------
def replay_tlog(path: Path, *flags: str) -> tuple[list[imu_t], imu_bridge.ImuBridge]:
    node = ReplayNode([], drone="tlog")
    bridge = imu_bridge.build(
        node, bridge_config("--mavlink", str(path), "--calibration", "/nonexist", *flags)
    )
    bridge.run()
    return [codec.decode(o.payload, imu_t, o.key) for o in node.outputs_on(node.keys.imu)], bridge


def test_a_tlog_is_read_as_fast_as_possible(tmp_path):
    path = tmp_path / "flight.tlog"
    motion = Motion(roll=0.1, pitch=0.2, yaw=-1.0, accel_up=1.25)
    start_unix_us = 1_700_000_000_000_000
    simulated_tlog(path, motion, seconds=2.0, start_unix_us=start_unix_us, delay_us=(800, 3000))
    msgs, bridge = replay_tlog(path, "--speed", "0")
    assert len(msgs) == 200 - 10  # every sample but the ten that set the clock
    np.testing.assert_allclose(accelerations(msgs), np.tile([0, 0, 1.25], (190, 1)), atol=1e-6)
    assert_increasing(msgs)
    # Stamped at the FC's sample time on the recorded clock, plus the smallest delay seen so
    # far: never more than the delays the log was written with, and only ever shrinking.
    sampled = [start_unix_us + 10_000_000 + (10 + k) * 10_000 for k in range(190)]
    implied_delay = np.array([m.header.utime for m in msgs]) - sampled
    assert implied_delay.min() >= 800 and implied_delay.max() <= 3000
    assert np.all(np.diff(implied_delay) <= 0)
    assert bridge.connections == 0  # a log is not a device


def test_a_tlog_plays_at_its_recorded_pace(tmp_path):
    path = tmp_path / "flight.tlog"
    simulated_tlog(path, Motion(), seconds=1.0)
    started = time.monotonic()
    msgs, _ = replay_tlog(path, "--speed", "4")
    assert len(msgs) == 90
    assert time.monotonic() - started >= 0.99 / 4  # never faster than the recording allows


def test_calibration_of_a_tlog_flight(tmp_path):
    path, cal = tmp_path / "biased.tlog", tmp_path / "cal.json"
    simulated_tlog(path, Motion(accel_bias_frd=(0.2, 0.1, -0.4)), seconds=0.5)
    raw, _ = replay_tlog(path, "--speed", "0")
    ImuCalibration((0.2, 0.1, -0.4)).save(cal)
    node = ReplayNode([], drone="tlog")
    bridge = imu_bridge.build(
        node, bridge_config("--mavlink", str(path), "--calibration", str(cal), "--speed", "0")
    )
    bridge.run()
    fixed = [codec.decode(o.payload, imu_t, o.key) for o in node.outputs]
    assert accelerations(raw)[:, 2].mean() == pytest.approx(0.4, abs=1e-6)
    np.testing.assert_allclose(accelerations(fixed).mean(axis=0), [0, 0, 0], atol=1e-6)
    assert json.loads(cal.read_text())["format"] == "pidrone-imu-calibration"
