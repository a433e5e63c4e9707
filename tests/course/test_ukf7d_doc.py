"""The 7-D UKF's page (course_docs/ukf7d.md), run as its reader would, from a folder of their
own (a student's repository with the 7-D filter done, where the page is docs/ukf7d.md): the
square's log written and described, the 2-D filters replayed on it, a hover with the camera's
sensors, the camera's heading echoed while the simulator spins, and the student's 7-D filter
live beside ukf7d and replayed beside it."""

from __future__ import annotations

import json
import math
import shutil
import sys
from pathlib import Path

import pytest

from pidrone.interfaces.keys import ESTIMATOR_7D, STUDENT_ESTIMATOR_7D
from pidrone.services.tools import classroom
from tests.support import doc_commands
from tests.support.doc_commands import DocRunner

PAGE = classroom.REPO_ROOT / "course_docs" / "ukf7d.md"
VENV_BIN = Path(sys.executable).parent

# heavy, as every guide's run from its reader's folder (make test parses every line of it)
# the page's whole run (a 7-D replay among its lines): long on a loaded machine
pytestmark = [pytest.mark.zenoh, pytest.mark.slow, pytest.mark.heavy, pytest.mark.timeout(600)]


def test_the_ukf7d_page_runs(tmp_path: Path, env: dict[str, str]) -> None:
    home = tmp_path / "home"
    home.mkdir()
    shutil.copytree(
        classroom.REPO_ROOT / "solutions" / "state_estimators", home / "state_estimators"
    )
    shutil.copytree(classroom.REPO_ROOT / classroom.LAUNCH_SOURCE, home / classroom.LAUNCH_DIR)
    runner = DocRunner(home, home, doc_commands.reader_env(home, VENV_BIN, env))
    run = runner.run(PAGE)
    print(run.report())
    assert not run.failures, run.failure_report()
    assert len(run.ran) == 10 and not run.skipped, run.report()
    by_command = {r.command: r for r in run.ran}
    info = by_command["pidrone log info square.lcmlog"].output
    for type_name in ("flow_t", "camera_pose_t", "ground_truth_7d_t", "ground_truth_t"):
        assert type_name in info, info
    replay = by_command["pidrone replay square.lcmlog"].output
    assert "ukf2d" in replay and "sensor/flow" in replay and "truth/state7d" in replay, replay
    assert (home / "square.lcmlog").is_file() and (home / "hover7d.lcmlog").is_file()
    echo = by_command["pidrone echo sensor/camera_pose --field yaw -n 5"].output
    yaws = [float(v) for v in echo.split() if _is_number(v)]
    assert len(yaws) == 5 and all(-math.pi <= y < math.pi for y in yaws), echo
    # the student's filter replayed scores as ukf7d does (live: tests/integration/test_launcher)
    scores = json.loads((home / "mine.json").read_text())["states_7d"]
    ours, reference = scores[STUDENT_ESTIMATOR_7D], scores[ESTIMATOR_7D]
    assert ours["count"] == reference["count"] > 1000
    assert ours["rmse"] == pytest.approx(reference["rmse"], abs=1e-9)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
