"""IMU throughput: the highest IMU rate the ukf2d service keeps up with, dropping nothing.

ukf2d runs as its own process. After one range_t has initialised it, imu_t is published at
increasing rates for a few seconds each, with header times spaced at exactly the rate (so the
filter sees a real high-rate sensor, never a repeat or a clock jump). Every IMU message must
come back as one state_t; what does not is a drop. A rate counts as sustained when nothing was
dropped and the messages sent last (the final tenth of the step) came back within
``MAX_BACKLOG_S`` (median): Zenoh and TCP buffer megabytes, so a service that falls behind for
3 s drops nothing but builds a backlog, and that is not keeping up. A stall caused by another
process in the middle of a step shows in the p99 but not in the tail, so it does not count.
The figure is the highest rate sustained.

Baseline, in the same run: the same sender and the same payloads into a bare Zenoh echo
process, i.e. what the transport and one Python callback sustain on their own.

    .venv/bin/python bench/imu_rate.py [--rates 250 500 1000 2000 4000 8000 16000] [--seconds 3]
"""

from __future__ import annotations

import argparse
import threading
import time
from dataclasses import dataclass

import benchlib
import zenoh
from benchlib import Figure

from pidrone.interfaces import Keys, encode, imu_t, range_t

DEFAULT_RATES = (250, 500, 1000, 2000, 4000, 8000, 16000)
STOP_AFTER_FAILURES = 2  # consecutive rates not sustained: the higher ones are not tried
TARGET_HZ = 1000
MAX_BACKLOG_S = 0.05  # median latency of the last tenth of a step above this: falling behind
SETTLE_S = 0.3  # a window is complete once no reply has come for this long
MAX_DRAIN_S = 3.0
PROBE_TIMEOUT_S = 20.0
UTIME_BASE = 1_000_000_000_000


@dataclass
class Step:
    """One rate: what was sent, what came back, how fast the sender really was."""

    target_hz: int
    sent: int
    received: int
    send_s: float
    latencies_s: list[float]  # sorted, one per reply
    tail_latency_s: float  # median latency of the last tenth of the messages sent
    settled: bool  # False: replies were still arriving when the drain wait ended

    def latency(self, q: float) -> float:
        return benchlib.percentile(self.latencies_s, q)

    @property
    def dropped(self) -> int:
        return self.sent - self.received

    @property
    def achieved_hz(self) -> float:
        return self.sent / self.send_s if self.send_s > 0 else 0.0

    @property
    def sustained(self) -> bool:
        return self.dropped == 0 and self.tail_latency_s <= MAX_BACKLOG_S


@dataclass
class Sweep:
    name: str
    steps: list[Step]

    @property
    def best(self) -> Step | None:
        """The highest rate sustained."""
        return max((s for s in self.steps if s.sustained), key=lambda s: s.target_hz, default=None)

    @property
    def best_hz(self) -> float:
        return float(self.best.target_hz) if self.best else 0.0


@dataclass
class Result:
    echo: Sweep
    ukf: Sweep
    rates: list[int]

    @property
    def figures(self) -> list[Figure]:
        top = max((s.target_hz for s in self.echo.steps), default=0)
        capped = " (capped: the highest rate tried)" if self.echo.best_hz >= top else ""
        met = "met" if self.ukf.best_hz >= TARGET_HZ else "NOT met"
        return [
            Figure(
                "IMU rate sustained, no drops",
                self.ukf.best_hz,
                self.echo.best_hz,
                "Hz",
                f"zenoh echo{capped}",
                f"target >= {TARGET_HZ} Hz {met}",
            )
        ]

    def lines(self) -> list[str]:
        out = ["## imu_rate: imu_t in, one state_t out per message"]
        for sweep in (self.echo, self.ukf):
            out.append(f"  {sweep.name}")
            out.append(
                "    target Hz  achieved Hz     sent  received  dropped  p50 ms   p99 ms"
                "  tail ms  sustained"
            )
            for s in sweep.steps:
                out.append(
                    f"    {s.target_hz:9d}  {s.achieved_hz:11.0f}  {s.sent:7d}  {s.received:8d}"
                    f"  {s.dropped:6d}{' ' if s.settled else '*'}"
                    f"  {s.latency(50) * 1e3:6.2f}  {s.latency(99) * 1e3:7.2f}"
                    f"  {s.tail_latency_s * 1e3:7.2f}"
                    f"  {'yes' if s.sustained else 'no'}"
                )
            if not all(s.settled for s in sweep.steps):
                out.append(
                    f"    * replies were still arriving {MAX_DRAIN_S:g} s after the last send: "
                    "later ones count as dropped"
                )
            skipped = [hz for hz in self.rates if hz not in {s.target_hz for s in sweep.steps}]
            if skipped:
                out.append(f"    not tried (two rates in a row not sustained): {skipped}")
        out += [f"  {f.line()}" for f in self.figures]
        return out


def imu_payloads(first_utime: int, hz: int, count: int, seq0: int) -> list[bytes]:
    """``count`` encoded imu_t, header times ``1/hz`` apart (encoded ahead of the timed loop
    so the sender's own cost is one ``put``)."""
    step_us = 1e6 / hz
    out = []
    msg = imu_t()
    msg.header.frame_id = "body_z_up"
    msg.orientation = [1.0, 0.0, 0.0, 0.0]
    msg.angular_velocity = [0.0, 0.0, 0.0]
    for k in range(count):
        msg.header.utime = first_utime + round(k * step_us)
        msg.header.seq = seq0 + k
        msg.linear_acceleration = [0.0, 0.0, 0.01 * (k % 11 - 5)]
        out.append(encode(msg))
    return out


def init_range(utime: int, seq: int) -> bytes:
    msg = range_t()
    msg.header.utime, msg.header.seq, msg.header.frame_id = utime, seq, "range_sensor"
    msg.range, msg.min_range, msg.max_range = 0.4, 0.0, 3.0
    return encode(msg)


class Replies:
    """Reply header utimes and arrival times, appended from the Zenoh thread."""

    def __init__(self) -> None:
        self.utimes: list[int] = []
        self.times: list[float] = []
        self.first = threading.Event()

    def on_sample(self, sample: zenoh.Sample) -> None:
        self.times.append(time.perf_counter())
        self.utimes.append(benchlib.header_utime(sample.payload.to_bytes()))
        self.first.set()

    def wait_settled(self, deadline_after: float) -> bool:
        """Wait until no reply has arrived for ``SETTLE_S``; False if replies were still
        coming after ``deadline_after`` seconds."""
        deadline = time.perf_counter() + deadline_after
        seen, quiet_since = len(self.utimes), time.perf_counter()
        while time.perf_counter() < deadline:
            time.sleep(0.02)
            now_seen = len(self.utimes)
            if now_seen != seen:
                seen, quiet_since = now_seen, time.perf_counter()
            elif time.perf_counter() - quiet_since >= SETTLE_S:
                return True
        return False


def sweep(
    name: str,
    session: zenoh.Session,
    imu_pub: zenoh.Publisher,
    init_pub: zenoh.Publisher | None,
    reply_key: str,
    rates: list[int],
    seconds: float,
) -> Sweep:
    """Initialise (one range, or one IMU for the echo), then run every rate in turn."""
    replies = Replies()
    subscriber = session.declare_subscriber(reply_key, replies.on_sample)
    steps: list[Step] = []
    try:
        benchlib.wait_matching(imu_pub, PROBE_TIMEOUT_S)
        if init_pub is not None:
            benchlib.wait_matching(init_pub, PROBE_TIMEOUT_S)
        utime, seq = UTIME_BASE, 0
        deadline = time.monotonic() + PROBE_TIMEOUT_S
        while not replies.first.is_set():
            if time.monotonic() > deadline:
                raise TimeoutError(f"{name}: no reply on {reply_key} within {PROBE_TIMEOUT_S} s")
            if init_pub is not None:
                init_pub.put(init_range(utime, seq))
            else:
                imu_pub.put(imu_payloads(utime, 1000, 1, seq)[0])
            utime, seq = utime + 10_000, seq + 1
            replies.first.wait(0.1)
        replies.wait_settled(MAX_DRAIN_S)
        for hz in rates:
            count = round(hz * seconds)
            payloads = imu_payloads(utime, hz, count, seq)
            first = utime
            utime, seq = utime + round(count * 1e6 / hz), seq + count
            steps.append(_blast(imu_pub, payloads, hz, seconds, replies, first))
            recent = steps[-STOP_AFTER_FAILURES:]
            if len(recent) == STOP_AFTER_FAILURES and not any(s.sustained for s in recent):
                break
    finally:
        subscriber.undeclare()
    return Sweep(name, steps)


def _blast(
    publisher: zenoh.Publisher,
    payloads: list[bytes],
    hz: int,
    seconds: float,
    replies: Replies,
    first_utime: int,
) -> Step:
    """Send ``payloads`` at ``hz``; match the replies of this window to their sends."""
    start_index = len(replies.utimes)
    put = publisher.put
    give_up = time.perf_counter() + 2 * seconds + 1.0  # a sender that cannot keep up stops
    pacer = benchlib.Pacer(hz)
    t0 = pacer.next - pacer.period
    sent_at: list[float] = []
    stamp = time.perf_counter
    for payload in payloads:
        pacer.wait()
        sent_at.append(stamp())
        put(payload)
        if pacer.next > give_up:
            break
    t_end = time.perf_counter()
    settled = replies.wait_settled(MAX_DRAIN_S)
    step_us = 1e6 / hz
    latencies: list[float] = []
    tail: list[float] = []
    tail_from = len(sent_at) - max(1, len(sent_at) // 10)
    for utime, arrived in zip(
        replies.utimes[start_index:], replies.times[start_index:], strict=False
    ):
        k = round((utime - first_utime) / step_us)
        if 0 <= k < len(sent_at):
            latencies.append(arrived - sent_at[k])
            if k >= tail_from:
                tail.append(arrived - sent_at[k])
    latencies.sort()
    tail_latency = benchlib.percentile(sorted(tail), 50) if tail else float("inf")
    return Step(hz, len(sent_at), len(latencies), t_end - t0, latencies, tail_latency, settled)


def run(rates: list[int] | None = None, seconds: float = 3.0) -> Result:
    """Sweep the echo baseline, then ukf2d, each against a fresh child process."""
    benchlib.quiet_zenoh_logs()
    rates = sorted(rates or DEFAULT_RATES)
    budget = len(rates) * (seconds + MAX_DRAIN_S + 2.0) + 30.0

    port = benchlib.free_port()
    rendezvous = f"tcp/127.0.0.1:{port}"
    tag = benchlib.unique_drone("benchimu")
    ping, pong = f"bench/{tag}/ping", f"bench/{tag}/pong"
    with benchlib.child(benchlib.echo_argv(rendezvous, ping, pong, budget)) as echo:
        benchlib.wait_for_port(port, PROBE_TIMEOUT_S, echo.proc)
        session = benchlib.open_plain_session(rendezvous)
        try:
            pub = session.declare_publisher(ping)
            echo_sweep = sweep(
                "zenoh echo (same imu_t payloads)", session, pub, None, pong, rates, seconds
            )
        finally:
            session.close()

    port = benchlib.free_port()
    rendezvous = f"tcp/127.0.0.1:{port}"
    keys = Keys(benchlib.unique_drone("benchimu"))
    env = {"PIDRONE_RENDEZVOUS": rendezvous}
    with benchlib.child(benchlib.ukf2d_argv(keys.drone, rendezvous), env) as ukf:
        benchlib.wait_for_port(port, PROBE_TIMEOUT_S, ukf.proc)
        session = benchlib.open_plain_session(rendezvous)
        try:
            imu_pub = session.declare_publisher(keys.imu)
            range_pub = session.declare_publisher(keys.range)
            ukf_sweep = sweep(
                "ukf2d service", session, imu_pub, range_pub, keys.state("ukf2d"), rates, seconds
            )
        finally:
            session.close()
    return Result(echo_sweep, ukf_sweep, rates)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rates", type=int, nargs="+", default=list(DEFAULT_RATES), metavar="HZ")
    parser.add_argument("--seconds", type=float, default=3.0, help="seconds per rate")
    args = parser.parse_args()
    result = run(args.rates, args.seconds)
    print("\n".join(result.lines()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
