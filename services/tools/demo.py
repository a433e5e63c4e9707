"""``pidrone demo``: the whole service set over real Zenoh, watched live, then summarised.

Starts ukf2d, ema and analytics as separate processes, waits until each has announced itself
(liveliness), then starts the simulator for ``--duration`` seconds. Meanwhile it shows a live
view; at the end it prints RMSE and ±1σ coverage against ground truth, message rates, and writes
``summary.json``, a plot and the recording of the run (a replayable scenario) to ``--out``.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

from rich.console import Console
from rich.live import Live

from pidrone.interfaces.transport_options import options_from_args
from pidrone.interfaces.zenoh_node import ZenohNode
from pidrone.services import simulator
from pidrone.services.analytics import RunCollector
from pidrone.services.recorder import Recorder
from pidrone.services.runner import install_stop_signals, setup_logging
from pidrone.services.tools.launcher import Launcher, ServiceProcess
from pidrone.services.tools.report import plot_run, print_summary, write_summary
from pidrone.services.tools.watch import LiveView

ESTIMATOR_SERVICES = ("ukf2d", "ema", "analytics")
READY_TIMEOUT_S = 30.0


def _wait_ready(node: ZenohNode, launcher: Launcher, names: tuple[str, ...], drone: str) -> bool:
    deadline = time.monotonic() + READY_TIMEOUT_S
    wanted = {f"pidrone/{drone}/alive/{n}" for n in names}
    while time.monotonic() < deadline:
        launcher.poll()
        if wanted <= set(node.alive_services(drone, timeout=0.5)):
            return True
        time.sleep(0.2)
    return False


def demo_main(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    console = Console()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    transport = options_from_args(args)
    node = ZenohNode("demo", drone=args.drone, transport=transport)
    collector = RunCollector()
    lock = threading.Lock()

    def collect(key: str, payload: bytes) -> None:
        with lock:
            collector.add(key, payload, time.monotonic())

    node.subscribe_raw(node.keys.everything, collect)
    recorder = Recorder(node, [node.keys.everything], out / "run.lcmlog", overwrite=True)
    ir_var = ["--ir-var", repr(args.ir_var)]
    services = [
        ServiceProcess("ukf2d", ir_var),
        ServiceProcess("ema", []),
        ServiceProcess("analytics", []),
        ServiceProcess(
            "simulator",
            [
                *ir_var,
                "--profile",
                args.profile,
                "--seed",
                str(args.seed),
                "--duration",
                repr(args.duration),
            ],
            finite=True,
        ),
    ]
    launcher = Launcher(
        services, ["--drone", args.drone, *transport.to_argv()], log_dir=out / "logs"
    )
    stop = threading.Event()
    install_stop_signals(stop, lambda: None)
    code = 0
    try:
        console.print(
            f"starting {', '.join(ESTIMATOR_SERVICES)} on drone [bold]{args.drone}[/] "
            f"(logs in {out / 'logs'})"
        )
        launcher.start(list(ESTIMATOR_SERVICES))
        if not _wait_ready(node, launcher, ESTIMATOR_SERVICES, args.drone):
            console.print("[red]the estimators did not come up; see the logs above[/]")
            return 1
        console.print(f"running the [bold]{args.profile}[/] profile for {args.duration:g} s ...")
        launcher.start(["simulator"])
        view = LiveView(collector, lock, args.duration, title="pidrone demo")
        deadline = time.monotonic() + args.duration + READY_TIMEOUT_S
        with Live(
            view.render(), console=console, refresh_per_second=4, transient=True, auto_refresh=False
        ) as live:
            last_line = 0.0
            while not stop.is_set() and not launcher.finished("simulator"):
                launcher.poll()
                if time.monotonic() > deadline:
                    console.print("[red]the simulator did not finish in time[/]")
                    code = 1
                    break
                live.update(view.render(), refresh=True)
                if not console.is_terminal and time.monotonic() - last_line > 5:
                    console.print(f"  {time.monotonic() - view.started:5.1f} s ...")
                    last_line = time.monotonic()
                time.sleep(0.25)
        time.sleep(0.5)  # the last estimates are still in flight
    finally:
        launcher.stop()
        recorder.close()
        node.close()
    if stop.is_set():
        console.print("[yellow]stopped early[/]")
    summary = collector.summary()
    for event in launcher.events:
        console.print(f"[yellow]{event}[/]")
    print_summary(summary, console)
    summary_path = args.summary or out / "summary.json"
    write_summary(summary, summary_path)
    plot_path = plot_run(
        collector,
        out / "demo.png",
        title=f"pidrone demo: {args.profile}, {args.duration:g} s, seed {args.seed}",
    )
    console.print(
        f"summary: {summary_path}\nplot:    {plot_path}\n"
        f"log:     {out / 'run.lcmlog'} (replay it: pidrone replay {out / 'run.lcmlog'})"
    )
    if not summary["estimators"].get("ukf2d", {}).get("count"):
        console.print("[red]no UKF estimates were received[/]")
        code = 1
    return code


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--profile",
        choices=simulator.PROFILES,
        default="up-down",
        help="motion profile (default up-down)",
    )
    parser.add_argument(
        "--duration", type=float, default=20.0, metavar="S", help="seconds of flight (default 20)"
    )
    parser.add_argument(
        "--ir-var",
        "--ir_var",
        type=float,
        default=simulator.SimConfig.ir_var,
        metavar="M2",
        help="IR noise variance, also the UKF's R",
    )
    parser.add_argument("--seed", type=int, default=0, help="simulator seed")
    parser.add_argument(
        "--summary", type=Path, metavar="PATH", help="summary JSON path (default OUT/summary.json)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("out/demo"),
        metavar="DIR",
        help="where the summary, plot, logs and recording go (default out/demo)",
    )


if __name__ == "__main__":  # pragma: no cover
    sys.exit("run it as: pidrone demo")
