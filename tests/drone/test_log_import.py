"""``pidrone log import``: flight logs with a known motion (``flightlogs``) become scenarios whose
IMU, range and reference are that motion, on the flight controller's clock; ukf2d replayed on
them follows the reference. The command itself: ``test_log_import_command.py``."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm

from pidrone.interfaces import codec, ground_truth_t, imu_t, range_t
from pidrone.services.hardware.mavlink_imu import (
    BOOT_MS_WRAP_US,
    FRAME_ID,
    quaternion_enu_flu,
)
from pidrone.services.hardware.mavlink_tlog import write_tlog
from pidrone.services.tools import scenario
from pidrone.services.tools.flightlog.scenario import ImportResult
from pidrone.services.tools.flightlog.series import LogImportError
from pidrone.services.tools.flightlog.timeline import REBOOT_GAP_US, FcTimeline, TimeOutOfLine
from pidrone.services.tools.flightlog.tlog import pressure_altitude
from tests.drone.log_import_support import (
    BOOT_US,
    FLIGHT,
    convert,
    decoded,
    header_seconds,
)
from tests.support.flightlogs import (
    BARO_ZERO,
    START_UNIX_US,
    flight_bin,
    flight_frames,
    flight_tlog,
    insert_garbage,
    isa_pressure_hpa,
)


def replay_rmse(result: ImportResult, *flags: str) -> dict:
    parser = argparse.ArgumentParser()
    scenario.add_replay_arguments(parser)
    args = parser.parse_args(["scenario.lcmlog", *flags])
    configs = scenario.EstimatorConfigs.from_args(args)
    _, collector = scenario.replay_events(result.events, ["ukf2d"], configs)
    return collector.summary()["estimators"]


# -- the flight controller's clock ------------------------------------------------------------
def test_the_fc_timeline_unwraps_time_boot_ms_and_joins_the_time_fields():
    timeline = FcTimeline()
    near_wrap_ms = (1 << 32) - 20
    usec = near_wrap_ms * 1000  # time_usec does not wrap; time_boot_ms does, 20 ms later
    stamps = []
    for k in range(50):
        boot_ms = (near_wrap_ms + k) & 0xFFFFFFFF
        stamps.append(timeline.stamp(boot_ms * 1000, BOOT_MS_WRAP_US, arrival_us=k * 1000))
        stamps.append(timeline.stamp(usec + k * 1000 + 400, None, arrival_us=k * 1000 + 400))
    assert stamps == [usec + k * 1000 + d for k in range(50) for d in (0, 400)]
    assert timeline.reboots == 0


def test_the_fc_timeline_continues_after_a_reboot():
    with_arrivals, without_arrivals = FcTimeline(), FcTimeline()
    for k in range(10):
        with_arrivals.stamp(30_000_000 + k * 10_000, None, arrival_us=k * 10_000)
        without_arrivals.stamp(30_000_000 + k * 10_000)
    # Booted again: its time restarts near zero; the recorder saw a 4 s silence. The first
    # sample of the new clock is only believed with the second.
    with pytest.raises(TimeOutOfLine):
        with_arrivals.stamp(1_500_000, None, arrival_us=90_000 + 4_000_000)
    after = with_arrivals.stamp(1_510_000, None, arrival_us=90_000 + 4_010_000)
    assert after == 30_090_000 + 4_010_000
    assert with_arrivals.stamp(1_520_000, None, arrival_us=4_110_000) == after + 10_000
    with pytest.raises(TimeOutOfLine):
        without_arrivals.stamp(1_500_000)
    assert without_arrivals.stamp(1_510_000) == 30_090_000 + REBOOT_GAP_US
    assert REBOOT_GAP_US > 2_000_000  # estimators start over after 2 s of nothing
    assert (with_arrivals.reboots, without_arrivals.reboots) == (1, 1)


def test_the_fc_timeline_believes_a_jump_only_when_the_next_sample_agrees():
    timeline = FcTimeline()
    stamps = [timeline.stamp(5_000_000 + k * 10_000, None, arrival_us=k * 10_000) for k in range(5)]
    # A corrupt time stamp, far ahead of the arrival times, then one far back: each alone.
    for corrupt in (900_000_000, 1_000, 1 << 60):
        with pytest.raises(TimeOutOfLine):
            timeline.stamp(corrupt, None, arrival_us=50_000)
    assert timeline.stamp(5_050_000, None, arrival_us=50_000) == 5_050_000  # the line goes on
    assert (timeline.out_of_line, timeline.reboots) == (3, 0)
    # Racing ahead of the arrival times twice running is a new clock: continued after the old.
    with pytest.raises(TimeOutOfLine):
        timeline.stamp(9_000_000, None, arrival_us=60_000)
    assert timeline.stamp(9_010_000, None, arrival_us=70_000) == 5_050_000 + 20_000
    assert (timeline.out_of_line, timeline.reboots) == (3, 1)
    assert stamps == [5_000_000 + k * 10_000 for k in range(5)]
    # Without arrival times, a confirmed jump ahead is a pause in logging: times kept.
    dataflash = FcTimeline()
    dataflash.stamp(1_000_000)
    with pytest.raises(TimeOutOfLine):
        dataflash.stamp(8_000_000)
    assert dataflash.stamp(8_010_000) == 8_010_000 and dataflash.reboots == 0


def test_pressure_altitude_inverts_the_standard_atmosphere():
    for altitude in (-100.0, 0.0, 120.0, 1500.0, 3000.0):
        assert pressure_altitude(isa_pressure_hpa(altitude)) == pytest.approx(altitude, abs=1e-3)


# -- .tlog -----------------------------------------------------------------------------------
@pytest.mark.parametrize(("imu", "tolerance"), [("HIGHRES_IMU", 1e-4), ("SCALED_IMU", 0.02)])
def test_tlog_imu_is_the_vertical_acceleration_in_world_enu(tmp_path, imu, tolerance):
    result = convert(flight_tlog(tmp_path / "f.tlog", imu=imu))
    imus = decoded(result, "sensor/imu", imu_t)
    assert len(imus) == 300  # 6 s at 50 Hz, every sample paired with an ATTITUDE
    accel = np.array([m.linear_acceleration for m in imus])
    t = header_seconds(imus)
    np.testing.assert_allclose(accel[:, 2], FLIGHT.accel(t), atol=tolerance)
    np.testing.assert_allclose(accel[:, :2], 0.0, atol=tolerance)  # it only moves up and down
    assert np.ptp(accel[:, 2]) > 3.5  # ±2 m/s²: gravity was removed, not the motion
    expected_q = quaternion_enu_flu(FLIGHT.roll, FLIGHT.pitch, FLIGHT.yaw)
    np.testing.assert_allclose(imus[0].orientation, expected_q, atol=1e-6)
    assert {m.header.frame_id for m in imus} == {FRAME_ID}
    assert f"{imu} + ATTITUDE" in result.summary_lines()[1]


def test_imu_samples_far_from_any_attitude_are_left_out(tmp_path):
    parser = apm.MAVLink(None)
    records = [
        (t, frame)
        for t, frame in flight_frames()
        if parser.parse_char(frame).get_type() != "ATTITUDE" or t < START_UNIX_US + 13_000_000
    ]
    path = tmp_path / "f.tlog"
    write_tlog(path, records)  # no ATTITUDE after FC time 12.98 s
    result = convert(path)
    imus = decoded(result, "sensor/imu", imu_t)
    assert len(imus) == 150 + 25  # and those up to 0.5 s after the last ATTITUDE
    assert header_seconds(imus)[-1] == pytest.approx(13.48)
    assert result.skipped["IMU samples with no attitude within 0.5 s"] == 300 - 175


def test_tlog_range_is_the_downward_rangefinder(tmp_path):
    result = convert(flight_tlog(tmp_path / "f.tlog"))
    ranges = decoded(result, "sensor/range", range_t)
    assert len(ranges) == 120 - 12  # every tenth reading had no return: left out, counted
    values = np.array([m.range for m in ranges])
    np.testing.assert_allclose(values, FLIGHT.z(header_seconds(ranges)), atol=0.0051)  # cm
    assert {(m.min_range, m.max_range) for m in ranges} == {(0.05, 4.0)}
    assert {m.header.frame_id for m in ranges} == {"range_sensor"}
    assert result.range_kind == "rangefinder"
    assert result.skipped["rangefinder readings without a valid return"] == 12
    assert "rangefinder: DISTANCE_SENSOR id 1, downward" in "\n".join(result.summary_lines())


@pytest.mark.parametrize("reference", ["GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"])
def test_tlog_reference_is_the_fc_estimate_on_the_range_zero(tmp_path, reference):
    result = convert(flight_tlog(tmp_path / "f.tlog", reference=reference))
    truth = decoded(result, "truth/state", ground_truth_t)
    assert len(truth) == 60
    t = header_seconds(truth)
    # The FC's zero is 0.30 m off the rangefinder's: moved onto it (mm and cm quantisation).
    np.testing.assert_allclose([m.z for m in truth], FLIGHT.z(t), atol=0.006)
    np.testing.assert_allclose([m.z_dot for m in truth], FLIGHT.z_dot(t), atol=0.006)
    assert result.reference_offset_m == pytest.approx(0.30, abs=0.006)
    assert {m.header.frame_id for m in truth} == {"fc_estimate"}
    assert f"FC estimate: {reference}" in "\n".join(result.summary_lines())


def test_a_glitch_of_the_range_does_not_move_the_reference(tmp_path):
    result = convert(flight_tlog(tmp_path / "f.tlog", range_glitches={0: 3.0, 3: 0.2}))
    assert result.reference_offset_m == pytest.approx(0.30, abs=0.006)  # the median of 2 s
    truth = decoded(result, "truth/state", ground_truth_t)
    np.testing.assert_allclose([m.z for m in truth], FLIGHT.z(header_seconds(truth)), atol=0.006)


def test_times_are_the_fc_clock_sorted_and_monotonic(tmp_path):
    result = convert(flight_tlog(tmp_path / "f.tlog"))
    event_times = [utime for utime, _, _ in result.events]
    assert event_times == sorted(event_times)
    for suffix, msg_type in (("imu", imu_t), ("range", range_t), ("state", ground_truth_t)):
        messages = decoded(result, suffix, msg_type)
        times = [m.header.utime for m in messages]
        assert np.all(np.diff(times) > 0), suffix
        assert [m.header.seq for m in messages] == list(range(len(messages)))
    headers = {}
    for utime, key, payload in result.events:
        msg = codec.decode(payload, codec.identify(payload), key)
        headers.setdefault(key, []).append(msg.header.utime == utime)
    assert all(all(same) for same in headers.values())  # each event at its header time
    assert event_times[0] == BOOT_US  # FC time, not the recorder's Unix time
    assert result.duration_s == pytest.approx(6.0, abs=0.05)


def test_without_a_rangefinder_the_barometer_is_the_range(tmp_path):
    result = convert(flight_tlog(tmp_path / "f.tlog", rangefinder_hz=None))
    ranges = decoded(result, "sensor/range", range_t)
    assert len(ranges) == 60
    relative = FLIGHT.z(header_seconds(ranges)) - FLIGHT.z(BOOT_US / 1e6)
    np.testing.assert_allclose([m.range for m in ranges], relative, atol=2e-3)
    assert {m.header.frame_id for m in ranges} == {"baro_relative"}
    assert ranges[0].range == 0.0 and ranges[0].min_range < -1.0  # it may go below its zero
    assert (
        "barometric altitude relative to the first sample: SCALED_PRESSURE"
        in (result.summary_lines()[2])
    )
    # The reference moved onto the barometer's zero: the first sample's altitude.
    truth = decoded(result, "truth/state", ground_truth_t)
    np.testing.assert_allclose(
        [m.z for m in truth], FLIGHT.z(header_seconds(truth)) - FLIGHT.z(BOOT_US / 1e6), atol=3e-3
    )


def test_range_source_flag(tmp_path):
    both = flight_tlog(tmp_path / "both.tlog")
    assert convert(both, range_source="baro").range_kind == "baro"
    assert convert(both, range_source="rangefinder").range_kind == "rangefinder"
    baro_only = flight_tlog(tmp_path / "baro.tlog", rangefinder_hz=None)
    with pytest.raises(LogImportError, match=r"no downward rangefinder readings.*baro or auto"):
        convert(baro_only, range_source="rangefinder")
    rangefinder_only = flight_tlog(tmp_path / "rf.tlog", baro_hz=None)
    with pytest.raises(LogImportError, match="no barometer"):
        convert(rangefinder_only, range_source="baro")


def test_a_wrap_of_time_boot_ms_keeps_times_monotonic(tmp_path):
    wrap_ms = (1 << 32) - 3000  # the 49.7-day wrap comes 3 s into the log
    result = convert(flight_tlog(tmp_path / "f.tlog", boot_ms_start=wrap_ms))
    imus = decoded(result, "sensor/imu", imu_t)
    ranges = decoded(result, "sensor/range", range_t)
    assert len(imus) == 300 and len(ranges) == 108 and result.reboots == 0
    for messages in (imus, ranges):
        assert np.all(np.diff([m.header.utime for m in messages]) > 0)
    t = header_seconds(ranges)
    assert t[0] < BOOT_MS_WRAP_US / 1e6 < t[-1]
    np.testing.assert_allclose([m.range for m in ranges], FLIGHT.z(t), atol=0.0051)


def test_a_reboot_in_the_log_continues_the_time_line(tmp_path):
    before = flight_frames(seconds=3.0)
    # Rebooted: 2 s after the last frame, the FC talks again, its clock 1 s after boot.
    last_arrival = max(t for t, _ in before)
    after = flight_frames(
        seconds=3.0, boot_ms_start=1000, start_unix_us=last_arrival + 2_000_000 - 1_000_000
    )
    path = tmp_path / "reboot.tlog"
    write_tlog(path, before + after)
    result = convert(path)
    assert result.reboots == 1
    assert "clock restarted 1 time(s) (a reboot)" in "\n".join(result.summary_lines())
    imus = decoded(result, "sensor/imu", imu_t)
    assert len(imus) == 300 - 1  # the new clock's first sample is only believed with the next
    assert result.skipped["samples with a time stamp out of line with the others"] == 0
    times = np.array([m.header.utime for m in imus])
    steps = np.diff(times)
    assert np.all(steps > 0)
    # The silence as recorded (delays of 0.5-3 ms), and the 20 ms of the sample left out.
    assert 1_995_000 <= steps.max() <= 2_000_000 + 20_000 + 5_000


@pytest.mark.parametrize(("name", "make"), [("f.tlog", flight_tlog), ("f.bin", flight_bin)])
def test_corrupt_bytes_in_the_middle_are_skipped_and_counted(tmp_path, name, make):
    clean = convert(make(tmp_path / f"clean-{name}"))
    path = make(tmp_path / name)
    insert_garbage(path, 0.5, bytes(range(7, 60)))
    result = convert(path)
    if name.endswith(".bin"):
        assert result.skipped["corrupt bytes"] == 53  # exactly the bytes put in
    else:
        assert result.skipped["corrupt frames"] >= 1  # the garbage, and a frame it cut
    assert "corrupt" in "\n".join(result.summary_lines())
    assert len(result.events) >= len(clean.events) - 3  # at most one record lost per stream
    times = [utime for utime, _, _ in result.events]
    assert times == sorted(times)


# -- .bin (DataFlash) --------------------------------------------------------------------------
def test_dataflash_becomes_the_same_scenario(tmp_path):
    result = convert(flight_bin(tmp_path / "00000042.BIN"))
    imus = decoded(result, "sensor/imu", imu_t)
    assert len(imus) == 600  # the second IMU (I = 1) is not read, though written first
    accel = np.array([m.linear_acceleration for m in imus])
    np.testing.assert_allclose(accel[:, 2], FLIGHT.accel(header_seconds(imus)), atol=1e-4)
    np.testing.assert_allclose(accel[:, :2], 0.0, atol=1e-4)
    # ATT's degrees became MAVLink's radians: the same orientation as from the .tlog.
    expected_q = quaternion_enu_flu(FLIGHT.roll, FLIGHT.pitch, FLIGHT.yaw)
    np.testing.assert_allclose(imus[0].orientation, expected_q, atol=1e-6)
    ranges = decoded(result, "sensor/range", range_t)
    assert len(ranges) == 108  # Stat NoData left out; the forward rangefinder not read
    np.testing.assert_allclose(
        [m.range for m in ranges], FLIGHT.z(header_seconds(ranges)), atol=1e-6
    )
    assert {(m.min_range, m.max_range) for m in ranges} == {(0.05, 4.0)}  # RNGFND2_MIN/_MAX
    assert "rangefinder: RFND instance 1, downward" in "\n".join(result.summary_lines())
    truth = decoded(result, "truth/state", ground_truth_t)
    t = header_seconds(truth)
    np.testing.assert_allclose([m.z for m in truth], FLIGHT.z(t), atol=1e-5)  # core 0 only
    np.testing.assert_allclose([m.z_dot for m in truth], FLIGHT.z_dot(t), atol=1e-5)
    assert result.events[0][0] == BOOT_US
    assert "FC estimate: XKF1 (EKF3: PD, VD)" in "\n".join(result.summary_lines())


def test_dataflash_older_layouts_and_a_position_reference(tmp_path):
    params = {"RNGFND2_MIN_CM": 10.0, "RNGFND2_MAX_CM": 700.0}
    path = flight_bin(tmp_path / "old.bin", rangefinder="RFND_CM", reference="POS", params=params)
    result = convert(path)
    ranges = decoded(result, "sensor/range", range_t)
    # Dist in cm (format C): DFReader's ×0.01 makes it metres, to the cm it was logged in.
    np.testing.assert_allclose(
        [m.range for m in ranges], FLIGHT.z(header_seconds(ranges)), atol=0.006
    )
    assert {(m.min_range, m.max_range) for m in ranges} == {(0.10, 7.0)}
    truth = decoded(result, "truth/state", ground_truth_t)
    t = header_seconds(truth)
    np.testing.assert_allclose([m.z for m in truth], FLIGHT.z(t), atol=0.006)
    # POS has no velocity: ż is differentiated from z (10 Hz: a few cm/s off at the ends).
    np.testing.assert_allclose([m.z_dot for m in truth][1:-1], FLIGHT.z_dot(t)[1:-1], atol=0.02)
    assert "POS (RelHomeAlt)" in "\n".join(result.summary_lines())


@pytest.mark.parametrize(("ekf_type", "used"), [(None, "XKF1"), (3, "XKF1"), (2, "NKF1")])
def test_dataflash_reference_is_the_ekf_the_vehicle_flew_on(tmp_path, ekf_type, used):
    params = {"RNGFND2_MIN": 0.05, "RNGFND2_MAX": 4.0}
    if ekf_type is not None:
        params["AHRS_EKF_TYPE"] = ekf_type
    path = flight_bin(tmp_path / "f.bin", reference=("XKF1", "NKF1"), params=params)
    assert f"FC estimate: {used} (" in "\n".join(convert(path).summary_lines())


def test_dataflash_without_a_rangefinder_uses_baro_relative_to_its_first_sample(tmp_path):
    result = convert(flight_bin(tmp_path / "f.bin", rangefinder=None, params={}))
    ranges = decoded(result, "sensor/range", range_t)
    t = header_seconds(ranges)
    # BARO.Alt is FLIGHT.z + 0.7 m: relative to its first sample, the 0.7 is gone.
    assert BARO_ZERO > 0
    np.testing.assert_allclose([m.range for m in ranges], FLIGHT.z(t) - FLIGHT.z(t[0]), atol=1e-5)
    assert {m.header.frame_id for m in ranges} == {"baro_relative"}


# -- replaying the scenario --------------------------------------------------------------------
def test_ukf2d_replayed_on_an_imported_tlog_follows_the_reference(tmp_path):
    result = convert(flight_tlog(tmp_path / "f.tlog", seconds=10.0))
    scores = replay_rmse(result)
    assert scores["ukf2d"]["count"] > 400
    assert scores["ukf2d"]["rmse"] < 0.01  # the drone swings ±0.2 m


def test_ukf2d_replayed_on_a_noisy_barometer_beats_the_raw_readings(tmp_path):
    path = flight_tlog(tmp_path / "f.tlog", seconds=20.0, rangefinder_hz=None, baro_noise=0.1)
    result = convert(path)
    assert result.residual_m is not None and result.residual_m[1] == pytest.approx(0.1, rel=0.3)
    scores = replay_rmse(result, "--ir-var", "0.01")
    assert scores["ir_raw"]["rmse"] == pytest.approx(0.1, rel=0.3)
    assert scores["ukf2d"]["rmse"] < 0.5 * scores["ir_raw"]["rmse"]
