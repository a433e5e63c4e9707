"""What ``pidrone up`` starts: the values of its flags and a TOML launch file made into one
plan (the services, each with its options), the plan as the processes to start, and every
check that can refuse it before anything starts (unknown services and options, values a
service's own flags refuse, two services on one port).

Nothing here starts a process: ``pidrone.services.tools.up`` runs the plan through
``launcher``. A plan that cannot start raises ``PlanError``, one line saying what is wrong.
"""

from __future__ import annotations

import argparse
import importlib
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any, NoReturn

from pidrone.services.hardware.mavlink_link import parse_mavlink_url
from pidrone.services.runner import SERVICES, service_module
from pidrone.services.student import Assignment, assignment_for, assignment_of
from pidrone.services.tools.launcher import ServiceProcess

DASHBOARD = "dashboard"
DASHBOARD_MODULE = "pidrone.services.dashboard"
FOXGLOVE = "foxglove"
CLI_MODULE = "pidrone.services.tools.cli"
# The viewers `pidrone up` can start beside the services, by the module whose flags and checks
# their options go through.
VIEWERS = {DASHBOARD: DASHBOARD_MODULE, FOXGLOVE: "pidrone.services.foxglove_server"}
LAUNCHABLE = (*sorted(SERVICES), *VIEWERS)
IMU = "imu"  # --without imu: the IMU stream, whoever publishes it
# Option names a launch file may use beside a service's own flags.
ALIASES = {("student", "path"): "student"}
PRIMARIES = ("ukf2d", "ukf7d")
# With a 7-D filter (--primary ukf7d, a student's 7-D file, ukf7d), the simulator flies this
# planar profile unless told another, with the camera's sensors whatever the profile: a 7-D
# filter has no x, y or yaw without them.
PLANAR_DEFAULT = "square"


class PlanError(ValueError):
    """A plan that cannot start: one line saying which value is wrong and what would do."""


@dataclass
class LaunchPlan:
    """Which services to start, in order, each with its options by name (a flag of that
    service without its dashes: ``ir_var`` for ``--ir-var``). ``source`` is what a message
    about it names: a launch file, or the command line. A service is in it at most once."""

    services: dict[str, dict[str, Any]] = field(default_factory=dict)
    source: str = "pidrone up"

    def add(self, name: str, **options: Any) -> None:
        self.services.setdefault(name, {}).update(options)

    def update(self, name: str, **options: Any) -> None:
        """Set options of ``name`` if it is planned (a tuning flag for a service not started
        applies to nothing)."""
        if name in self.services:
            self.services[name].update(options)

    def remove(self, name: str) -> None:
        self.services.pop(name, None)


def load_launch_file(path: Path) -> LaunchPlan:
    """A TOML launch file: one table per service, its keys that service's options."""
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise PlanError(f"no such launch file: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PlanError(f"cannot read the launch file {path}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise PlanError(f"{path} is not valid TOML: {exc}") from None
    plan = LaunchPlan(source=str(path))
    for name, options in data.items():
        if not isinstance(options, dict):
            raise PlanError(
                f"{path}: {name} = {options!r} is not a service: a launch file holds one "
                f"[service] table of options each ({', '.join(LAUNCHABLE)})"
            )
        if name not in LAUNCHABLE:
            raise PlanError(
                f"{path}: unknown service [{name}]; choose from {', '.join(LAUNCHABLE)}"
            )
        plan.add(name, **{key.replace("-", "_"): value for key, value in options.items()})
    return plan


def student_file(args: argparse.Namespace) -> Path | None:
    """``--student``'s file: its PATH, or without one the primary's stencil file (the 2-D
    one unless ``--primary ukf7d``); None without ``--student``."""
    if args.student is None:
        return None
    if args.student:
        return Path(args.student)
    return assignment_for(args.primary or PRIMARIES[0]).default_file  # "": no PATH given


def _planned_student(plan: LaunchPlan) -> Assignment | None:
    """The part of the course the planned student's file is, by its class (None: no student,
    or a file that names neither class, which the service itself reports when it starts)."""
    options = plan.services.get("student", {})
    path = options.get("student", options.get("path"))
    if not isinstance(path, str):
        return None
    try:
        return assignment_of(Path(path))
    except ImportError as exc:  # both classes in one file
        raise PlanError(str(exc)) from None


def check_primary(plan: LaunchPlan, args: argparse.Namespace) -> str:
    """The primary estimator: ``--primary``, else the planned student's part (its file's
    class), else ukf2d. A student's file of the other part than ``--primary`` is refused."""
    found = _planned_student(plan)
    primary = args.primary or (found.primary if found is not None else PRIMARIES[0])
    if found is not None and found.primary != primary:
        wanted = assignment_for(primary)
        raise PlanError(
            f"--primary {primary} runs a {wanted.class_name}, and the student's file holds a "
            f"{found.class_name}: give --student {wanted.default_file}, or --primary "
            f"{found.primary}"
        )
    return primary


def handout_plan(args: argparse.Namespace) -> LaunchPlan:
    """``--student --primary ukf2d --others ...`` as the handout's state_estimator.py ran it:
    the primary estimator (the student's filter when --student is given, else ukf2d or
    ukf7d), the others, the EMA always, and analytics whenever the simulator runs."""
    plan = LaunchPlan()
    student = student_file(args)
    if student is not None:
        plan.add("student", path=str(student))
    else:
        plan.add(args.primary or PRIMARIES[0])
    for name in [*args.others, "ema"]:
        plan.add(name)  # ukf2d beside --student: the reference, on state/ukf2d
    if "simulator" in plan.services:
        plan.add("analytics")
    return plan


def plan_from_args(args: argparse.Namespace) -> LaunchPlan:
    """The plan of ``pidrone up``: a launch file (``--launch``) or the handout's flags, and
    the flags that apply on top of either."""
    if args.launch is not None:
        plan = load_launch_file(args.launch)
        for name in args.others:
            plan.add(name)
        student = student_file(args)
        if student is not None:
            plan.add("student", path=str(student))
    else:
        plan = handout_plan(args)
    if args.ir_var is not None:
        plan.update("ukf2d", ir_var=args.ir_var)
        plan.update("ukf7d", ir_var=args.ir_var)
        plan.update("simulator", ir_var=args.ir_var)
    for name in ("student", "ukf2d"):
        if args.ir_throttled:
            plan.update(name, ir_throttled=True)
        if args.imu_throttled:
            plan.update(name, imu_throttled=True)
    if args.hz is not None:
        plan.update("student", hz=args.hz)
    if args.profile is not None:
        plan.update("simulator", profile=args.profile)
    if args.seed is not None:
        plan.update("simulator", seed=args.seed)
    primary = check_primary(plan, args)
    if "simulator" in plan.services and (primary == "ukf7d" or "ukf7d" in plan.services):
        plan.services["simulator"].setdefault("profile", PLANAR_DEFAULT)
        plan.services["simulator"].setdefault("sensors", "7d")
    if args.dashboard:
        plan.add(DASHBOARD)
    if args.dashboard_port is not None:
        plan.update(DASHBOARD, port=args.dashboard_port)
    if args.foxglove:
        plan.add(FOXGLOVE)
    if args.foxglove_port is not None:
        plan.update(FOXGLOVE, port=args.foxglove_port)
    if args.dashboard_host is not None:  # --host: where every viewer listens
        for viewer in VIEWERS:
            plan.update(viewer, host=args.dashboard_host)
    for name in args.without:
        if name == IMU:
            plan.remove("imu_bridge")
            plan.update("simulator", no_imu=True)
        else:
            plan.remove(name)
    for setting in args.set:
        apply_setting(plan, setting)
    fc_serial_from_environment(plan)
    return plan


def apply_setting(plan: LaunchPlan, setting: str) -> None:
    """``--set SERVICE.OPTION=VALUE`` (``true``/``false`` for a flag)."""
    target, sep, text = setting.partition("=")
    name, dot, option = target.partition(".")
    if not (sep and dot and name and option):
        raise PlanError(
            f"--set wants SERVICE.OPTION=VALUE (e.g. ukf2d.ir_var=0.0005), got {setting!r}"
        )
    if name not in plan.services:
        raise PlanError(
            f"--set {setting}: {name} is not started; planned: {', '.join(plan.services)}"
        )
    value: Any = {"true": True, "false": False}.get(text.lower(), text)
    plan.services[name][option.replace("-", "_")] = value


def fc_serial_from_environment(plan: LaunchPlan) -> None:
    """$PIDRONE_FC_SERIAL and $PIDRONE_FC_BAUD, as docker/drone.yml reads them, choose
    imu_bridge's port when nothing else does."""
    serial, baud = os.environ.get("PIDRONE_FC_SERIAL"), os.environ.get("PIDRONE_FC_BAUD")
    bridge = plan.services.get("imu_bridge")
    if bridge is not None and "mavlink" not in bridge and (serial or baud):
        bridge["mavlink"] = f"serial:{serial or '/dev/ttyAMA0'}:{baud or '115200'}"


class _RaisingParser(argparse.ArgumentParser):
    """A service's own parser that raises instead of printing usage and exiting."""

    def error(self, message: str) -> NoReturn:
        raise PlanError(message)

    def exit(self, status: int = 0, message: str | None = None) -> NoReturn:
        raise PlanError(message or f"exit {status}")


def _module(name: str) -> ModuleType:
    if name in VIEWERS:
        return importlib.import_module(VIEWERS[name])
    return service_module(name)


def _flags(parser: argparse.ArgumentParser) -> dict[str, tuple[str, argparse.Action]]:
    """Each long option of ``parser`` (its first spelling, and the action) by the names a plan
    may use: ``ir_var`` for ``--ir-var`` and ``--ir_var``, ``no_browser`` for ``--no-browser``."""
    flags: dict[str, tuple[str, argparse.Action]] = {}
    for action in parser._actions:  # argparse has no public list of its options
        for option in action.option_strings:
            if option.startswith("--") and option != "--help":
                flags.setdefault(option[2:].replace("-", "_"), (option, action))
    return flags


def option_argv(flag: str, action: argparse.Action, value: Any) -> list[str]:
    """The command-line words that give ``action`` (spelled ``flag``) the value ``value``."""
    if action.nargs == 0:  # a switch: true or false, never a value
        if not isinstance(value, bool):
            raise PlanError(f"{flag} is a switch: true or false, not {value!r}")
        if isinstance(action, argparse.BooleanOptionalAction):
            return [flag] if value else ["--no-" + flag[2:]]
        return [flag] if value else []
    if isinstance(value, bool | dict):
        raise PlanError(f"{flag} takes a value, not {value!r}")
    if isinstance(value, list):
        if action.nargs in ("*", "+"):
            return [flag, *map(str, value)]
        return [word for item in value for word in (flag, str(item))]  # an append option
    return [flag, str(value)]


def parse_service_options(
    name: str, options: dict[str, Any], source: str
) -> tuple[list[str], argparse.Namespace]:
    """``options`` checked against ``name``'s own flags: its command line and what its parser
    makes of it. ``PlanError`` names the option and, when it is unknown, the choices."""
    parser = _RaisingParser(prog=f"pidrone run {name}", add_help=False)
    _module(name).add_arguments(parser)
    flags = _flags(parser)
    argv: list[str] = []
    for key, value in options.items():
        key = ALIASES.get((name, key), key)
        if key not in flags:
            raise PlanError(
                f"{source}: unknown option {key!r} for {name}; choose from "
                f"{', '.join(sorted(flags))}"
            )
        try:
            argv += option_argv(*flags[key], value)
        except PlanError as exc:
            raise PlanError(f"{source}: {name}: {exc}") from None
    try:
        return argv, parser.parse_args(argv)
    except PlanError as exc:
        raise PlanError(f"{source}: {name}: {exc}") from None


def processes_from_plan(plan: LaunchPlan) -> list[ServiceProcess]:
    """The plan as processes, each service's options parsed by its own parser (nothing runs)."""
    processes = []
    for name, options in plan.services.items():
        argv, parsed = parse_service_options(name, options, plan.source)
        if name == DASHBOARD:
            # The launcher opens the page once, not each restart does.
            processes.append(
                ServiceProcess(name, [*argv, "--no-browser"], module=DASHBOARD_MODULE, args=parsed)
            )
        elif name == FOXGLOVE:  # its `pidrone foxglove` command
            processes.append(
                ServiceProcess(name, [FOXGLOVE, *argv], module=CLI_MODULE, args=parsed)
            )
        else:
            finite = name == "simulator" and parsed.duration is not None
            processes.append(ServiceProcess(name, argv, finite=finite, args=parsed))
    return processes


def plan_services(args: argparse.Namespace) -> list[ServiceProcess]:
    """``pidrone up``'s flags (and launch file) as the processes to start."""
    return processes_from_plan(plan_from_args(args))


def preflight(services: list[ServiceProcess], source: str = "pidrone up") -> None:
    """What each service would refuse when it starts, found before anything starts: its own
    checks (``config_from_args`` or ``check_args``: no device is opened), and two services
    opening one serial port or one listening port."""
    for service in services:
        if service.args is None:
            continue
        module = _module(service.name)
        for check in ("config_from_args", "check_args"):
            if hasattr(module, check):
                try:
                    getattr(module, check)(service.args)
                except (ValueError, FileNotFoundError, ImportError) as exc:
                    raise PlanError(f"{source}: {service.name}: {exc}") from None
    opened: dict[str, str] = {}
    for service in services:
        url = getattr(service.args, "mavlink", None)
        if not isinstance(url, str):
            continue
        link = parse_mavlink_url(url)
        if link.kind in ("serial", "udpin", "tcpin"):
            other = opened.setdefault(link.device, service.name)
            if other != service.name:
                raise PlanError(
                    f"{source}: {other} and {service.name} both open {link.device}: a port has "
                    f"one reader; give {service.name} another link to the flight controller "
                    "(its USB port /dev/ttyACM0, or a second UART)"
                )
