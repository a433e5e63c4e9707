"""Ctrl-C on a terminal, or SIGINT to the whole process group, stops every ``pidrone up``
configuration in a few lines, tracebacks none. Both signal the launcher's process group; the
services run in groups of their own, so each hears SIGINT once, from the launcher (a second
one was "exit now": the dashboard's web server printed about 40 lines of traceback, the other
services ``SystemExit`` at interpreter shutdown). A launcher killed outright takes its
services with it."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from pidrone.services.student import DEFAULT_STUDENT_FILE
from pidrone.services.tools.launcher import STOP_GRACE_S
from tests.support.corpus_tiers import tiered
from tests.support.ports import free_port
from tests.support.processes import CLI, Processes, children_of, cmdline, exists
from tests.support.terminal import Terminal
from tests.support.waiting import wait_until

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


def flags_of(name: str) -> tuple[list[str], list[str]]:
    """A configuration's flags (the dashboard's on a free port) and its services."""
    flags, services = configurations()[name]
    if "--dashboard" in flags:
        flags = [*flags, "--dashboard-port", str(free_port())]
    return flags, services


def stop_lines(after: str, services: list[str]) -> list[str]:
    """What ``up`` logged once stopped: checked clean and short, returned for the rest."""
    assert "Traceback" not in after and "ERROR" not in after, after
    assert "Exception ignored" not in after, after
    assert "ignored SIGINT" not in after, after
    lines = [line for line in after.splitlines() if line.strip() not in ("", "^C")]
    assert lines[-1].endswith("all services stopped"), after
    # one line a service stopped (the simulator says two: its count, then stopped), and the
    # launcher's two
    assert len(lines) <= len(services) + 4, after
    for service in services:
        assert f"{service} stopped" in after, (service, after)
    return lines


# make test stops the set with the dashboard (its server has a stop of its own); make test-heavy
# the other configurations too
@pytest.mark.parametrize("name", tiered(configurations(), ("dashboard",)))
def test_ctrl_c_stops_up_in_a_few_lines(name: str, env: dict[str, str], drone: str) -> None:
    flags, services = flags_of(name)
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
    lines = stop_lines(after, services)
    assert any(f"Ctrl-C: stopping {len(services)} service(s)" in line for line in lines), after


@pytest.mark.parametrize("name", tiered(["launch file", "dashboard"], ("launch file",)))
def test_sigint_to_the_process_group_stops_up_in_a_few_lines(
    name: str, procs: Processes, drone: str
) -> None:
    """``kill -INT -PGID`` (a supervisor, a script's trap): SIGINT to the whole group, as a
    terminal sends it but without the kernel's mark that tells a terminal's from a kill. Every
    service is in a group of its own, so it hears the launcher alone, once, and the set is
    down within the launcher's grace."""
    flags, services = flags_of(name)
    up = procs.cli("up", *flags, "--drone", drone, name="up")
    up.wait_for_stderr("Ctrl-C stops them all", timeout=30.0)
    up.wait_for_stderr(
        "running on drone", count=len(services) - ("dashboard" in services), timeout=60.0
    )
    if "dashboard" in services:
        up.wait_for_stderr("dashboard on http", timeout=30.0)
    children = children_of(up.pid)
    assert len(children) == len(services), [cmdline(pid) for pid in children]
    assert all(os.getpgid(pid) == pid for pid in children), "each service leads its own group"
    before = len(up.stderr())
    started = time.monotonic()
    os.killpg(up.pid, signal.SIGINT)
    code = up.wait_exit(30.0)
    took = time.monotonic() - started
    after = up.stderr()[before:]
    assert code == 0, after
    lines = stop_lines(after, services)
    assert any(f"SIGINT: stopping {len(services)} service(s)" in line for line in lines), after
    # no service needed SIGTERM (stop_lines: none "ignored SIGINT"), so the grace bounds it
    assert took < STOP_GRACE_S + 1.0, f"{took:.1f} s: {after}"
    assert not any(exists(pid) for pid in children), [cmdline(p) for p in children if exists(p)]


def test_a_launcher_killed_outright_takes_its_services_with_it(
    procs: Processes, drone: str
) -> None:
    """SIGKILL to the launcher alone (a test's cleanup, the OOM killer): its services, outside
    its group, get SIGTERM from the kernel and stop as they do on a stop signal."""
    up = procs.cli("up", "--others", "simulator", "--drone", drone, name="up")
    up.wait_for_stderr("running on drone", count=4, timeout=30.0)
    children = children_of(up.pid)
    assert len(children) == 4, [cmdline(pid) for pid in children]
    up.kill()
    assert wait_until(lambda: not any(exists(pid) for pid in children), 10.0), [
        cmdline(pid) for pid in children if exists(pid)
    ]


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
