"""Ctrl-C on a terminal stops every ``pidrone up`` configuration in a few lines, tracebacks
none: the keyboard's SIGINT reaches the launcher and all its services at once, and the
launcher must not signal them a second time (the dashboard's web server took a second SIGINT
as "exit now" and printed about 40 lines of traceback)."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from pidrone.services.student import DEFAULT_STUDENT_FILE
from tests.support.ports import free_port
from tests.support.processes import CLI
from tests.support.terminal import Terminal

pytestmark = pytest.mark.zenoh

ROOT = Path(__file__).resolve().parents[2]


def configurations() -> dict[str, tuple[list[str], list[str]]]:
    """Name -> (the flags of `pidrone up`, the services it runs)."""
    student = str(ROOT / "solutions" / DEFAULT_STUDENT_FILE)
    return {
        "launch file": (
            [
                "--launch",
                str(ROOT / "course_docs/launch/sim.toml"),
                "--set",
                f"student.path={student}",
            ],
            ["simulator", "ukf2d", "ema", "analytics", "student"],
        ),
        "dashboard": (
            ["--others", "simulator", "--dashboard", "--no-browser"],
            ["simulator", "ukf2d", "ema", "analytics", "dashboard"],
        ),
        "student": (
            ["--student", student, "--others", "simulator"],
            ["simulator", "ema", "analytics", "student"],
        ),
    }


@pytest.mark.parametrize("name", list(configurations()))
def test_ctrl_c_stops_up_in_a_few_lines(name: str, env: dict[str, str], drone: str) -> None:
    flags, services = configurations()[name]
    if "--dashboard" in flags:
        flags = [*flags, "--dashboard-port", str(free_port())]
    argv = [*CLI, "up", *flags, "--drone", drone]
    with Terminal(argv, {**env, "COLUMNS": "200"}, cwd=ROOT) as term:
        term.wait_for("Ctrl-C stops them all")
        term.wait_for("running on drone", count=len(services) - ("dashboard" in services))
        if "dashboard" in services:
            term.wait_for("dashboard: http")
            term.wait_for("dashboard on http")
        before = len(term.text())
        term.ctrl_c()
        code = term.wait_exit(30.0)
        after = term.text()[before:]
    assert code == 0, after
    assert "Traceback" not in after and "ERROR" not in after, after
    assert "ignored SIGINT" not in after, after
    lines = [line for line in after.splitlines() if line.strip() not in ("", "^C")]
    assert any(f"Ctrl-C: stopping {len(services)} service(s)" in line for line in lines), after
    assert lines[-1].endswith("all services stopped"), after
    # one line a service stopped (the simulator says two: its count, then stopped), and the
    # launcher's two
    assert len(lines) <= len(services) + 4, after
    for service in services:
        assert f"{service} stopped" in after, (service, after)


def test_a_signal_from_another_terminal_still_reaches_every_service(
    env: dict[str, str], drone: str
) -> None:
    """`kill -INT <up's pid>` (no terminal): the launcher passes SIGINT on itself."""
    argv = [*CLI, "up", "--others", "simulator", "--drone", drone]
    with Terminal(argv, env) as term:
        term.wait_for("running on drone", count=4)
        os.kill(term.popen.pid, signal.SIGINT)
        code = term.wait_exit(30.0)
        text = term.text()
    assert code == 0, text
    assert "SIGINT: stopping 4 service(s)" in text, text
    for service in ("simulator", "ukf2d", "ema", "analytics"):
        assert f"{service} stopped" in text, text
    assert "Traceback" not in text, text
