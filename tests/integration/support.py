"""Helpers of the integration suite: subprocesses with captured output, a plain Zenoh session,
/proc lookups and checks on published estimates. The fixtures in ``conftest.py`` build on them.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import random
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np
import pytest
import zenoh

from pidrone.interfaces import Keys, codec, encode, imu_t, range_t, state_t

CLI = [sys.executable, "-m", "pidrone.services.cli"]
STOP_TIMEOUT_S = 5.0
RUNNING_LINE = "running on drone"
# What a clean log never contains: an ERROR record or a Python traceback.
BAD_LOG = re.compile(r"\bERROR\b|Traceback")

M = TypeVar("M")


def free_port() -> int:
    """A TCP port on loopback that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def wait_until(predicate: Callable[[], bool], timeout: float, interval: float = 0.05) -> bool:
    """Poll ``predicate`` until it holds or ``timeout`` seconds pass; return its last value."""
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(interval)


def bad_log_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if BAD_LOG.search(line)]


# -- processes -----------------------------------------------------------------------------
@dataclass
class Proc:
    """One subprocess of a test, with its stdout and stderr in files."""

    name: str
    argv: list[str]
    popen: subprocess.Popen
    stdout_path: Path
    stderr_path: Path

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace")

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def describe(self) -> str:
        return (
            f"{self.name} (pid {self.pid}, rc {self.popen.poll()}): {' '.join(self.argv)}\n"
            f"--- stderr ---\n{self.stderr()[-4000:]}"
        )

    def wait_for_stderr(self, text: str, timeout: float = 15.0, count: int = 1) -> None:
        """Wait until stderr holds ``text`` ``count`` times; fail if the process exits first."""
        ok = wait_until(lambda: self.stderr().count(text) >= count or not self.alive(), timeout)
        if self.stderr().count(text) < count:
            state = "exited" if ok else f"timed out after {timeout:g} s"
            pytest.fail(f"{state} before logging {text!r} x{count}: {self.describe()}")

    def wait_running(self, timeout: float = 15.0) -> None:
        """Wait for the runner's "<service> running on drone ..." line."""
        self.wait_for_stderr(RUNNING_LINE, timeout)

    def wait_exit(self, timeout: float) -> int:
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"did not exit within {timeout:g} s: {self.describe()}")

    def assert_clean_log(self) -> None:
        bad = bad_log_lines(self.stderr())
        assert not bad, f"{self.name} logged errors: {bad}\n{self.describe()}"

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> float:
        """SIGINT, then assert exit code 0 within ``timeout`` s and a clean log; return the
        seconds it took to exit."""
        assert self.alive(), f"expected {self.name} to be running: {self.describe()}"
        started = time.monotonic()
        self.popen.send_signal(signal.SIGINT)
        code = self.wait_exit(timeout)
        took = time.monotonic() - started
        assert code == 0, f"{self.name} exited with {code} on SIGINT: {self.describe()}"
        self.assert_clean_log()
        return took

    def finish(self, timeout: float) -> None:
        """Wait for a process that ends by itself; assert code 0 and a clean log."""
        code = self.wait_exit(timeout)
        assert code == 0, f"{self.name} exited with {code}: {self.describe()}"
        self.assert_clean_log()

    def kill(self) -> None:
        """SIGKILL this process alone (not its children) and reap it."""
        if self.alive():
            self.popen.kill()
            self.popen.wait(5)


class Processes:
    """Starts the subprocesses of one test; ``cleanup`` kills whatever is left."""

    def __init__(self, directory: Path, env: dict[str, str], drone: str) -> None:
        self.dir = directory
        self.dir.mkdir(parents=True, exist_ok=True)
        self.env = env
        self.drone = drone
        self.procs: list[Proc] = []

    def start(self, argv: list[str], name: str, cwd: Path | None = None) -> Proc:
        """Start ``argv`` (in ``cwd``) in a new process group, stdout and stderr to files."""
        stem = f"{len(self.procs) + 1:02d}-{name}"
        stdout_path = self.dir / f"{stem}.out"
        stderr_path = self.dir / f"{stem}.err"
        with open(stdout_path, "wb") as out, open(stderr_path, "wb") as err:
            popen = subprocess.Popen(
                argv,
                stdout=out,
                stderr=err,
                stdin=subprocess.DEVNULL,
                env=self.env,
                start_new_session=True,
                cwd=cwd,
            )
        proc = Proc(name, argv, popen, stdout_path, stderr_path)
        self.procs.append(proc)
        return proc

    def service(self, service: str, *args: str, name: str | None = None) -> Proc:
        """``pidrone run SERVICE --drone <the test's drone> ARGS``, no transport flags (the
        rendezvous comes from $PIDRONE_RENDEZVOUS)."""
        return self.start([*CLI, "run", service, "--drone", self.drone, *args], name or service)

    def cli(self, *args: str, name: str, cwd: Path | None = None) -> Proc:
        """``pidrone ARGS`` (record, play, echo, up, demo), from ``cwd``."""
        return self.start([*CLI, *args], name, cwd)

    def cleanup(self) -> None:
        for proc in self.procs:
            # The whole group: a launcher's children share it.
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.popen.wait(5)


def parent_pid(pid: int) -> int | None:
    """The parent of ``pid`` from /proc/<pid>/stat, None when it does not exist."""
    stat = _stat(pid)
    return int(stat[1]) if stat else None


def process_state(pid: int) -> str | None:
    """The one-letter state of ``pid`` (R, S, Z, ...), None when it does not exist."""
    stat = _stat(pid)
    return stat[0] if stat else None


def _stat(pid: int) -> list[str] | None:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text.rsplit(")", 1)[1].split()  # after "pid (comm)": state, ppid, ...


def children_of(pid: int) -> list[int]:
    """PIDs of the live (non-zombie) children of ``pid``."""
    children = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            child = int(entry.name)
            if parent_pid(child) == pid and process_state(child) not in (None, "Z"):
                children.append(child)
    return sorted(children)


def cmdline(pid: int) -> list[str]:
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return []
    return [part.decode(errors="replace") for part in raw.split(b"\0") if part]


def exists(pid: int) -> bool:
    return process_state(pid) not in (None, "Z")


# -- a plain Zenoh session -------------------------------------------------------------------
@dataclass(frozen=True)
class Received:
    key: str
    payload: bytes
    arrival: float  # time.monotonic() at delivery


class Collector:
    """The samples of one subscription, in arrival order."""

    def __init__(self) -> None:
        self._items: list[Received] = []
        self._lock = threading.Lock()

    def add(self, sample: zenoh.Sample) -> None:
        item = Received(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic())
        with self._lock:
            self._items.append(item)

    @property
    def items(self) -> list[Received]:
        with self._lock:
            return list(self._items)

    def on(self, key: str, since: float = -math.inf) -> list[Received]:
        return [r for r in self.items if r.key == key and r.arrival > since]

    def decoded(self, key: str, msg_type: type[M], since: float = -math.inf) -> list[M]:
        """Every payload on ``key`` that arrived after ``since`` (monotonic), decoded; one that
        does not decode raises ``DecodeError`` and fails the test."""
        return [codec.decode(r.payload, msg_type, r.key) for r in self.on(key, since)]

    def wait_for(
        self, key: str, count: int = 1, timeout: float = 15.0, since: float = -math.inf
    ) -> list[Received]:
        """Wait until ``count`` samples on ``key`` arrived after ``since``; fail otherwise."""
        wait_until(lambda: len(self.on(key, since)) >= count, timeout)
        samples = self.on(key, since)
        assert len(samples) >= count, (
            f"{len(samples)} of {count} samples on {key!r} within {timeout:g} s "
            f"(keys seen: {sorted({r.key for r in self.items})})"
        )
        return samples


class Bus:
    """A plain peer session on a test's rendezvous: publish raw bytes, collect samples."""

    def __init__(self, endpoint: str) -> None:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("peer"))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        self.session = zenoh.open(conf)
        self._subscribers: list[zenoh.Subscriber] = []
        self._publishers: dict[str, zenoh.Publisher] = {}

    def collect(self, key_expr: str) -> Collector:
        collector = Collector()
        self._subscribers.append(self.session.declare_subscriber(key_expr, collector.add))
        return collector

    def publisher(self, key: str) -> zenoh.Publisher:
        if key not in self._publishers:
            self._publishers[key] = self.session.declare_publisher(key)
        return self._publishers[key]

    def put(self, key: str, payload: bytes) -> None:
        self.publisher(key).put(payload)

    def wait_subscribed(self, key: str, timeout: float = 10.0) -> None:
        """Wait until a subscriber matches ``key``: until then a put reaches nobody."""
        publisher = self.publisher(key)
        matched = wait_until(lambda: publisher.matching_status.matching, timeout)
        assert matched, f"no subscriber on {key!r} within {timeout:g} s"

    def alive(self, keys: Keys) -> set[str]:
        """Names of the services whose liveliness tokens are declared for ``keys``' drone."""
        replies = self.session.liveliness().get(keys.alive(), timeout=1.0)
        return {str(r.ok.key_expr).rsplit("/", 1)[1] for r in replies if r.ok is not None}

    def wait_alive(self, keys: Keys, names: set[str], timeout: float = 15.0) -> None:
        """Wait until every service in ``names`` has declared its liveliness token."""
        seen: set[str] = set()

        def ready() -> bool:
            nonlocal seen
            seen = self.alive(keys)
            return names <= seen

        assert wait_until(ready, timeout, 0.2), f"alive {sorted(seen)}, wanted {sorted(names)}"

    def close(self) -> None:
        for entity in [*self._subscribers, *self._publishers.values()]:
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()
        self.session.close()


# -- a sensor feed of the test's own -------------------------------------------------------
STEP_US = 20_000  # the test's sensor clock: one IMU and one range reading every 20 ms
ALTITUDE_M = 0.5


class Feed:
    """Publishes readings stamped on the test's own sensor clock, paced in real time."""

    def __init__(self, bus: Bus, keys: Keys, rng: random.Random) -> None:
        self.bus = bus
        self.keys = keys
        self.rng = rng
        self.utime = time.time_ns() // 1000
        self.seq = {"range": 0, "imu": 0}
        self.published: list[tuple[str, bytes]] = []  # (key, payload) of every put, in order

    def range_msg(self, utime: int, value: float | None = None) -> range_t:
        msg = range_t()
        msg.header.utime = utime
        msg.header.seq = self._next("range")
        msg.header.frame_id = "range_sensor"
        msg.range = ALTITUDE_M + self.rng.gauss(0.0, 0.01) if value is None else value
        msg.min_range, msg.max_range = 0.0, 3.0
        return msg

    def imu_msg(self, utime: int, accel_z: float | None = None) -> imu_t:
        msg = imu_t()
        msg.header.utime = utime
        msg.header.seq = self._next("imu")
        msg.header.frame_id = "body_z_up"
        msg.orientation = [1.0, 0.0, 0.0, 0.0]
        msg.angular_velocity = [0.0, 0.0, 0.0]
        accel = self.rng.gauss(0.0, 0.05) if accel_z is None else accel_z
        msg.linear_acceleration = [0.0, 0.0, accel]
        return msg

    def _next(self, stream: str) -> int:
        self.seq[stream] += 1
        return self.seq[stream]

    def put(self, msg: range_t | imu_t) -> None:
        key = self.keys.range if isinstance(msg, range_t) else self.keys.imu
        payload = encode(msg)
        self.bus.put(key, payload)
        self.published.append((key, payload))

    def steps(self, count: int, with_range: bool = True) -> None:
        """``count`` steps of good readings (IMU only when ``with_range`` is False)."""
        for _ in range(count):
            self.utime += STEP_US
            self.put(self.imu_msg(self.utime))
            if with_range:
                self.put(self.range_msg(self.utime + STEP_US // 4))
            time.sleep(STEP_US / 1e6)

    def until(self, condition: Callable[[], bool], timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, "no estimates: services not reached"
            self.steps(5)


# -- checks on estimates ---------------------------------------------------------------------
def state_arrays(msg: state_t) -> tuple[np.ndarray, np.ndarray]:
    """(mean, covariance) of a state_t as arrays."""
    return np.asarray(msg.mean, dtype=float), np.asarray(msg.covariance, dtype=float)


def is_finite_state(msg: state_t) -> bool:
    mean, cov = state_arrays(msg)
    return bool(np.all(np.isfinite(mean)) and np.all(np.isfinite(cov)))


def assert_sane_state(msg: state_t, n: int) -> None:
    """Finite mean and covariance of dimension ``n``; covariance symmetric PSD."""
    mean, cov = state_arrays(msg)
    assert msg.n == n and mean.shape == (n,) and cov.shape == (n, n), (msg.n, mean, cov)
    assert is_finite_state(msg), (mean, cov)
    assert np.allclose(cov, cov.T, rtol=0.0, atol=1e-12), cov
    scale = max(1.0, float(np.max(np.abs(cov))))
    assert float(np.min(np.linalg.eigvalsh(cov))) >= -1e-12 * scale, cov
