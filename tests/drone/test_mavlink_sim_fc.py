"""The simulated flight controller and the .tlog writer, checked with pymavlink itself."""

from __future__ import annotations

import json
import math
import signal
import struct
import threading
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common

from pidrone.services.hardware.mavlink_fc_model import FcModel, Motion, foreign_frames
from pidrone.services.hardware.mavlink_imu import GRAVITY
from pidrone.services.hardware.mavlink_sim_device import SimFlightController, free_udp_port
from pidrone.services.hardware.mavlink_sim_fc import main
from pidrone.services.hardware.mavlink_tlog import simulated_frames, simulated_tlog


def test_specific_force_of_a_tilted_hover_is_one_g_up():
    motion = Motion(roll=0.3, pitch=-0.2, yaw=1.0)
    force = motion.specific_force_frd(0.0, np.random.default_rng(0))
    assert float(np.linalg.norm(force)) == pytest.approx(GRAVITY)
    level = Motion().specific_force_frd(0.0, np.random.default_rng(0))
    np.testing.assert_allclose(level, [0, 0, -GRAVITY])  # FRD: gravity's reaction points up


def test_tlog_reads_back_with_pymavlink(tmp_path: Path):
    path = tmp_path / "flight.tlog"
    records = simulated_frames(Motion(accel_up=1.0), seconds=1.0, rate_hz=50, seed=3)
    assert simulated_tlog(path, Motion(accel_up=1.0), seconds=1.0, rate_hz=50, seed=3) == 101
    raw = path.read_bytes()
    (first_us,) = struct.unpack(">Q", raw[:8])
    assert first_us == records[0][0] & ~3 and raw[8] == 0xFD  # timestamp, then a v2 frame
    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    seen: dict[str, int] = {}
    stamps = []
    while (msg := log.recv_msg()) is not None:
        seen[msg.get_type()] = seen.get(msg.get_type(), 0) + 1
        stamps.append(round(msg._timestamp * 1e6))
    log.close()
    assert seen == {"HEARTBEAT": 1, "ATTITUDE": 50, "HIGHRES_IMU": 50}
    assert stamps == [usec & ~3 for usec, _ in records]


def test_mavlink1_frames_and_boot_time_wrap():
    records = simulated_frames(
        Motion(), seconds=0.1, imu="SCALED_IMU", mavlink1=True, boot_ms_start=(1 << 32) - 50
    )
    parser = apm.MAVLink(None)
    frames = [frame for _, frame in records]
    assert all(frame[0] == 0xFE for frame in frames)
    times = [parser.parse_char(frame).time_boot_ms for frame in frames]
    assert max(times) > (1 << 32) - 50 and min(times) < 50  # it wrapped inside the flight


@pytest.mark.parametrize(("dialect", "expected"), [(apm, "BAD_DATA"), (common, "UNKNOWN_150")])
def test_foreign_frames_cannot_be_read_in_our_dialects(dialect, expected):
    parser = dialect.MAVLink(None)
    parser.robust_parsing = True
    kinds = [parser.parse_char(frame).get_type() for frame in foreign_frames()]
    assert kinds == [expected, "UNKNOWN_17000"]


def test_integer_messages_saturate_on_the_rail():
    model = FcModel(Motion())
    assert model.message("SCALED_IMU", 0, fault="saturated").zacc == 32767
    assert math.isnan(model.message("HIGHRES_IMU", 0, fault="nan").xacc)


def test_answers_set_message_interval_and_streams():
    port = free_udp_port()
    ground = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="ardupilotmega")
    try:
        with SimFlightController(("127.0.0.1", port), refuse=["RAW_IMU"]) as fc:
            heartbeat = ground.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
            assert heartbeat is not None and heartbeat.get_srcSystem() == 1
            for message in ("ATTITUDE", "RAW_IMU"):
                msg_id = getattr(apm, f"MAVLINK_MSG_ID_{message}")
                ground.mav.command_long_send(1, 1, 511, 0, msg_id, 20_000, 0, 0, 0, 0, 0)
            acks = [ground.recv_match(type="COMMAND_ACK", blocking=True, timeout=10) for _ in "ab"]
            assert [a.result for a in acks] == [apm.MAV_RESULT_ACCEPTED, apm.MAV_RESULT_DENIED]
            attitude = ground.recv_match(type="ATTITUDE", blocking=True, timeout=10)
            assert attitude is not None
            assert [(r.message, r.interval_us) for r in fc.requests] == [
                ("ATTITUDE", 20_000),
                ("RAW_IMU", 20_000),
            ]
            assert fc.streaming == {"ATTITUDE": pytest.approx(50.0)}
            uptime = fc.boot_us()
            fc.reboot(downtime_s=0.0)
            assert fc.boot_us() < uptime and fc.streaming == {}  # time restarts, streams forgotten
            assert ground.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None
    finally:
        ground.close()


def test_runs_from_the_command_line(capsys):
    handler = signal.getsignal(signal.SIGINT)
    assert main(["--udp", f"127.0.0.1:{free_udp_port()}", "--seconds", "0.3"]) == 0
    assert signal.getsignal(signal.SIGINT) is handler  # left as it found it
    assert "HEARTBEAT" in capsys.readouterr().out
    assert main(["--bias", "1,2"]) == 2


def test_records_the_odometry_it_receives_and_streams_system_time(tmp_path: Path):
    """``pidrone sim-fc --autopilot px4 --record-odometry FILE``: a PX4 heartbeat, SYSTEM_TIME
    on request, and each ODOMETRY a companion sends as one JSON line (NaN as null)."""
    port, out = free_udp_port(), tmp_path / "odometry.jsonl"
    argv = ["--udp", f"127.0.0.1:{port}", "--autopilot", "px4", "--seconds", "2"]
    ground = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")
    fc = threading.Thread(target=main, args=([*argv, "--record-odometry", str(out)],))
    fc.start()
    try:
        heartbeat = ground.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        assert heartbeat is not None and heartbeat.autopilot == common.MAV_AUTOPILOT_PX4
        msg_id = common.MAVLINK_MSG_ID_SYSTEM_TIME
        ground.mav.command_long_send(1, 1, 511, 0, msg_id, 100_000, 0, 0, 0, 0, 0)
        first = ground.recv_match(type="SYSTEM_TIME", blocking=True, timeout=5)
        second = ground.recv_match(type="SYSTEM_TIME", blocking=True, timeout=5)
        assert first is not None and second is not None
        assert 50 <= second.time_boot_ms - first.time_boot_ms <= 250  # 10 Hz, in ms since boot
        pose = [math.nan] + [0.0] * 20  # MAVLink's "covariance unknown"
        velocity = [0.0] * 11 + [0.04] + [0.0] * 9
        for z in (-0.5, -0.6):
            ground.mav.odometry_send(
                123_456,
                common.MAV_FRAME_LOCAL_NED,
                common.MAV_FRAME_BODY_FRD,
                0,
                0,
                z,
                [1, 0, 0, 0],
                0,
                0,
                0.2,
                0,
                0,
                0,
                pose,
                velocity,
                3,
                common.MAV_ESTIMATOR_TYPE_VISION,
            )
    finally:
        fc.join(10)
        ground.close()
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert [line["z"] for line in lines] == pytest.approx([-0.5, -0.6])
    first_line = lines[0]
    assert first_line["pose_covariance"][0] is None and first_line["pose_covariance"][1] == 0
    assert first_line["velocity_covariance"][11] == pytest.approx(0.04)
    assert (first_line["time_usec"], first_line["reset_counter"]) == (123_456, 3)
    assert first_line["frame_id"] == common.MAV_FRAME_LOCAL_NED
    assert 0 < first_line["boot_us"] < 2_500_000 and first_line["source"] == [255, 0]
