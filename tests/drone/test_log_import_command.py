"""``pidrone log import`` as a command: what it writes and prints, its flags, and bad input, which
gets one line and exit 2 and leaves nothing behind."""

from __future__ import annotations

import numpy as np
import pytest

from pidrone.interfaces import imu_t
from pidrone.interfaces.eventlog import EventLogWriter, read_events
from pidrone.services.hardware.mavlink_imu import ImuCalibration
from pidrone.services.tools import cli, log_import
from pidrone.services.tools.flightlog.scenario import (
    ImportOptions,
    import_log,
    log_events,
)
from tests.drone.log_import_support import (
    BOOT_US,
    FLIGHT,
    convert,
    decoded,
    header_seconds,
    import_args,
    payloads,
    run_import,
    tlog_without,
    written,
)
from tests.support.flightlogs import (
    Flight,
    flight_bin,
    flight_tlog,
    insert_garbage,
)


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
