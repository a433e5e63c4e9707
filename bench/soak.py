"""Soak run: the full service set for a chosen duration at a high IMU rate, watching memory and
drops. Not part of CI (it is meant to run for an hour or more); run it by hand:

    .venv/bin/python bench/soak.py --duration 1h --imu-hz 1000
    .venv/bin/python bench/soak.py --duration 10m --imu-hz 1000 --out bench/soak.md

It starts the simulator (range at its usual ~57 Hz, IMU at ``--imu-hz``), ukf2d, ema, analytics
and a recorder, each as its own process on a private rendezvous, and listens to everything the
drone publishes from this process. Every ``--every`` seconds it samples each process's resident
memory (VmRSS) and prints a line; at the end it prints, per process, the memory growth per hour
(least-squares slope of RSS over time, after a warm-up) as a ratio of the process's RSS at the end
of the warm-up, and, per stream, the messages published and the drops: a gap in a stream's
sequence numbers is a message this listener never got, and ukf2d's estimates are compared with
the sensor inputs it was sent.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import benchlib
import numpy as np

from pidrone.interfaces import Keys, codec, imu_t, range_t, state_t

SERVICES = ("ukf2d", "ema", "analytics")
WARMUP_FRACTION = 0.1
MIN_WARMUP_S = 20.0


def duration(text: str) -> float:
    """Seconds from ``90``, ``90s``, ``10m`` or ``1.5h``."""
    match = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([smh]?)\s*", text)
    if not match:
        raise argparse.ArgumentTypeError(f"not a duration: {text!r} (try 600, 10m or 1h)")
    value, unit = float(match.group(1)), match.group(2) or "s"
    return value * {"s": 1, "m": 60, "h": 3600}[unit]


def rss_mb(pid: int) -> float | None:
    """Resident memory of ``pid`` in MiB, None once it has exited."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


@dataclass
class Stream:
    """Messages on one key, and the gaps in their sequence numbers."""

    count: int = 0
    gaps: int = 0
    restarts: int = 0
    last_seq: int | None = None

    def add(self, seq: int) -> None:
        self.count += 1
        if self.last_seq is not None:
            if seq > self.last_seq + 1:
                self.gaps += seq - self.last_seq - 1
            elif seq <= self.last_seq:
                self.restarts += 1  # a restarted publisher numbers from the start again
        self.last_seq = seq


@dataclass
class Listener:
    """Counts every message of the drone by key, with the gaps in each stream."""

    keys: Keys
    streams: dict[str, Stream] = field(default_factory=dict)
    bad: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_sample(self, sample: object) -> None:
        key = str(sample.key_expr)  # type: ignore[attr-defined]
        payload = sample.payload.to_bytes()  # type: ignore[attr-defined]
        msg_type = {self.keys.range: range_t, self.keys.imu: imu_t}.get(key)
        if msg_type is None and "/state/" in key:
            msg_type = state_t
        with self.lock:
            stream = self.streams.setdefault(key, Stream())
            if msg_type is None:
                stream.count += 1
                return
            try:
                stream.add(codec.decode(payload, msg_type, key).header.seq)
            except codec.DecodeError:
                self.bad += 1

    def snapshot(self) -> dict[str, Stream]:
        with self.lock:
            return {
                k: Stream(s.count, s.gaps, s.restarts, s.last_seq) for k, s in self.streams.items()
            }


def growth_per_hour(samples: list[tuple[float, float]], warmup_s: float) -> tuple[float, float]:
    """(slope in MiB/h after the warm-up, RSS at the end of the warm-up)."""
    kept = [(t, m) for t, m in samples if t >= warmup_s]
    if len(kept) < 3:
        return float("nan"), float("nan")
    t, m = np.array(kept).T
    slope_per_s = float(np.polyfit(t, m, 1)[0])
    return slope_per_s * 3600.0, float(m[0])


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--duration", type=duration, default=600.0, help="e.g. 600, 10m, 1h")
    parser.add_argument("--imu-hz", type=float, default=1000.0, help="IMU rate (default 1000)")
    parser.add_argument("--every", type=float, default=10.0, help="seconds between samples")
    parser.add_argument("--no-record", action="store_true", help="run without the recorder")
    parser.add_argument("--out", type=Path, help="also write the summary (markdown) here")
    args = parser.parse_args()

    drone = benchlib.unique_drone("soak")
    rendezvous = f"tcp/127.0.0.1:{benchlib.free_port()}"
    keys = Keys(drone)
    common = ["--drone", drone, "--rendezvous", rendezvous]
    cli = [benchlib.PYTHON, "-m", "pidrone.services.tools.cli"]
    workdir = Path(tempfile.mkdtemp(prefix="pidrone-soak-"))
    argvs = {name: [*cli, "run", name, *common] for name in SERVICES}
    if not args.no_record:
        log = str(workdir / "soak.lcmlog")
        argvs["recorder"] = [*cli, "record", keys.everything, "--out", log, *common]
    argvs["simulator"] = [*cli, "run", "simulator", "--imu-hz", str(args.imu_hz), *common]

    print(f"# soak: {args.duration:g} s at IMU {args.imu_hz:g} Hz; drone {drone}; {workdir}")
    print("# " + "; ".join(benchlib.machine()))
    children = {name: benchlib.Child(argv) for name, argv in argvs.items()}
    listener = Listener(keys)
    session = benchlib.open_plain_session(rendezvous)
    subscriber = session.declare_subscriber(keys.everything, listener.on_sample)
    samples: dict[str, list[tuple[float, float]]] = {name: [] for name in children}
    started = time.monotonic()
    try:
        names = list(children)
        print("  t (s)  " + "  ".join(f"{n:>10}" for n in names) + "   (RSS MiB)   messages")
        while (elapsed := time.monotonic() - started) < args.duration:
            time.sleep(min(args.every, max(0.0, args.duration - elapsed)))
            elapsed = time.monotonic() - started
            row = []
            for name, child in children.items():
                mb = rss_mb(child.proc.pid)
                if mb is None:
                    raise RuntimeError(f"{name} exited: {child.tail()}")
                samples[name].append((elapsed, mb))
                row.append(f"{mb:10.1f}")
            total = sum(s.count for s in listener.snapshot().values())
            print(f"{elapsed:7.0f}  " + "  ".join(row) + f"   {total:>12,}", flush=True)
    finally:
        subscriber.undeclare()
        for child in children.values():
            child.close()
        session.close()

    summary = summarize(args, keys, samples, listener)
    print("\n".join(summary))
    if args.out:
        args.out.write_text("\n".join(["# Soak run", "", "```text", *summary, "```", ""]))
        print(f"wrote {args.out}")
    return 0


def summarize(
    args: argparse.Namespace,
    keys: Keys,
    samples: dict[str, list[tuple[float, float]]],
    listener: Listener,
) -> list[str]:
    warmup = max(MIN_WARMUP_S, WARMUP_FRACTION * args.duration)
    lines = [
        f"soak of {args.duration:g} s, IMU {args.imu_hz:g} Hz; command: {' '.join(sys.argv)}",
        *benchlib.machine(),
        f"memory growth after a {warmup:g} s warm-up (least-squares slope of VmRSS):",
    ]
    for name, series in samples.items():
        slope, base = growth_per_hour(series, warmup)
        share = slope / base * 100 if base == base and base > 0 else float("nan")
        lines.append(
            f"  {name:<10} {base:8.1f} MiB at warm-up -> {series[-1][1] if series else 0:8.1f} "
            f"MiB at the end; {slope:+8.2f} MiB/h = {share:+6.2f} % of its RSS per hour"
        )
    streams = listener.snapshot()
    lines.append("messages heard by a plain subscriber (gaps = sequence numbers never heard):")
    for key, stream in sorted(streams.items()):
        heard = stream.count + stream.gaps
        drop = stream.gaps / heard * 100 if heard else 0.0
        lines.append(
            f"  {key.removeprefix(keys.prefix + '/'):<22} {stream.count:>10,} heard  "
            f"{stream.gaps:>6,} gaps = {drop:.3f} % dropped  ({stream.restarts} restarts)"
        )
    inputs = sum(streams[k].count for k in (keys.range, keys.imu) if k in streams)
    estimates = streams.get(keys.state("ukf2d"), Stream()).count
    ratio = estimates / inputs if inputs else float("nan")
    lines.append(
        f"ukf2d: {estimates:,} estimates for {inputs:,} sensor inputs heard = {ratio:.4f} "
        "(1.0000: one estimate per input, none skipped)"
    )
    lines.append(f"undecodable payloads heard: {listener.bad}")
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
