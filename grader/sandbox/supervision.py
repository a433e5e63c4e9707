"""Watching one sandboxed run: feed its stdin, drain its pipes, keep its clocks, reap it.

One selector loop does all of it, so nothing is left running when it returns. A run is
anything :class:`Launched`: a process of its own (:class:`PopenChild`) or a worker forked by
a zygote (:class:`pidrone.grader.sandbox.zygote.ZygoteRun`).
"""

from __future__ import annotations

import math
import os
import selectors
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from pidrone.grader.sandbox.processes import Processes

if TYPE_CHECKING:
    import resource

    from pidrone.grader.sandbox.run import SandboxLimits

_WATCHDOG_S = 0.05
_EXIT_GRACE_S = 1.0
# A wall clock is stretched by the time the run waited for a CPU (a busy machine's doing, not
# the submission's), by at most this many times its own length: a wait that never ends (sleep,
# a lock) is still ended on time, a busy loop by the CPU limit or, on a machine so busy that it
# waits too, by twice the limit at most (an honest replay needs an eighth of its limit in CPU:
# it still finishes at a sixteenth of a core; a hang in a loaded test suite costs twice, not
# three times, its limit).
WAIT_CREDIT_CAP = 1.0


class Launched(Protocol):
    """A started run as the supervisor sees it: our ends of its three standard pipes, and
    how to learn that it ended (``(exit code, CPU seconds)``; a signal as 128 + its number
    where a launcher reports it so)."""

    stdin: int
    stdout: int
    stderr: int
    exit_fd: int | None  # readable when the run may have ended

    def close_stdin(self) -> None: ...

    def poll(self) -> tuple[int, float] | None: ...

    def reap(self) -> tuple[int, float]: ...

    def release(self) -> None: ...


class PopenChild:
    """A run that is a process of its own: we reap it, with ``wait4``'s accounting."""

    def __init__(self, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stdin and proc.stdout and proc.stderr
        self.proc = proc
        self.stdin = proc.stdin.fileno()
        self.stdout = proc.stdout.fileno()
        self.stderr = proc.stderr.fileno()
        try:
            self.exit_fd: int | None = os.pidfd_open(proc.pid)
        except (AttributeError, OSError):
            self.exit_fd = None

    def close_stdin(self) -> None:
        assert self.proc.stdin
        self.proc.stdin.close()

    def poll(self) -> tuple[int, float] | None:
        pid, status, usage = os.wait4(self.proc.pid, os.WNOHANG)
        return self._ended(status, usage) if pid else None

    def reap(self) -> tuple[int, float]:
        _, status, usage = os.wait4(self.proc.pid, 0)
        return self._ended(status, usage)

    def _ended(self, status: int, usage: resource.struct_rusage) -> tuple[int, float]:
        self.proc.returncode = os.waitstatus_to_exitcode(status)
        return self.proc.returncode, usage.ru_utime + usage.ru_stime

    def release(self) -> None:
        if self.exit_fd is not None:
            os.close(self.exit_fd)
            self.exit_fd = None
        for stream in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()


class Tail:
    """The last ``cap`` bytes of a stream, and how many came in all."""

    def __init__(self, cap: int) -> None:
        self.cap = cap
        self.data = bytearray()
        self.total = 0

    def add(self, chunk: bytes) -> None:
        self.total += len(chunk)
        self.data += chunk
        if len(self.data) > 2 * self.cap:
            del self.data[: len(self.data) - self.cap]

    def text(self) -> str:
        kept = bytes(self.data[-self.cap :]) if self.cap > 0 else b""
        dropped = self.total - len(kept)
        prefix = f"[... {dropped} earlier bytes discarded ...]\n" if dropped else ""
        return prefix + kept.decode("utf-8", "replace")


@dataclass
class Run:
    """Raw facts of a finished child, before they are judged into an outcome."""

    returncode: int
    cpu_s: float
    elapsed_s: float
    submission_s: float | None  # from the confinement line to the end
    killed: str | None
    head: bytes | None  # the child's confinement line, None if it never came
    loaded: bool  # the child said the submission's file was imported
    limit_s: float  # the wall-clock limit that was in force at the end
    answer: bytes
    answer_too_large: bool
    stdout: Tail
    stderr: Tail


def supervise(
    child: Launched,
    answer_fd: int,
    params: bytes,
    limits: SandboxLimits,
    processes: Processes,
    started: float,
    loaded_line: bytes,
    on_part: Callable[[int], None] | None = None,
) -> Run:
    """Feed stdin, drain every pipe, watch the clock and the process count, reap the child.
    ``on_part`` hears the number of parts done each time a part of a batch reports.

    One selector loop does all of it, so nothing is left running when it returns: no reader
    thread to join, no pipe the child could block on, whatever the child writes.
    """
    stdout, stderr = Tail(limits.output_bytes), Tail(limits.output_bytes)
    head: bytes | None = None
    head_at: float | None = None
    loaded = False
    answer = bytearray()
    too_large = False
    sel = selectors.DefaultSelector()
    for fd in (child.stdin, child.stdout, child.stderr, answer_fd):
        os.set_blocking(fd, False)
    sel.register(child.stdout, selectors.EVENT_READ, "stdout")
    sel.register(child.stderr, selectors.EVENT_READ, "stderr")
    sel.register(answer_fd, selectors.EVENT_READ, "answer")
    if params:
        sel.register(child.stdin, selectors.EVENT_WRITE, "stdin")
    else:
        child.close_stdin()
    pending = memoryview(params)
    if child.exit_fd is not None:
        sel.register(child.exit_fd, selectors.EVENT_READ, "exit")

    deadline = started + limits.startup_s  # until the submission starts, then wall_s
    total_deadline = math.inf
    limit_s = limits.wall_s
    parts_done, scanned = 0, 0

    waited_base, credit = 0.0, 0.0  # CPU wait when the deadline was set; the credit it gave

    def part_deadline(now: float) -> float:
        """The deadline once ``parts_done`` parts have reported: the next part's own wall
        clock, within the whole run's."""
        nonlocal limit_s, waited_base, credit
        waited_base, credit = processes.cpu_wait_seconds(), 0.0
        if parts_done < len(limits.part_wall_s):
            own = now + limits.part_wall_s[parts_done]
            if own < total_deadline:
                limit_s = limits.part_wall_s[parts_done]
                return own
        limit_s = limits.wall_s
        return total_deadline

    killed: str | None = None
    killed_at = 0.0
    exited_at: float | None = None
    returncode, cpu = 0, 0.0
    next_watch = time.monotonic()
    readers = {"stdout", "stderr", "answer"}
    try:
        while True:
            now = time.monotonic()
            if exited_at is None:
                ended = child.poll()
                if ended is not None:
                    exited_at = now
                    returncode, cpu = ended
                    if child.exit_fd is not None:
                        sel.unregister(child.exit_fd)
            if exited_at is not None:
                if not readers & {key.data for key in sel.get_map().values()}:
                    break
                if now > exited_at + _EXIT_GRACE_S:
                    processes.kill()  # something the child left behind still holds a pipe
                    if now > exited_at + 2 * _EXIT_GRACE_S:
                        break
            elif killed is None and now >= deadline + credit:
                processes.watch()  # a fresh count of the time it waited for a CPU
                waited = processes.cpu_wait_seconds() - waited_base
                credit = min(waited, WAIT_CREDIT_CAP * limits.wall_s)
                if now >= deadline + credit:
                    killed, killed_at = ("timeout" if head is not None else "startup"), now
                    processes.kill()
            elif killed is None and now >= next_watch:
                next_watch = now + _WATCHDOG_S
                if processes.watch() > limits.max_procs:
                    killed, killed_at = "procs", now
                    processes.kill()
            elif killed is not None and now > killed_at + 1.0:
                processes.kill()  # repeat: a kill can race a fork
                killed_at = now
            wait = _WATCHDOG_S if exited_at is None else 0.1
            if exited_at is None and killed is None:
                wait = max(0.0, min(wait, deadline + credit - now))
            for key, _ in sel.select(wait):
                name = key.data
                if name == "exit":
                    continue
                if name == "stdin":
                    try:
                        sent = os.write(key.fd, pending[:65536])
                        pending = pending[sent:]
                    except BlockingIOError:
                        continue
                    except OSError:
                        pending = pending[:0]
                    if not pending:
                        sel.unregister(key.fd)
                        child.close_stdin()
                    continue
                try:
                    chunk = os.read(key.fd, 1 << 16)
                except BlockingIOError:
                    continue
                except OSError:
                    chunk = b""
                if not chunk:
                    sel.unregister(key.fd)
                elif name == "stdout":
                    stdout.add(chunk)
                elif name == "stderr":
                    stderr.add(chunk)
                elif not too_large:
                    answer += chunk
                    if head is None and b"\n" in answer:
                        cut = answer.index(b"\n")
                        head = bytes(answer[:cut])
                        del answer[: cut + 1]
                        head_at = time.monotonic()
                        total_deadline = head_at + limits.wall_s
                        deadline = part_deadline(head_at)
                    if head is not None and not loaded and answer.startswith(loaded_line):
                        loaded = True
                        del answer[: len(loaded_line)]
                        deadline = part_deadline(time.monotonic())  # the import is not part 0's
                    if loaded and limits.part_wall_s:
                        done = answer.count(b"\n", scanned)
                        scanned = len(answer)
                        if done:
                            parts_done += done
                            deadline = part_deadline(time.monotonic())
                            if on_part is not None:
                                on_part(parts_done)
                    if len(answer) > limits.result_bytes or (
                        head is None and len(answer) > 1 << 16
                    ):
                        too_large = True
                        answer.clear()
    finally:
        if exited_at is None:
            processes.kill()
            returncode, cpu = child.reap()
            exited_at = time.monotonic()
        sel.close()
        child.release()
        os.close(answer_fd)
    return Run(
        returncode=returncode,
        cpu_s=max(cpu, processes.cpu_seconds()),
        elapsed_s=exited_at - started,
        submission_s=None if head_at is None else exited_at - head_at,
        killed=killed,
        head=head,
        loaded=loaded,
        limit_s=limit_s,
        answer=bytes(answer),
        answer_too_large=too_large,
        stdout=stdout,
        stderr=stderr,
    )
