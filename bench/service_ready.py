"""Service start-up: ``pidrone run ukf2d`` from its process start to its first estimate heard.

The benchmark holds a private rendezvous port as a plain Zenoh peer, feeds range and IMU
readings of one drone at 200 Hz, starts ``pidrone run ukf2d`` (the console script, exactly as a
user would) and times from the process start to the first ``state/ukf2d`` sample it hears.
**Baseline:** a bare script, started the same way from the same interpreter, that imports zenoh
and FilterPy's UKF (which brings numpy and scipy), opens a peer session joining the same port
and puts a sample every 5 ms until it is stopped: the same interpreter, imports and session a
service cannot do without, and nothing of ours. Median of ``--runs`` after one warm-up each, the
two interleaved; bytecode is cached in a private folder, as an installed command's is. Goal: at
most 1.5x.

    .venv/bin/python bench/service_ready.py [--runs 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import benchlib
import zenoh
from benchlib import Figure

from pidrone.interfaces import Keys, encode, header_t, imu_t, range_t

TARGET_RATIO = 1.5
FEED_HZ = 200.0
READY_TIMEOUT_S = 60.0
BARE_KEY = "bench/ready/bare"
BARE = """
import sys, time, zenoh
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("connect/endpoints", '["' + sys.argv[1] + '"]')
conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
conf.insert_json5("scouting/multicast/enabled", "false")
session = zenoh.open(conf)
while True:
    session.put(sys.argv[2], b"ready")
    time.sleep(0.005)
"""


def _readings(keys: Keys, seq: int) -> list[tuple[str, bytes]]:
    """One range and one IMU reading at this moment, the drone level at 0.4 m."""
    utime = int(time.time() * 1e6)
    rng, imu = range_t(), imu_t()
    for msg, frame in ((rng, "ir"), (imu, "imu")):
        msg.header = header_t()
        msg.header.utime, msg.header.seq, msg.header.frame_id = utime, seq, frame
    rng.range, rng.min_range, rng.max_range = 0.4, 0.05, 2.0
    imu.orientation = (1.0, 0.0, 0.0, 0.0)
    return [(keys.range, encode(rng)), (keys.imu, encode(imu))]


def time_to_first(argv: list[str], key: str, session: zenoh.Session, env: dict[str, str]) -> float:
    """Seconds from starting ``argv`` to the first sample heard on ``key``."""
    heard = threading.Event()
    subscriber = session.declare_subscriber(key, lambda _sample: heard.set())
    try:
        start = time.perf_counter()
        with benchlib.child(argv, env=env):
            if not heard.wait(READY_TIMEOUT_S):
                raise TimeoutError(f"nothing on {key} within {READY_TIMEOUT_S:g} s")
            return time.perf_counter() - start
    finally:
        subscriber.undeclare()


@dataclass
class Result:
    runs: int
    service_s: list[float]
    bare_s: list[float]

    @property
    def figures(self) -> list[Figure]:
        return [
            Figure(
                "pidrone run ukf2d, start to first estimate",
                statistics.median(self.service_s) * 1e3,
                statistics.median(self.bare_s) * 1e3,
                "ms",
                "a bare script importing zenoh + FilterPy and opening a session",
                f"goal <= {TARGET_RATIO:g}x",
            )
        ]

    def lines(self) -> list[str]:
        def row(values: list[float]) -> str:
            return ", ".join(f"{v * 1e3:.0f}" for v in values)

        out = [f"## service_ready: median of {self.runs} runs each, after a warm-up"]
        out.append(f"  pidrone run ukf2d, first estimate (ms): {row(self.service_s)}")
        out.append(f"  bare zenoh + FilterPy script, first put (ms): {row(self.bare_s)}")
        out += [f"  {f.line()}" for f in self.figures]
        return out


def run(runs: int = 5) -> Result:
    benchlib.quiet_zenoh_logs()
    port = benchlib.free_port()
    rendezvous = f"tcp/127.0.0.1:{port}"
    drone = benchlib.unique_drone("ready")
    keys = Keys(drone)
    script = Path(benchlib.PYTHON).with_name("pidrone")
    service = [str(script), "run", "ukf2d", "--drone", drone, "--rendezvous", rendezvous]
    bare = [benchlib.PYTHON, "-c", BARE, rendezvous, BARE_KEY]
    session = benchlib.open_listening_session(rendezvous)
    stop = threading.Event()

    def feed() -> None:
        seq = 0
        while not stop.wait(1 / FEED_HZ):
            for key, payload in _readings(keys, seq):
                session.put(key, payload)
            seq += 1

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    service_s: list[float] = []
    bare_s: list[float] = []
    try:
        with tempfile.TemporaryDirectory(prefix="pidrone-pycache-") as cache:
            env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
            env["PYTHONPYCACHEPREFIX"] = cache
            for i in range(runs + 1):  # the first of each is the warm-up
                ready = time_to_first(service, keys.state("ukf2d"), session, env)
                base = time_to_first(bare, BARE_KEY, session, env)
                if i:
                    service_s.append(ready)
                    bare_s.append(base)
    finally:
        stop.set()
        feeder.join()
        session.close()
    return Result(runs, service_s, bare_s)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=5, help="measured runs of each")
    args = parser.parse_args()
    print("\n".join(benchlib.machine()))
    print("\n".join(run(args.runs).lines()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
