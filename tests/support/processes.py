"""Subprocesses of a test, with their stdout and stderr in files, the checks on their logs, and
``/proc`` lookups of a process tree. The ``procs`` fixture of ``tests/conftest.py`` builds on them.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.support.waiting import wait_until

CLI = [sys.executable, "-m", "pidrone.services.tools.cli"]
# A service stops in well under a second; on two cores running the suite three files at a time
# a process can wait seconds for a CPU. A real hang lasts forever, and ``stacks`` says where.
STOP_TIMEOUT_S = 15.0
RUNNING_LINE = "running on drone"
# What a clean log never contains: an ERROR record or a Python traceback.
BAD_LOG = re.compile(r"\bERROR\b|Traceback")


def bad_log_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if BAD_LOG.search(line)]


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
            pytest.fail(f"did not exit within {timeout:g} s: {self.describe()}{self.stacks()}")

    def stacks(self) -> str:
        """Every thread's stack, Python and native, of a process that hangs (py-spy)."""
        spy = shutil.which("py-spy", path=str(Path(sys.executable).parent))
        if spy is None or not self.alive():
            return ""
        try:
            dump = subprocess.run(
                [spy, "dump", "--native", "--pid", str(self.pid)],
                capture_output=True,
                text=True,
                timeout=30,
            )
        except subprocess.TimeoutExpired:
            return "\n--- py-spy dump timed out ---"
        return f"\n--- py-spy dump ---\n{dump.stdout[-8000:]}{dump.stderr[-2000:]}"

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
