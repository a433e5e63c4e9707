"""The ``pidrone`` command: every tool of the project as a subcommand.

Each command is a row of ``COMMANDS``: its name, its help line, and the module and functions
that implement it. A module is imported only when its command runs or shows its own --help, so
``pidrone --help`` imports none of them (nor filterpy, matplotlib, ...). Other packages add
commands through the entry-point group ``pidrone.commands`` (the grader adds ``pidrone grade
...``): one entry point per command name, whose object returns that package's ``Command`` rows.
``pidrone --help`` reads only their names; an entry point is loaded when its command is asked
for, so nothing here imports the packages that add them.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
from collections.abc import Callable
from typing import Any, NamedTuple, NoReturn

ENTRY_POINT_GROUP = "pidrone.commands"
DISTRIBUTION = "pidrone-ukf"
RUN = "run"
RUN_HELP = "run one service alone"
# argparse suggests a close command name by itself from Python 3.14 on; before, difflib does.
ARGPARSE_SUGGESTS = sys.version_info >= (3, 14)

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
  pidrone echo 'pidrone/*/state/ukf2d'          # every drone's reference estimate
  pidrone watch --plot run.png                  # live view beside `pidrone up`
  pidrone dashboard                             # both views in a browser (or: up --dashboard)
  pidrone echo sensor/range --field range > ir_data.txt   # this drone's range sensor
  pidrone topic list                            # keys on the bus: types, rates, who is alive
  pidrone hz sensor/imu                         # the IMU's rate every second, like rostopic hz
  pidrone record 'pidrone/**' --out flight.lcmlog
  pidrone log info flight.lcmlog                # keys, counts, rates, types, like rosbag info
  pidrone play flight.lcmlog --speed 2
  pidrone play flight.lcmlog --drone pi7 --loop # a recorded flight, as pi7's, over and over
  pidrone classroom template ../ukf2d-template  # the GitHub Classroom template repo

Run `pidrone COMMAND --help` for each command's options.
"""


class Command(NamedTuple):
    """One subcommand: its name as typed, its help line, and where it is implemented.

    ``module`` is imported only when the command runs or shows its own --help. ``add_arguments``
    and ``run`` name functions of it: ``add_arguments(parser)``, and ``run(args) -> int``, or,
    for a ``service``, ``run(node, config)`` building what the runner runs on a Zenoh node of
    that name until Ctrl-C; ``config`` then names the module's configuration class, whose
    ``from_args(args)`` the runner turns the parsed flags into.
    """

    name: str
    help: str
    module: str
    add_arguments: str
    run: str
    epilog: str = ""
    on_zenoh: bool = True  # gets --drone, -v and the transport flags
    service: str = ""
    defaults: tuple[tuple[str, Any], ...] = ()  # set after the common flags
    config: str = ""


COMMANDS: tuple[Command, ...] = (
    Command(
        "demo",
        "run simulator + ukf2d + ema + analytics over Zenoh, then summarise",
        "pidrone.services.tools.demo",
        "add_arguments",
        "demo_main",
    ),
    Command(
        "simulate",
        "write a simulated scenario (sensors + truth) to an LCM log",
        "pidrone.services.tools.scenario",
        "add_simulate_arguments",
        "simulate_main",
        "example: pidrone simulate --profile ir-dropout --duration 60 --seed 1 --out d.lcmlog",
        on_zenoh=False,
    ),
    Command(
        "replay",
        "run estimators over a log in virtual time and summarise",
        "pidrone.services.tools.scenario",
        "add_replay_arguments",
        "replay_main",
        "example: pidrone replay d.lcmlog --estimators ukf2d ema --summary d.json",
        on_zenoh=False,
    ),
    Command(
        "up",
        "start a set of services, as the handout's state_estimator.py",
        "pidrone.services.tools.launcher",
        "add_arguments",
        "up_main",
    ),
    Command(
        "record",
        "record keys to an LCM log until Ctrl-C",
        "pidrone.services.recorder",
        "add_record_arguments",
        "build_recorder",
        "examples:\n"
        "  pidrone record 'pidrone/**' --out flight.lcmlog --duration 60\n"
        "  pidrone record 'sensor/*' --out sensors.lcmlog     # this drone's sensors",
        service="recorder",
        config="RecordConfig",
    ),
    Command(
        "play",
        "publish a recorded or simulated log on its keys, or on another drone's",
        "pidrone.services.recorder",
        "add_play_arguments",
        "build_player",
        "examples:\n"
        "  pidrone play flight.lcmlog --speed 0            # its own keys, as fast as possible\n"
        "  pidrone play flight.lcmlog --drone pi7 --loop   # as drone pi7's, over and over\n"
        "  pidrone play flight.lcmlog --keys sensor/range sensor/imu "
        "--remap pidrone/flight=pidrone/pi7\n\n"
        "--drone D publishes every pidrone/<drone>/... key of the log as pidrone/D/... (after\n"
        "--remap); without it the keys are the log's own. A log that holds several drones is\n"
        "refused with --drone: choose one with --keys. A loop repeats the header times, so an\n"
        "estimator starts over at each pass, as it does when a sensor clock jumps back.",
        service="player",
        defaults=(("drone", None),),  # None unless given: a given --drone renames the keys
        config="PlayConfig",
    ),
    Command(
        "echo",
        "print the messages on a key expression",
        "pidrone.services.tools.echo",
        "add_arguments",
        "build",
        "examples:\n"
        "  pidrone echo sensor/range --field range > ir_data.txt   # this drone's range\n"
        "  pidrone echo 'pidrone/*/state/ukf2d' -n 3               # every drone's estimate\n"
        "  pidrone echo sensor/imu --drone pi7 --field linear_acceleration.2",
        service="echo",
        config="EchoConfig",
    ),
    Command(
        "hz",
        "the rate of a key every second, and the min/max/std of its gaps, like rostopic hz",
        "pidrone.services.tools.topics",
        "add_hz_arguments",
        "build_hz",
        "examples:\n"
        "  pidrone hz sensor/range                  # this drone's range sensor, until Ctrl-C\n"
        "  pidrone hz 'pidrone/*/sensor/*' --seconds 5\n"
        "  pidrone hz sensor/imu --drone pi7 --count 3",
        service="hz",
        config="HzConfig",
    ),
    Command(
        "topic list",
        "the keys on the bus with their types and rates, and the services alive",
        "pidrone.services.tools.topics",
        "add_list_arguments",
        "list_main",
        "examples:\n"
        "  pidrone topic list                       # every drone, a 2 s listen\n"
        "  pidrone topic list --seconds 5 --json > topics.json\n"
        "  pidrone topic list 'sensor/*' --drone pi7",
    ),
    Command(
        "watch",
        "live terminal view of a drone's estimators against truth",
        "pidrone.services.tools.watch",
        "add_arguments",
        "watch_main",
        "example: pidrone watch --plot run.png",
    ),
    Command(
        "dashboard",
        "the web dashboard: Height Readings and UKF Analysis, live in a browser",
        "pidrone.services.dashboard",
        "add_arguments",
        "dashboard_main",
    ),
    Command(
        "doctor",
        "which services are alive and which keys carry data, at what rate",
        "pidrone.services.tools.doctor",
        "add_arguments",
        "doctor_main",
        "example: pidrone doctor --seconds 5 --connect tcp/192.168.1.10:7447",
    ),
    Command(
        "router",
        "a Zenoh router for a classroom of drones (clients join with --connect)",
        "pidrone.services.router",
        "add_arguments",
        "router_main",
        "example: pidrone router --listen tcp/0.0.0.0:7447",
    ),
    Command(
        "log import",
        "turn a flight log (.tlog, DataFlash .bin) into a scenario to replay and grade",
        "pidrone.services.tools.log_import",
        "add_arguments",
        "import_main",
        "example: pidrone log import flight.tlog --out flight.lcmlog && "
        "pidrone replay flight.lcmlog",
        on_zenoh=False,
    ),
    Command(
        "log info",
        "what an LCM log holds: duration, keys, counts, rates, types, like rosbag info",
        "pidrone.services.tools.log_info",
        "add_arguments",
        "info_main",
        "examples:\n"
        "  pidrone log info flight.lcmlog\n"
        "  pidrone log info out/demo/run.lcmlog --json",
        on_zenoh=False,
    ),
    Command(
        "calibrate imu",
        "accelerometer zero of the flight controller's IMU (level, still), for imu_bridge",
        "pidrone.services.tools.calibrate",
        "add_arguments",
        "calibrate_main",
        "example: pidrone calibrate imu --mavlink serial:/dev/ttyAMA0:115200",
        on_zenoh=False,
    ),
    Command(
        "sim-fc",
        "a simulated MAVLink flight controller on UDP, for imu_bridge without hardware",
        "pidrone.services.hardware.mavlink_sim_fc",
        "add_arguments",
        "sim_fc_main",
        "example: pidrone sim-fc --udp 127.0.0.1:14550 --pitch 10",
        on_zenoh=False,
    ),
    Command(
        "classroom",
        "make the student template repo and the reference repo",
        "pidrone.services.tools.classroom",
        "add_arguments",
        "classroom_main",
        "example: pidrone classroom template ../ukf2d-template",
        on_zenoh=False,
    ),
)


def _formatter(prog: str) -> argparse.HelpFormatter:
    return argparse.RawDescriptionHelpFormatter(prog, max_help_position=32)


def _suggesting() -> dict[str, Any]:
    return {"suggest_on_error": True} if ARGPARSE_SUGGESTS else {}


class _Parser(argparse.ArgumentParser):
    """argparse's parser with one-line errors that say where the help is."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see: {self.prog} --help)\n")


class _Version(argparse.Action):
    """``--version``: the installed distribution's version, looked up only when asked for."""

    def __init__(self, option_strings: list[str], dest: str, **_: Any) -> None:
        super().__init__(
            option_strings,
            argparse.SUPPRESS,
            nargs=0,
            default=argparse.SUPPRESS,
            help="print the version and exit",
        )

    def __call__(self, parser: argparse.ArgumentParser, *_: Any) -> NoReturn:
        from importlib.metadata import PackageNotFoundError, version

        try:
            text = f"{DISTRIBUTION} {version(DISTRIBUTION)}"
        except PackageNotFoundError:
            text = f"{DISTRIBUTION}: not installed (pip install -e . in the repository)"
        print(text)  # on stdout, as argparse's own version action prints
        parser.exit()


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
        **_suggesting(),
    )


def _service_runner(
    name: str, build: Callable, from_args: Callable[[argparse.Namespace], object]
) -> Callable[[argparse.Namespace], int]:
    from pidrone.services.runner import run_service

    return lambda args: run_service(name, build, from_args, args)


def _register(sub: argparse._SubParsersAction, command: Command) -> argparse.ArgumentParser:
    """The command's parser, with its module imported and its options added."""
    module = importlib.import_module(command.module)
    p = _add(sub, command.name, command.help, module.__doc__ or "", command.epilog)
    getattr(module, command.add_arguments)(p)
    if command.on_zenoh:
        from pidrone.services.runner import add_common_arguments

        add_common_arguments(p)
    run = getattr(module, command.run)
    if command.service:
        config = getattr(module, command.config)
        run = _service_runner(command.service, run, config.from_args)
    p.set_defaults(func=run, **dict(command.defaults))
    return p


def _register_run(
    sub: argparse._SubParsersAction, only: str | None
) -> dict[str, argparse.ArgumentParser]:
    """``pidrone run SERVICE`` from the runner's registry; with ``only``, the other services
    are names and help lines (their modules are not imported)."""
    from pidrone.services import runner

    p = _add(sub, RUN, RUN_HELP, runner.__doc__ or "")
    services = p.add_subparsers(dest="service", metavar="SERVICE", required=True)
    parsers = {RUN: p}
    for name, entry in runner.SERVICES.items():
        if only is None or name == only:
            command = Command(
                name,
                entry.help,
                entry.module,
                "add_arguments",
                "build",
                service=name,
                config=entry.config,
            )
            parsers[f"{RUN} {name}"] = _register(services, command)
        else:
            _add(services, name, entry.help)
    return parsers


class EntryPoint(NamedTuple):
    """One ``pidrone.commands`` entry point: a command's name and ``module:object``."""

    name: str
    value: str

    @property
    def module(self) -> str:
        return self.value.partition(":")[0].strip()

    def load(self) -> Any:
        found: Any = importlib.import_module(self.module)
        for part in self.value.partition(":")[2].strip().split("."):
            found = getattr(found, part) if part else found
        return found


def _distribution(folder_name: str) -> str:
    """A ``*.dist-info``/``*.egg-info`` folder's distribution, normalised as packaging does."""
    return re.sub(r"[-_.]+", "-", folder_name.rpartition(".")[0].split("-")[0]).lower()


def _entry_points() -> dict[str, EntryPoint]:
    """The commands other packages add, by name (ours win a clash); imports none of them.

    Read from each installed distribution's ``entry_points.txt`` on ``sys.path``, the first of
    a distribution winning as with importlib.metadata, whose own import (email, zipfile, csv)
    would cost more than the whole of ``pidrone --help`` besides (a test compares the two).
    """
    ours = {c.name for c in COMMANDS} | {RUN}
    seen: set[str] = set()
    found: dict[str, EntryPoint] = {}
    for folder in sys.path:
        try:
            entries = sorted(os.listdir(folder or "."))
        except OSError:
            continue
        for entry in entries:
            if not entry.endswith((".dist-info", ".egg-info")):
                continue
            distribution = _distribution(entry)
            if distribution in seen:
                continue
            seen.add(distribution)
            try:
                with open(os.path.join(folder or ".", entry, "entry_points.txt")) as f:
                    text = f.read()
            except OSError:
                continue
            for name, value in _group(text, ENTRY_POINT_GROUP):
                if name not in ours:
                    found.setdefault(name, EntryPoint(name, value))
    return found


def _group(text: str, group: str) -> list[tuple[str, str]]:
    """The ``name = value`` lines of one ``[group]`` section of an entry_points.txt."""
    lines, inside = [], False
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith("[") and line.endswith("]"):
            inside = line[1:-1].strip() == group
        elif inside and "=" in line and not line.startswith(("#", ";")):
            name, _, value = line.partition("=")
            lines.append((name.strip(), value.strip()))
    return lines


def _load(entry_point: EntryPoint) -> Command:
    """The command an entry point names: its object returns its package's commands. One that
    cannot load (an image without the grader's code) ends in one line, exit code 2."""
    try:
        found = {command.name: command for command in entry_point.load()()}
    except ImportError as exc:
        found, why = {}, f"cannot import {entry_point.value}: {exc}"
    else:
        why = f"{entry_point.value} returns no command of that name"
    if entry_point.name not in found:
        print(f"pidrone {entry_point.name}: not available here ({why})", file=sys.stderr)
        raise SystemExit(2)
    return found[entry_point.name]


def commands() -> list[Command]:
    """Every command, those other packages add included (their modules are imported)."""
    return [*COMMANDS, *map(_load, _entry_points().values())]


def _build(
    word: str | None, service: str | None, plugins: dict[str, EntryPoint]
) -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    """The ``pidrone`` parser and each fully built command's parser by name: every command
    when ``word`` is None, else ``word`` alone (under ``run``, ``service`` alone), the others
    being names and help lines."""
    parser = _Parser(
        prog="pidrone",
        description=DESCRIPTION,
        epilog=EXAMPLES,
        formatter_class=_formatter,
        **_suggesting(),
    )
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    built: dict[str, argparse.ArgumentParser] = {}
    for command in COMMANDS:
        if word is None or command.name == word:
            built[command.name] = _register(sub, command)
        else:
            _add(sub, command.name, command.help)
    if word is None or word == RUN:
        built.update(_register_run(sub, service))
    else:
        _add(sub, RUN, RUN_HELP)
    for name, entry_point in plugins.items():
        if word is None or name == word:
            built[name] = _register(sub, _load(entry_point))
        else:
            _add(sub, name, f"from {entry_point.module}: see pidrone {name} --help")
    return parser, built


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command, each module imported: for tools that check many command
    lines at once (the docs' and the compose files' tests). ``main`` builds only what it runs."""
    return _build(None, None, _entry_points())[0]


def _join_compound(argv: list[str], names: set[str]) -> list[str]:
    """``grade batch ...`` as the one word ``"grade batch"``: a command whose name is two
    words (``pidrone grade batch``) shares its first word with a command that takes a
    positional argument (``pidrone grade SUBMISSION_DIR``), which argparse cannot tell apart
    by itself. A submission folder named like such a word is given as ``./batch``."""
    if len(argv) >= 2 and f"{argv[0]} {argv[1]}" in names:
        return [f"{argv[0]} {argv[1]}", *argv[2:]]
    return argv


def _close(word: str, candidates: list[str], n: int) -> list[str]:
    import difflib  # only a mistyped command line needs it

    return difflib.get_close_matches(word, candidates, n=n)


def _did_you_mean(word: str, candidates: list[str], prefix: str = "") -> str:
    matches = _close(word, candidates, 2)
    return f"; did you mean {' or '.join(repr(prefix + m) for m in matches)}?" if matches else ""


def _unknown_word(argv: list[str], names: list[str]) -> int | None:
    """Exit code 2 and one line for a first word that names no command; None when argparse
    will say so itself, with its own suggestion."""
    word = argv[0]
    family = sorted(n for n in names if n.startswith(word + " "))
    if family:  # `pidrone log`: say which commands begin with that word
        second = [n.split(" ", 1)[1] for n in family]
        hint = _did_you_mean(argv[1], second, f"pidrone {word} ") if len(argv) > 1 else ""
        listed = ", ".join(f"pidrone {c}" for c in family)
        print(f"pidrone {word}: give one of: {listed} (each has --help){hint}", file=sys.stderr)
        return 2
    if ARGPARSE_SUGGESTS:
        return None
    hint = _did_you_mean(word, names)
    print(f"pidrone: error: no command {word!r}{hint} (see: pidrone --help)", file=sys.stderr)
    return 2


def _unknown_service(name: str) -> int | None:
    from pidrone.services.runner import SERVICES

    if name in SERVICES or ARGPARSE_SUGGESTS:
        return None
    hint = _did_you_mean(name, list(SERVICES))
    print(
        f"pidrone run: error: no service {name!r}{hint} (choose from {', '.join(SERVICES)})",
        file=sys.stderr,
    )
    return 2


def _flag_hint(extras: list[str], parser: argparse.ArgumentParser) -> str:
    # argparse has no public list of a parser's options, nor suggests flags in any version
    flags = [s for action in parser._actions for s in action.option_strings]
    unknown = [e.split("=", 1)[0] for e in extras if e.startswith("-") and e != "-"]
    matches = dict.fromkeys(m for u in unknown for m in _close(u, flags, 1))
    return f"; did you mean {' or '.join(matches)}?" if matches else ""


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ours = [c.name for c in COMMANDS] + [RUN]
    first = argv[0] if argv else ""
    # Other packages' command names are read only when the first word is none of ours.
    plugins = {} if any(first == name.split()[0] for name in ours) else _entry_points()
    names = [*ours, *plugins]
    argv = _join_compound(argv, {name for name in names if " " in name})
    word = argv[0] if argv else ""
    if word and not word.startswith("-") and word not in names:
        code = _unknown_word(argv, names)
        if code is not None:
            return code
    service = argv[1] if word == RUN and len(argv) > 1 and not argv[1].startswith("-") else ""
    if service and (code := _unknown_service(service)) is not None:
        return code
    parser, built = _build(word, service, plugins)
    args, extras = parser.parse_known_args(argv)
    if extras:
        leaf = built.get(f"{RUN} {args.service}" if args.command == RUN else args.command, parser)
        leaf.error(f"unrecognized arguments: {' '.join(extras)}{_flag_hint(extras, leaf)}")
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:
        if not _is_session_failure(exc):
            raise
        # a tool (doctor, watch, topic list, ...) that could not open its session: one line,
        # with the code a service gives, never a traceback
        from pidrone.services.runner import session_failure_code

        said = re.sub(r"\s+at \S+\.rs:\d+\.?$", "", str(exc))  # zenoh's own source line
        print(f"pidrone {args.command}: cannot open a Zenoh session: {said}", file=sys.stderr)
        return session_failure_code(exc)


def _is_session_failure(exc: Exception) -> bool:
    """A refusal by the router, or zenoh's own error (its module, so that zenoh need not be
    imported to name it)."""
    from pidrone.interfaces.transport import RouterRefused

    return isinstance(exc, RouterRefused) or type(exc).__module__.split(".")[0] == "zenoh"


if __name__ == "__main__":
    sys.exit(main())
