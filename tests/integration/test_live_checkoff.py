"""``pidrone checkoff --live`` beside a running filter: the student's filter (the reference
solution, as a student's file) runs in ``pidrone up`` with the simulator and ukf2d; the
check-off hears its estimates and innovations on the bus and passes it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pidrone.services.student import DEFAULT_STUDENT_FILE
from pidrone.services.tools.classroom import REPO_ROOT
from tests.support.processes import Processes

# heavy: a pidrone up with four services and a check-off listening to it take 15-20 s of the
# suite's budget; make test-heavy runs it (CI runs both)
pytestmark = [pytest.mark.zenoh, pytest.mark.heavy, pytest.mark.timeout(180)]

SOLUTION = REPO_ROOT / "solutions"


def test_a_live_checkoff_hears_the_filters_and_passes_the_reference(
    procs: Processes, tmp_path: Path
) -> None:
    up = procs.cli(
        "up", "--student", str(SOLUTION / DEFAULT_STUDENT_FILE), "--others", "simulator", "ukf2d",
        "ema", "--drone", procs.drone, name="up",
    )  # fmt: skip
    up.wait_for_stderr("ukf2d running", timeout=60.0)
    out = tmp_path / "checkoff"
    checkoff = procs.cli(
        "checkoff", "--student", str(SOLUTION), "--live", "--seconds", "8", "--drone",
        procs.drone, "--out", str(out), name="checkoff",
    )  # fmt: skip
    assert checkoff.wait_exit(90.0) == 0, checkoff.describe()
    report = json.loads((out / "checkoff.json").read_text())
    assert report["passed"] and report["updates"] > 100, report
    assert "readings" in checkoff.stderr() and (out / "nis.png").is_file()
    assert up.alive(), up.describe()


def test_a_live_checkoff_with_nothing_to_hear_says_so(procs: Processes, tmp_path: Path) -> None:
    checkoff = procs.cli(
        "checkoff", "--student", str(SOLUTION), "--live", "--seconds", "2", "--drone",
        procs.drone, "--out", str(tmp_path / "co"), name="checkoff",
    )  # fmt: skip
    assert checkoff.wait_exit(60.0) == 2, checkoff.describe()
    assert "is pidrone up --student ... running there?" in checkoff.stderr()
    assert not (tmp_path / "co").exists()
