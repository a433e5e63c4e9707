"""The dashboard guide (course_docs/dashboard.md), run as its reader runs it: a student in their
repository (``~/ukf2d``: the template's files from a fresh clone of this repository, the filter
done and the course's launch files in ``launch/``), with this project's virtual environment
first on ``PATH``. The reader's terminal has no display, so no line opens a browser: each
dashboard prints its address, which is what the test reads. The drone's launch file and the
classroom's dashboard are marked in the guide as needing what a test machine does not have."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from pidrone.services.tools import classroom
from tests.support import doc_commands
from tests.support.doc_commands import DocRunner

ROOT = classroom.REPO_ROOT
GUIDE = ROOT / "course_docs" / "dashboard.md"
VENV_BIN = Path(sys.executable).parent
PAGE = "http://127.0.0.1:8765/"
# what `pidrone up --dashboard` prints once the page answers (the guide quotes it)
UP_ADDRESS = f"INFO    pidrone.launcher: dashboard: {PAGE}"

# a guide's whole run, installs included: long on a loaded machine, and a hang still ends
pytestmark = [pytest.mark.zenoh, pytest.mark.slow, pytest.mark.timeout(600)]


# make test parses the guide's lines (tests/integration/test_launcher.py); running them all
# from the reader's repository takes a minute, so it is heavy like every other guide's run
@pytest.mark.heavy
def test_the_dashboard_guide_runs(tmp_path: Path, env: dict[str, str]) -> None:
    """The student's filter with the dashboard, beside the reference and from sim.toml; the
    dashboard alone beside a ``pidrone up``, on its port and on 9000; the square flown by the
    simulator with the reference 7-D UKF and the dashboard."""
    home = tmp_path / "home"
    checkout = doc_commands.course_checkout(ROOT, home / "pidrone-ukf")
    student = classroom.write_solution(home / "ukf2d", checkout)
    for target, source in classroom.student_files(checkout).items():
        (student / target).parent.mkdir(parents=True, exist_ok=True)
        (student / target).write_bytes(source.read_bytes())
    reader = doc_commands.reader_env(home, VENV_BIN, env)
    # a display would make every dashboard open a real browser
    assert not {"DISPLAY", "WAYLAND_DISPLAY"} & set(reader), reader
    runner = DocRunner(home, student, reader, placeholders={"IR_VARIANCE_ESTIMATE": "0.0005"})
    with doc_commands.fixed_ports():  # the page's ports 8765 and 9000
        run = runner.run(GUIDE)
    print(run.report())
    assert not run.failures, run.failure_report()
    assert len(run.ran) == 7, run.report()
    skipped = sorted(line.skip for line, _ in run.skipped)
    assert skipped == ["in the classroom", "on the drone"], run.report()
    drone = reader["PIDRONE_DRONE"]

    ups = [r for r in run.ran if r.command.startswith("pidrone up ")]
    with_page = [r for r in ups if r.command.endswith("--dashboard")]
    assert len(ups) == 5 and len(with_page) == 4, run.report()
    for r in with_page:
        assert UP_ADDRESS in r.output, (r.command, r.output[-3000:])
        # no display: the address is printed instead of a browser opened
        assert f"no display: open {PAGE} in a browser" in r.output, r.output[-3000:]
    mine = [r for r in with_page if "--student" in r.command or "--launch" in r.command]
    assert len(mine) == 3, run.report()
    for r in mine:
        assert f"pidrone.student: student running on drone '{drone}'" in r.output, r.output
    alongside = next(r for r in ups if r.command == "pidrone up --others simulator")
    assert "pidrone.launcher: dashboard" not in alongside.output, alongside.output[-3000:]

    alone = next(r for r in run.ran if r.command.split("#")[0].split() == ["pidrone", "dashboard"])
    assert f"pidrone.dashboard: dashboard on {PAGE} (Ctrl-C stops it)" in alone.output, alone.output
    assert f"no display: open {PAGE} in a browser" in alone.output, alone.output
    other = next(r for r in run.ran if r.command == "pidrone dashboard --port 9000 --no-browser")
    assert "dashboard on http://127.0.0.1:9000/ (Ctrl-C stops it)" in other.output, other.output
    assert "in a browser" not in other.output, other.output

    # the square: the plan names ukf7d, which ran on the reader's drone until Ctrl-C
    square = next(r for r in ups if "ukf7d --profile square" in r.command)
    plan = f"drone '{drone}': ukf2d, simulator, ukf7d, ema, analytics, dashboard."
    assert plan in square.output, square.output[-3000:]
    assert f"pidrone.ukf7d: ukf7d running on drone '{drone}'" in square.output, square.output
    assert "pidrone.ukf7d: ukf7d stopped" in square.output, square.output[-3000:]
