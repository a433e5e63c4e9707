"""``pidrone up``: start a set of services as separate processes, like the handout's
``state_estimator.py``, restart any that dies, and stop them all cleanly on Ctrl-C.

    pidrone up --student --primary ukf2d --others simulator --ir_var 0.0005
    pidrone up --student --primary ukf2d --others simulator ukf2d   # yours beside the reference
    pidrone up --student --primary ukf7d --others simulator ukf7d   # the 7-D part, in the plane
    pidrone up --launch course_docs/launch/sim.toml                 # a launch file
    pidrone up --launch launch/sim.toml                             # the same, in a student repo
    pidrone up --launch course_docs/launch/drone.toml --set fc_feed.rate=20

The handout's spellings (``--ir_var``, ``--ir_throttled``, ``--imu_throttled``, ``-hz``,
``--loop_hz``) are accepted alongside the dashed ones. With ``--student`` your filter is the
primary estimator (``state/ukf2d_student``); ``--others ukf2d`` adds the reference
(``state/ukf2d``) beside it. No service is started twice.

The 7-D part: ``--student`` with ``--primary ukf7d`` runs
``state_estimators/student_state_estimator_ukf_7d.py`` (``state/ukf7d_student``), and
``--others ukf7d`` the reference beside it. A file says which part it is by its class
(``UKFStateEstimator2D`` or ``UKFStateEstimator7D``): ``--student FILE`` alone runs a 7-D file as
the primary, and a file of the other part than ``--primary`` is refused. With a 7-D filter in the
set (yours or ``ukf7d``), the simulator flies the ``square`` unless ``--profile`` (or
``--set simulator.profile=...``) says another, with the camera's flow and pose on any profile.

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
address once it answers, opening it in the browser when there is a screen; ``--foxglove``
starts the Foxglove WebSocket server (``pidrone foxglove``, port 8766) the same way; ``--host
0.0.0.0`` lets other machines open either (a Pi without a screen):

    pidrone up --student --others simulator --dashboard --dashboard-port 8765
    pidrone up --others simulator --foxglove --foxglove-port 8766
    pidrone up --launch course_docs/launch/drone-dashboard.toml --host 0.0.0.0
"""

# One job: the `pidrone up` command, its flags and its run (the docstring above is its --help
# description). What to start is launch_plan's; keeping the processes alive is launcher's.

from __future__ import annotations

import argparse
import logging
import signal
from pathlib import Path

from pidrone.interfaces.transport_options import options_from_args
from pidrone.services.dashboard import (
    DEFAULT_HOST,
    DEFAULT_PORT,
    PortInUseError,
    bind_socket,
    dashboard_url,
    open_browser,
    port_answers,
)
from pidrone.services.foxglove_server import DEFAULT_PORT as FOXGLOVE_PORT
from pidrone.services.runner import SERVICES, setup_logging
from pidrone.services.simulator import PROFILES
from pidrone.services.student import DEFAULT_STUDENT_FILE, STUDENT_FILE_7D, add_loop_rate_argument
from pidrone.services.tools.launch_plan import (
    DASHBOARD,
    FOXGLOVE,
    IMU,
    LAUNCHABLE,
    PRIMARIES,
    PlanError,
    plan_from_args,
    preflight,
    processes_from_plan,
)
from pidrone.services.tools.launcher import EXIT_CONFIG, Launcher, ServiceProcess, StopSignals
from pidrone.services.ukf2d import add_throttle_arguments

log = logging.getLogger("pidrone.launcher")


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


def port_taken(port: int, host: str = DEFAULT_HOST) -> bool:
    try:
        bind_socket(host, port).close()
    except PortInUseError:
        return True
    return False


def check_viewer_port(services: list[ServiceProcess], name: str) -> tuple[str, int] | None:
    """A planned viewer's port (``dashboard``, ``foxglove``) must be free before anything
    starts; its host and port, or None when it is not planned."""
    viewer = next((s for s in services if s.name == name), None)
    if viewer is None or viewer.args is None:
        return None
    host, port = viewer.args.host, viewer.args.port
    if not 0 < port <= 65535:
        raise PlanError(f"--{name}-port must be in 1..65535, got {port}")
    if port_taken(port, host):
        raise PlanError(
            f"port {port} is in use (another {name}?): choose another with --{name}-port N"
        )
    return host, port


def check_dashboard(services: list[ServiceProcess], open_page: bool) -> DashboardAnnouncer | None:
    """The dashboard's port must be free before anything starts; its announcer, if planned."""
    address = check_viewer_port(services, DASHBOARD)
    return None if address is None else DashboardAnnouncer(*address, open_page)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--student",
        nargs="?",
        const="",  # no PATH: the primary's file (launch_plan.student_file); a str, as typed
        metavar="PATH",
        help=f"run the student's UKF from PATH (default {DEFAULT_STUDENT_FILE}, with --primary "
        f"ukf7d {STUDENT_FILE_7D}) as the primary estimator, on state/ukf2d_student "
        "(state/ukf7d_student)",
    )
    parser.add_argument(
        "--primary",
        choices=PRIMARIES,
        default=None,
        help="the primary estimator: ukf2d, or ukf7d for the 7-D part (default: the student "
        "file's part, else ukf2d)",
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
        help=f"the address the dashboard and the Foxglove server listen on (default "
        f"{DEFAULT_HOST}, this machine only; 0.0.0.0 lets other machines open them: a Pi "
        "without a screen)",
    )
    dashboard.add_argument(
        "--no-browser",
        dest="browser",
        action="store_false",
        help="with --dashboard: print the address, do not open a browser",
    )
    foxglove = parser.add_argument_group("Foxglove")
    foxglove.add_argument(
        "--foxglove",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="also start the Foxglove WebSocket server (pidrone foxglove): every key a channel",
    )
    foxglove.add_argument(
        "--foxglove-port",
        type=int,
        metavar="N",
        help=f"the Foxglove server's WebSocket port (default {FOXGLOVE_PORT})",
    )


def up_main(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    try:
        plan = plan_from_args(args)
        services = processes_from_plan(plan)
        preflight(services, plan.source)
        announcer = check_dashboard(services, args.browser)
        check_viewer_port(services, FOXGLOVE)  # it logs its own address once it listens
    except PlanError as exc:
        log.error("%s", exc)
        return EXIT_CONFIG
    common = ["--drone", args.drone, *options_from_args(args).to_argv()]
    launcher = Launcher(services, common)
    with StopSignals() as stop:
        launcher.start()
        log.info(
            "drone %r: %s. Ctrl-C stops them all.",
            args.drone,
            ", ".join(s.name for s in launcher.services),
        )
        try:
            while stop.received is None and not launcher.failure:
                launcher.poll()
                if announcer is not None:
                    announcer.poll()
                if all(s.done for s in launcher.services):
                    break
                stop.wait(0.2)
        finally:
            if stop.received is not None:
                how = "Ctrl-C" if stop.from_terminal else signal.Signals(stop.received).name
                log.info("%s: stopping %d service(s)", how, len(launcher.services))
            launcher.stop()
    log.info("all services stopped")
    if launcher.failure:
        log.error("%s", launcher.failure)
        return EXIT_CONFIG
    return 0
