"""MAVLink IMU messages to imu_t: frames, signs, gravity removal, calibration, bad samples."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as apm

from pidrone.services.hardware.mavlink_fc_model import FcModel, Motion
from pidrone.services.hardware.mavlink_imu import (
    ENU_FROM_NED,
    FLU_FROM_FRD,
    FRAME_ID,
    GRAVITY,
    BadSample,
    CalibrationError,
    ImuCalibration,
    MavlinkImuStream,
    body_sample,
    imu_from_mavlink,
    imu_is_finite,
    quaternion_enu_flu,
    rotation_from_quaternion,
    rotation_ned_frd,
)

MAV = apm.MAVLink(None)
ANGLE = st.floats(-math.pi, math.pi)


def messages(motion: Motion, kind: str, boot_us: int = 5_000_000) -> tuple[object, object]:
    """(IMU message, ATTITUDE) a noiseless FC with ``motion`` sends at ``boot_us``."""
    model = FcModel(motion)
    return model.message(kind, boot_us), model.message("ATTITUDE", boot_us)


def highres(accel: tuple[float, float, float], gyro=(0.0, 0.0, 0.0), time_usec: int = 1) -> object:
    return MAV.highres_imu_encode(time_usec, *accel, *gyro, 0, 0, 0, 0, 0, 0, 0, 0)


# -- frames and signs ------------------------------------------------------------------------
@settings(max_examples=200, deadline=None)
@given(ANGLE, st.floats(-1.5, 1.5), ANGLE)
def test_quaternion_is_the_frd_ned_rotation_seen_in_flu_enu(roll, pitch, yaw):
    q = quaternion_enu_flu(roll, pitch, yaw)
    expected = ENU_FROM_NED @ rotation_ned_frd(roll, pitch, yaw) @ FLU_FROM_FRD
    assert math.isclose(float(np.linalg.norm(q)), 1.0, abs_tol=1e-12)
    assert q[0] >= 0.0
    np.testing.assert_allclose(rotation_from_quaternion(q), expected, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(st.floats(-1.2, 1.2), st.floats(-1.2, 1.2), ANGLE)
def test_the_range_driver_reads_cos_roll_cos_pitch_from_the_quaternion(roll, pitch, yaw):
    w, x, y, z = quaternion_enu_flu(roll, pitch, yaw)  # ir_driver's tilt compensation
    assert w * w - x * x - y * y + z * z == pytest.approx(math.cos(roll) * math.cos(pitch))


def test_level_facing_north_turns_body_x_to_world_north():
    q = quaternion_enu_flu(0.0, 0.0, 0.0)
    np.testing.assert_allclose(q, [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)], atol=1e-12)
    np.testing.assert_allclose(rotation_from_quaternion(q) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    east = quaternion_enu_flu(0.0, 0.0, math.pi / 2)  # yaw +90°: facing east, ENU's +x
    np.testing.assert_allclose(east, [1, 0, 0, 0], atol=1e-12)


def test_nose_up_and_right_side_down_signs():
    nose_up = rotation_from_quaternion(quaternion_enu_flu(0.0, math.radians(20), 0.0))
    assert (nose_up @ [1, 0, 0])[2] > 0.3  # body x (forward) points up
    right_down = rotation_from_quaternion(quaternion_enu_flu(math.radians(20), 0.0, 0.0))
    assert (right_down @ [0, 1, 0])[2] > 0.3  # body y (left) points up


# -- gravity removal -------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["HIGHRES_IMU", "SCALED_IMU", "RAW_IMU"])
@pytest.mark.parametrize(
    "motion",
    [
        Motion(),
        Motion(roll=0.3, pitch=-0.25, yaw=2.0),
        Motion(accel_up=2.0),
        Motion(roll=-0.2, pitch=0.35, yaw=-1.0, accel_up=-1.5),
    ],
    ids=["level-hover", "tilted-hover", "level-up-2", "tilted-down-1.5"],
)
def test_linear_acceleration_is_world_enu_with_gravity_removed(kind, motion):
    imu = imu_from_mavlink(*messages(motion, kind))
    tolerance = 1e-6 if kind == "HIGHRES_IMU" else 0.03  # mG integers quantise
    np.testing.assert_allclose(imu.linear_acceleration, [0, 0, motion.accel_up], atol=tolerance)
    np.testing.assert_allclose(
        imu.orientation, quaternion_enu_flu(motion.roll, motion.pitch, motion.yaw), atol=1e-6
    )
    assert imu.header.frame_id == FRAME_ID


def test_free_fall_reads_minus_g():
    imu = imu_from_mavlink(highres((0.0, 0.0, 0.0)), messages(Motion(), "ATTITUDE")[1])
    np.testing.assert_allclose(imu.linear_acceleration, [0, 0, -GRAVITY], atol=1e-9)


def test_gyro_turns_from_frd_to_flu():
    imu, attitude = messages(Motion(gyro_frd=(0.1, 0.2, 0.3)), "HIGHRES_IMU")
    np.testing.assert_allclose(
        imu_from_mavlink(imu, attitude).angular_velocity, [0.1, -0.2, -0.3], atol=1e-6
    )


def test_scaled_imu_units_are_milli_g_and_milli_rad():
    msg = MAV.scaled_imu_encode(1234, 0, 0, -1000, 100, 0, 0, 0, 0, 0, 0)
    sample = body_sample(msg)
    np.testing.assert_allclose(sample.accel_frd, [0, 0, -GRAVITY])
    np.testing.assert_allclose(sample.gyro_frd, [0.1, 0, 0])
    assert sample.fc_time_us == 1_234_000 and sample.wrap_us == (1 << 32) * 1000


# -- bad samples -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "msg",
    [
        highres((math.nan, 0.0, -GRAVITY)),
        highres((0.0, 0.0, -GRAVITY), gyro=(math.inf, 0.0, 0.0)),
        highres((0.0, 0.0, -17 * GRAVITY)),
        MAV.scaled_imu_encode(1, 0, 0, 32767, 0, 0, 0, 0, 0, 0),
        MAV.raw_imu_encode(1, 0, -32768, 0, 0, 0, 0, 0, 0, 0),
        MAV.attitude_encode(1, 0, 0, 0, 0, 0, 0),
    ],
    ids=["nan-accel", "inf-gyro", "above-16g", "scaled-rail", "raw-rail", "not-imu"],
)
def test_bad_samples_are_refused(msg):
    with pytest.raises(BadSample):
        body_sample(msg)


def test_non_finite_attitude_is_refused():
    imu, _ = messages(Motion(), "HIGHRES_IMU")
    with pytest.raises(BadSample, match="ATTITUDE"):
        imu_from_mavlink(imu, MAV.attitude_encode(1, math.nan, 0, 0, 0, 0, 0))


FIELD = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32), st.just(math.nan))


@settings(max_examples=300, deadline=None)
@given(st.tuples(FIELD, FIELD, FIELD), st.tuples(FIELD, FIELD, FIELD), st.tuples(FIELD, FIELD))
def test_any_float_input_gives_a_finite_imu_or_a_refusal(accel, gyro, tilt):
    attitude = MAV.attitude_encode(1, tilt[0], tilt[1], 0.0, 0, 0, 0)
    try:
        imu = imu_from_mavlink(highres(accel, gyro), attitude)
    except BadSample:
        return
    assert imu_is_finite(imu)


# -- calibration -----------------------------------------------------------------------------
def test_calibration_removes_a_bias():
    bias = (0.3, -0.2, 0.5)
    level = imu_from_mavlink(*messages(Motion(accel_bias_frd=bias), "HIGHRES_IMU"))
    # facing north: FRD x (forward) is ENU +y, FRD y (right) is ENU +x, FRD z (down) is ENU -z
    np.testing.assert_allclose(level.linear_acceleration, [-0.2, 0.3, -0.5], atol=1e-6)
    imu, attitude = messages(Motion(roll=0.1, accel_bias_frd=bias), "HIGHRES_IMU")
    fixed = imu_from_mavlink(imu, attitude, ImuCalibration(bias))
    np.testing.assert_allclose(fixed.linear_acceleration, [0, 0, 0], atol=1e-6)


def test_calibration_file_round_trip(tmp_path: Path):
    path = tmp_path / "sub" / "imu_calibration.json"
    ImuCalibration((0.1, -0.2, 0.3)).save(path, samples=42)
    loaded = ImuCalibration.load(path)
    assert loaded.offset_frd == pytest.approx((0.1, -0.2, 0.3))
    assert loaded.source == str(path)
    assert json.loads(path.read_text())["samples"] == 42


def test_missing_calibration_file_is_not_an_error_of_its_own(tmp_path: Path):
    with pytest.raises(FileNotFoundError):
        ImuCalibration.load(tmp_path / "none.json")


@pytest.mark.parametrize(
    ("content", "complaint"),
    [
        ("{not json", "not readable JSON"),
        ('{"accel_offset_frd_mps2": [0, 0, 0]}', "not a pidrone-imu-calibration file"),
        ('{"format": "pidrone-imu-calibration", "accel_offset_frd_mps2": [0, 0]}', "3 finite"),
        ('{"format": "pidrone-imu-calibration", "accel_offset_frd_mps2": [0, "a", 0]}', "3 fin"),
        ('{"format": "pidrone-imu-calibration", "accel_offset_frd_mps2": [0, 0, 9]}', "exceed"),
    ],
)
def test_malformed_calibration_files_are_refused_clearly(tmp_path: Path, content, complaint):
    path = tmp_path / "cal.json"
    path.write_text(content)
    with pytest.raises(CalibrationError, match=complaint) as err:
        ImuCalibration.load(path)
    assert str(path) in str(err.value)


# -- a stream of messages --------------------------------------------------------------------
class Feed:
    """Feeds a MavlinkImuStream with a noiseless FC's messages, 100 Hz, 2 ms of delay."""

    def __init__(self, stream: MavlinkImuStream) -> None:
        self.stream = stream
        self.model = FcModel(Motion())
        self.published: list = []

    def tick(self, boot_us: int, kinds: tuple[str, ...] = ("HIGHRES_IMU",), attitude=True):
        local = 1_700_000_000_000_000 + boot_us + 2000
        if attitude:
            self.stream.feed(self.model.message("ATTITUDE", boot_us), local)
        for kind in kinds:
            imu = self.stream.feed(self.model.message(kind, boot_us), local)
            if imu is not None:
                self.published.append((kind, imu))


def test_stream_reads_the_preferred_message_and_falls_back_when_it_stops():
    feed = Feed(MavlinkImuStream())
    for k in range(50):
        feed.tick(k * 10_000, ("SCALED_IMU", "HIGHRES_IMU"))
    assert {kind for kind, _ in feed.published} == {"HIGHRES_IMU"}
    assert len(feed.published) == 50 - 10  # the first ten set the clock
    for k in range(50, 300):  # HIGHRES_IMU stops: after 1 s SCALED_IMU takes over
        feed.tick(k * 10_000, ("SCALED_IMU",))
    kinds = [kind for kind, _ in feed.published]
    assert kinds[-1] == "SCALED_IMU"
    times = [imu.header.utime for _, imu in feed.published]
    assert all(b > a for a, b in itertools.pairwise(times))


def test_stream_reads_the_first_imu_only():
    feed = Feed(MavlinkImuStream())
    for k in range(20):
        feed.tick(k * 10_000)
        second_imu = MAV.highres_imu_encode(k * 10_000, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1)
        assert feed.stream.feed(second_imu, 1_700_000_000_000_000 + k * 10_000 + 2000) is None
    assert len(feed.published) == 10  # twenty of the first IMU, less the ten that set the clock
    assert [imu.header.seq for _, imu in feed.published] == list(range(10))


def test_stream_needs_a_recent_attitude():
    feed = Feed(MavlinkImuStream())
    for k in range(30):
        feed.tick(k * 10_000, attitude=False)
    assert feed.published == [] and feed.stream.counts.no_attitude == 20


def test_stream_stamps_the_fc_sample_time_and_counts_junk():
    stream = MavlinkImuStream()
    feed = Feed(stream)
    stream.feed(apm.MAVLink_bad_data(b"\x01\x02", "Bad prefix"), 0)
    stream.feed(apm.MAVLink_unknown(17000, bytearray(b"xx")), 0)
    for k in range(20):
        feed.tick(k * 10_000)
    assert stream.counts.bad_frames == 1 and stream.counts.unknown_frames == 1
    first = feed.published[0][1]
    assert first.header.utime == 1_700_000_000_000_000 + 10 * 10_000 + 2000
    assert [imu.header.seq for _, imu in feed.published] == list(range(10))
