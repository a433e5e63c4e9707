"""A classroom on one router: N simulated drones, one dashboard and one recorder, all through
``pidrone router`` with the access control of ``pidrone classroom credentials``.

For each N of ``--drones`` (10, 30, 100), with fresh processes: ``pidrone classroom
credentials`` writes a classroom of N drones and 2 viewers on a loopback port of its own, which
``pidrone router --config router.json5`` serves (passwords, each drone allowed its own keys);
``pidrone dashboard`` and ``pidrone record 'pidrone/**'`` join as the viewers. N drones, each a
client session with its own ``drone-NAME.json5``, publish what a simulator and a ukf2d do at
their rates and sizes: ``range_t`` at 57 Hz, ``imu_t`` at 26 Hz and a ``state_t`` after each
reading, numbered by ``header.seq`` from 0, stamped with the wall clock, each drone at a phase
of its own; lighter than the real services (no filter runs), ``--per-process`` to a process.

Printed for each N, over ``--seconds`` of publishing (120; ``--long``: 600): the rate
published against the nominal 166 messages a second a drone; the **rate kept per drone** (its
messages in the recorder's log against what it published); what was **lost**: missing from the
recorder's log against what the publishers counted, and by ``header.seq`` in that log (as
``pidrone log info`` counts it), the same two for the dashboard (``/healthz``); the recorder's
intake **lag** and how long the log and the dashboard's count still grew after the last put;
the **CPU and memory** of the router, the dashboard, the recorder and the publishers.

The figures replace this script's section of ``bench/results.md`` (between ``SECTION_BEGIN``
and ``SECTION_END``; ``run_all.py`` keeps it; ``--results``, ``--no-write``). Every wait is
bounded; every child is stopped with SIGINT, then killed after 3 s (``benchlib.Child``).

    .venv/bin/python bench/classroom.py                        # 10, 30, 100 drones x 2 min
    .venv/bin/python bench/classroom.py --drones 100 --seconds 30
"""

from __future__ import annotations

import argparse
import datetime as dt
import heapq
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import benchlib
import zenoh
from dashboard import _cpu_seconds as cpu_seconds
from soak import rss_mb

from pidrone.interfaces import Keys, encode, imu_t, range_t, state_t
from pidrone.interfaces.eventlog import iter_events
from pidrone.interfaces.seq_gaps import GapCounter
from pidrone.services.tools.classroom_config import client_file_name

RANGE_HZ, IMU_HZ = 57.0, 26.0  # SimConfig's ir_hz and imu_hz; ukf2d answers every reading
NOMINAL_HZ = 2 * (RANGE_HZ + IMU_HZ)  # a drone's messages a second: readings and estimates
READY_TIMEOUT_S = 90.0  # N sessions to open and route (100 take about 10 s); "go" to come
CATCH_UP_TIMEOUT_S = 60.0  # the longest the recorder's log may still grow after the last put
SECTION_BEGIN, SECTION_END = "<!-- classroom:begin -->", "<!-- classroom:end -->"


# -- a publisher of some drones (a child process) --------------------------------------------
class DroneStreams:
    """One drone's session and what its simulator and ukf2d put: a reading, then the estimate
    it makes, each stream numbered by ``header.seq`` from 0."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self.session = session
        self.range, self.imu, self.state = range_t(), imu_t(), state_t()
        self.range.header.frame_id, self.imu.header.frame_id = "range_sensor", "body_z_up"
        self.range.min_range, self.range.max_range = 0.0, 3.0
        self.imu.orientation, self.imu.angular_velocity = [1.0, 0.0, 0.0, 0.0], [0.0] * 3
        self.imu.linear_acceleration = [0.0, 0.0, 0.1]
        self.state.header.frame_id, self.state.estimator = "world_z_up", "ukf2d"
        self.state.n, self.state.mean = 2, [0.4, 0.0]
        self.state.covariance = [[3.6e-5, 0.0], [0.0, 3.6e-5]]
        self.keys = {"range": keys.range, "imu": keys.imu, "state": keys.state("ukf2d")}
        self.publishers = {
            stream: session.declare_publisher(
                key,
                reliability=zenoh.Reliability.RELIABLE,
                congestion_control=zenoh.CongestionControl.DROP,  # as every service's
                priority=zenoh.Priority.DATA,
            )
            for stream, key in self.keys.items()
        }
        self.sent: Counter[str] = Counter()

    def put(self, sensor: str, now: float) -> None:
        reading = self.range if sensor == "range" else self.imu
        for stream, msg in ((sensor, reading), ("state", self.state)):
            msg.header.utime = round(now * 1e6)
            msg.header.seq = self.sent[stream]
            self.publishers[stream].put(encode(msg))
            self.sent[stream] += 1


def publish(args: argparse.Namespace) -> int:
    """The publisher child: a session per drone, "publisher ready" once every publisher has a
    subscriber, then on SIGUSR1 ``--seconds`` of publishing; prints its counts as JSON."""
    stop = benchlib.child_stop_event()
    go = threading.Event()
    signal.signal(signal.SIGUSR1, lambda *_: go.set())
    drones: list[DroneStreams] = []
    try:
        for name in args.names:
            conf = zenoh.Config.from_file(str(args.classroom / client_file_name(name)))
            drones.append(DroneStreams(zenoh.open(conf), Keys(name)))
        for drone in drones:
            for publisher in drone.publishers.values():
                benchlib.wait_matching(publisher, READY_TIMEOUT_S)
        print("publisher ready", flush=True)
        if not go.wait(READY_TIMEOUT_S) or stop.is_set():
            return 1
        start = time.monotonic()
        end = start + args.seconds
        periods = {"range": 1.0 / RANGE_HZ, "imu": 1.0 / IMU_HZ}
        # Each drone's sensors at a phase of their own, as independent clocks would be.
        due = [
            (start + period * (i + 1) / (len(drones) + 1), i, sensor)
            for i in range(len(drones))
            for sensor, period in periods.items()
        ]
        heapq.heapify(due)
        behind = 0.0
        while due[0][0] < end and not stop.is_set():
            when, i, sensor = heapq.heappop(due)
            delay = when - time.monotonic()
            if delay > 0.001:
                stop.wait(delay)
            behind = max(behind, -delay)
            drones[i].put(sensor, time.time())
            heapq.heappush(due, (when + periods[sensor], i, sensor))
        sent = {d.keys[s]: n for d in drones for s, n in d.sent.items()}
        report = {"sent": sent, "seconds": time.monotonic() - start, "behind_s": behind}
        print(json.dumps(report), flush=True)
        return 0
    finally:
        for drone in drones:
            for publisher in drone.publishers.values():
                publisher.undeclare()
            drone.session.close()


# -- this process: the classroom, the samples, the figures ------------------------------------
@dataclass
class Usage:
    """CPU and memory of a group of processes, sampled each second."""

    name: str
    pids: list[int]
    cpu_s: float = 0.0
    busiest: float = 0.0  # the largest share of a core in one sampling second
    rss_mb: float = 0.0  # the largest resident set seen (summed over the group)
    _last: float | None = None

    def cell(self, seconds: float) -> str:
        """``12 % (30 %), 41 MiB``: the mean share of a core, the busiest second, the RSS."""
        cpu, busiest = 100 * self.cpu_s / seconds, 100 * self.busiest
        return f"{cpu:.0f} % ({busiest:.0f} %), {self.rss_mb:.0f} MiB"

    def sample(self, interval: float) -> None:
        cpu, rss = 0.0, 0.0
        for pid in self.pids:
            try:
                cpu += cpu_seconds(pid)
            except OSError:
                continue  # exited meanwhile
            rss += rss_mb(pid) or 0.0
        if self._last is not None:
            self.cpu_s += max(0.0, cpu - self._last)
            self.busiest = max(self.busiest, (cpu - self._last) / interval)
        self._last = cpu
        self.rss_mb = max(self.rss_mb, rss)


def machine_busy() -> tuple[float, float]:
    """(busy, total) jiffies of every core since boot, from /proc/stat."""
    values = [float(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    idle = values[3] + values[4]  # idle + iowait
    return sum(values) - idle, sum(values)


class Sampler(threading.Thread):
    """Samples every group each second until stopped; the machine's busy share over the span."""

    def __init__(self, groups: list[Usage]) -> None:
        super().__init__(name="classroom-sampler", daemon=True)
        self.groups = groups
        self.stop = threading.Event()
        self._first = machine_busy()
        # The busy share of all cores (x nproc: 2.0 is both cores busy) and the load average
        # at the end (other work on the machine).
        self.machine = (0.0, 0.0)

    def run(self) -> None:
        last = time.monotonic()
        while True:
            now = time.monotonic()
            for group in self.groups:
                group.sample(max(now - last, 1e-3))  # the first sample sets a baseline only
            if self.stop.wait(1.0):
                break
            last = now
        busy, total = machine_busy()
        share = (busy - self._first[0]) / max(1.0, total - self._first[1])
        self.machine = (share * len(os.sched_getaffinity(0)), os.getloadavg()[0])


@dataclass
class Run:
    """One N: what was published, what the recorder logged, the dashboard's count, usage."""

    drones: int
    seconds: float
    sent: dict[str, int]
    behind_s: float
    logged: Counter[str]
    lost_by_seq: int
    lag_ms: tuple[float, float]
    catch_up_s: tuple[float, float]  # the recorder's log, the dashboard's count
    health: dict
    usage: list[Usage]
    machine: tuple[float, float]  # busy share of all cores (x nproc), the load average
    recorder_code: int | None  # its exit code on SIGINT: -9 when it was killed after 3 s

    @property
    def published(self) -> int:
        return sum(self.sent.values())

    @property
    def missing(self) -> int:
        """Messages published and not in the recorder's log (never negative per key)."""
        return sum(max(0, n - self.logged[key]) for key, n in self.sent.items())

    @property
    def dashboard_lost(self) -> int:
        return sum(int(k.get("lost", 0)) for k in self.health.get("keys", {}).values())

    def kept(self) -> tuple[float, float]:
        """Min and median over the drones of their messages logged / published."""
        sent: Counter[str] = Counter()
        logged: Counter[str] = Counter()
        for key, n in self.sent.items():
            drone = key.split("/")[1]  # pidrone/<drone>/...
            sent[drone] += n
            logged[drone] += self.logged[key]
        ratios = sorted(logged[drone] / n for drone, n in sent.items())
        return ratios[0], statistics.median(ratios)

    def lines(self) -> list[str]:
        rate = self.published / self.seconds
        low, median = self.kept()
        usage = "; ".join(f"{u.name} {u.cell(self.seconds)}" for u in self.usage)
        received = int(self.health.get("messages_received", 0))
        return [
            f"  {self.drones} drones, {self.seconds:.1f} s: published {self.published:,} "
            f"({rate:,.0f} msg/s = {rate / (self.drones * NOMINAL_HZ):.3f}x the nominal "
            f"{self.drones * NOMINAL_HZ:,.0f}; the publishers fell behind by {self.behind_s:.3f}"
            " s at most)",
            f"    recorder: logged {sum(self.logged.values()):,}; missing {self.missing:,}; "
            f"lost by seq {self.lost_by_seq:,}; intake lag p50 {self.lag_ms[0]:.1f} ms, p99 "
            f"{self.lag_ms[1]:.1f} ms; log still growing {self.catch_up_s[0]:.1f} s after the "
            f"end; exit code {self.recorder_code}",
            f"    rate kept per drone (recorder's log / published): min {low:.4f}x, median "
            f"{median:.4f}x",
            f"    dashboard: received {received:,} ({received / max(1, self.published):.4f}x); "
            f"lost by seq {self.dashboard_lost:,}; rows dropped "
            f"{self.health.get('rows_dropped', '?')}; count still growing "
            f"{self.catch_up_s[1]:.1f} s after the end",
            f"    {usage}; the machine {100 * self.machine[0]:.0f} % busy (of "
            f"{100 * len(os.sched_getaffinity(0))} %), load average {self.machine[1]:.1f}",
        ]

    def row(self) -> str:
        low, _ = self.kept()
        rate = self.published / self.seconds
        received = int(self.health.get("messages_received", 0))
        cells = [
            str(self.drones),
            f"{rate:,.0f} ({rate / (self.drones * NOMINAL_HZ):.3f}x)",
            f"{low:.4f}x",
            f"{self.missing:,} / {self.lost_by_seq:,}",
            f"{self.published - received:,} / {self.dashboard_lost:,}",
            f"{self.lag_ms[0]:.0f} / {self.lag_ms[1]:.0f} ms",
            f"{self.catch_up_s[0]:.1f} / {self.catch_up_s[1]:.1f} s",
            *(u.cell(self.seconds) for u in self.usage),
            f"{100 * self.machine[0]:.0f} %, {self.machine[1]:.1f}",
        ]
        return "| " + " | ".join(cells) + " |"


def wait_for_output(child: benchlib.Child, text: str, timeout: float) -> None:
    """Until ``text`` is in the child's output; raise if it exits or ``timeout`` runs out."""
    deadline = time.monotonic() + timeout
    while text not in child.tail(200):
        if child.proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"no {text!r} from {child.argv[:4]} ...:\n{child.tail()}")
        time.sleep(0.1)


def healthz(port: int) -> dict:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=10) as answer:
        return dict(json.load(answer))


def until_stable(read: Callable[[], object], timeout: float) -> float:
    """Seconds until ``read()`` gives the same value twice 0.5 s apart (bounded)."""
    started = time.monotonic()
    last = read()
    while time.monotonic() - started < timeout:
        time.sleep(0.5)
        now = read()
        if now == last:
            return max(0.0, time.monotonic() - started - 0.5)
        last = now
    return timeout


def read_log(path: Path) -> tuple[Counter[str], int, tuple[float, float]]:
    """Messages per key in a recorder's log, the seqs lost (log info's count), intake lag."""
    logged: Counter[str] = Counter()
    gaps = GapCounter()
    lags: list[float] = []
    for utime, key, payload in iter_events(path):
        logged[key] += 1
        gaps.add_payload(key, payload)
        lags.append((utime - benchlib.header_utime(payload)) / 1e3)
    lags.sort()
    return logged, gaps.lost, (benchlib.percentile(lags, 50), benchlib.percentile(lags, 99))


def run_classroom(drones: int, seconds: float, per_process: int, work: Path) -> Run:
    """One N with fresh processes in ``work``; every child stopped however it ends."""
    port, http_port = benchlib.free_port(), benchlib.free_port()
    tag = benchlib.unique_drone("cls")
    names = [f"{tag}d{i:03d}" for i in range(drones)]
    classroom, log_path = work / f"classroom-{drones}", work / f"classroom-{drones}.lcmlog"
    pidrone = benchlib.pidrone_argv()
    subprocess.run(
        [*pidrone, "classroom", "credentials", "--drones", *names, "--viewers", "2",
         "--listen", f"tcp/127.0.0.1:{port}", "--router-address", "127.0.0.1",
         "--out", str(classroom)],
        check=True, stdout=subprocess.DEVNULL, timeout=60, cwd=benchlib.ROOT,
    )  # fmt: skip
    groups = [names[i : i + per_process] for i in range(0, drones, per_process)]
    router_argv = [*pidrone, "router", "--config", str(classroom / "router.json5")]
    dashboard_argv = [*pidrone, "dashboard", "--config", str(classroom / "viewer-1.json5")]
    dashboard_argv += ["--port", str(http_port), "--no-browser"]
    recorder_argv = [*pidrone, "record", "pidrone/**", "--out", str(log_path)]
    recorder_argv += ["--config", str(classroom / "viewer-2.json5")]
    publisher_argv = [benchlib.PYTHON, str(Path(__file__).resolve()), "publish"]
    publisher_argv += ["--classroom", str(classroom), "--seconds", repr(seconds), "--names"]
    with (
        benchlib.child(router_argv) as router,
        benchlib.child(dashboard_argv) as dashboard,
        benchlib.child(recorder_argv) as recorder,
    ):
        benchlib.wait_for_port(port, READY_TIMEOUT_S, router.proc)
        benchlib.wait_for_port(http_port, READY_TIMEOUT_S, dashboard.proc)
        wait_for_output(recorder, "running on drone", READY_TIMEOUT_S)
        publishers = [benchlib.Child([*publisher_argv, *group]) for group in groups]
        try:
            for publisher in publishers:
                wait_for_output(publisher, "publisher ready", READY_TIMEOUT_S)
            time.sleep(1.0)  # the routes of the last publishers to be ready settle
            usage = [
                Usage("router", [router.proc.pid]),
                Usage("dashboard", [dashboard.proc.pid]),
                Usage("recorder", [recorder.proc.pid]),
                Usage("publishers", [p.proc.pid for p in publishers]),
            ]
            sampler = Sampler(usage)
            sampler.start()
            for publisher in publishers:
                publisher.proc.send_signal(signal.SIGUSR1)
            for publisher in publishers:
                publisher.proc.wait(seconds + READY_TIMEOUT_S)
            logging_s = until_stable(lambda: log_path.stat().st_size, CATCH_UP_TIMEOUT_S)
            counting_s = until_stable(
                lambda: healthz(http_port)["messages_received"], CATCH_UP_TIMEOUT_S
            )
            sampler.stop.set()
            sampler.join(5.0)
            health = healthz(http_port)
            reports = [json.loads(p.tail(1)) for p in publishers]
        finally:
            for publisher in publishers:
                publisher.close()
        recorder_code = recorder.stop()  # its log complete before it is read
    logged, lost, lag = read_log(log_path)
    log_path.unlink()  # 100 drones x 2 min is 2 million events
    sent = {key: n for report in reports for key, n in report["sent"].items()}
    return Run(
        drones, max(r["seconds"] for r in reports), sent, max(r["behind_s"] for r in reports),
        logged, lost, lag, (logging_s, counting_s), health, usage,
        sampler.machine, recorder_code,
    )  # fmt: skip


# -- results.md -----------------------------------------------------------------------------------
def section(text: str) -> str | None:
    """This benchmark's section of a results.md (its markers included), None when it has none."""
    begin, end = text.find(SECTION_BEGIN), text.find(SECTION_END)
    return text[begin : end + len(SECTION_END)] if 0 <= begin < end else None


def replace_section(text: str, new: str) -> str:
    """``text`` with its section replaced by ``new`` (appended when it has none)."""
    old = section(text)
    if old is None:
        return text.rstrip("\n") + "\n\n" + new + "\n"
    return text.replace(old, new)


def markdown(runs: list[Run], command: str, host: list[str], started: dt.datetime) -> str:
    header = (
        "| drones | published msg/s (of nominal) | rate kept per drone, min | recorder: missing"
        " / lost by seq | dashboard: missing / lost by seq | recorder lag p50 / p99 |"
        " catch-up: recorder / dashboard |"
        " router CPU (busiest s), RSS | dashboard | recorder | publishers | machine busy, load |"
    )
    lines = [
        SECTION_BEGIN,
        "## A classroom on one router (`bench/classroom.py`)",
        "",
        f"- date: {started.isoformat(timespec='seconds')}",
        f"- command: `{command}`",
        *[f"- {line}" for line in host],
        "",
        "CPU is the mean share of one core over the run (the busiest second in brackets); the "
        "machine's busy share is of all its cores, with the load average at the end of the run "
        "(this machine is shared with other work). Missing: published and not received, "
        "counted against what the publishers sent.",
        "",
        header,
        "|" + "---|" * (header.count("|") - 1),
        *[run.row() for run in runs],
        "",
        "```text",
        *[line for run in runs for line in run.lines()],
        "```",
        SECTION_END,
    ]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="role")
    child = sub.add_parser("publish", help="(a publisher child process)")
    child.add_argument("--classroom", type=Path, required=True)
    child.add_argument("--seconds", type=float, required=True)
    child.add_argument("--names", nargs="+", required=True)
    parser.add_argument(
        "--drones", type=int, nargs="+", default=[10, 30, 100], metavar="N",
        help="classroom sizes to run, each with fresh processes (default: 10 30 100)",
    )  # fmt: skip
    parser.add_argument("--seconds", type=float, default=120.0, help="publishing per size")
    parser.add_argument("--long", action="store_true", help="10 minutes per size")
    parser.add_argument(
        "--per-process", type=int, default=25, metavar="K",
        help="drones per publisher process (default 25: 100 drones in 4 processes)",
    )  # fmt: skip
    results = benchlib.BENCH_DIR / "results.md"
    parser.add_argument("--results", type=Path, default=results, help="results.md to update")
    parser.add_argument("--no-write", action="store_true", help="print the figures only")
    args = parser.parse_args()
    if args.role == "publish":
        return publish(args)
    if min(args.drones) < 1 or args.per_process < 1 or args.seconds <= 0:
        parser.error("--drones, --per-process and --seconds must be positive")
    seconds = 600.0 if args.long else args.seconds
    started = dt.datetime.now().astimezone()
    host = benchlib.machine()
    print("\n".join(host), "", sep="\n", flush=True)
    runs = []
    with tempfile.TemporaryDirectory(prefix="pidrone-classroom-") as work:
        for drones in args.drones:
            print(f"running {drones} drones for {seconds:g} s ...", flush=True)
            runs.append(run_classroom(drones, seconds, args.per_process, Path(work)))
            print("\n".join(runs[-1].lines()), flush=True)
    if not args.no_write:
        command = " ".join([".venv/bin/python", "bench/classroom.py", *sys.argv[1:]])
        text = args.results.read_text() if args.results.exists() else "# Benchmark results\n"
        new = markdown(runs, command, host, started)
        args.results.write_text(replace_section(text, new))
        print(f"wrote its section of {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
