"""Scenarios offline: ``pidrone simulate`` writes one, ``pidrone replay`` runs estimators on one.

Replay uses the replay backend (virtual time), so it runs as fast as the CPU allows and gives
bit-identical estimates every time for the same log.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

from rich.console import Console

from pidrone.interfaces import Keys, ReplayNode, encode
from pidrone.interfaces.eventlog import Event, EventLogError, EventLogWriter, read_events
from pidrone.interfaces.keys import Kind, default_drone_name, parse
from pidrone.services import analytics7d, ema, simulator, student, ukf2d, ukf7d
from pidrone.services.analytics import RunCollector
from pidrone.services.ema import EmaConfig
from pidrone.services.runner import REPLAYABLE, Service, service_module, setup_logging
from pidrone.services.student import StudentConfig
from pidrone.services.tools.report import plot_run, print_summary, write_summary
from pidrone.services.ukf2d import Ukf2dConfig
from pidrone.services.ukf7d import Ukf7dConfig


@dataclass(frozen=True)
class EstimatorConfigs:
    """How each replayable service (``runner.REPLAYABLE``) is set up, a field by its name
    (a test holds the two to the same names)."""

    # a replay publishes no innovations unless asked (see add_replay_arguments)
    ukf2d: Ukf2dConfig = field(default_factory=lambda: Ukf2dConfig(innovations=False))
    ema: EmaConfig = field(default_factory=EmaConfig)
    ukf7d: Ukf7dConfig = field(default_factory=Ukf7dConfig)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        """The estimators' flags of ``pidrone replay``."""
        return cls(
            ukf2d=Ukf2dConfig.from_args(args),
            ema=EmaConfig.from_args(args),
            ukf7d=Ukf7dConfig.from_args(args),
        )


def build_replayable(node: ReplayNode, name: str, configs: EstimatorConfigs) -> Service:
    """The replayable service ``name`` on ``node``, set up by its part of ``configs``."""
    return service_module(name).build(node, getattr(configs, name))


def simulated_events(config: simulator.SimConfig, drone: str, start_utime: int = 0) -> list[Event]:
    return [(u, k, encode(m)) for u, k, m in simulator.generate(config, Keys(drone), start_utime)]


def simulate_main(args: argparse.Namespace) -> int:
    try:
        config = simulator.config_from_args(args)
    except ValueError as exc:  # a flag out of its range: one line, as `pidrone run` says it
        Console(stderr=True).print(f"[red]error:[/] {exc}")
        return 2
    events = simulated_events(config, args.drone)
    try:
        with EventLogWriter(args.out, overwrite=args.force) as log:
            for utime, key, payload in events:
                log.write(utime, key, payload)
    except FileExistsError as exc:
        Console(stderr=True).print(f"[red]error:[/] {exc}")
        return 2
    sensors = ", 7-D sensors" if config.seven_d else ""
    Console().print(
        f"wrote {len(events)} events ({config.profile}, {config.duration:g} s, "
        f"seed {config.seed}{sensors}) to {args.out}"
    )
    return 0


def replay_events(
    events: list[Event],
    estimators: list[str],
    configs: EstimatorConfigs,
    student_config: StudentConfig | None = None,
) -> tuple[ReplayNode, RunCollector]:
    """Run ``estimators`` (names of ``REPLAYABLE``, set up by ``configs``) and, with a
    ``student_config``, a student's filter from its file over ``events`` in virtual time;
    collect inputs and estimates.

    The student's ``start_loop()`` drives the clock, as it would live; the reference estimators
    ride along on their callbacks. A recording of a live run already holds the estimates of the
    live estimators: those of the estimators being re-run are left out, so only fresh ones count.
    """
    students = [student.estimator_name_of(student_config.path)] if student_config else []
    rerun = [*estimators, *students]
    events = [e for e in events if not _is_output_of(e[1], rerun)]
    node = ReplayNode(events, name="replay")
    for name in estimators:
        build_replayable(node, name, configs)
    if student_config is not None:
        student.build(node, student_config).run()
    node.spin()
    collector = RunCollector()
    for utime, key, payload in events:
        collector.add(key, payload, utime / 1e6)
    for out in node.outputs:
        collector.add(out.key, out.payload, out.utime / 1e6)
    return node, collector


def _is_output_of(key: str, estimators: list[str]) -> bool:
    parsed = parse(key)
    return (
        parsed is not None
        and parsed.kind in (Kind.STATE, Kind.ANALYSIS, Kind.INNOVATION)
        and parsed.name in estimators
    )


def replay_main(args: argparse.Namespace) -> int:
    err = Console(stderr=True)
    unknown = [e for e in args.estimators if e not in REPLAYABLE]
    if unknown:
        err.print(f"[red]error:[/] unknown estimator(s) {unknown}; choose from {list(REPLAYABLE)}")
        return 2
    try:
        configs = EstimatorConfigs.from_args(args)
        if args.student is not None:
            student.check_args(args)  # there, and one filter in it
    except (ValueError, FileNotFoundError, ImportError) as exc:  # ukf7d's noise levels too
        err.print(f"[red]error:[/] {exc}")
        return 2
    try:
        events = read_events(args.log)
    except EventLogError as exc:
        err.print(f"[red]error:[/] {exc}")
        return 2
    if not events:
        err.print(f"[red]error:[/] {args.log} holds no events")
        return 2
    setup_logging(args.verbose, level=logging.WARNING)
    student_config = StudentConfig.from_args(args) if args.student is not None else None
    node, collector = replay_events(events, args.estimators, configs, student_config)
    summary = collector.summary()
    summary.update(analytics7d.replay_summary(events, node.outputs))  # a 7-D estimator's, if any
    print_summary(summary)
    if node.stats.rejected:
        err.print(
            f"[yellow]{sum(node.stats.rejected.values())} payloads rejected:[/] "
            f"{dict(node.stats.rejected)}"
        )
    if args.summary:
        write_summary(summary, args.summary)
        Console().print(f"summary written to {args.summary}")
    if args.plot:
        primary = student.estimator_name_of(args.student) if args.student else "ukf2d"
        plot_run(collector, args.plot, primary=primary, title=f"Replay of {args.log.name}")
        Console().print(f"plot written to {args.plot}")
    return 0


def add_simulate_arguments(parser: argparse.ArgumentParser) -> None:
    simulator.add_arguments(parser, duration_default=30.0)
    parser.add_argument(
        "--out", type=Path, required=True, metavar="LOG.lcmlog", help="the LCM log to write"
    )
    parser.add_argument("--force", action="store_true", help="overwrite an existing log")
    parser.add_argument("--drone", default=default_drone_name(), help="drone name used in the keys")


def add_replay_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, metavar="LOG.lcmlog", help="a scenario or a recording")
    parser.add_argument(
        "--estimators",
        nargs="+",
        default=["ukf2d", "ema"],
        metavar="NAME",
        help=f"estimators to run ({', '.join(REPLAYABLE)}; default ukf2d ema)",
    )
    parser.add_argument("--summary", type=Path, metavar="PATH", help="write the summary JSON here")
    parser.add_argument("--plot", type=Path, metavar="PNG", help="write a plot of the run here")
    parser.add_argument(
        "--student",
        type=Path,
        metavar="PATH",
        help="also run a student's UKFStateEstimator2D or UKFStateEstimator7D from PATH (its "
        "start_loop drives the clock)",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="show every log line")
    student.add_loop_rate_argument(parser)
    ukf2d.add_arguments(parser)
    # A replay's summary and plot read no innovations, and it runs about 12 % faster without
    # them; --innovations asks for them all the same.
    parser.set_defaults(innovations=False)
    ema.add_arguments(parser)
    ukf7d.add_7d_arguments(parser)  # --ir-var and --accel-var are ukf2d's and ukf7d's both
