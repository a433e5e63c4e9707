"""``pidrone up``: start a set of services as separate processes, like the handout's
``state_estimator.py``, restart any that dies, and stop them all cleanly on Ctrl-C.

    pidrone up --student --primary ukf2d --others simulator --ir_var 0.0005
    pidrone up --student --primary ukf2d --others simulator ukf2d   # yours beside the reference
    pidrone up --launch course_docs/launch/sim.toml                 # a launch file
    pidrone up --launch course_docs/launch/drone.toml --set fc_feed.rate=20

The handout's spellings (``--ir_var``, ``--ir_throttled``, ``--imu_throttled``, ``-hz``,
``--loop_hz``) are accepted alongside the dashed ones. With ``--student`` your filter is the
primary estimator (``state/ukf2d_student``); ``--others ukf2d`` adds the reference
(``state/ukf2d``) beside it. No service is started twice.

A launch file (TOML) lists the services, each a table of its own options, spelled as its flags
without the dashes (``pidrone run SERVICE --help`` lists them)::

    [simulator]
    profile = "step"
    [ukf2d]
    ir_var = 0.0005
    [student]
    path = "state_estimators/student_state_estimator_ukf_2d.py"
    [imu_bridge]
    mavlink = "serial:/dev/ttyAMA0:921600"

The flags and a launch file build the same plan; ``--others``, ``--student``, ``--dashboard``,
the tuning flags, ``--without`` and ``--set SERVICE.OPTION=VALUE`` apply on top of a file.
Everything is checked before anything starts (unknown services and options, values each
service's own flags refuse, a missing student file, a --mavlink URL that cannot be read, two
services on one serial port): one line says what is wrong, and the exit code is 2. A service
that exits with code 2 later (a configuration error) is not restarted: the set is stopped.

``--without imu`` is the handout's "stop the IMU service": no imu_bridge, and a simulator that
publishes no IMU.

``--dashboard`` starts the web dashboard with them (kept alive like the others) and prints its
address once it answers, opening it in the browser when there is a screen; ``--host 0.0.0.0``
lets other machines open it (a Pi without a screen):

    pidrone up --student --others simulator --dashboard --dashboard-port 8765
    pidrone up --launch course_docs/launch/drone-dashboard.toml --host 0.0.0.0
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import IO, Any, NoReturn

from pidrone.interfaces.transport import options_from_args
from pidrone.services.dashboard import (
    DEFAULT_HOST,
    DEFAULT_PORT,
    dashboard_url,
    open_browser,
    port_answers,
)
from pidrone.services.hardware.mavlink_link import parse_mavlink_url
from pidrone.services.runner import SERVICES, service_module
from pidrone.services.simulator import PROFILES
from pidrone.services.student import DEFAULT_STUDENT_FILE, EXIT_UNFINISHED, add_loop_rate_argument
from pidrone.services.ukf2d import add_throttle_arguments

log = logging.getLogger("pidrone.launcher")

RESTART_BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 8.0)
STOP_GRACE_S = 5.0
EXIT_CONFIG = 2  # what a service (and argparse) exits with for a wrong option
DASHBOARD = "dashboard"
DASHBOARD_MODULE = "pidrone.services.dashboard"
LAUNCHABLE = (*sorted(SERVICES), DASHBOARD)
IMU = "imu"  # --without imu: the IMU stream, whoever publishes it
# Option names a launch file may use beside a service's own flags.
ALIASES = {("student", "path"): "student"}


@dataclass
class ServiceProcess:
    name: str
    argv: list[str]
    finite: bool = False  # exits by itself when done (a simulator with --duration)
    module: str | None = None  # run as `python -m MODULE ARGV` rather than `pidrone run NAME`
    proc: subprocess.Popen | None = None
    restarts: int = 0
    next_start: float = 0.0
    done: bool = False
    output: IO | None = field(default=None, repr=False)
    args: argparse.Namespace | None = field(default=None, repr=False)  # its options, parsed


class Launcher:
    """Keeps a set of service processes running."""

    def __init__(
        self,
        services: list[ServiceProcess],
        common_argv: list[str],
        log_dir: Path | None = None,
        max_restarts: int = len(RESTART_BACKOFF_S),
    ) -> None:
        self.services = services
        self.common_argv = common_argv
        self.log_dir = log_dir
        self.max_restarts = max_restarts
        self.events: list[str] = []
        self.failure = ""  # why the whole set must stop (a configuration error)

    def command(self, service: ServiceProcess) -> list[str]:
        if service.module is not None:
            return [sys.executable, "-m", service.module, *service.argv, *self.common_argv]
        return [
            sys.executable,
            "-m",
            "pidrone.services.tools.cli",
            "run",
            service.name,
            *service.argv,
            *self.common_argv,
        ]

    def _spawn(self, service: ServiceProcess) -> None:
        stdout = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            service.output = open(self.log_dir / f"{service.name}.log", "a")  # noqa: SIM115
            stdout = service.output
        service.proc = subprocess.Popen(
            self.command(service),
            stdout=stdout,
            stderr=subprocess.STDOUT if stdout else None,
            stdin=subprocess.DEVNULL,
        )
        log.info("started %s (pid %d)", service.name, service.proc.pid)

    def start(self, names: list[str] | None = None) -> None:
        for service in self.services:
            if names is None or service.name in names:
                self._spawn(service)

    def poll(self) -> None:
        """Report and restart services that died; call this regularly."""
        now = time.monotonic()
        for service in self.services:
            if service.done or service.proc is None:
                continue
            code = service.proc.poll()
            if code is None:
                continue
            if code == 0 and service.finite:
                service.done = True
                continue
            if code == EXIT_CONFIG:
                self.failure = (
                    f"{service.name} exited with code {EXIT_CONFIG}, a configuration error (its "
                    "log above says which): not restarting it, stopping all services"
                )
                self._report(self.failure)
                service.done = True
                continue
            if code == EXIT_UNFINISHED:
                self._report(
                    f"{service.name} stopped at an unfinished TODO (see its log); not restarting it"
                )
                service.done = True
                continue
            if service.next_start == 0.0:
                how = f"signal {-code}" if code < 0 else f"code {code}"
                if service.restarts >= self.max_restarts:
                    self._report(
                        f"{service.name} exited with {how}; gave up after "
                        f"{service.restarts} restarts"
                    )
                    service.done = True
                    continue
                delay = RESTART_BACKOFF_S[min(service.restarts, len(RESTART_BACKOFF_S) - 1)]
                self._report(f"{service.name} exited with {how}; restarting in {delay:g} s")
                service.next_start = now + delay
            elif now >= service.next_start:
                service.restarts += 1
                service.next_start = 0.0
                self._spawn(service)

    def _report(self, text: str) -> None:
        self.events.append(text)
        log.warning("%s", text)

    def running(self, name: str) -> bool:
        service = next(s for s in self.services if s.name == name)
        return service.proc is not None and service.proc.poll() is None

    def finished(self, name: str) -> bool:
        return next(s for s in self.services if s.name == name).done

    def stop(self) -> None:
        """SIGINT every service, then SIGTERM, then SIGKILL for any still running."""
        live = [s.proc for s in self.services if s.proc is not None and s.proc.poll() is None]
        for sig, grace in (
            (signal.SIGINT, STOP_GRACE_S),
            (signal.SIGTERM, 2.0),
            (signal.SIGKILL, 2.0),
        ):
            for proc in live:
                if proc.poll() is None:
                    proc.send_signal(sig)
            deadline = time.monotonic() + grace
            while time.monotonic() < deadline and any(p.poll() is None for p in live):
                time.sleep(0.05)
            live = [p for p in live if p.poll() is None]
            if not live:
                break
            log.warning("%d service(s) ignored %s", len(live), sig.name)
        for service in self.services:
            if service.output is not None:
                service.output.close()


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


def handout_plan(args: argparse.Namespace) -> LaunchPlan:
    """``--student --primary ukf2d --others ...`` as the handout's state_estimator.py ran it:
    the primary estimator (the student's filter when --student is given, else ukf2d), the
    others, the EMA always, and analytics whenever the simulator runs."""
    plan = LaunchPlan()
    if args.student is not None:
        plan.add("student", path=str(args.student))
    else:
        plan.add("ukf2d")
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
        if args.student is not None:
            plan.add("student", path=str(args.student))
    else:
        plan = handout_plan(args)
    if args.ir_var is not None:
        plan.update("ukf2d", ir_var=args.ir_var)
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
    if args.dashboard:
        plan.add(DASHBOARD)
    if args.dashboard_port is not None:
        plan.update(DASHBOARD, port=args.dashboard_port)
    if args.dashboard_host is not None:
        plan.update(DASHBOARD, host=args.dashboard_host)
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
    if name == DASHBOARD:
        import pidrone.services.dashboard as dashboard

        return dashboard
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


class DashboardAnnouncer:
    """Prints the dashboard's address (and opens it) once it answers, without blocking."""

    def __init__(self, host: str, port: int, open_page: bool) -> None:
        self.host = host
        self.port = port
        self.url = dashboard_url(host, port)
        self.open_page = open_page
        self.done = False

    def poll(self) -> None:
        if self.done or not port_answers(self.host, self.port):
            return
        self.done = True
        log.info("dashboard: %s", self.url)
        if self.open_page:
            open_browser(self.url)


def dashboard_port_taken(port: int, host: str = DEFAULT_HOST) -> bool:
    from pidrone.services.dashboard.server import PortInUseError, bind_socket

    try:
        bind_socket(host, port).close()
    except PortInUseError:
        return True
    return False


def check_dashboard(services: list[ServiceProcess], open_page: bool) -> DashboardAnnouncer | None:
    """The dashboard's port must be free before anything starts; its announcer, if planned."""
    dashboard = next((s for s in services if s.name == DASHBOARD), None)
    if dashboard is None or dashboard.args is None:
        return None
    host, port = dashboard.args.host, dashboard.args.port
    if not 0 < port <= 65535:
        raise PlanError(f"--dashboard-port must be in 1..65535, got {port}")
    if dashboard_port_taken(port, host):
        raise PlanError(
            f"port {port} is in use (another dashboard?): choose another with --dashboard-port N"
        )
    return DashboardAnnouncer(host, port, open_page)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--student",
        nargs="?",
        const=DEFAULT_STUDENT_FILE,
        type=Path,
        metavar="PATH",
        help=f"run the student's UKF from PATH (default {DEFAULT_STUDENT_FILE}) as the primary "
        "estimator, on state/ukf2d_student",
    )
    parser.add_argument(
        "--primary",
        choices=["ukf2d"],
        default="ukf2d",
        help="the primary estimator (default ukf2d)",
    )
    parser.add_argument(
        "--others",
        nargs="*",
        default=[],
        choices=sorted(SERVICES),
        metavar="SERVICE",
        help=f"other services to start: {', '.join(sorted(SERVICES))}; ukf2d beside --student "
        "runs the reference next to yours",
    )
    parser.add_argument(
        "--launch",
        type=Path,
        metavar="FILE.toml",
        help="start the services a launch file lists, with their options (course_docs/launch/)",
    )
    parser.add_argument(
        "--without",
        nargs="+",
        default=[],
        choices=[*LAUNCHABLE, IMU],
        metavar="SERVICE",
        help="leave out services; 'imu' is the IMU stream: no imu_bridge, a simulator without IMU",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SERVICE.OPTION=VALUE",
        help="one option of a planned service, e.g. --set imu_bridge.mavlink="
        "serial:/dev/ttyAMA0:921600 (repeatable; true/false for a switch)",
    )
    parser.add_argument(
        "--ir-var",
        "--ir_var",
        type=float,
        default=None,
        metavar="M2",
        help="IR variance: the simulator's noise and the reference UKF's R",
    )
    add_loop_rate_argument(parser)
    add_throttle_arguments(parser)
    parser.set_defaults(hz=None)  # only what is given is passed on: each service has its default
    parser.add_argument("--profile", choices=PROFILES, help="simulator motion profile")
    parser.add_argument("--seed", type=int, help="simulator seed")
    dashboard = parser.add_argument_group("web dashboard")
    dashboard.add_argument(
        "--dashboard",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="also start the web dashboard (Height Readings, UKF Analysis) and print its address",
    )
    dashboard.add_argument(
        "--dashboard-port",
        type=int,
        metavar="N",
        help=f"the dashboard's HTTP port (default {DEFAULT_PORT})",
    )
    dashboard.add_argument(
        "--host",
        dest="dashboard_host",
        metavar="ADDRESS",
        help=f"the address the dashboard listens on (default {DEFAULT_HOST}, this machine only; "
        "0.0.0.0 lets other machines open it: a Pi without a screen)",
    )
    dashboard.add_argument(
        "--no-browser",
        dest="browser",
        action="store_false",
        help="with --dashboard: print the address, do not open a browser",
    )


def up_main(args: argparse.Namespace) -> int:
    from pidrone.services.runner import install_stop_signals, setup_logging

    setup_logging(args.verbose)
    try:
        plan = plan_from_args(args)
        services = processes_from_plan(plan)
        preflight(services, plan.source)
        announcer = check_dashboard(services, args.browser)
    except PlanError as exc:
        log.error("%s", exc)
        return EXIT_CONFIG
    common = ["--drone", args.drone, *options_from_args(args).to_argv()]
    launcher = Launcher(services, common)
    stopping = {"now": False}
    install_stop_signals(None, lambda: stopping.update(now=True))
    launcher.start()
    log.info(
        "drone %r: %s. Ctrl-C stops them all.",
        args.drone,
        ", ".join(s.name for s in launcher.services),
    )
    try:
        while not stopping["now"] and not launcher.failure:
            launcher.poll()
            if announcer is not None:
                announcer.poll()
            if all(s.done for s in launcher.services):
                break
            time.sleep(0.2)
    finally:
        launcher.stop()
    log.info("all services stopped")
    if launcher.failure:
        log.error("%s", launcher.failure)
        return EXIT_CONFIG
    return 0
