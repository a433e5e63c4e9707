"""A recorded flight graded beside the canned scenarios: reported, never scored, and refused
clearly when it cannot be used."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from pidrone.grader.grade import flight_limits, grade_submission
from pidrone.grader.options import GradeOptions
from pidrone.grader.references import logged_events
from pidrone.interfaces.eventlog import EventLogError
from pidrone.services.tools.classroom import REPO_ROOT
from pidrone.services.tools.flightlog.scenario import log_events, write_scenario
from tests.support.flightlogs import flight_tlog

SOLUTION_REPO = REPO_ROOT / "solutions"


@pytest.fixture(scope="module")
def flight_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A MAVLink telemetry log with a rangefinder, imported as `pidrone log import` does."""
    folder = tmp_path_factory.mktemp("flight")
    tlog = flight_tlog(folder / "hop.tlog", seconds=8.0)
    out = folder / "hop.lcmlog"
    write_scenario(list(log_events(tlog, drone="somedrone")), out)
    return out


def test_a_flight_is_reported_beside_the_scores_and_changes_none(flight_log: Path) -> None:
    grade = grade_submission(SOLUTION_REPO, GradeOptions(flights=(flight_log,)))
    assert grade.score == pytest.approx(100.0) and grade.max_score == pytest.approx(100.0)
    check = next(c for c in grade.checks if c.name == "Real flights (not scored)")
    assert check.max_score == 0.0
    line = check.feedback[0]
    assert line.startswith("flight hop: RMSE ") and "the reference UKF" in line, line
    rmse_mm = float(line.split("RMSE ")[1].split(" mm")[0])
    assert 0.0 < rmse_mm < 50.0, line  # the reference solution follows the flight
    assert check.figures and check.figures[0].name == "scenario-flight hop.png"


def test_the_events_are_moved_onto_the_graders_keys(flight_log: Path) -> None:
    keys = {key for _, key, _ in logged_events(flight_log)}
    assert keys == {
        "pidrone/grader/sensor/range",
        "pidrone/grader/sensor/imu",
        "pidrone/grader/truth/state",
    }


def test_limits_grow_with_the_length_of_a_flight(flight_log: Path) -> None:
    limits = flight_limits(flight_log)
    assert limits.wall_s > 8.0 and limits.result_bytes >= 4_000_000


def test_a_log_without_range_readings_is_refused(tmp_path: Path, flight_log: Path) -> None:
    no_range = tmp_path / "imu-only.lcmlog"
    events = [e for e in logged_events(flight_log) if not e[1].endswith("/sensor/range")]
    write_scenario(events, no_range)
    with pytest.raises(EventLogError, match="no range readings"):
        logged_events(no_range)
    garbage = tmp_path / "garbage.lcmlog"
    garbage.write_bytes(b"not a log at all")
    result = subprocess.run(
        [sys.executable, "-m", "pidrone.services.tools.cli", "grade", str(SOLUTION_REPO),
         "--flight", str(garbage)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    assert "--flight" in result.stderr and "Traceback" not in result.stderr


def test_the_gradescope_results_carry_the_flight_at_no_points(
    flight_log: Path, tmp_path: Path
) -> None:
    results = tmp_path / "results.json"
    done = subprocess.run(
        [sys.executable, "-m", "pidrone.services.tools.cli", "grade", str(SOLUTION_REPO),
         "--assignment", "ukf2d", "--flight", str(flight_log), "--results", str(results)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    tests = {t["name"]: t for t in json.loads(results.read_text())["tests"]}
    assert tests["Real flights (not scored)"]["max_score"] == 0
    assert sum(t["max_score"] for t in tests.values()) == pytest.approx(100.0)
