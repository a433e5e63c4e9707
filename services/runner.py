"""Run one service as a process: open a Zenoh node, build the service, run until SIGINT/SIGTERM.

Every service module offers ``add_arguments(parser)``, a configuration class whose
``from_args(args)`` reads the parsed flags, and ``build(node, config)``, which returns a
``Service``: its ``run()`` is a main loop (like the simulator's) or, for a service driven by
callbacks, spins the node until it is told to stop.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import signal
import sys
import threading
from collections.abc import Callable
from types import ModuleType
from typing import TYPE_CHECKING, NamedTuple, Protocol, TypeVar

from pidrone.interfaces.transport_options import options_from_args
from pidrone.services.arguments import add_common_arguments as add_common_arguments

if TYPE_CHECKING:
    from pidrone.interfaces import Node


class Service(Protocol):
    """What a service's ``build`` returns."""

    def run(self) -> None:
        """Serve until done (a finite simulation, ``--count`` messages) or the node stops."""
        ...


ConfigT = TypeVar("ConfigT")


class ServiceEntry(NamedTuple):
    """A service of ``pidrone run``: names only, so that listing them imports nothing.

    This table is the one list of services: ``pidrone run`` and ``pidrone up`` offer its names,
    and a replay (``pidrone replay``, the grader's reference runs) can re-run those marked
    ``replayable`` (estimators that only react to the bus, built on a virtual-time node).
    """

    module: str
    help: str
    config: str  # the configuration class in ``module``
    replayable: bool = False


SERVICES: dict[str, ServiceEntry] = {
    "simulator": ServiceEntry(
        "pidrone.services.simulator", "simulated sensors and ground truth", "SimConfig"
    ),
    "ukf2d": ServiceEntry(
        "pidrone.services.ukf2d", "the reference 2D UKF", "Ukf2dConfig", replayable=True
    ),
    "ema": ServiceEntry(
        "pidrone.services.ema", "the EMA altitude filter", "EmaConfig", replayable=True
    ),
    "ukf7d": ServiceEntry(
        "pidrone.services.ukf7d",
        "the reference 7D UKF: position, velocity and yaw",
        "Ukf7dConfig",
        replayable=True,
    ),
    "analytics": ServiceEntry(
        "pidrone.services.analytics",
        "error and 1-sigma of every estimator vs truth",
        "AnalyticsConfig",
    ),
    "student": ServiceEntry(
        "pidrone.services.student",
        "a student's UKFStateEstimator2D or UKFStateEstimator7D from its file",
        "StudentConfig",
    ),
    "ir_driver": ServiceEntry(
        "pidrone.services.ir_driver",
        "the downward range sensor (VL53L0X, analog IR, sim, replay)",
        "IrDriverConfig",
    ),
    "imu_bridge": ServiceEntry(
        "pidrone.services.imu_bridge",
        "the flight controller's IMU over MAVLink, as imu_t",
        "ImuBridgeConfig",
    ),
    "fc_feed": ServiceEntry(
        "pidrone.services.fc_feed",
        "one estimator's altitude to the flight controller, as MAVLink ODOMETRY",
        "FcFeedConfig",
    ),
}

LOG_FORMAT = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"


def setup_logging(verbose: bool = False, level: int = logging.INFO) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else level, format=LOG_FORMAT, datefmt="%H:%M:%S"
    )


def service_module(name: str) -> ModuleType:
    return importlib.import_module(SERVICES[name].module)


REPLAYABLE = tuple(name for name, entry in SERVICES.items() if entry.replayable)


def install_stop_signals(stop: threading.Event | None, on_stop: Callable[[], object]) -> None:
    """SIGINT and SIGTERM set ``stop`` and call ``on_stop()`` once; a second one exits at once.

    Both run in a thread of their own, never in the handler: Python runs a handler in the main
    thread between two bytecodes, possibly just after that thread took the lock of the very
    Event being set (inside ``Event.wait``), and ``Event.set`` would then wait for that lock
    forever (a simulator once hung on SIGINT so, caught by py-spy in a test)."""
    stopping: list[int] = []

    def stop_now() -> None:
        if stop is not None:
            stop.set()
        on_stop()

    def handler(signum: int, _frame: object) -> None:
        if stopping:
            sys.exit(128 + signum)
        stopping.append(signum)
        threading.Thread(target=stop_now, name="stop-signal", daemon=True).start()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


# A session that could not reach its router (not up yet, or gone): worth starting again, unlike
# a configuration error (2), which the launcher never restarts. sysexits' EX_TEMPFAIL.
EXIT_NO_SESSION = 75


def session_failure_code(exc: Exception) -> int:
    """2 for what retrying cannot fix (refused credentials, a malformed endpoint or config),
    EXIT_NO_SESSION when nothing answered."""
    from pidrone.interfaces.transport import RouterRefused

    if isinstance(exc, RouterRefused):
        return 2
    return EXIT_NO_SESSION if "Unable to connect" in str(exc) else 2


def run_service(
    name: str,
    build: Callable[[Node, ConfigT], Service],
    from_args: Callable[[argparse.Namespace], ConfigT],
    args: argparse.Namespace,
) -> int:
    """Open a Zenoh node called ``name``, ``build(node, from_args(args))`` the service on it and
    run it until it finishes or is stopped; returns the exit code. ``args`` also holds the
    common flags (``--drone``, ``-v``, the transport), which only the runner reads."""
    from pidrone.interfaces.zenoh_node import ZenohNode

    setup_logging(args.verbose)
    log = logging.getLogger(f"pidrone.{name}")
    try:
        node = ZenohNode(name, drone=args.drone, transport=options_from_args(args))
    except Exception as exc:  # zenoh raises ZError for bad endpoints or config
        log.error("cannot open a Zenoh session: %s", exc)
        return session_failure_code(exc)
    with node:
        install_stop_signals(threading.Event(), node.shutdown)
        try:
            # Under this try: a flag that from_args refuses exits 2, as a failed build does.
            service = build(node, from_args(args))
        except (ValueError, FileNotFoundError, ImportError, SyntaxError) as exc:
            log.error("%s", exc)
            return 2
        log.info("%s running on drone %r", name, node.drone)
        service.run()
        log.info("%s stopped", name)
    return 0
