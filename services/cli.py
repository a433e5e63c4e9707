"""The ``pidrone`` command: every tool of the project as a subcommand."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass

DESCRIPTION = """\
The PiDrone 2D UKF on Eclipse Zenoh: services for a simulated or real drone, the reference
estimators, and tools to record, replay and inspect what they publish.

Keys: pidrone/<drone>/sensor/{range,imu}, pidrone/<drone>/truth/state,
      pidrone/<drone>/state/<estimator>, pidrone/<drone>/analysis/<estimator>,
      pidrone/<drone>/alive/<service>, pidrone/<drone>/device/<device>
"""

EXAMPLES = """\
examples:
  pidrone demo                                  # the whole set, live, then a summary
  pidrone simulate --profile step --duration 60 --seed 3 --out step.lcmlog
  pidrone replay step.lcmlog --summary step.json --plot step.png
  pidrone up --student --primary ukf2d --others simulator --ir_var 0.0005
  pidrone up --launch course_docs/launch/sim.toml   # services and options from a file
  pidrone run ukf2d --ir-var 0.0005             # one service alone
  pidrone run ir_driver --backend sim           # the range sensor, no hardware
  pidrone sim-fc --udp 127.0.0.1:14550 &        # a simulated flight controller, then:
  pidrone run imu_bridge --mavlink udpin:127.0.0.1:14550
  pidrone run fc_feed --mavlink /dev/ttyACM0 --estimator ukf2d_student  # altitude to the FC
  pidrone echo 'pidrone/*/state/ukf2d'
  pidrone watch --plot run.png                  # live view beside `pidrone up`
  pidrone dashboard                             # both views in a browser (or: up --dashboard)
  pidrone echo pidrone/$(hostname)/sensor/range --field range > ir_data.txt
  pidrone record 'pidrone/**' --out flight.lcmlog
  pidrone play flight.lcmlog --speed 2
  pidrone classroom template ../ukf2d-template  # the GitHub Classroom template repo

Run `pidrone COMMAND --help` for each command's options.
"""


def _formatter(prog: str) -> argparse.HelpFormatter:
    return argparse.RawDescriptionHelpFormatter(prog, max_help_position=32)


def _add(
    sub: argparse._SubParsersAction,
    name: str,
    help_text: str,
    description: str = "",
    epilog: str = "",
) -> argparse.ArgumentParser:
    return sub.add_parser(
        name,
        help=help_text,
        description=description or help_text,
        epilog=epilog,
        formatter_class=_formatter,
    )


def _service_runner(name: str, build: Callable) -> Callable[[argparse.Namespace], int]:
    from pidrone.services.runner import run_service

    return lambda args: run_service(name, build, args)


@dataclass(frozen=True)
class Command:
    """One subcommand: its options, what runs it, and whether it joins Zenoh."""

    name: str
    help: str
    doc: str
    epilog: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    func: Callable[[argparse.Namespace], int]
    on_zenoh: bool = True  # gets --drone, -v and the transport flags


def commands() -> list[Command]:
    from pidrone.grader import batch as grader_batch
    from pidrone.grader import bundle as grader_bundle
    from pidrone.grader import cli as grader_cli
    from pidrone.grader import redteam as grader_redteam
    from pidrone.services import (
        calibrate,
        classroom,
        dashboard,
        demo,
        doctor,
        echo,
        launcher,
        log_import,
        recorder,
        router,
        scenario,
        watch,
    )
    from pidrone.services.hardware import mavlink_sim_fc

    return [
        Command(
            "demo",
            "run simulator + ukf2d + ema + analytics over Zenoh, then summarise",
            demo.__doc__ or "",
            "",
            demo.add_arguments,
            demo.demo_main,
        ),
        Command(
            "simulate",
            "write a simulated scenario (sensors + truth) to an LCM log",
            scenario.__doc__ or "",
            "example: pidrone simulate --profile ir-dropout --duration 60 --seed 1 --out d.lcmlog",
            scenario.add_simulate_arguments,
            scenario.simulate_main,
            on_zenoh=False,
        ),
        Command(
            "replay",
            "run estimators over a log in virtual time and summarise",
            scenario.__doc__ or "",
            "example: pidrone replay d.lcmlog --estimators ukf2d ema --summary d.json",
            scenario.add_replay_arguments,
            scenario.replay_main,
            on_zenoh=False,
        ),
        Command(
            "up",
            "start a set of services, as the handout's state_estimator.py",
            launcher.__doc__ or "",
            "",
            launcher.add_arguments,
            launcher.up_main,
        ),
        Command(
            "record",
            "record keys to an LCM log until Ctrl-C",
            recorder.__doc__ or "",
            "example: pidrone record 'pidrone/**' --out flight.lcmlog --duration 60",
            recorder.add_record_arguments,
            _service_runner("recorder", recorder.build_recorder),
        ),
        Command(
            "play",
            "publish a recorded or simulated log on its keys",
            recorder.__doc__ or "",
            "example: pidrone play flight.lcmlog --speed 0",
            recorder.add_play_arguments,
            _service_runner("player", recorder.build_player),
        ),
        Command(
            "echo",
            "print the messages on a key expression",
            echo.__doc__ or "",
            "example: pidrone echo pidrone/$(hostname)/sensor/range --field range > ir_data.txt",
            echo.add_arguments,
            _service_runner("echo", echo.build),
        ),
        Command(
            "watch",
            "live terminal view of a drone's estimators against truth",
            watch.__doc__ or "",
            "example: pidrone watch --plot run.png",
            watch.add_arguments,
            watch.watch_main,
        ),
        Command(
            "dashboard",
            "the web dashboard: Height Readings and UKF Analysis, live in a browser",
            dashboard.__doc__ or "",
            "",
            dashboard.add_arguments,
            dashboard.dashboard_main,
        ),
        Command(
            "grade",
            "grade a student's filter: scores, feedback report, Gradescope results",
            grader_cli.__doc__ or "",
            "example: pidrone grade ../student-repo --results results.json --report-dir feedback\n"
            "see also: pidrone grade batch --help, pidrone grade gradescope-bundle --help",
            grader_cli.add_arguments,
            grader_cli.grade_main,
            on_zenoh=False,
        ),
        Command(
            "grade batch",
            "grade a whole classroom: gradebook.csv, a report per student, summary.html",
            grader_batch.__doc__ or "",
            "examples:\n"
            "  pidrone grade batch ~/classroom/ukf2d-submissions --out grades --jobs 2\n"
            "  pidrone grade batch --roster classroom_roster.csv --deadline "
            "2026-03-01T23:59-05:00 --out grades\n"
            "  pidrone grade batch --roster classroom_roster.csv --out grades --resume",
            grader_batch.add_arguments,
            grader_batch.batch_main,
            on_zenoh=False,
        ),
        Command(
            "grade gradescope-bundle",
            "write the Gradescope autograder zip (setup.sh, run_autograder, the wheel)",
            grader_bundle.__doc__ or "",
            "example: pidrone grade gradescope-bundle autograder.zip",
            grader_bundle.add_arguments,
            grader_bundle.bundle_main,
            on_zenoh=False,
        ),
        Command(
            "grade redteam",
            "grade the hostile corpus as a batch: does the sandbox hold on this machine?",
            grader_redteam.__doc__ or "",
            "example: pidrone grade redteam --out /tmp/redteam --jobs 2 --report redteam.md",
            grader_redteam.add_arguments,
            grader_redteam.redteam_main,
            on_zenoh=False,
        ),
        Command(
            "doctor",
            "which services are alive and which keys carry data, at what rate",
            doctor.__doc__ or "",
            "example: pidrone doctor --seconds 5 --connect tcp/192.168.1.10:7447",
            doctor.add_arguments,
            doctor.doctor_main,
        ),
        Command(
            "router",
            "a Zenoh router for a classroom of drones (clients join with --connect)",
            router.__doc__ or "",
            "example: pidrone router --listen tcp/0.0.0.0:7447",
            router.add_arguments,
            router.router_main,
        ),
        Command(
            "log import",
            "turn a flight log (.tlog, DataFlash .bin) into a scenario to replay and grade",
            log_import.__doc__ or "",
            "example: pidrone log import flight.tlog --out flight.lcmlog && "
            "pidrone replay flight.lcmlog",
            log_import.add_arguments,
            log_import.import_main,
            on_zenoh=False,
        ),
        Command(
            "calibrate imu",
            "accelerometer zero of the flight controller's IMU (level, still), for imu_bridge",
            calibrate.__doc__ or "",
            "example: pidrone calibrate imu --mavlink serial:/dev/ttyAMA0:115200",
            calibrate.add_arguments,
            calibrate.calibrate_main,
            on_zenoh=False,
        ),
        Command(
            "sim-fc",
            "a simulated MAVLink flight controller on UDP, for imu_bridge without hardware",
            mavlink_sim_fc.__doc__ or "",
            "example: pidrone sim-fc --udp 127.0.0.1:14550 --pitch 10",
            mavlink_sim_fc.add_arguments,
            mavlink_sim_fc.sim_fc_main,
            on_zenoh=False,
        ),
        Command(
            "classroom",
            "make the student template repo and the reference repo",
            classroom.__doc__ or "",
            "example: pidrone classroom template ../ukf2d-template",
            classroom.add_arguments,
            classroom.classroom_main,
            on_zenoh=False,
        ),
    ]


def build_parser() -> argparse.ArgumentParser:
    from pidrone.services import runner

    parser = argparse.ArgumentParser(
        prog="pidrone", description=DESCRIPTION, epilog=EXAMPLES, formatter_class=_formatter
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for command in commands():
        _register(sub, command, runner.add_common_arguments)
    p = _add(sub, "run", "run one service alone", runner.__doc__ or "")
    services = p.add_subparsers(dest="service", metavar="SERVICE", required=True)
    for name, (_, help_text) in runner.SERVICES.items():
        module = runner.service_module(name)
        _register(
            services,
            Command(
                name,
                help_text,
                module.__doc__ or "",
                "",
                module.add_arguments,
                _service_runner(name, module.build),
            ),
            runner.add_common_arguments,
        )
    return parser


def _register(
    sub: argparse._SubParsersAction,
    command: Command,
    add_common: Callable[[argparse.ArgumentParser], None],
) -> None:
    p = _add(sub, command.name, command.help, command.doc, command.epilog)
    command.add_arguments(p)
    if command.on_zenoh:
        add_common(p)
    p.set_defaults(func=command.func)


def _join_compound(argv: list[str], names: set[str]) -> list[str]:
    """``grade batch ...`` as the one word ``"grade batch"``: a command whose name is two
    words (``pidrone grade batch``) shares its first word with a command that takes a
    positional argument (``pidrone grade SUBMISSION_DIR``), which argparse cannot tell apart
    by itself. A submission folder named like such a word is given as ``./batch``."""
    if len(argv) >= 2 and f"{argv[0]} {argv[1]}" in names:
        return [f"{argv[0]} {argv[1]}", *argv[2:]]
    return argv


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    names = {c.name for c in commands()}
    compound = {name for name in names if " " in name}
    argv = _join_compound(argv, compound)
    # `pidrone log` or `pidrone calibrate` alone: say which commands begin with that word.
    if argv and argv[0] not in names and any(n.startswith(argv[0] + " ") for n in compound):
        choices = sorted(n for n in compound if n.startswith(argv[0] + " "))
        print(
            f"pidrone {argv[0]}: give one of: {', '.join(f'pidrone {c}' for c in choices)} "
            f"(each has --help)",
            file=sys.stderr,
        )
        return 2
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
