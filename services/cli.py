"""The ``pidrone`` command: every tool of the project as a subcommand."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

DESCRIPTION = """\
The PiDrone 2D UKF on Eclipse Zenoh: services for a simulated or real drone, the reference
estimators, and tools to record, replay and inspect what they publish.

Keys: pidrone/<drone>/sensor/{range,imu}, pidrone/<drone>/truth/state,
      pidrone/<drone>/state/<estimator>, pidrone/<drone>/analysis/<estimator>,
      pidrone/<drone>/alive/<service>
"""

EXAMPLES = """\
examples:
  pidrone demo                                  # the whole set, live, then a summary
  pidrone simulate --profile step --duration 60 --seed 3 --out step.lcmlog
  pidrone replay step.lcmlog --summary step.json --plot step.png
  pidrone up --student --primary ukf2d --others simulator --ir_var 0.0005
  pidrone run ukf2d --ir-var 0.0005             # one service alone
  pidrone echo 'pidrone/*/state/ukf2d'
  pidrone watch --plot run.png                  # live view beside `pidrone up`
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


def build_parser() -> argparse.ArgumentParser:
    from pidrone.services import (
        classroom,
        demo,
        echo,
        launcher,
        recorder,
        runner,
        scenario,
        watch,
    )

    parser = argparse.ArgumentParser(
        prog="pidrone", description=DESCRIPTION, epilog=EXAMPLES, formatter_class=_formatter
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = _add(
        sub,
        "demo",
        "run simulator + ukf2d + ema + analytics over Zenoh, then summarise",
        demo.__doc__ or "",
    )
    demo.add_arguments(p)
    runner.add_common_arguments(p)
    p.set_defaults(func=demo.demo_main)

    p = _add(
        sub,
        "simulate",
        "write a simulated scenario (sensors + truth) to an LCM log",
        scenario.__doc__ or "",
        "example: pidrone simulate --profile ir-dropout --duration 60 --seed 1 --out d.lcmlog",
    )
    scenario.add_simulate_arguments(p)
    p.set_defaults(func=scenario.simulate_main, verbose=False)

    p = _add(
        sub,
        "replay",
        "run estimators over a log in virtual time and summarise",
        scenario.__doc__ or "",
        "example: pidrone replay d.lcmlog --estimators ukf2d ema --summary d.json",
    )
    scenario.add_replay_arguments(p)
    p.set_defaults(func=scenario.replay_main, verbose=False)

    p = _add(sub, "run", "run one service alone", runner.__doc__ or "")
    services = p.add_subparsers(dest="service", metavar="SERVICE", required=True)
    for name, (_, help_text) in runner.SERVICES.items():
        module = runner.service_module(name)
        sp = _add(services, name, help_text, module.__doc__ or "")
        module.add_arguments(sp)
        runner.add_common_arguments(sp)
        sp.set_defaults(func=_service_runner(name, module.build))

    p = _add(
        sub,
        "up",
        "start a set of services, as the handout's state_estimator.py",
        launcher.__doc__ or "",
    )
    launcher.add_arguments(p)
    runner.add_common_arguments(p)
    p.set_defaults(func=launcher.up_main)

    p = _add(
        sub,
        "record",
        "record keys to an LCM log until Ctrl-C",
        recorder.__doc__ or "",
        "example: pidrone record 'pidrone/**' --out flight.lcmlog --duration 60",
    )
    recorder.add_record_arguments(p)
    runner.add_common_arguments(p)
    p.set_defaults(func=_service_runner("recorder", recorder.build_recorder))

    p = _add(
        sub,
        "play",
        "publish a recorded or simulated log on its keys",
        recorder.__doc__ or "",
        "example: pidrone play flight.lcmlog --speed 0   # as fast as possible",
    )
    recorder.add_play_arguments(p)
    runner.add_common_arguments(p)
    p.set_defaults(func=_service_runner("player", recorder.build_player))

    p = _add(
        sub,
        "echo",
        "print the messages on a key expression",
        echo.__doc__ or "",
        "example: pidrone echo pidrone/$(hostname)/sensor/range --field range > ir_data.txt",
    )
    echo.add_arguments(p)
    runner.add_common_arguments(p)
    p.set_defaults(func=_service_runner("echo", echo.build))

    p = _add(
        sub,
        "watch",
        "live terminal view of a drone's estimators against truth",
        watch.__doc__ or "",
        "example: pidrone watch --plot run.png",
    )
    watch.add_arguments(p)
    runner.add_common_arguments(p)
    p.set_defaults(func=watch.watch_main)

    from pidrone.grader import cli as grader_cli

    p = _add(
        sub,
        "grade",
        "grade a student's filter: scores, feedback report, Gradescope results",
        grader_cli.__doc__ or "",
        "example: pidrone grade ../student-repo --results results.json --report-dir feedback",
    )
    grader_cli.add_arguments(p)
    p.set_defaults(func=grader_cli.grade_main)

    p = _add(
        sub,
        "classroom",
        "make the student template repo and the reference repo",
        classroom.__doc__ or "",
        "example: pidrone classroom template ../ukf2d-template",
    )
    classroom.add_arguments(p)
    p.set_defaults(func=classroom.classroom_main)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
