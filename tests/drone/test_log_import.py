"""``pidrone log import``: flight logs with a known motion (``flightlogs``) become scenarios whose
IMU, range and reference are that motion, on the flight controller's clock; ukf2d replayed on
them follows the reference; bad input gets one line and exit 2, and leaves nothing behind."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm

from pidrone.interfaces import codec, ground_truth_t, imu_t, range_t
from pidrone.interfaces.eventlog import EventLogWriter, read_events
from pidrone.services.hardware.mavlink_imu import (
    BOOT_MS_WRAP_US,
    FRAME_ID,
    ImuCalibration,
    quaternion_enu_flu,
)
from pidrone.services.hardware.mavlink_tlog import write_tlog
from pidrone.services.tools import cli, log_import, scenario
from pidrone.services.tools.flightlog.scenario import (
    ImportOptions,
    ImportResult,
    import_log,
    log_events,
)
from pidrone.services.tools.flightlog.series import LogImportError
from pidrone.services.tools.flightlog.timeline import REBOOT_GAP_US, FcTimeline, TimeOutOfLine
from pidrone.services.tools.flightlog.tlog import pressure_altitude
from tests.support.flightlogs import (
    BARO_ZERO,
    BOOT_MS_START,
    START_UNIX_US,
    Flight,
    flight_bin,
    flight_frames,
    flight_tlog,
    insert_garbage,
    isa_pressure_hpa,
)

FLIGHT = Flight()
BOOT_US = BOOT_MS_START * 1000


# -- helpers ---------------------------------------------------------------------------------
def convert(path: Path, **options: object) -> ImportResult:
    return import_log(path, ImportOptions(drone="test", **options))  # type: ignore[arg-type]


def decoded(result: ImportResult, suffix: str, msg_type: type) -> list:
    return [codec.decode(p, msg_type, k) for _, k, p in result.events if k.endswith(suffix)]


def header_seconds(messages: list) -> np.ndarray:
    """Header times as the flight controller's boot time in seconds (what ``Flight`` takes)."""
    return np.array([m.header.utime for m in messages]) / 1e6


def import_args(log: Path, out: Path, *flags: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    log_import.add_arguments(parser)
    return parser.parse_args([str(log), "--out", str(out), *flags])


def run_import(capsys: pytest.CaptureFixture[str], log: Path, out: Path, *flags: str):
    code = log_import.import_main(import_args(log, out, *flags))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def without(records: list[tuple[int, bytes]], *names: str) -> list[tuple[int, bytes]]:
    """The .tlog records whose frame is none of the message types ``names``."""
    parser = apm.MAVLink(None)
    return [(t, f) for t, f in records if parser.parse_char(f).get_type() not in names]


def payloads(path: Path, suffix: str) -> list[bytes]:
    return [p for _, k, p in read_events(path) if k.endswith(suffix)]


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


# -- the command -------------------------------------------------------------------------------
def test_import_main_writes_the_scenario_and_prints_a_summary(tmp_path, capsys):
    log, out = flight_tlog(tmp_path / "my flight.tlog"), tmp_path / "out" / "scenario.lcmlog"
    code, stdout, stderr = run_import(capsys, log, out)
    assert (code, stderr) == (0, "")
    expected = list(log_events(log))  # drone: the file name, made key-safe
    assert read_events(out) == expected
    assert {key.split("/")[1] for _, key, _ in expected} == {"my_flight"}
    assert "6.0 s of flight as drone 'my_flight'" in stdout
    for text in ("pidrone/my_flight/sensor/imu", "50.0 Hz", "DISTANCE_SENSOR id 1", "replay it"):
        assert text in stdout
    assert [p.name for p in out.parent.iterdir()] == ["scenario.lcmlog"]  # no temporary file


def test_start_and_end_cut_a_window(tmp_path, capsys):
    log, out = flight_tlog(tmp_path / "f.tlog"), tmp_path / "w.lcmlog"
    code, _, _ = run_import(capsys, log, out, "--start", "2", "--end", "4.5", "--drone", "w")
    assert code == 0
    times = [utime for utime, _, _ in read_events(out)]
    assert times[0] >= BOOT_US + 2_000_000 and times[-1] <= BOOT_US + 4_500_000
    assert (times[-1] - times[0]) / 1e6 == pytest.approx(2.5, abs=0.05)


def test_the_calibration_file_is_applied(tmp_path, capsys):
    bias = (0.2, -0.1, 0.3)
    log = flight_tlog(tmp_path / "biased.tlog", Flight(accel_bias_frd=bias))
    calibration = tmp_path / "cal.json"
    ImuCalibration(bias).save(calibration)
    raw = decoded(convert(log), "sensor/imu", imu_t)
    fixed = decoded(convert(log, calibration=ImuCalibration.load(calibration)), "imu", imu_t)
    raw_error = np.array([m.linear_acceleration[2] for m in raw]) - FLIGHT.accel(
        header_seconds(raw)
    )
    fixed_error = np.array([m.linear_acceleration[2] for m in fixed]) - FLIGHT.accel(
        header_seconds(fixed)
    )
    assert abs(raw_error.mean()) > 0.2
    np.testing.assert_allclose(fixed_error, 0.0, atol=1e-4)
    out = tmp_path / "cal.lcmlog"
    code, _, _ = run_import(capsys, log, out, "--calibration", str(calibration))
    assert code == 0
    assert payloads(out, "sensor/imu") == [m.encode() for m in fixed]


def written(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def tlog_without(path: Path, *names: str) -> Path:
    write_tlog(path, without(flight_frames(), *names))
    return path


BAD_LOGS = {
    "missing": (lambda p: p / "nope.tlog", "no such flight log"),
    "directory": (lambda p: p, "is not a file"),
    "empty": (lambda p: written(p / "e.tlog", b""), "is empty"),
    "text": (
        lambda p: written(p / "notes.txt", b"landed fine\n" * 20),
        "neither a MAVLink telemetry log",
    ),
    "garbage tlog": (
        lambda p: written(p / "g.tlog", bytes(range(256)) * 8),
        "holds no MAVLink frames",
    ),
    "garbage bin": (
        lambda p: written(p / "g.bin", bytes(range(200)) * 8),
        "holds no DataFlash messages",
    ),
    "text dataflash": (
        lambda p: written(p / "t.log", b"FMT, 128, 89, FMT, BBnNZ\n"),
        "text DataFlash log",
    ),
    "no imu": (lambda p: tlog_without(p / "n.tlog", "HIGHRES_IMU"), "no IMU data"),
    "no attitude": (
        lambda p: tlog_without(p / "a.tlog", "ATTITUDE"),
        "no HIGHRES_IMU sample has an attitude",
    ),
    "dataflash without imu": (
        lambda p: flight_bin(p / "n.bin", imu_hz=None),
        "no IMU data (looked for IMU with ATT)",
    ),
    "no range": (
        lambda p: flight_tlog(p / "r.tlog", rangefinder_hz=None, baro_hz=None),
        "neither a downward rangefinder nor a barometer",
    ),
}


@pytest.mark.parametrize("case", list(BAD_LOGS))
def test_bad_input_gets_one_line_and_exit_2(tmp_path, capsys, case):
    make, message = BAD_LOGS[case]
    inputs = tmp_path / "in"
    inputs.mkdir()
    log = make(inputs)
    outputs = tmp_path / "out"
    code, stdout, stderr = run_import(capsys, log, outputs / "s.lcmlog")
    assert code == 2
    assert stdout == ""
    assert stderr.startswith("error: ") and message in stderr
    assert len(stderr.splitlines()) == 1, stderr  # one line, however long
    assert not outputs.exists() or not any(outputs.iterdir())


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (("--start", "3", "--end", "2"), "must come after --start"),
        (("--start", "-1"), "--start must be a number of seconds >= 0"),
        (("--start", "60"), "no IMU data between --start and --end"),
        (("--drone", "a/b"), "cannot be a key chunk"),
        (("--calibration", "/nonexistent/cal.json"), "no IMU calibration at"),
    ],
)
def test_bad_flags_get_one_line_and_exit_2(tmp_path, capsys, flags, message):
    log, out = flight_tlog(tmp_path / "f.tlog"), tmp_path / "s.lcmlog"
    code, _, stderr = run_import(capsys, log, out, *flags)
    assert code == 2 and message in stderr and not out.exists()


def test_an_existing_scenario_is_only_replaced_with_force(tmp_path, capsys):
    log, out = flight_tlog(tmp_path / "f.tlog"), tmp_path / "s.lcmlog"
    out.write_bytes(b"keep me")
    code, _, stderr = run_import(capsys, log, out)
    assert code == 2 and "exists (pass --force to overwrite)" in stderr
    assert out.read_bytes() == b"keep me"
    code, _, stderr = run_import(capsys, log, log, "--force")
    assert code == 2 and "is the flight log itself" in stderr
    code, _, _ = run_import(capsys, log, out, "--force")
    assert code == 0 and len(read_events(out)) == len(convert(log).events)


def test_a_failed_write_leaves_nothing_behind(tmp_path, capsys, monkeypatch):
    log, outputs = flight_tlog(tmp_path / "f.tlog"), tmp_path / "out"
    calls = iter(range(1 << 30))

    def failing_write(self: EventLogWriter, utime: int, key: str, payload: bytes) -> None:
        if next(calls) == 100:
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(EventLogWriter, "write", failing_write)
    code, _, stderr = run_import(capsys, log, outputs / "s.lcmlog")
    assert code == 2 and "No space left on device" in stderr
    assert list(outputs.iterdir()) == []


def test_pymavlinks_chatter_about_bad_bytes_stays_off_the_terminal(tmp_path, capfd):
    log, out = flight_bin(tmp_path / "f.bin"), tmp_path / "s.lcmlog"
    insert_garbage(log, 0.5, bytes(600))  # DFReader's indexer reports each byte, from C
    assert log_import.import_main(import_args(log, out)) == 0
    captured = capfd.readouterr()
    assert captured.err == ""
    assert "600 corrupt bytes" in captured.out


def test_log_events_yields_the_scenario_for_the_grader(tmp_path):
    log = flight_bin(tmp_path / "flight.bin")
    events = list(log_events(log, range_source="baro", start_s=1.0))
    options = ImportOptions(drone="flight", range_source="baro", start_s=1.0)
    assert events == import_log(log, options).events
    assert {key for _, key, _ in events} == {
        "pidrone/flight/sensor/imu",
        "pidrone/flight/sensor/range",
        "pidrone/flight/truth/state",
    }
    assert events[0][0] >= BOOT_US + 1_000_000


def test_through_the_pidrone_command(tmp_path, capsys):
    if "log import" not in {command.name for command in cli.commands()}:
        pytest.skip("`pidrone log import` is not wired into the CLI yet")
    log, out = flight_tlog(tmp_path / "f.tlog"), tmp_path / "s.lcmlog"
    assert cli.main(["log", "import", str(log), "--out", str(out)]) == 0
    assert "imported" in capsys.readouterr().out
    assert cli.main(["replay", str(out), "--summary", str(tmp_path / "s.json")]) == 0
    assert (tmp_path / "s.json").is_file()
