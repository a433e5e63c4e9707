"""Pipeline latency: a sensor ``put`` in this process to the ukf2d estimate it causes arriving
back here, with ukf2d running as its own process (``pidrone run ukf2d``).

Baselines, in the same run:

* a bare Zenoh ping-pong of 64 B through an echo process: what the transport and two Python
  callbacks cost on their own (the difference is what decoding, the filter step and encoding
  add);
* the floor the goal of at most 1.5x is set against: that ping-pong plus one step of the bare
  filter (ukf2d's ``Ukf2d`` called directly in this process), the steps taken at the requests'
  own pace (a range and an IMU reading in turn, ``1/hz`` apart). Paced, a step costs several
  times what it costs back to back (both are printed): between two messages the machine runs
  other work and the filter's code and data leave the caches, for any service at this rate;
* a bare ukf2d (``bare_ukf2d.py``): the same decoding, filter step and encoding in a plain
  zenoh-python script, so the ratio against it is what the Node runtime and
  ``EstimatorService`` (checks, counters, locking, logging) add.

Requests and responses are matched by header utime, so a lost message is counted, never
mistaken for a late one.

    .venv/bin/python bench/latency.py [--samples 2000] [--hz 100]
"""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import benchlib
import zenoh
from benchlib import Figure

from pidrone.interfaces import Keys, decode, encode, imu_t, range_t, state_t

PROBE_TIMEOUT_S = 20.0
DRAIN_S = 1.0
UTIME_STEP = 10_000  # µs of header time between samples (100 Hz sensor clock)
UTIME_BASE = 1_000_000_000_000
STEPS = 2000  # back to back
PACED_STEPS = 400  # at the requests' rate: 4 s at 100 Hz

# make(i) -> (kind, utime, payload): the kind picks the publisher; extract(reply) -> utime
MakeFn = Callable[[int], tuple[str, int, bytes]]
ExtractFn = Callable[[bytes], int]


@dataclass
class Run:
    """Latencies (µs) of one ping-pong, by request kind."""

    name: str
    latencies_us: list[float]
    sent: int
    lost: int
    by_kind: dict[str, list[float]] = field(default_factory=dict)
    lost_detail: list[str] = field(default_factory=list)  # kinds and utimes of lost requests
    child_log: str = ""  # the child's last lines, kept when something was lost

    def p(self, q: float, kind: str | None = None) -> float:
        values = self.latencies_us if kind is None else self.by_kind.get(kind, [])
        return benchlib.percentile(sorted(values), q)


def step_us(steps: int = STEPS, pause_s: float = 0.0) -> float:
    """Median µs of one bare filter step, a range and an IMU reading in turn (header times
    10 ms apart), ``pause_s`` of sleep between two steps."""
    from pidrone.services.ukf2d import Ukf2d

    f = Ukf2d()
    f.on_range(UTIME_BASE, 0.4)
    times = []
    for i in range(1, steps + 1):
        utime = UTIME_BASE + i * UTIME_STEP
        start = time.perf_counter()
        if i % 2:
            f.on_range(utime, 0.4)
        else:
            f.on_imu(utime, 0.0)
        times.append((time.perf_counter() - start) * 1e6)
        if pause_s:
            time.sleep(pause_s)
    return benchlib.percentile(sorted(times), 50)


@dataclass
class Result:
    echo: Run
    ukf: Run
    bare: Run  # the same work in a plain zenoh script
    hz: float
    step_us: float  # one bare filter step at the requests' pace, median
    back_to_back_step_us: float  # the same, steps back to back

    @property
    def figures(self) -> list[Figure]:
        note = (
            f"{self.ukf.sent} samples at {self.hz:g} Hz; lost: ukf2d {self.ukf.lost}, "
            f"ping-pong {self.echo.lost}"
        )
        floor = self.echo.p(50) + self.step_us
        met = "met" if self.ukf.p(50) <= 1.5 * floor else "NOT met"
        return [
            Figure("latency p50", self.ukf.p(50), self.echo.p(50), "µs", "zenoh ping-pong", note),
            Figure("latency p99", self.ukf.p(99), self.echo.p(99), "µs", "zenoh ping-pong", note),
            Figure(
                "latency p50 over the floor",
                self.ukf.p(50),
                floor,
                "µs",
                f"ping-pong p50 + one bare filter step at {self.hz:g} Hz "
                f"({self.step_us:.0f} µs; {self.back_to_back_step_us:.0f} µs back to back)",
                f"goal <= 1.5x {met}",
            ),
            Figure(
                "latency p50 over a bare ukf2d",
                self.ukf.p(50),
                self.bare.p(50),
                "µs",
                "the same work in a plain zenoh script",
                f"lost: bare {self.bare.lost}",
            ),
        ]

    def lines(self) -> list[str]:
        out = [f"## latency: sensor put -> ukf2d state_t back ({self.ukf.sent} samples)"]
        for run in (self.echo, self.bare, self.ukf):
            out.append(
                f"  {run.name:<24} p50 {run.p(50):8.1f} µs   p99 {run.p(99):8.1f} µs   "
                f"max {max(run.latencies_us, default=float('nan')):8.1f} µs   "
                f"lost {run.lost}/{run.sent}"
            )
        for kind in ("range", "imu"):
            if kind in self.ukf.by_kind:
                out.append(
                    f"  {'ukf2d, ' + kind + ' only':<24} p50 {self.ukf.p(50, kind):8.1f} µs   "
                    f"p99 {self.ukf.p(99, kind):8.1f} µs"
                )
        for run in (self.echo, self.bare, self.ukf):
            if run.lost:
                out.append(f"  {run.name} lost: {', '.join(run.lost_detail[:10])}")
                out += [f"    | {line}" for line in run.child_log.splitlines()]
        out += [f"  {f.line()}" for f in self.figures]
        return out


def ping_pong(
    name: str,
    session: zenoh.Session,
    publishers: dict[str, zenoh.Publisher],
    reply_key: str,
    make: MakeFn,
    extract: ExtractFn,
    samples: int,
    warmup: int,
    hz: float,
) -> Run:
    """Send ``samples`` requests at ``hz`` after a probe and a warm-up; time each reply."""
    sent_ns: dict[int, int] = {}
    recv_ns: dict[int, int] = {}
    first_reply = threading.Event()

    def on_reply(sample: zenoh.Sample) -> None:
        now = time.perf_counter_ns()  # before anything else: decoding is not on the clock
        utime = extract(sample.payload.to_bytes())
        recv_ns.setdefault(utime, now)
        first_reply.set()

    subscriber = session.declare_subscriber(reply_key, on_reply)
    measured: list[tuple[str, int]] = []
    try:
        for publisher in publishers.values():
            benchlib.wait_matching(publisher, PROBE_TIMEOUT_S)
        i = 0
        # Probe: the reverse route (child -> here) is ready once a reply comes back.
        deadline = time.monotonic() + PROBE_TIMEOUT_S
        while not first_reply.is_set():
            if time.monotonic() > deadline:
                raise TimeoutError(f"{name}: no reply on {reply_key} within {PROBE_TIMEOUT_S} s")
            kind, _, payload = make(i)
            publishers[kind].put(payload)
            i += 1
            first_reply.wait(0.1)
        pacer = benchlib.Pacer(hz)
        for n in range(warmup + samples):
            kind, utime, payload = make(i)
            publisher = publishers[kind]
            i += 1
            pacer.wait()
            sent_ns[utime] = time.perf_counter_ns()
            publisher.put(payload)
            if n >= warmup:
                measured.append((kind, utime))
        deadline = time.monotonic() + DRAIN_S
        while time.monotonic() < deadline and not all(u in recv_ns for _, u in measured[-10:]):
            time.sleep(0.01)
    finally:
        subscriber.undeclare()
    latencies: list[float] = []
    by_kind: dict[str, list[float]] = {}
    lost_detail: list[str] = []
    for n, (kind, utime) in enumerate(measured):
        got = recv_ns.get(utime)
        if got is None:
            lost_detail.append(f"#{n} {kind} utime {utime}")
            continue
        us = (got - sent_ns[utime]) / 1e3
        latencies.append(us)
        by_kind.setdefault(kind, []).append(us)
    lost = len(measured) - len(latencies)
    return Run(name, latencies, len(measured), lost, by_kind, lost_detail)


def echo_payload(i: int) -> tuple[str, int, bytes]:
    """64 B laid out like a pidrone message (8 B of fingerprint, then the utime)."""
    utime = UTIME_BASE + i * UTIME_STEP
    return "ping", utime, bytes(8) + utime.to_bytes(8, "big") + bytes(48)


def sensor_payload(i: int) -> tuple[str, int, bytes]:
    """Range on even ``i`` (so the filter initialises on the first), IMU on odd."""
    utime = UTIME_BASE + i * UTIME_STEP
    if i % 2 == 0:
        msg = range_t()
        msg.header.utime, msg.header.seq, msg.header.frame_id = utime, i // 2, "range_sensor"
        msg.range = 0.4 + 0.01 * ((i // 2) % 7)
        msg.min_range, msg.max_range = 0.0, 3.0
        return "range", utime, encode(msg)
    msg = imu_t()
    msg.header.utime, msg.header.seq, msg.header.frame_id = utime, i // 2, "body_z_up"
    msg.orientation = [1.0, 0.0, 0.0, 0.0]
    msg.angular_velocity = [0.0, 0.0, 0.0]
    msg.linear_acceleration = [0.0, 0.0, 0.05]
    return "imu", utime, encode(msg)


def state_utime(payload: bytes) -> int:
    return decode(payload, state_t, "state").header.utime


def _measure_against(
    argv: list[str],
    env: dict[str, str],
    port: int,
    name: str,
    put_keys: dict[str, str],
    reply_key: str,
    make: MakeFn,
    extract: ExtractFn,
    samples: int,
    warmup: int,
    hz: float,
) -> Run:
    """Start the child, join it with a plain session, ping-pong, stop the child."""
    rendezvous = f"tcp/127.0.0.1:{port}"
    with benchlib.child(argv, env) as proc:
        benchlib.wait_for_port(port, PROBE_TIMEOUT_S, proc.proc)
        session = benchlib.open_plain_session(rendezvous)
        try:
            publishers = {kind: session.declare_publisher(k) for kind, k in put_keys.items()}
            result = ping_pong(
                name, session, publishers, reply_key, make, extract, samples, warmup, hz
            )
        finally:
            session.close()
        if result.lost:
            result.child_log = proc.tail(8)
        return result


def run(samples: int = 2000, hz: float = 100.0, warmup: int = 100) -> Result:
    """Measure the echo baseline, then ukf2d, each against a fresh child process."""
    benchlib.quiet_zenoh_logs()
    budget = (samples + warmup) / hz + 30.0

    port = benchlib.free_port()
    rendezvous = f"tcp/127.0.0.1:{port}"
    tag = benchlib.unique_drone("benchlat")
    ping, pong = f"bench/{tag}/ping", f"bench/{tag}/pong"
    echo_run = _measure_against(
        benchlib.echo_argv(rendezvous, ping, pong, budget),
        {},
        port,
        "zenoh ping-pong (64 B)",
        {"ping": ping},
        pong,
        echo_payload,
        benchlib.header_utime,
        samples,
        warmup,
        hz,
    )

    def filter_run(name: str, argv: Callable[[str, str], list[str]]) -> Run:
        port = benchlib.free_port()
        rendezvous = f"tcp/127.0.0.1:{port}"
        keys = Keys(benchlib.unique_drone("benchlat"))
        return _measure_against(
            argv(keys.drone, rendezvous),
            {"PIDRONE_RENDEZVOUS": rendezvous},
            port,
            name,
            {"range": keys.range, "imu": keys.imu},
            keys.state("ukf2d"),
            sensor_payload,
            state_utime,
            samples,
            warmup,
            hz,
        )

    bare_run = filter_run(
        "bare ukf2d (plain zenoh)", lambda d, r: benchlib.bare_ukf2d_argv(d, r, budget)
    )
    ukf_run = filter_run("ukf2d (range_t/imu_t)", benchlib.ukf2d_argv)
    paced = step_us(PACED_STEPS, 1.0 / hz)
    return Result(echo_run, ukf_run, bare_run, hz, paced, step_us())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--samples", type=int, default=2000, help="measured samples per side")
    parser.add_argument("--hz", type=float, default=100.0, help="request rate")
    parser.add_argument("--warmup", type=int, default=100, help="unmeasured samples first")
    args = parser.parse_args()
    result = run(args.samples, args.hz, args.warmup)
    print("\n".join(result.lines()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
