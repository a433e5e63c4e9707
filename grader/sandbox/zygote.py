"""Warm starts for sandboxed runs: a zygote imports numpy and FilterPy once and forks a fresh,
freshly confined worker for each run.

A run in a process of its own pays the interpreter's start and about 1.2 s of imports (numpy,
and scipy through filterpy) before the submission's first line; a grade is one run, so a
batch paid that once per submission. A zygote is the same child program
(:mod:`pidrone.grader.sandbox.child`, started with ``"serve"``) in a bubblewrap sandbox of its
own, with the mount plan a single run gets but a scratch *root* bound where one run's scratch folder
would be. Each run then is a worker forked from it, in a scratch folder of its own under that
root; the worker lives exactly the life of a run in its own process (see ``child._work``).

What keeps one submission from another, and from the zygote:

* one run at a time per zygote; after it, every process it left is killed (the pid namespace
  must hold only init and the zygote again, or the zygote is thrown away) and its scratch
  folder removed;
* each worker confines itself after the fork exactly as a single run does (limits, its own
  uid when the grader is root, no capabilities, seccomp, no sockets) and in a Landlock domain
  of its own: it reads only the interpreter, the system and the child-side packages, writes
  only its own scratch folder, and (Landlock ABI 6) can signal nothing outside its domain, so
  neither the zygote nor init, and nothing a previous run left behind survives to be read;
* the zygote is undumpable (no ptrace, no ``/proc/pid/mem`` by its uid), never imports a
  submission, and a worker keeps no descriptor of the control socket.

Zygotes are used only in ``bwrap`` mode with Landlock ABI 6 or later, and not when
``PIDRONE_ZYGOTE=0``; elsewhere every run starts a process of its own, as before. They are
kept per set of covered folders, at most one per concurrent run, and die with the grader.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import logging
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

from pidrone.grader.sandbox.isolation import (
    SandboxError,
    bwrap_mounts,
    bwrap_prefix,
    child_env,
    needed_paths,
)
from pidrone.grader.sandbox.processes import Tenant, namespace_of
from pidrone.grader.sandbox.scratch import remove_tree

log = logging.getLogger("pidrone.grader")

ZYGOTE_ENV = "PIDRONE_ZYGOTE"
LANDLOCK_ABI = 6  # signal scoping: a worker cannot signal the zygote or init
_READY_S = 60.0  # the zygote's own start (imports included)
_REPORT_S = 10.0  # from a killed worker to the zygote's report of it
_SETTLE_S = 2.0  # for a run's last processes to be gone
_RUNS_PER_ZYGOTE = 500  # then it is replaced, so nothing accumulates in one forever
MAX_IDLE = 4  # idle zygotes kept in all (each holds an interpreter with numpy and scipy)
_CHILD_CODE = "from pidrone.grader.sandbox.child import main; main()"


def enabled(mode: str) -> bool:
    """Whether runs in ``mode`` are forked from a zygote here."""
    if mode != "bwrap" or os.environ.get(ZYGOTE_ENV, "1").strip() == "0":
        return False
    from pidrone.grader.sandbox import confine as sandbox_confine

    return sandbox_confine.landlock_abi() >= LANDLOCK_ABI


class Zygote:
    """One warm, confined interpreter in a bubblewrap sandbox, forking one worker at a time."""

    def __init__(self, hidden: list[Path], with_uid: bool) -> None:
        self.root = Path(tempfile.mkdtemp(prefix="pidrone-zygote-")).resolve()
        self.root.chmod(0o711)  # a run's own uid must cross it to reach its scratch folder
        self.runs = 0
        self.returned = time.monotonic()  # when it last went back to the pool
        self.alive = True
        self._stderr = tempfile.TemporaryFile()  # noqa: SIM115 (closed with the zygote)
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.control = ours
        prefix = list(bwrap_prefix() or ())
        if os.geteuid() == 0:
            prefix += ["--cap-drop", "ALL"]
            if with_uid:
                prefix += ["--cap-add", "CAP_SETUID", "--cap-add", "CAP_SETGID"]
        config = json.dumps({"serve": True, "control_fd": theirs.fileno()})
        cmd = [*prefix, *bwrap_mounts(needed_paths(), hidden, self.root)]
        cmd += ["--chdir", str(self.root), "--"]
        cmd += [sys.executable, "-I", "-B", "-c", _CHILD_CODE, config]
        try:
            self.proc = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=self._stderr,
                pass_fds=(theirs.fileno(),),
                cwd=self.root,
                env=child_env(self.root),
                start_new_session=True,
            )
        except OSError as exc:
            self._cleanup()
            raise SandboxError(f"the zygote could not start: {exc}") from exc
        finally:
            theirs.close()
        try:
            self._await_ready()
            self.ns, self.spare = namespace_of(self.proc.pid)
        except SandboxError:
            self.discard()
            raise

    def _await_ready(self) -> None:
        ready, _, _ = select.select([self.control], [], [], _READY_S)
        message = self.control.recv(4096) if ready else b""
        try:
            said = json.loads(message) if message else {}
        except ValueError:
            said = {"failed": repr(message[:200])}
        if said.get("ready") is not True:
            self._stderr.seek(0)
            stderr = self._stderr.read()[-1000:].decode(errors="replace").strip()
            why = said.get("failed") or ("no answer in time" if not ready else "it ended")
            raise SandboxError(f"the zygote did not start ({why}): {stderr}")

    def usable(self) -> bool:
        return self.alive and self.proc.poll() is None and self.runs < _RUNS_PER_ZYGOTE

    def new_scratch(self) -> Path:
        """An empty folder for the next run, inside the zygote's scratch root."""
        return Path(tempfile.mkdtemp(prefix="run-", dir=self.root))

    def tenant(self) -> Tenant:
        """The processes of the run in progress: the namespace less init and the zygote."""
        return Tenant(self.ns, self.spare)

    def launch(self, config: dict[str, Any]) -> tuple[ZygoteRun, int]:
        """Ask for a worker running ``config``; returns the run and our end of its result
        pipe."""
        stdin, stdout, stderr, answer = (os.pipe2(os.O_CLOEXEC) for _ in range(4))
        theirs = [stdin[0], stdout[1], stderr[1], answer[1]]
        try:
            socket.send_fds(self.control, [json.dumps(config).encode()], theirs)
        except OSError as exc:
            for fd in (stdin[1], stdout[0], stderr[0], answer[0]):
                os.close(fd)
            self.discard()
            raise SandboxError(f"the zygote did not take the run: {exc}") from exc
        finally:
            for fd in theirs:
                os.close(fd)
        self.runs += 1
        return ZygoteRun(self, stdin[1], stdout[0], stderr[0]), answer[0]

    def settle(self, tenant: Tenant) -> None:
        """Kill whatever the last run left; a zygote whose namespace will not empty is not
        used again."""
        deadline = time.monotonic() + _SETTLE_S
        while tenant.members():
            tenant.kill()
            if time.monotonic() > deadline:
                log.warning("a run's processes outlived it in the zygote; starting a new one")
                self.discard()
                return
            time.sleep(0.01)

    def discard(self) -> None:
        """Kill the sandbox (init's death ends its whole pid namespace) and forget it."""
        self.alive = False
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        for pid in self.spare if hasattr(self, "spare") else ():
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=5)
        self._cleanup()

    def _cleanup(self) -> None:
        self.control.close()
        self._stderr.close()
        remove_tree(self.root)


class ZygoteRun:
    """A worker of a zygote as :func:`pidrone.grader.sandbox.supervision.supervise` sees a run: its
    pipes, and its end as the zygote reports it on the control socket."""

    def __init__(self, zygote: Zygote, stdin: int, stdout: int, stderr: int) -> None:
        self.zygote = zygote
        self.stdin, self.stdout, self.stderr = stdin, stdout, stderr
        self.exit_fd: int | None = zygote.control.fileno()
        self._stdin_open = True

    def close_stdin(self) -> None:
        if self._stdin_open:
            os.close(self.stdin)
            self._stdin_open = False

    def poll(self) -> tuple[int, float] | None:
        try:
            message = self.zygote.control.recv(4096, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return None
        except OSError:
            message = b""
        return self._ended(message)

    def reap(self) -> tuple[int, float]:
        ready, _, _ = select.select([self.zygote.control], [], [], _REPORT_S)
        try:
            message = self.zygote.control.recv(4096) if ready else b""
        except OSError:
            message = b""
        return self._ended(message)

    def _ended(self, message: bytes) -> tuple[int, float]:
        try:
            report = json.loads(message)
            return int(report["exit"]), float(report["cpu"])
        except (ValueError, KeyError, TypeError):
            # no report: the zygote is gone, and its namespace, the worker included, with it
            self.zygote.discard()
            return 128 + signal.SIGKILL, 0.0

    def release(self) -> None:
        self.close_stdin()
        for fd in (self.stdout, self.stderr):
            os.close(fd)
        self.exit_fd = None


Key = tuple[tuple[str, ...], bool]
_idle: dict[Key, list[Zygote]] = {}
_starting: dict[Key, Future[Zygote]] = {}
_lock = threading.Lock()
_broken: list[str] = []  # why zygotes cannot start here, once known
# Every zygote is started from this one thread: bwrap's --die-with-parent follows the thread
# that started it, and a batch's worker threads end with the batch.
_starter = ThreadPoolExecutor(max_workers=1, thread_name_prefix="zygote-starter")


def _key(hidden: list[Path], with_uid: bool) -> Key:
    return tuple(str(p) for p in hidden), with_uid


def warm_up(hidden: list[Path], with_uid: bool) -> None:
    """Start a zygote for these covers in the background unless one is idle or starting, so
    that its imports overlap whatever the grader does before its first run."""
    key = _key(hidden, with_uid)
    with _lock:
        if not _broken and not _idle.get(key) and key not in _starting:
            _starting[key] = _starter.submit(Zygote, hidden, with_uid)


@contextlib.contextmanager
def borrowed(hidden: list[Path], with_uid: bool) -> Iterator[Zygote | None]:
    """An idle zygote for this set of covers (started if there is none), returned to the pool
    afterwards if it is still sound; None where zygotes cannot start here (said once)."""
    key = _key(hidden, with_uid)
    zygote: Zygote | None = None
    with _lock:
        pool = _idle.setdefault(key, [])
        while pool and zygote is None:
            candidate = pool.pop()
            if candidate.usable():
                zygote = candidate
            else:
                candidate.discard()
        starting = None if zygote is not None else _starting.pop(key, None)
        if zygote is None and starting is None and not _broken:
            starting = _starter.submit(Zygote, hidden, with_uid)
    if zygote is None and starting is not None:
        try:
            zygote = starting.result()
        except Exception as exc:  # any failure to start means: every run starts alone
            with _lock:
                if not _broken:
                    log.warning("runs start one process each: %s", exc)
                _broken.append(str(exc))
    if zygote is None:
        yield None
        return
    try:
        yield zygote
    finally:
        surplus: list[Zygote] = []
        if zygote.usable():
            zygote.returned = time.monotonic()
            with _lock:
                _idle.setdefault(key, []).append(zygote)
                surplus = _surplus()
        elif zygote.alive:
            zygote.discard()
        for extra in surplus:
            extra.discard()


def _surplus() -> list[Zygote]:
    """Idle zygotes beyond ``MAX_IDLE``, taken out of the pool (under ``_lock``): the oldest
    first, so that sets of covers no longer asked for (an earlier batch's) do not pile up."""
    idle = sorted((z for pool in _idle.values() for z in pool), key=lambda z: z.returned)
    extra = idle[: max(0, len(idle) - MAX_IDLE)]
    for pool in _idle.values():
        pool[:] = [z for z in pool if z not in extra]
    return extra


def idle_pids() -> set[int]:
    """Host pids of the idle zygotes' own processes (bwrap, init, the zygote): what a search
    for processes a run left behind must not count (anything else in their namespaces is)."""
    with _lock:
        zygotes = [z for pool in _idle.values() for z in pool]
    return {pid for z in zygotes for pid in (z.proc.pid, *z.spare)}


@atexit.register
def shutdown() -> None:
    """Stop every idle zygote (they would die with this process anyway: --die-with-parent)."""
    with _lock:
        zygotes = [z for pool in _idle.values() for z in pool]
        starting = list(_starting.values())
        _idle.clear()
        _starting.clear()
    for future in starting:
        with contextlib.suppress(SandboxError):
            zygotes.append(future.result())
    for zygote in zygotes:
        zygote.discard()
