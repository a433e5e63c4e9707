"""``pidrone watch``: a live terminal view of one drone's estimators against truth.

Subscribes ``pidrone/<drone>/**`` and shows, a few times a second, the latest truth, raw range
and every estimate with its σ, and the running RMSE and ±1σ coverage of each. Ctrl-C (or
``--duration``) ends it with the summary table, and ``--plot``/``--summary`` keep the run.
Run it beside ``pidrone up ...`` to watch your filter against the EMA and ground truth.
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from pathlib import Path

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table

from pidrone.interfaces.keys import STUDENT_ESTIMATOR
from pidrone.interfaces.transport_options import options_from_args
from pidrone.interfaces.zenoh_node import ZenohNode
from pidrone.services.analytics import RunCollector, Track
from pidrone.services.runner import install_stop_signals, setup_logging
from pidrone.services.tools.report import plot_run, print_summary, summary_table, write_summary


class LiveView:
    """The terminal view: latest values, then the running summary table."""

    def __init__(
        self,
        collector: RunCollector,
        lock: threading.Lock,
        duration: float | None = None,
        title: str = "pidrone watch",
    ) -> None:
        self.collector = collector
        self.lock = lock
        self.duration = duration
        self.title = title
        self.started = time.monotonic()

    @staticmethod
    def _last(track: Track) -> str:
        if not track.z:
            return "–"
        sigma = math.sqrt(track.var[-1]) if track.var[-1] > 0 else 0.0
        return f"{track.z[-1]:.3f}" + (f" ± {sigma:.3f}" if sigma else "")

    def header(self) -> str:
        elapsed = time.monotonic() - self.started
        if self.duration is None:
            return f"[bold]{self.title}[/]  {elapsed:5.1f} s  (Ctrl-C to stop)"
        done = min(1.0, elapsed / self.duration)
        bar = "█" * int(30 * done) + "░" * (30 - int(30 * done))
        return f"[bold]{self.title}[/]  {bar} {elapsed:5.1f} / {self.duration:g} s"

    def render(self) -> Group:
        with self.lock:
            summary = self.collector.summary()
            truth = f"{self.collector.truth.z[-1]:.3f}" if self.collector.truth.z else "–"
            latest = Table(box=None, show_header=True)
            for column in ("now (m)", "truth", "raw IR", *self.collector.estimators):
                latest.add_column(column)
            latest.add_row(
                "",
                truth,
                self._last(self.collector.ir_raw),
                *(self._last(t) for t in self.collector.estimators.values()),
            )
        return Group(self.header(), latest, summary_table(summary))


def watch_main(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    console = Console()
    collector = RunCollector()
    lock = threading.Lock()
    stop = threading.Event()
    with ZenohNode("watch", drone=args.drone, transport=options_from_args(args)) as node:

        def collect(key: str, payload: bytes) -> None:
            with lock:
                collector.add(key, payload, time.monotonic())

        node.subscribe_raw(node.keys.everything, collect)
        install_stop_signals(stop, lambda: None)
        view = LiveView(collector, lock, args.duration)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        with Live(
            view.render(), console=console, refresh_per_second=4, auto_refresh=False, transient=True
        ) as live:
            while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
                live.update(view.render(), refresh=True)
                stop.wait(0.25)
    summary = collector.summary()
    print_summary(summary, console)
    if args.summary:
        write_summary(summary, args.summary)
        console.print(f"summary: {args.summary}")
    if args.plot:
        primary = args.primary if args.primary in collector.estimators else "ukf2d"
        plot_run(collector, args.plot, primary=primary, title=f"pidrone watch: {args.drone}")
        console.print(f"plot: {args.plot}")
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument("--plot", type=Path, metavar="PNG", help="write a plot of the run on exit")
    parser.add_argument("--summary", type=Path, metavar="PATH", help="write the summary JSON")
    parser.add_argument(
        "--primary",
        default=STUDENT_ESTIMATOR,
        help=f"estimator drawn with its ±1σ band (default {STUDENT_ESTIMATOR}, else ukf2d)",
    )
