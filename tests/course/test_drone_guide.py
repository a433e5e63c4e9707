"""The drone guide (course_docs/drone.md), run as far as a laptop goes: against the simulated
devices the project has (the VL53L0X driver on a simulated chip, ``--backend sim``, and the
simulated flight controller, ``pidrone sim-fc``), from the reader's home folder.

The reader's home is a folder of the test's (``HOME``): ``~/pidrone-ukf`` is a fresh clone of
this repository's HEAD, ``~/ukf2d`` the student's repository: the template's files (but its
wheel, which no line here installs) with the student's filter done (the solution's). This
project's virtual environment is first on ``PATH`` (its ``pidrone``); the install block, marked
heavy, runs in the heavy test (a venv in ``~/pidrone-venv`` with the clone installed in it).
The lines marked ``# (on the drone)``, ``# (as root)``, ``# (with docker)`` and
``# (in the classroom)`` need what a test machine does not have; the test lists them.

It is one heavy test (``make test-heavy``, run by CI after ``make test``): a fast test of the
desk lines alone ran the same lines again in every CI run.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

from pidrone.services.tools import classroom
from tests.support import doc_commands
from tests.support.doc_commands import DocRun, DocRunner

ROOT = classroom.REPO_ROOT
GUIDE = ROOT / "course_docs" / "drone.md"
VENV_BIN = Path(sys.executable).parent

# a guide's whole run, installs included: long on a loaded machine, and a hang still ends
pytestmark = [pytest.mark.zenoh, pytest.mark.slow, pytest.mark.timeout(600)]


@pytest.mark.heavy
def test_the_drone_guide_with_its_install(tmp_path: Path, env: dict[str, str]) -> None:
    """The guide's desk lines with its install block: ``~/pidrone-venv`` with the clone
    installed, on ``PATH`` from ``~/.bashrc``, and every later ``pidrone`` that venv's; the
    drone's name in ~/.bashrc, the services on the simulated sensor and flight controller with
    ``pidrone doctor`` beside them, the student's filter with the reference and without the
    IMU, ``pidrone watch``, the launch files of the student's repository (one with the
    dashboard), and the feed to the simulated flight controller."""
    run = run_guide(tmp_path, env)
    assert len(run.ran) == 18, run.report()
    assert (tmp_path / "home" / "pidrone-venv" / "bin" / "pidrone").is_file()
    reasons = {line.skip for line, _ in run.skipped}
    assert reasons == {"on the drone", "as root", "with docker", "in the classroom"}
    hardware = [line.bare for line, _ in run.skipped if line.skip == "on the drone"]
    assert len(hardware) == 12, hardware
    home = tmp_path / "home"
    assert "export PIDRONE_DRONE=pi7" in (home / ".bashrc").read_text()
    bench = next(r for r in run.ran if "ir_driver.backend=sim" in r.command)
    assert "vl53l0x answers" in bench.output, bench.output[-3000:]
    doctor = next(r for r in run.ran if r.command == "pidrone doctor")
    assert "ir_driver" in doctor.output and "imu_bridge" in doctor.output, doctor.output
    assert (home / "ukf2d" / "flight.png").is_file(), "watched from the repository, after §9"
    launch = [r for r in run.ran if "--launch launch/sim.toml" in r.command]
    assert len(launch) == 2 and all(r.cwd == str(home / "ukf2d") for r in launch)
    assert (home / "ukf2d" / "odometry.jsonl").exists()


def run_guide(tmp_path: Path, env: dict[str, str]) -> DocRun:
    """The whole guide, its install block too, from the reader's home."""
    home = tmp_path / "home"
    checkout = doc_commands.course_checkout(ROOT, home / "pidrone-ukf")
    # the template's files but its wheel (which no line here installs), the filter done
    student = classroom.write_solution(home / "ukf2d", checkout)
    for target, source in classroom.student_files(checkout).items():
        (student / target).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(source, student / target)
    runner = DocRunner(home, home, doc_commands.reader_env(home, VENV_BIN, env), heavy=True)
    with doc_commands.fixed_ports():
        run = runner.run(GUIDE)
    print(run.report())
    assert not run.failures, run.failure_report()
    return run
