"""``pidrone checkoff`` from a recorded flight: the reference passes, a filter whose R is 100x
too large fails on its NIS, the report and figures are written, and bad input is refused with
one line and exit status 2."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from pidrone.grader.classroom import checkoffs
from pidrone.grader.classroom.gradebook import Row, write_gradebook
from pidrone.interfaces.eventlog import EventLogWriter
from pidrone.services import simulator
from pidrone.services.student import DEFAULT_STUDENT_FILE
from pidrone.services.tools.classroom import REPO_ROOT
from pidrone.services.tools.scenario import simulated_events

SOLUTION = REPO_ROOT / "solutions" / DEFAULT_STUDENT_FILE
R_LINE = "        self.ukf.R = np.array([[0.0005]])\n"


def write_flight(path: Path, profile: str = "up-down", seed: int = 5, imu: bool = True) -> Path:
    events = simulated_events(simulator.SimConfig(profile, 20.0, seed=seed), "flight")
    with EventLogWriter(path, overwrite=True) as log:
        for utime, key, payload in events:
            if imu or not key.endswith("sensor/imu"):
                log.write(utime, key, payload)
    return path


def student_with(folder: Path, old: str = R_LINE, new: str = R_LINE) -> Path:
    source = SOLUTION.read_text()
    assert old in source
    target = folder / DEFAULT_STUDENT_FILE
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(source.replace(old, new))
    return folder


def checkoff(*argv: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "pidrone.services.tools.cli", "checkoff", *map(str, argv)],
        capture_output=True,
        text=True,
        timeout=240,
    )


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_flight(tmp_path_factory.mktemp("flight") / "up-down.lcmlog")


def test_the_reference_passes_and_everything_is_written(flight: Path, tmp_path: Path) -> None:
    without = write_flight(tmp_path / "range-only.lcmlog", seed=6, imu=False)
    out = tmp_path / "checkoff"
    done = checkoff(
        "--student", student_with(tmp_path / "me"), "--log", flight,
        "--log-without-imu", without, "--out", out,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads((out / "checkoff.json").read_text())
    assert report["passed"] is True and report["nis_verdict"] == "consistent"
    names = [c["name"] for c in report["criteria"]]
    assert names[:2] == ["NIS mean", "NIS inside the 95 % bound"]
    assert all(set(c) >= {"name", "value", "bound", "passed"} for c in report["criteria"])
    assert all(c["passed"] for c in report["criteria"])
    for figure in ("height_readings.png", "nis.png", "with_without_imu.png"):
        assert (out / figure).read_bytes().startswith(b"\x89PNG"), figure
    page = (out / "checkoff.html").read_text()
    assert page.count("data:image/png;base64,") == 3 and "passed" in page
    assert done.stdout.splitlines()[-1] == "check-off passed"


def test_r_100x_too_large_fails_on_its_nis(flight: Path, tmp_path: Path) -> None:
    student = student_with(tmp_path / "me", new="        self.ukf.R = np.array([[0.05]])\n")
    done = checkoff("--student", student, "--log", flight, "--out", tmp_path / "co")
    assert done.returncode == 1, done.stdout + done.stderr
    report = json.loads((tmp_path / "co" / "checkoff.json").read_text())
    verdicts = {c["name"]: c["passed"] for c in report["criteria"]}
    assert verdicts["NIS mean"] is False and report["nis_verdict"] == "underconfident"
    (nis_mean,) = [c for c in report["criteria"] if c["name"] == "NIS mean"]
    assert nis_mean["value"] < nis_mean["bound"][0] and "measure R" in nis_mean["says"]
    assert "FAIL  NIS mean" in done.stdout
    assert done.stdout.splitlines()[-1] == "check-off not passed"


@pytest.mark.parametrize("what", ["no log", "not a log", "no range", "no student file"])
def test_bad_input_is_refused_in_one_line(what: str, flight: Path, tmp_path: Path) -> None:
    student, log = student_with(tmp_path / "me"), flight
    if what == "no log":
        log = tmp_path / "missing.lcmlog"
    elif what == "not a log":
        log = tmp_path / "notes.txt"
        log.write_text("not an event log\n")
    elif what == "no range":
        log = tmp_path / "imu-only.lcmlog"
        with EventLogWriter(log) as writer:
            for utime, key, payload in simulated_events(simulator.SimConfig("hover", 2.0), "d"):
                if key.endswith("sensor/imu"):
                    writer.write(utime, key, payload)
    else:
        student = tmp_path / "empty-repo"
        student.mkdir()
    done = checkoff("--student", student, "--log", log, "--out", tmp_path / "co")
    assert done.returncode == 2, done.stdout + done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in done.stderr, done.stderr
    assert not (tmp_path / "co").exists()


def test_a_check_off_for_the_roster_reaches_the_gradebook(flight: Path, tmp_path: Path) -> None:
    roster = tmp_path / "class" / "roster.csv"
    roster.parent.mkdir()
    roster.write_text("student,repo\nana,../ana\nbo,../bo\n")
    student = student_with(tmp_path / "ana")
    kept = roster.parent / "checkoffs.csv"
    entry = checkoffs.roster_student(roster, "ana")
    checkoffs.record(roster, entry, False, "earlier.lcmlog", tmp_path / "earlier.html")
    done = checkoff(  # checked off again: the gradebook takes the latest
        "--student", student, "--log", flight, "--out", tmp_path / "co",
        "--roster", roster, "--student-id", "ana",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    rows = list(csv.DictReader(kept.open()))
    assert [r["student"] for r in rows] == ["ana", "ana"] and rows[-1]["verdict"] == "passed"
    assert rows[0]["verdict"] == "not passed" and rows[-1]["flight"].endswith("up-down.lcmlog")
    assert rows[-1]["report"].endswith("checkoff.html")
    graded = [Row("ana", "../ana", score=100.0), Row("bo", "../bo", score=80.0)]
    checkoffs.merge(graded, kept)
    write_gradebook(graded, tmp_path / "gradebook.csv")
    book = {r["student"]: r for r in csv.DictReader((tmp_path / "gradebook.csv").open())}
    assert book["ana"]["checkoff"] == "passed" and book["ana"]["checkoff_time"] == rows[-1]["time"]
    assert book["bo"]["checkoff"] == "" and book["bo"]["checkoff_time"] == ""


def test_a_student_the_roster_does_not_know_is_refused(flight: Path, tmp_path: Path) -> None:
    roster = tmp_path / "roster.csv"
    roster.write_text("student,repo\nana,../ana\n")
    done = checkoff(
        "--student", student_with(tmp_path / "me"), "--log", flight, "--out", tmp_path / "co",
        "--roster", roster, "--student-id", "zed",
    )  # fmt: skip
    assert done.returncode == 2 and "has no student 'zed' (it has: ana)" in done.stderr
    assert not (tmp_path / "checkoffs.csv").exists() and not (tmp_path / "co").exists()


FLIGHT_CONTROLLER_LOGS = {
    "the course's sample (simulated flight controller)": "course_docs/samples/hover.bin",
    "a real ArduPilot flight (pymavlink's test.BIN)": "tests/fixtures/ardupilot/test.BIN",
}


# make test imports the real flight; make test-heavy the course's sample too
@pytest.mark.parametrize(
    "log",
    [
        pytest.param(log, id=name, marks=() if "ArduPilot" in name else pytest.mark.heavy)
        for name, log in FLIGHT_CONTROLLER_LOGS.items()
    ],
)
def test_an_imported_flight_controller_log_gets_its_report(tmp_path: Path, log: str) -> None:
    """A DataFlash log imported as a TA would: the check-off writes its report and figures,
    and its verdict is the criteria's, whatever they say of the reference's R on that flight
    (on the real one, a barometer's 5 cm against the default R of an IR sensor)."""
    imported = tmp_path / "flight.lcmlog"
    done = subprocess.run(
        [sys.executable, "-m", "pidrone.services.tools.cli", "log", "import",
         str(REPO_ROOT / log), "--out", str(imported)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    out = tmp_path / "co"
    done = checkoff("--student", student_with(tmp_path / "me"), "--log", imported, "--out", out)
    report = json.loads((out / "checkoff.json").read_text())
    assert done.returncode == (0 if report["passed"] else 1), done.stderr
    assert report["passed"] == all(c["passed"] for c in report["criteria"])
    nis_mean = report["criteria"][0]
    assert nis_mean["passed"] == (report["nis_verdict"] in ("consistent", "overconfident at times"))
    assert (out / "height_readings.png").is_file() and (out / "nis.png").is_file()
