"""Finding, counting and killing what a sandboxed run started, from ``/proc``.

With a pid namespace the run is that namespace; without one it is the launcher's session and
descendants. CPU time is sampled here because bwrap, not the grader, reaps the submission.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys


def _proc_pids() -> list[int]:
    try:
        return [int(name) for name in os.listdir("/proc") if name.isdigit()]
    except OSError:
        return []


def _pid_ns(pid: int) -> str | None:
    try:
        return os.readlink(f"/proc/{pid}/ns/pid")
    except OSError:
        return None


def _stat_after_name(pid: int) -> list[bytes] | None:
    """The fields of ``/proc/PID/stat`` after the command's name (which may hold spaces and
    parentheses: it ends at the last ``)``), from the state on; None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            data = f.read()
    except OSError:
        return None
    return data[data.rfind(b")") + 2 :].split()


def _stat_fields(pid: int) -> tuple[int, int, int] | None:
    """(ppid, pgid, sid) of a process, or None when it is gone."""
    fields = _stat_after_name(pid)
    return None if fields is None else (int(fields[1]), int(fields[2]), int(fields[3]))


_CLOCK_TICK = os.sysconf("SC_CLK_TCK")


def _cpu_of(pid: int) -> float | None:
    """CPU seconds of a process and of the children it has reaped, or None when it is gone."""
    fields = _stat_after_name(pid)
    return None if fields is None else sum(int(v) for v in fields[11:15]) / _CLOCK_TICK


def _run_delay_of(pid: int) -> float | None:
    """Seconds the process's main thread has been ready to run but waiting for a CPU
    (``/proc/PID/schedstat``), or None when it is gone or the kernel does not say."""
    try:
        with open(f"/proc/{pid}/schedstat", "rb") as f:
            fields = f.read().split()
    except OSError:
        return None
    return int(fields[1]) / 1e9 if len(fields) >= 2 else None


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(p) for p in f.read().split()]
    except OSError:
        return [p for p in _proc_pids() if (_stat_fields(p) or (0,))[0] == pid]


class Processes:
    """Finds and kills everything a run started, for whichever isolation it uses.

    With a pid namespace, the sandbox is that namespace (identified through the launcher's
    child, its init): counting is by namespace and killing its init kills it all. Without one
    the sandbox is the launcher's session and descendants, as far as they can be found.
    """

    def __init__(self, leader: int, namespaced: bool, uid: int | None) -> None:
        self.leader = leader
        self.namespaced = namespaced
        self.uid = uid
        self.own_ns = _pid_ns(os.getpid())
        self.init: int | None = None
        self.ns: str | None = None
        self.cpu: dict[int, float] = {}
        self.waited: dict[int, float] = {}

    def _find_namespace(self) -> None:
        if self.ns is not None or not self.namespaced:
            return
        for child in _children(self.leader):
            ns = _pid_ns(child)
            if ns is not None and ns != self.own_ns:
                self.init, self.ns = child, ns
                return

    def members(self) -> list[int]:
        self._find_namespace()
        if self.ns is not None:
            return [p for p in _proc_pids() if _pid_ns(p) == self.ns]
        if self.namespaced:
            return [self.leader]
        stats = {p: _stat_fields(p) for p in _proc_pids()}
        found = {self.leader}
        for pid, fields in stats.items():
            if fields is not None and self.leader in (fields[1], fields[2]):
                found.add(pid)
        grew = True
        while grew:
            grew = False
            for pid, fields in stats.items():
                if fields is not None and pid not in found and fields[0] in found:
                    found.add(pid)
                    grew = True
        return sorted(found)

    def watch(self) -> int:
        """Count the submission's processes (the members, less the sandbox's own init) and
        sample their CPU time and how long they waited for a CPU.

        The samples stand in for ``wait4``'s accounting where a launcher does not reap its
        children itself (bwrap), so a child killed at the hard CPU limit still reads as
        having used its CPU; they are at most one watchdog period old.
        """
        members = self.members()
        for pid in members:
            used = _cpu_of(pid)
            if used is not None and pid != self.init:
                self.cpu[pid] = max(used, self.cpu.get(pid, 0.0))
            waited = _run_delay_of(pid)
            if waited is not None and pid != self.init:
                self.waited[pid] = max(waited, self.waited.get(pid, 0.0))
        return len(members) - (self.init in members)

    def cpu_seconds(self) -> float:
        return sum(self.cpu.values())

    def cpu_wait_seconds(self) -> float:
        """How long the run's processes have waited for a CPU, as last watched: time a busy
        machine took from them, which the wall clock does not charge (see ``supervise``)."""
        return sum(self.waited.values())

    def kill(self) -> None:
        self._find_namespace()
        targets = [] if self.ns is not None else self.members()
        if self.init is not None:
            targets.append(self.init)
        for pid in targets:
            _signal(pid, signal.SIGKILL)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.leader, signal.SIGKILL)
        if self.uid is not None and not self.namespaced:
            # kill(-1) as the run's own uid reaches every process it still has, wherever
            subprocess.run(
                [sys.executable, "-I", "-c", "import os; os.kill(-1, 9)"],
                user=self.uid,
                group=self.uid,
                extra_groups=[],
                env={},
                capture_output=True,
                timeout=10,
                check=False,
            )


def _signal(pid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.kill(pid, sig)


class Tenant(Processes):
    """The processes of one run inside a sandbox that outlives it (a zygote's): the members of
    its pid namespace other than the sandbox's own (``spare``: init and the zygote), which are
    neither counted, charged nor killed."""

    def __init__(self, ns: str, spare: set[int]) -> None:
        super().__init__(leader=-1, namespaced=True, uid=None)
        self.ns = ns
        self.spare = spare

    def members(self) -> list[int]:
        return [p for p in _proc_pids() if p not in self.spare and _pid_ns(p) == self.ns]

    def kill(self) -> None:
        for pid in self.members():
            _signal(pid, signal.SIGKILL)


def namespace_of(leader: int) -> tuple[str, set[int]]:
    """The pid namespace a launcher (bwrap) made, and its members (host pids) as they are now;
    SandboxError when it has none yet."""
    from pidrone.grader.sandbox.isolation import SandboxError

    found = Processes(leader, namespaced=True, uid=None)
    members = found.members()
    if found.ns is None:
        raise SandboxError("the sandbox has no pid namespace of its own")
    return found.ns, set(members)
