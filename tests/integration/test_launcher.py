"""``pidrone up``: a set of service processes, kept alive and stopped together."""

from __future__ import annotations

import logging
import os
import re
import shlex
import shutil
import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from pidrone.interfaces import Keys, state_t
from pidrone.interfaces.frames import wrap_angle
from pidrone.interfaces.keys import ESTIMATOR_7D, STUDENT_ESTIMATOR, STUDENT_ESTIMATOR_7D
from pidrone.interfaces.states import YAW, X, Y, Z
from pidrone.services.student import DEFAULT_STUDENT_FILE, STUDENT_FILE_7D
from pidrone.services.tools import cli, launch_plan, launcher
from pidrone.services.tools.classroom import REPO_ROOT
from tests.support.bus import Bus
from tests.support.processes import Processes, children_of, cmdline, exists
from tests.support.waiting import wait_until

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
    from pidrone.services.tools.classroom import REPO_ROOT

    source = (REPO_ROOT / "solutions" / DEFAULT_STUDENT_FILE).read_text()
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
    states.wait_for(keys.state(STUDENT_ESTIMATOR), count=20, timeout=20.0)
    launcher.wait_for_stderr("ZeroDivisionError: student bug", timeout=10.0)
    assert "student.py:" in launcher.stderr()
    assert launcher.alive()
    os.kill(launcher.pid, signal.SIGINT)
    assert launcher.wait_exit(10.0) == 0


def test_a_launch_file_runs_the_student_beside_the_reference_live(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys, drone: str, tmp_path: Path
) -> None:
    """The course's sim.toml, as a student runs it from their repository: the reference on
    state/ukf2d and the student's filter on state/ukf2d_student, both live, and analytics on
    both."""
    from pidrone.services.tools.classroom import REPO_ROOT

    shutil.copytree(REPO_ROOT / "solutions" / "state_estimators", tmp_path / "state_estimators")
    launcher = procs.cli(
        "up",
        "--launch",
        str(REPO_ROOT / "course_docs" / "launch" / "sim.toml"),
        "--drone",
        drone,
        name="up-launch",
        cwd=tmp_path,
    )
    bus = open_bus()
    states = bus.collect(keys.state())
    states.wait_for(keys.state("ukf2d"), count=20, timeout=30.0)
    states.wait_for(keys.state(STUDENT_ESTIMATOR), count=20, timeout=30.0)
    analysis = bus.collect(keys.analysis())
    analysis.wait_for(keys.analysis(STUDENT_ESTIMATOR), count=5, timeout=20.0)
    assert launcher.alive()
    os.kill(launcher.pid, signal.SIGINT)
    assert launcher.wait_exit(10.0) == 0


# tests/course/test_ukf7d_doc.py runs the same pidrone up in make test; this one compares the
# two filters live, in make test-heavy.
@pytest.mark.heavy
def test_a_7d_student_runs_beside_ukf7d_live(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys, drone: str, tmp_path: Path
) -> None:
    """``pidrone up --student --primary ukf7d --others simulator ukf7d`` from a student's
    repository: the simulator flies the square, the student's 7-D filter publishes n = 7 on
    state/ukf7d_student beside the reference on state/ukf7d, and the two agree on the states
    of the same header times once both have run a few seconds (each starts at the first range
    it hears, and live the order of two readings a few ms apart may differ between them)."""
    shutil.copytree(REPO_ROOT / "solutions" / "state_estimators", tmp_path / "state_estimators")
    launcher = procs.cli(
        *("up", "--student", "--primary", "ukf7d", "--others", "simulator", "ukf7d"),
        *("--without", "ema", "analytics", "--drone", drone),
        name="up-7d",
        cwd=tmp_path,
    )
    launcher.wait_for_stderr("running on drone", count=3, timeout=30.0)
    bus = open_bus()
    states = bus.collect(keys.state())
    mine_key, theirs_key = keys.state(STUDENT_ESTIMATOR_7D), keys.state(ESTIMATOR_7D)
    states.wait_for(mine_key, count=30, timeout=30.0)
    first = min(m.header.utime for m in states.decoded(mine_key, state_t))
    states.wait_for(mine_key, count=450, timeout=40.0)  # about 4 s: one for each input
    mine = {m.header.utime: m for m in states.decoded(mine_key, state_t)}
    theirs = {m.header.utime: m for m in states.decoded(theirs_key, state_t)}
    assert all(m.n == 7 and len(m.mean) == 7 for m in [*mine.values(), *theirs.values()])
    settled = sorted(u for u in set(mine) & set(theirs) if u > first + 1_500_000)
    assert len(settled) > 150, (len(mine), len(theirs), len(settled))
    diff = np.array([mine[u].mean for u in settled]) - [theirs[u].mean for u in settled]
    diff[:, YAW] = [wrap_angle(d) for d in diff[:, YAW]]
    rms = np.sqrt(np.mean(diff**2, axis=0))  # about 1e-8 of each: the same filter
    assert np.all(rms[[X, Y, Z]] < 0.005), rms  # m
    assert rms[YAW] < 0.01, rms  # rad
    assert np.ptp([mine[u].mean[X] for u in settled]) > 0.1, "it flew the square"
    assert launcher.alive()
    os.kill(launcher.pid, signal.SIGINT)
    assert launcher.wait_exit(10.0) == 0


# -- composing a plan ------------------------------------------------------------------------
def up_args(*argv: str):
    return cli.build_parser().parse_args(["up", *argv])


def planned(*argv: str) -> dict[str, list[str]]:
    return {s.name: s.argv for s in launch_plan.plan_services(up_args(*argv))}


def test_the_student_runs_beside_the_reference_and_nothing_starts_twice() -> None:
    """``--others ukf2d`` beside ``--student`` starts the reference (state/ukf2d) next to the
    student's filter (state/ukf2d_student); names given twice start one process."""
    both = planned("--student", "--others", "simulator", "ukf2d", "student", "ema", "ukf2d")
    assert list(both) == ["student", "simulator", "ukf2d", "ema", "analytics"]
    assert both["student"] == ["--student", str(DEFAULT_STUDENT_FILE)]
    assert list(planned("--others", "ukf2d", "ema")) == ["ukf2d", "ema"]  # ukf2d is the primary
    assert list(planned("--others", "student")) == ["ukf2d", "student", "ema"]


def test_the_7d_part_runs_its_file_on_a_planar_flight(tmp_path: Path) -> None:
    """``--primary ukf7d`` runs the 7-D file (``--student`` alone names it), and a 7-D file
    alone is the 7-D part; with a 7-D filter the simulator flies the square with the camera's
    sensors unless a profile is given (then on any profile, the sensors still)."""
    seven = ["--student", str(STUDENT_FILE_7D)]
    plan = planned("--student", "--primary", "ukf7d", "--others", "simulator", "ukf7d")
    assert list(plan) == ["student", "simulator", "ukf7d", "ema", "analytics"]
    assert plan["student"] == seven
    assert plan["simulator"] == ["--profile", "square", "--sensors", "7d"]
    mine = tmp_path / "mine.py"
    mine.write_text((REPO_ROOT / "solutions" / STUDENT_FILE_7D).read_text())
    assert planned("--student", str(mine), "--others", "simulator")["simulator"][1] == "square"
    assert planned("--primary", "ukf7d", "--others", "simulator", "--profile", "hover")[
        "simulator"
    ] == ["--profile", "hover", "--sensors", "7d"]
    spin = planned("--others", "simulator", "ukf7d", "--set", "simulator.profile=yaw-spin")
    assert list(spin) == ["ukf2d", "simulator", "ukf7d", "ema", "analytics"]
    assert spin["simulator"] == ["--profile", "yaw-spin", "--sensors", "7d"]
    assert planned("--student", "--others", "simulator")["simulator"] == []  # the 2-D part's
    both = tmp_path / "both.py"
    both.write_text("class UKFStateEstimator2D:\n    pass\n\n\nclass UKFStateEstimator7D: ...\n")
    with pytest.raises(launch_plan.PlanError, match="both UKFStateEstimator2D and UKFStateEst"):
        planned("--student", str(both))


def test_the_handout_flags_and_a_launch_file_make_the_same_plan(tmp_path: Path) -> None:
    flags = up_args(
        *("--student", "mine.py", "--primary", "ukf2d", "--others", "simulator", "ukf2d"),
        *("--ir_var", "0.001", "--ir_throttled", "-hz", "20", "--profile", "step"),
    )
    launch = tmp_path / "same.toml"
    launch.write_text(
        "[student]\npath = 'mine.py'\nir_throttled = true\nhz = 20.0\n"
        "[simulator]\nir_var = 0.001\nprofile = 'step'\n"
        "[ema]\n[ukf2d]\nir_var = 0.001\nir-throttled = true\n[analytics]\n"
    )
    from_flags = launch_plan.plan_from_args(flags)
    from_file = launch_plan.plan_from_args(up_args("--launch", str(launch)))
    assert from_file.services == {name: from_flags.services[name] for name in from_file.services}
    assert set(from_file.services) == set(from_flags.services)
    argv = {s.name: s.argv for s in launch_plan.processes_from_plan(from_flags)}
    assert argv["student"] == ["--student", "mine.py", "--ir-throttled", "--hz", "20.0"]
    assert argv["simulator"] == ["--ir-var", "0.001", "--profile", "step"]
    assert argv["ukf2d"] == ["--ir-var", "0.001", "--ir-throttled"]


def test_options_on_top_of_a_file_and_without_the_imu(tmp_path: Path) -> None:
    launch = tmp_path / "drone.toml"
    launch.write_text(
        '[imu_bridge]\n[simulator]\nprofile = "hover"\n[ema]\n'
        '[fc_feed]\nmavlink = "/dev/ttyACM0"\nestimator = "ukf2d"\n'
    )
    plan = planned(
        *("--launch", str(launch), "--set", "fc_feed.rate=20", "--set", "ema.alpha=0.3"),
        *("--without", "imu", "--dashboard", "--host", "0.0.0.0"),
    )
    assert list(plan) == ["simulator", "ema", "fc_feed", "dashboard"]  # no imu_bridge
    assert plan["simulator"] == ["--profile", "hover", "--no-imu"]  # nor a simulated IMU
    assert plan["fc_feed"][-2:] == ["--rate", "20"]
    assert plan["ema"] == ["--alpha", "0.3"]
    assert plan["dashboard"] == ["--host", "0.0.0.0", "--no-browser"]


def test_the_fc_serial_port_comes_from_the_environment_as_in_docker(monkeypatch) -> None:
    monkeypatch.setenv("PIDRONE_FC_SERIAL", "/dev/ttyS0")
    monkeypatch.setenv("PIDRONE_FC_BAUD", "921600")
    assert planned("--others", "imu_bridge")["imu_bridge"] == [
        "--mavlink",
        "serial:/dev/ttyS0:921600",
    ]
    given = planned("--others", "imu_bridge", "--set", "imu_bridge.mavlink=udpin:0.0.0.0:14550")
    assert given["imu_bridge"] == ["--mavlink", "udpin:0.0.0.0:14550"]


BAD_PLANS = {
    "unknown service": ("[simulater]\n", [], "unknown service [simulater]; choose from analytics,"),
    "unknown option": ("[ukf2d]\nir_vr = 1\n", [], "unknown option 'ir_vr' for ukf2d; choose from"),
    "bad profile": (
        '[simulator]\nprofile = "hovr"\n',
        [],
        "invalid choice: 'hovr' (choose from 'hover', 'up-down',",
    ),
    "a value of the wrong type": ("[ukf2d]\nir_var = 'small'\n", [], "invalid float value"),
    "missing student file": ("[student]\n", [], "student file not found: "),
    "unreadable serial port": (
        '[imu_bridge]\nmavlink = "serial:ttyAMA0"\n',
        [],
        "cannot read serial port and baud from 'serial:ttyAMA0'",
    ),
    "two readers of one port": (
        '[imu_bridge]\nmavlink = "/dev/ttyAMA0"\n'
        '[fc_feed]\nmavlink = "serial:/dev/ttyAMA0:921600"\nestimator = "ukf2d"\n',
        [],
        "imu_bridge and fc_feed both open /dev/ttyAMA0",
    ),
    "a required option": ('[fc_feed]\nmavlink = "/dev/ttyACM0"\n', [], "required: --estimator"),
    "--set of a service not started": (
        "[ema]\n",
        ["--set", "ukf2d.ir_var=1"],
        "ukf2d is not started",
    ),
    "not TOML": ("[ukf2d\n", [], "is not valid TOML"),
    "the other part's file": (
        "[simulator]\n",
        ["--student", str(REPO_ROOT / "solutions" / DEFAULT_STUDENT_FILE), "--primary", "ukf7d"],
        "--primary ukf7d runs a UKFStateEstimator7D, and the student's file holds a "
        "UKFStateEstimator2D: give --student state_estimators/student_state_estimator_ukf_7d.py",
    ),
}


@pytest.mark.parametrize("case", list(BAD_PLANS))
def test_a_bad_plan_stops_up_before_anything_starts(
    case: str, tmp_path: Path, monkeypatch, caplog
) -> None:
    """Exit code 2, one line naming the value (and the choices), and no process started."""
    text, extra, expected = BAD_PLANS[case]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "up.toml").write_text(text)

    def no_process(*_args, **_kwargs):
        raise AssertionError("a process was started")

    monkeypatch.setattr(launcher.subprocess, "Popen", no_process)
    caplog.set_level(logging.INFO, logger="pidrone")
    assert cli.main(["up", "--launch", "up.toml", *extra]) == 2
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and "\n" not in errors[0], errors
    assert expected in errors[0]
    assert not any(re.match(r"started \w+ \(pid", r.getMessage()) for r in caplog.records)


def test_a_bad_profile_on_the_command_line_is_refused_by_argparse(capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["up", "--others", "simulator", "--profile", "hovr"])
    assert exit_info.value.code == 2
    assert "invalid choice: 'hovr' (choose from 'hover'" in capsys.readouterr().err


def test_a_service_exiting_with_code_2_is_not_restarted_and_stops_the_set() -> None:
    """A configuration error does not go away by itself: no restart, and the set stops."""
    bad = launcher.ServiceProcess("bad", ["--no-such-flag"], module="json.tool")  # argparse: 2
    good = launcher.ServiceProcess("good", ["0", "--bind", "127.0.0.1"], module="http.server")
    run = launcher.Launcher([bad, good], [])
    run.start()
    try:
        assert wait_until(lambda: (run.poll(), run.failure)[1] != "", 10.0), run.events
        for _ in range(10):  # a restart would come 0.5 s later
            run.poll()
            time.sleep(0.1)
        assert bad.restarts == 0 and bad.done
        assert "bad exited with code 2, a configuration error" in run.failure
        assert "stopping all services" in run.failure
    finally:
        run.stop()
    assert good.proc is not None and good.proc.poll() is not None


# -- every command line of the docs parses ----------------------------------------------------
GUIDES = sorted((REPO_ROOT / "course_docs").glob("*.md"))
LAUNCH_FILES = sorted((REPO_ROOT / "course_docs" / "launch").glob("*.toml"))
SHELL_STOPS = {"|", ">", ">>", "&", "&&", ";", "2>&1"}
# The docs' shell variables and placeholders, as a reader would fill them in.
PLACEHOLDERS = {"IR_VARIANCE_ESTIMATE": "0.0005", "$seed": "1", "$q": "0.05"}


def code_lines(text: str) -> list[str]:
    """The lines of fenced and indented code blocks, continuation lines joined."""
    lines, fenced = [], False
    for line in text.splitlines():
        if line.strip().startswith("```"):
            fenced = not fenced
        elif fenced or line.startswith("    "):
            lines.append(line.strip())
    return re.sub(r"\\\n\s*", " ", "\n".join(lines)).splitlines()


def commands_in(text: str) -> list[list[str]]:
    """Each ``pidrone ...`` command of ``text``'s code, as words, cut at the shell's operators."""
    commands = []
    for line in code_lines(text):
        for old, new in PLACEHOLDERS.items():
            line = line.replace(old, new)
        try:
            split = shlex.split(line, comments=True)
        except ValueError:  # a line of a program's output, with a lone quote in it
            if line.startswith(("pidrone ", "./pidrone ")):
                raise
            continue
        # ./pidrone is the checkout's own launcher, as the TA guide spells it
        words = ["pidrone" if w == "./pidrone" else w for w in split]
        while "pidrone" in words:
            words = words[words.index("pidrone") :]
            end = next((i for i, w in enumerate(words) if w in SHELL_STOPS), len(words))
            commands.append(words[1:end])
            words = words[end:]
    return commands


def readme_commands() -> list[list[str]]:
    """The README's command spans that are real commands: no placeholders ([..], |, CAPS), and
    not a command's bare name mentioned in a sentence."""
    spans = re.findall(r"`(pidrone [^`]+)`", (REPO_ROOT / "README.md").read_text())
    concrete = [s for s in spans if not re.search(r"[\[|]|\b[A-Z]{2,}\b", s)]
    names = {c.name for c in cli.commands()}
    return [shlex.split(s)[1:] for s in concrete if s.removeprefix("pidrone ") not in names]


def launch_file_commands(path: Path) -> list[list[str]]:
    """The commands a launch file's comments give: ``#   pidrone ...`` lines."""
    lines = [line.lstrip("#").strip() for line in path.read_text().splitlines()]
    return [shlex.split(line)[1:] for line in lines if line.startswith("pidrone ")]


def doc_commands() -> list[tuple[str, list[str]]]:
    found = [(guide.name, argv) for guide in GUIDES for argv in commands_in(guide.read_text())]
    found += [(path.name, argv) for path in LAUNCH_FILES for argv in launch_file_commands(path)]
    return found + [("README.md", argv) for argv in readme_commands()]


def local_paths(argv: list[str]) -> list[str]:
    """Paths into this repository as the guides spell them on a drone (~/pidrone-ukf)."""
    out = []
    for word in argv:
        word = word.replace("~/pidrone-ukf/", f"{REPO_ROOT}/")
        if word.startswith("course_docs/"):
            word = str(REPO_ROOT / word)
        elif word.startswith("launch/"):  # the launch files as a student's repository has them
            word = str(REPO_ROOT / "course_docs" / word)
        elif word.startswith("../ukf2d-solution/"):  # the TA guide's solution repository
            word = str(REPO_ROOT / "solutions" / word.removeprefix("../ukf2d-solution/"))
        out.append(word)
    return out


def test_every_command_of_the_guides_and_launch_files_parses(monkeypatch) -> None:
    """Each ``pidrone`` command of course_docs/, of the launch files' comments and of the
    README parses with the CLI's parser; each ``pidrone up`` also builds its plan and passes
    every check that runs before anything starts (from a student's repository)."""
    commands = doc_commands()
    assert len(commands) > 90, commands
    assert {"drone.md", "dashboard.md", "ta_guide.md", "README.md", "sim.toml", "drone.toml"} <= {
        name for name, _ in commands
    }
    monkeypatch.chdir(REPO_ROOT / "solutions")  # the student file is where the guides say
    for variable in ("PIDRONE_FC_SERIAL", "PIDRONE_FC_BAUD"):
        monkeypatch.delenv(variable, raising=False)
    names = {c.name for c in cli.commands()}
    parser = cli.build_parser()
    for source, argv in commands:
        argv = local_paths(argv)
        try:
            args = parser.parse_args(cli._join_compound(argv, {n for n in names if " " in n}))
        except SystemExit as exc:
            if exc.code == 0 and {"--help", "--version"} & set(argv):
                continue
            pytest.fail(f"{source}: pidrone {shlex.join(argv)} does not parse")
        if argv[0] == "up":
            services = launch_plan.plan_services(args)
            launch_plan.preflight(services)
            assert len({s.name for s in services}) == len(services)
    drone_plans = [argv for name, argv in commands if name == "drone.toml" and argv[0] == "up"]
    assert drone_plans, "drone.toml says how to start it"
    services = launch_plan.plan_services(parser.parse_args(local_paths(drone_plans[0])))
    assert [s.name for s in services] == [
        "ir_driver",
        "imu_bridge",
        "ukf2d",
        "ema",
        "student",
        "fc_feed",
    ]
