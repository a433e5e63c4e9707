"""Dashboard throughput: 4 drones at full sensor rate into the dashboard, out to 4 pages.

One publisher process emits, for each of ``--drones`` drones, what the simulator, ukf2d, ema
and analytics publish together: range at 57 Hz, IMU at ``--imu-hz`` (26 Hz as the simulator,
100 Hz as ``imu_bridge`` asks a flight controller for by default, 1000 Hz for a fast IMU),
ground truth at every sensor reading, a ukf2d state and its analysis at every reading, an EMA
state and its analysis at every range. Header times are the wall clock at publication. The
dashboard runs as its own process (``python -m pidrone.services.dashboard``); this process
opens one WebSocket page per drone.

Reported: messages a second heard by the dashboard against a bare Zenoh subscriber on the same
keys in this process (the baseline); rows the pages received against the forwardable messages
the baseline heard for their drones (every message but IMU readings, which are counted and not
forwarded), less the rows thinned on purpose (a series above 250 rows/s, as a 1 kHz IMU makes
the UKF's states), so 1.00x means nothing was lost; frames sent and dropped per page; the
dashboard's CPU; and the lag from a reading's header time to the frame leaving the server and
to the page holding it, against the bare subscriber's own lag (frames leave every 75 ms, so
the dashboard adds about half of that).

``--busy-cores N`` runs N processes that spin for the whole scenario: the machine as it is when
a classroom's other work (a batch grade, a build) shares it. The dashboard's own figures are
then measured against the same bare subscriber, which shares the same loaded machine.

    .venv/bin/python bench/dashboard.py [--seconds 8] [--imu-hz 26 100 1000] [--drones 4]
                                        [--busy-cores 1]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import benchlib
import httpx
import zenoh
from benchlib import Figure
from websockets.asyncio.client import connect

from pidrone.interfaces import (
    Keys,
    encode,
    ground_truth_t,
    imu_t,
    range_t,
    state_t,
    ukf_stats_t,
)
from pidrone.interfaces.keys import parse

RANGE_HZ = 57.0
READY_TIMEOUT_S = 30.0
DRAIN_S = 1.5  # after the publisher stops: the last frames are still on their way
PUBLISHER_GRACE_S = 20.0  # the publisher gives up waiting for "go" after this


# -- the publisher (a child process) ---------------------------------------------------------
class DroneStream:
    """What one drone's services publish at each sensor reading, with fresh header times."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys
        self.seq = 0
        self.truth, self.range, self.imu = ground_truth_t(), range_t(), imu_t()
        self.imu.orientation = [1.0, 0.0, 0.0, 0.0]
        self.imu.angular_velocity = [0.0, 0.0, 0.0]
        self.range.min_range, self.range.max_range = 0.0, 3.0
        self.states = {name: state_t() for name in ("ukf2d", "ema")}
        self.stats = {name: ukf_stats_t() for name in ("ukf2d", "ema")}
        for name in self.states:
            self.states[name].estimator = self.stats[name].estimator = name

    def messages(self, sensor: str, now: float) -> list[tuple[str, object]]:
        utime = round(now * 1e6)
        z = 0.4 + 0.2 * math.sin(now)
        self.seq += 1
        out: list[tuple[str, object]] = [(self.keys.truth, self.truth)]
        self.truth.z = z
        if sensor == "range":
            self.range.range = z + 0.01
            out.append((self.keys.range, self.range))
            names = ("ukf2d", "ema")
        else:
            self.imu.linear_acceleration = [0.0, 0.0, 0.1]
            out.append((self.keys.imu, self.imu))
            names = ("ukf2d",)
        for name in names:
            sigma = 0.006 if name == "ukf2d" else 0.0
            state = self.states[name]
            state.n, state.mean = 2, [z + 0.002, 0.0]
            state.covariance = [[sigma**2, 0.0], [0.0, sigma**2]]
            stats = self.stats[name]
            stats.error, stats.stddev = 0.002, sigma
            out += [(self.keys.state(name), state), (self.keys.analysis(name), stats)]
        for _, msg in out:
            msg.header.utime = utime  # type: ignore[attr-defined]
            msg.header.seq = self.seq  # type: ignore[attr-defined]
        return out


def publish(args: argparse.Namespace) -> int:
    """The publisher child: listens on the rendezvous, waits for ``go``, publishes for
    ``--seconds``, prints what it published as JSON."""
    zenoh.init_log_from_env_or("error")
    session = benchlib.open_listening_session(args.rendezvous)
    go = threading.Event()
    go_sub = session.declare_subscriber(f"bench/{args.tag}/go", lambda _sample: go.set())
    streams = [DroneStream(Keys(f"{args.tag}d{i}")) for i in range(args.drones)]
    publishers = {
        key: session.declare_publisher(key)
        for stream in streams
        for sensor in ("range", "imu")
        for key, _ in stream.messages(sensor, 0.0)
    }
    published: Counter[str] = Counter()
    print("publisher ready", flush=True)
    try:
        if not go.wait(PUBLISHER_GRACE_S):
            return 1
        for publisher in publishers.values():
            benchlib.wait_matching(publisher, READY_TIMEOUT_S)
        time.sleep(0.5)  # routes to every subscriber settle shortly after the first
        periods = {"range": 1.0 / RANGE_HZ, "imu": 1.0 / args.imu_hz}
        start = time.monotonic()
        # Each drone's sensors start at a different phase, as independent clocks would.
        due = {
            (i, sensor): start + period * (i + 1) / (args.drones + 1)
            for i in range(args.drones)
            for sensor, period in periods.items()
        }
        end = start + args.seconds
        while True:
            (drone, sensor), when = min(due.items(), key=lambda item: item[1])
            if when >= end:
                break
            delay = when - time.monotonic()
            if delay > 0.001:
                time.sleep(delay)
            for key, msg in streams[drone].messages(sensor, time.time()):
                publishers[key].put(encode(msg))
                published[key] += 1
            due[(drone, sensor)] = when + periods[sensor]
        print(json.dumps({"published": published, "seconds": time.monotonic() - start}))
        return 0
    finally:
        go_sub.undeclare()
        for publisher in publishers.values():
            publisher.undeclare()
        session.close()


# -- this process: baseline subscriber, pages, figures ---------------------------------------
@dataclass
class Baseline:
    """A bare Zenoh subscriber on the dashboard's keys: counts and lag per drone."""

    counts: Counter[str] = field(default_factory=Counter)  # by key
    lags_s: list[float] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_sample(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        lag = time.time() - benchlib.header_utime(payload) / 1e6
        with self.lock:
            self.counts[str(sample.key_expr)] += 1
            self.lags_s.append(lag)

    def forwardable(self, drone: str) -> int:
        """Messages the dashboard forwards for ``drone`` (all but IMU readings)."""
        with self.lock:
            return sum(
                n
                for key, n in self.counts.items()
                if (p := parse(key)) and p.drone == drone and p.kind != "sensor/imu"
            )

    @property
    def total(self) -> int:
        with self.lock:
            return sum(self.counts.values())


@dataclass
class Page:
    """One WebSocket page watching one drone."""

    drone: str
    frames: int = 0
    rows: int = 0
    server_lags_s: list[float] = field(default_factory=list)  # frame sent - header time
    page_lags_s: list[float] = field(default_factory=list)  # frame received - header time
    ready: asyncio.Event = field(default_factory=asyncio.Event)

    async def watch(self, url: str, stop: asyncio.Event) -> None:
        async with connect(url, open_timeout=READY_TIMEOUT_S, max_size=None) as ws:
            await ws.send(json.dumps({"subscribe": self.drone}))
            while not stop.is_set():
                try:
                    text = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                received = time.time()
                frame = json.loads(text)
                if frame["type"] == "history":
                    self.ready.set()
                if frame["type"] != "data":
                    continue
                self.frames += 1
                for columns in frame["series"].values():
                    for t in columns[0]:
                        self.rows += 1
                        self.server_lags_s.append(frame["sent"] - t)
                        self.page_lags_s.append(received - t)


@dataclass
class Scenario:
    """One run: a number of drones at one IMU rate."""

    drones: int
    imu_hz: float
    seconds: float
    published: int
    server_received: int
    baseline: Baseline
    pages: list[Page]
    clients: list[dict]
    per_second: list[float]
    dashboard_cpu_s: float
    rows_thinned: int
    rows_dropped: int
    busy_cores: int = 0

    @property
    def name(self) -> str:
        busy = f", {self.busy_cores} core{'s' * (self.busy_cores > 1)} busy" * bool(self.busy_cores)
        return f"{self.drones} drones, IMU {self.imu_hz:g} Hz{busy}"

    @property
    def delivered(self) -> int:
        return sum(p.rows for p in self.pages)

    @property
    def forwardable(self) -> int:
        return sum(self.baseline.forwardable(p.drone) for p in self.pages)

    def lag_ms(self, which: str, q: float) -> float:
        values = sorted(v for p in self.pages for v in getattr(p, which))
        return benchlib.percentile(values, q) * 1e3

    @property
    def baseline_lag_ms(self) -> tuple[float, float]:
        with self.baseline.lock:
            values = sorted(self.baseline.lags_s)
        return benchlib.percentile(values, 50) * 1e3, benchlib.percentile(values, 99) * 1e3

    def figures(self) -> list[Figure]:
        thinned = f"; {self.rows_thinned:,} rows thinned on purpose" if self.rows_thinned else ""
        base50, base99 = self.baseline_lag_ms
        return [
            Figure(
                f"dashboard intake, {self.name}",
                self.server_received / self.seconds,
                self.baseline.total / self.seconds,
                "msg/s",
                "bare zenoh subscriber",
                f"published {self.published / self.seconds:,.0f} msg/s",
            ),
            Figure(
                f"dashboard rows to {len(self.pages)} pages, {self.name}",
                self.delivered,
                self.forwardable - self.rows_thinned,
                "rows",
                "forwardable messages heard by the bare subscriber"
                + (" less those thinned" if self.rows_thinned else ""),
                f"{sum(c['frames_dropped'] for c in self.clients)} frames dropped{thinned}",
            ),
            Figure(
                f"dashboard lag p50 to the page, {self.name}",
                self.lag_ms("page_lags_s", 50),
                base50,
                "ms",
                "bare zenoh subscriber",
                "frames every 75 ms",
            ),
            Figure(
                f"dashboard lag p99 to the page, {self.name}",
                self.lag_ms("page_lags_s", 99),
                base99,
                "ms",
                "bare zenoh subscriber",
            ),
        ]

    def lines(self) -> list[str]:
        rates = sorted(self.per_second)
        out = [
            f"  {self.name}, {self.seconds:.1f} s: published {self.published:,} messages; "
            f"dashboard heard {self.server_received:,}, bare subscriber "
            f"{self.baseline.total:,}",
            f"    dashboard messages/s, per second: min {rates[0]:,.0f}, median "
            f"{benchlib.percentile(rates, 50):,.0f}, max {rates[-1]:,.0f}; CPU "
            f"{100 * self.dashboard_cpu_s / self.seconds:.0f} % of a core",
            f"    rows thinned (above the per-series cap): {self.rows_thinned:,}; "
            f"rows dropped (stalled loop): {self.rows_dropped:,}",
            "    page   drone  data frames in  rows in  frames sent  dropped"
            "  lag p50/p99 ms: sent by the server, held by the page",
        ]
        for i, (page, client) in enumerate(zip(self.pages, self.clients, strict=True)):
            server50 = benchlib.percentile(sorted(page.server_lags_s), 50) * 1e3
            server99 = benchlib.percentile(sorted(page.server_lags_s), 99) * 1e3
            page50 = benchlib.percentile(sorted(page.page_lags_s), 50) * 1e3
            page99 = benchlib.percentile(sorted(page.page_lags_s), 99) * 1e3
            out.append(
                f"    {i + 1:4d}  {page.drone[-3:]:>6s}  {page.frames:14,d}  {page.rows:7,d}"
                f"  {client['frames_sent']:11,d}  {client['frames_dropped']:7,d}"
                f"  {server50:6.1f} / {server99:6.1f},  {page50:6.1f} / {page99:6.1f}"
            )
        base50, base99 = self.baseline_lag_ms
        out.append(f"    bare zenoh subscriber lag p50/p99: {base50:.2f} / {base99:.2f} ms")
        return out


@dataclass
class Result:
    scenarios: list[Scenario]

    @property
    def figures(self) -> list[Figure]:
        return [figure for s in self.scenarios for figure in s.figures()]

    def lines(self) -> list[str]:
        out = ["## dashboard: drones at full rate into the dashboard, out to one page each"]
        for scenario in self.scenarios:
            out += scenario.lines()
        out += [f"  {f.line()}" for f in self.figures]
        return out


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


BUSY_LOOP = "while True: pass"


def run_scenario(seconds: float, imu_hz: float, drones: int, busy_cores: int = 0) -> Scenario:
    """Fresh children on a rendezvous of their own: the publisher (which holds it), then the
    dashboard, then the baseline subscriber and the pages in this process; ``busy_cores``
    spinning processes for the whole of it."""
    with contextlib.ExitStack() as stack:
        for _ in range(busy_cores):
            stack.enter_context(benchlib.child([benchlib.PYTHON, "-c", BUSY_LOOP]))
        scenario = _run_scenario(seconds, imu_hz, drones)
    scenario.busy_cores = busy_cores
    return scenario


def _run_scenario(seconds: float, imu_hz: float, drones: int) -> Scenario:
    rendezvous = f"tcp/127.0.0.1:{benchlib.free_port()}"
    http_port = benchlib.free_port()
    tag = benchlib.unique_drone("benchdash")
    names = [f"{tag}d{i}" for i in range(drones)]
    publisher_argv = [
        benchlib.PYTHON,
        str(Path(__file__).resolve()),
        "publish",
        *("--rendezvous", rendezvous, "--tag", tag, "--drones", str(drones)),
        *("--imu-hz", repr(imu_hz), "--seconds", repr(seconds)),
    ]
    dashboard_argv = [
        *(benchlib.PYTHON, "-m", "pidrone.services.dashboard", "--no-browser"),
        *("--port", str(http_port), "--rendezvous", rendezvous, "--drone", names[0]),
    ]
    with benchlib.child(publisher_argv) as publisher:
        benchlib.wait_for_port(int(rendezvous.rsplit(":", 1)[1]), READY_TIMEOUT_S, publisher.proc)
        with benchlib.child(dashboard_argv) as dashboard:
            benchlib.wait_for_port(http_port, READY_TIMEOUT_S, dashboard.proc)
            session = benchlib.open_plain_session(rendezvous)
            baseline = Baseline()
            subscribers = [
                session.declare_subscriber(f"pidrone/*/{group}/**", baseline.on_sample)
                for group in ("sensor", "truth", "state", "analysis")
            ]
            try:
                measured = asyncio.run(
                    _measure(session, tag, names, http_port, publisher, dashboard.proc.pid)
                )
            finally:
                for subscriber in subscribers:
                    subscriber.undeclare()
                session.close()
    pages, health, per_second, cpu_s, report = measured
    clients = [next(c for c in health["clients"] if c["drone"] == p.drone) for p in pages]
    return Scenario(
        drones=drones,
        imu_hz=imu_hz,
        seconds=report["seconds"],
        published=sum(report["published"].values()),
        server_received=health["messages_received"],
        baseline=baseline,
        pages=pages,
        clients=clients,
        per_second=per_second,
        dashboard_cpu_s=cpu_s,
        rows_thinned=health["rows_thinned"],
        rows_dropped=health["rows_dropped"],
    )


async def _measure(
    session: zenoh.Session,
    tag: str,
    drones: list[str],
    http_port: int,
    publisher: benchlib.Child,
    dashboard_pid: int,
) -> tuple[list[Page], dict, list[float], float, dict]:
    """Pages on, ``go``, sample /healthz every second until the publisher is done, drain."""
    url = f"ws://127.0.0.1:{http_port}/ws"
    stop = asyncio.Event()
    pages = [Page(drone) for drone in drones]
    tasks = [asyncio.create_task(page.watch(url, stop)) for page in pages]
    async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{http_port}", timeout=10) as http:
        try:
            await asyncio.wait_for(
                asyncio.gather(*(page.ready.wait() for page in pages)), READY_TIMEOUT_S
            )
            cpu0 = _cpu_seconds(dashboard_pid)
            session.put(f"bench/{tag}/go", b"go")
            per_second: list[float] = []
            last = (time.monotonic(), (await http.get("/healthz")).json()["messages_received"])
            deadline = time.monotonic() + PUBLISHER_GRACE_S + 60
            while publisher.proc.poll() is None and time.monotonic() < deadline:
                await asyncio.sleep(1.0)
                now = (time.monotonic(), (await http.get("/healthz")).json()["messages_received"])
                per_second.append((now[1] - last[1]) / (now[0] - last[0]))
                last = now
            await asyncio.sleep(DRAIN_S)
            health = (await http.get("/healthz")).json()
            cpu_s = _cpu_seconds(dashboard_pid) - cpu0
        finally:
            stop.set()
            await asyncio.gather(*tasks, return_exceptions=True)
    if publisher.proc.returncode != 0:
        raise RuntimeError(f"the publisher failed: {publisher.tail()}")
    report = json.loads(publisher.tail(1))
    # The first and last samples cover part of a second of publishing only.
    full = per_second[1:-1] if len(per_second) > 2 else per_second
    return pages, health, full or [0.0], cpu_s, report


def run(
    seconds: float = 8.0,
    imu_rates: tuple[float, ...] = (26.0, 100.0, 1000.0),
    drones: int = 4,
    busy_cores: int = 0,
    loaded_rates: tuple[float, ...] = (),
) -> Result:
    """One scenario per IMU rate, each with fresh processes (``busy_cores`` spinning beside
    them); then one per rate of ``loaded_rates`` with a core busy."""
    benchlib.quiet_zenoh_logs()
    scenarios = [run_scenario(seconds, hz, drones, busy_cores) for hz in imu_rates]
    scenarios += [run_scenario(seconds, hz, drones, busy_cores=1) for hz in loaded_rates]
    return Result(scenarios)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="role")
    child = sub.add_parser("publish", help="(the publisher child process)")
    child.add_argument("--rendezvous", required=True)
    child.add_argument("--tag", required=True)
    child.add_argument("--drones", type=int, required=True)
    child.add_argument("--imu-hz", type=float, required=True)
    child.add_argument("--seconds", type=float, required=True)
    parser.add_argument("--seconds", type=float, default=8.0, help="seconds of publishing")
    parser.add_argument(
        "--imu-hz", type=float, nargs="+", default=[26.0, 100.0, 1000.0], help="IMU rates to run"
    )
    parser.add_argument("--drones", type=int, default=4, help="drones (one page each)")
    parser.add_argument(
        "--busy-cores",
        type=int,
        default=0,
        metavar="N",
        help="N spinning processes beside every scenario (a machine shared with other work)",
    )
    args = parser.parse_args()
    if args.role == "publish":
        return publish(args)
    if args.busy_cores < 0:
        parser.error("--busy-cores must be 0 or more")
    print("\n".join(benchlib.machine()), "", sep="\n", flush=True)
    result = run(args.seconds, tuple(args.imu_hz), args.drones, args.busy_cores)
    print("\n".join(result.lines()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
