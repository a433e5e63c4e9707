"""``pidrone up``: a set of service processes, kept alive and stopped together."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from pidrone.interfaces import Keys, state_t

from .support import Bus, Processes, children_of, cmdline, exists, wait_until

pytestmark = pytest.mark.zenoh

SERVICES = {"ukf2d", "simulator", "ema", "analytics"}


def service_children(launcher_pid: int) -> dict[str, int]:
    """The launcher's live children by service name (``... cli run <service> ...``)."""
    found = {}
    for pid in children_of(launcher_pid):
        argv = cmdline(pid)
        if "run" in argv and argv.index("run") + 1 < len(argv):
            found[argv[argv.index("run") + 1]] = pid
    return found


def group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def test_launcher_restarts_a_killed_service_and_stops_all(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys, drone: str
) -> None:
    """``pidrone up --others simulator ema`` runs ukf2d, simulator, ema and analytics as child
    processes. A child killed with SIGKILL is reported and restarted, and its estimates resume;
    SIGINT to the launcher stops every child within 8 s, exit code 0, and leaves none behind."""
    launcher = procs.cli("up", "--others", "simulator", "ema", "--drone", drone, name="up")
    launcher.wait_for_stderr("Ctrl-C stops them all")
    launcher.wait_for_stderr("running on drone", count=len(SERVICES))
    bus = open_bus()
    states = bus.collect(keys.state())
    bus.wait_alive(keys, SERVICES)
    states.wait_for(keys.state("ema"), count=10)
    states.wait_for(keys.state("ukf2d"), count=10)

    children = service_children(launcher.pid)
    assert set(children) == SERVICES, children
    os.kill(children["ema"], signal.SIGKILL)
    killed_at = time.monotonic()
    killed_utime = time.time_ns() // 1000

    launcher.wait_for_stderr("ema exited with signal 9; restarting in 0.5 s", timeout=5.0)
    launcher.wait_for_stderr("started ema (pid", count=2, timeout=5.0)
    resumed = states.wait_for(keys.state("ema"), count=20, timeout=15.0, since=killed_at)
    assert len(resumed) >= 20
    fresh = states.decoded(keys.state("ema"), state_t, since=killed_at + 0.5)
    assert any(m.header.utime > killed_utime + 500_000 for m in fresh)
    after = service_children(launcher.pid)
    assert set(after) == SERVICES, after
    assert after["ema"] != children["ema"]
    assert {k: v for k, v in after.items() if k != "ema"} == {
        k: v for k, v in children.items() if k != "ema"
    }, "only the killed service is restarted"

    took = launcher.stop(timeout=8.0)
    assert took < 8.0
    log = launcher.stderr()
    assert "all services stopped" in log
    for name in SERVICES:
        assert f"{name} stopped" in log, f"{name} did not stop cleanly"
    assert "ignored SIGINT" not in log
    pids = set(children.values()) | set(after.values())
    assert wait_until(lambda: not any(exists(pid) for pid in pids), 2.0), [
        (pid, cmdline(pid)) for pid in pids if exists(pid)
    ]
    assert not group_alive(launcher.pid), "processes left in the launcher's group"


def test_a_student_bug_is_shown_with_its_line_and_the_rest_keeps_running(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys, drone: str, tmp_path: Path
) -> None:
    """``pidrone up --student FILE`` with a callback that raises: the error is logged with the
    student's file and line, the student's filter keeps handling the other callback, and the
    simulator and EMA go on publishing."""
    from pidrone.services.classroom import REPO_ROOT

    source = (REPO_ROOT / "solutions" / STUDENT).read_text()
    buggy = source.replace(
        "            self.last_control_input = np.array([data.linear_acceleration[2]])\n",
        "            raise ZeroDivisionError('student bug')\n",
    )
    assert buggy != source
    student = tmp_path / "student.py"
    student.write_text(buggy)
    launcher = procs.cli(
        "up",
        "--student",
        str(student),
        "--others",
        "simulator",
        "--drone",
        drone,
        name="up-student",
    )
    bus = open_bus()
    states = bus.collect(keys.state())
    states.wait_for(keys.state("ema"), count=20, timeout=20.0)
    states.wait_for(keys.state("ukf2d_student"), count=20, timeout=20.0)
    launcher.wait_for_stderr("ZeroDivisionError: student bug", timeout=10.0)
    assert "student.py:" in launcher.stderr()
    assert launcher.alive()
    os.kill(launcher.pid, signal.SIGINT)
    assert launcher.wait_exit(10.0) == 0


STUDENT = Path("state_estimators/student_state_estimator_ukf_2d.py")
