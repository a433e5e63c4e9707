"""What the benchmarks share: a private rendezvous, child processes that always stop, a plain
Zenoh session, pacing and percentiles.

Every benchmark meets its child process on a loopback port of its own and uses a drone name of
its own, so a run never hears (or disturbs) anything else on the machine.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import os
import platform
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import zenoh

BENCH_DIR = Path(__file__).resolve().parent
ROOT = BENCH_DIR.parent
PYTHON = sys.executable
STOP_GRACE_S = 3.0

# Both state_t and the sensor messages open with an 8-byte fingerprint followed by the header,
# whose first field is the int64 utime: the benchmarks read it without a full decode.
_UTIME = struct.Struct(">q")


def header_utime(payload: bytes) -> int:
    """The header utime of an LCM pidrone message (bytes 8..16, big-endian)."""
    return _UTIME.unpack_from(payload, 8)[0]


def free_port() -> int:
    """A loopback TCP port nobody listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def unique_drone(prefix: str) -> str:
    """A drone name no other process uses, so keys never collide."""
    return f"{prefix}{os.getpid()}x{uuid.uuid4().hex[:6]}"


def wait_for_port(port: int, timeout: float, proc: subprocess.Popen | None = None) -> None:
    """Block until something accepts TCP on 127.0.0.1:``port`` (the child is listening)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"child exited with code {proc.returncode} before listening")
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"nothing listened on 127.0.0.1:{port} within {timeout:g} s")


class Child:
    """A child process that is always stopped: SIGINT, then SIGKILL after a grace period.

    Output goes to a temporary file so that a failure can show the child's last lines.
    """

    def __init__(self, argv: Sequence[str], env: dict[str, str] | None = None) -> None:
        self.argv = list(argv)
        self._log = tempfile.TemporaryFile(mode="w+b")  # noqa: SIM115 (closed in stop)
        self.proc = subprocess.Popen(
            self.argv,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env={**os.environ, **(env or {})},
            cwd=ROOT,
        )

    def tail(self, lines: int = 20) -> str:
        self._log.flush()
        self._log.seek(0)
        text = self._log.read().decode(errors="replace")
        return "\n".join(text.splitlines()[-lines:])

    def stop(self) -> int | None:
        """Stop the child (SIGINT, then SIGKILL) and return its exit code."""
        proc = self.proc
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGINT)
            try:
                proc.wait(STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
                proc.wait(STOP_GRACE_S)
        return proc.returncode

    def close(self) -> None:
        try:
            self.stop()
        finally:
            self._log.close()


@contextlib.contextmanager
def child(argv: Sequence[str], env: dict[str, str] | None = None) -> Iterator[Child]:
    """Run ``argv`` for the duration of the block; it is stopped however the block ends."""
    c = Child(argv, env)
    try:
        yield c
    except BaseException:
        c.stop()
        tail = c.tail()
        if tail:
            print(f"--- last output of {' '.join(c.argv[:4])} ...:\n{tail}", file=sys.stderr)
        raise
    finally:
        c.close()


def pidrone_argv() -> list[str]:
    """The installed console script beside this interpreter, else the CLI module."""
    script = Path(sys.executable).with_name("pidrone")
    return [str(script)] if script.is_file() else [PYTHON, "-m", "pidrone.services.tools.cli"]


def ukf2d_argv(drone: str, rendezvous: str) -> list[str]:
    """The reference UKF run alone, exactly as a user would start it."""
    return [
        PYTHON,
        "-m",
        "pidrone.services.tools.cli",
        "run",
        "ukf2d",
        "--drone",
        drone,
        "--rendezvous",
        rendezvous,
    ]


def echo_argv(rendezvous: str, ping: str, pong: str, max_seconds: float) -> list[str]:
    """The bare-Zenoh echo (the transport baseline)."""
    return [
        PYTHON,
        str(BENCH_DIR / "zenoh_echo.py"),
        "--rendezvous",
        rendezvous,
        "--ping",
        ping,
        "--pong",
        pong,
        "--max-seconds",
        str(max_seconds),
    ]


def bare_ukf2d_argv(drone: str, rendezvous: str, max_seconds: float) -> list[str]:
    """The same filter work as ukf2d in a plain zenoh-python script (a baseline)."""
    return [
        PYTHON,
        str(BENCH_DIR / "bare_ukf2d.py"),
        "--rendezvous",
        rendezvous,
        "--drone",
        drone,
        "--max-seconds",
        str(max_seconds),
    ]


def child_stop_event() -> threading.Event:
    """For a benchmark's child process: an event set on SIGINT or SIGTERM (how the benchmarks
    stop their children), with Zenoh's own log kept to errors."""
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    zenoh.init_log_from_env_or("error")
    return stop


def serve_until_stopped(
    stop: threading.Event,
    max_seconds: float,
    name: str,
    entities: Sequence[zenoh.Subscriber | zenoh.Publisher],
) -> None:
    """A benchmark child's life once it has declared ``entities``: it says "``name`` ready"
    (what its parent waits for), serves until ``stop`` or ``max_seconds``, then undeclares
    them (the caller closes the session)."""
    print(f"{name} ready", flush=True)
    stop.wait(max_seconds)
    for entity in entities:
        entity.undeclare()


def open_plain_session(rendezvous: str) -> zenoh.Session:
    """A bare Zenoh peer that joins ``rendezvous`` and listens on loopback only (the same way a
    second pidrone process joins the first one)."""
    host = rendezvous.rsplit(":", 1)[0]
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", f'["{rendezvous}"]')
    conf.insert_json5("listen/endpoints", f'["{host}:0"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def open_listening_session(rendezvous: str) -> zenoh.Session:
    """A bare Zenoh peer that holds ``rendezvous`` itself (a child the benchmark joins)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", f'["{rendezvous}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def wait_matching(publisher: zenoh.Publisher, timeout: float) -> None:
    """Block until ``publisher`` has a subscriber (the child's route is in place)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if publisher.matching_status.matching:
            return
        time.sleep(0.02)
    raise TimeoutError(f"no subscriber on {publisher.key_expr} within {timeout:g} s")


class Pacer:
    """Ticks at ``hz`` on the monotonic clock: sleeps while the next tick is far, spins when it
    is close (a plain sleep overshoots by 50-100 µs, too much above ~2 kHz). The spin yields
    the GIL so that receive callbacks in this process are not starved."""

    SPIN_S = 300e-6

    def __init__(self, hz: float, start: float | None = None) -> None:
        self.period = 1.0 / hz
        self.next = (time.perf_counter() if start is None else start) + self.period

    def wait(self) -> None:
        target = self.next
        remaining = target - time.perf_counter()
        if remaining > self.SPIN_S:
            time.sleep(remaining - self.SPIN_S)
        while time.perf_counter() < target:
            time.sleep(0)
        self.next += self.period


def percentile(sorted_values: Sequence[float], q: float) -> float:
    """The ``q``-th percentile (0-100) by linear interpolation; values must be sorted."""
    if not sorted_values:
        return float("nan")
    pos = (len(sorted_values) - 1) * q / 100.0
    lo = int(pos)
    hi = min(lo + 1, len(sorted_values) - 1)
    frac = pos - lo
    return sorted_values[lo] * (1 - frac) + sorted_values[hi] * frac


def ratio(value: float, baseline: float) -> float:
    return value / baseline if baseline else float("inf")


@dataclass
class Figure:
    """One result line: a value, its baseline, and how they compare."""

    name: str
    value: float
    baseline: float
    unit: str
    baseline_name: str
    note: str = ""

    @property
    def ratio(self) -> float:
        return ratio(self.value, self.baseline)

    def line(self) -> str:
        extra = f"; {self.note}" if self.note else ""
        return (
            f"{self.name}: {_fmt(self.value)} {self.unit} vs {self.baseline_name} "
            f"{_fmt(self.baseline)} {self.unit} = {self.ratio:.2f}x{extra}"
        )


def _fmt(value: float) -> str:
    if value != value or value in (float("inf"), float("-inf")):
        return str(value)
    if abs(value) >= 100:
        return f"{value:,.0f}"
    if abs(value) >= 10:
        return f"{value:.1f}"
    return f"{value:.3g}"


def quiet_zenoh_logs() -> None:
    """Zenoh's own logging at error level unless RUST_LOG says otherwise."""
    zenoh.init_log_from_env_or("error")


def machine() -> list[str]:
    """What the figures were measured on."""
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        cores = len(os.sched_getaffinity(0))  # what `nproc` prints
    except AttributeError:
        cores = os.cpu_count() or 0
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())

    def version(dist: str) -> str:
        try:
            return importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            return "not installed"

    return [
        f"nproc: {cores}; CPU: {cpu}; {platform.system()} {platform.release()}",
        f"Python {platform.python_version()}; eclipse-zenoh {version('eclipse-zenoh')}; "
        f"filterpy {version('filterpy')}; numpy {version('numpy')}",
        f"load average at start: {load}",
    ]
