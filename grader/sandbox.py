"""Run one grader task against one untrusted submission in a confined child process.

:func:`run_task` copies the submission to a scratch folder, starts
:mod:`pidrone.grader.child` there under the strongest isolation the machine offers, feeds it
the task's parameters, collects its answer and returns a :class:`SandboxOutcome`: raw data and
a status, never a score. Whatever the submission does (crash, hang, exit, fork bomb, memory
bomb, flood of output, writes, sockets, signals) ends as an outcome; the grader itself is
never blocked, killed or written to.

Isolation modes
---------------
Chosen by ``run_task(isolation=...)``, else the ``PIDRONE_SANDBOX`` environment variable,
else ``auto`` (the first that works, in this order):

``bwrap`` (bubblewrap installed)
    New pid, network, ipc and uts namespaces; ``/`` bound read-only; fresh tmpfs over ``/tmp``,
    ``/var/tmp`` and ``/run``; the scratch copy bound read-write (the only writable place);
    tmpfs over the grader's home, the project checkout (so ``solutions/``, ``grader/``, tests
    and the git history cannot be read), the original submission and the folders given as
    ``hide``, with only what the child needs bound back read-only: the interpreter, the
    virtualenv, ``interfaces/``, ``services/`` and the child-side files of ``grader/`` listed
    in ``pidrone.grader.child.CHILD_FILES``. ``--new-session``, ``--die-with-parent``, and no
    capabilities. As root the child then becomes a fresh,
    run-specific uid, so ``RLIMIT_NPROC`` caps exactly this run's processes and file
    permissions apply (``/etc/shadow`` is unreadable even before Landlock).
``unshare`` (util-linux, no bubblewrap)
    New pid (with its own ``/proc``), network, ipc, uts and mount namespaces; ``--map-root-user``
    when not root. The file system is the host's: what keeps the submission from writing
    outside the scratch folder, and from reading the grader, the solutions or ``/etc/shadow``,
    is Landlock (below). **Without Landlock this mode does not hide the grader's files or the
    reference solution**; it is then offered only to a root grader whose interpreter other
    users can read, so the run gets its own uid, and that uid can still write where everybody
    may (``/tmp``, ``/dev/shm``).
``plain`` (last resort)
    No namespaces: a new session, killed as a process group and by a search of the
    descendants; everything else as ``unshare``. A daemon that left the session would escape
    that kill, so here the submission may not create processes at all (seccomp), unless the
    run has its own uid, whose every process is killed at the end.

The two fallbacks are offered only where something other than a private mount tree keeps the
submission off the grader's and the project's files: a uid switch (root, and an interpreter
other users may read) or Landlock (for ``plain``, Landlock ABI 6 or later, whose signal
scoping stands in for the pid namespace). Otherwise :func:`choose_isolation` raises
SandboxError: install bubblewrap. Linux only.

In every mode the child (see :mod:`pidrone.grader.sandbox_confine`), before it imports the
submission, sets soft and hard limits (CPU, address space, file size, open files, no core
dumps, ``RLIMIT_NPROC`` where it counts), drops every capability, sets ``no_new_privs``, refuses
``socket(2)`` and, where ``RLIMIT_NPROC`` cannot count (a root uid is exempt), the creation of
processes with seccomp; applies Landlock where the kernel has it (read only the interpreter,
libraries and the child-side pidrone packages; write only the scratch folder; no ``execve``,
no TCP, no signals or ptrace outside the sandbox); and replaces Python's socket constructors.
It runs ``python -I -B`` with a minimal environment (no ``PYTHON*``; ``HOME`` and ``TMPDIR``
are the scratch folder; one BLAS thread), its working directory the scratch copy. The answer
comes on a dedicated pipe, not stdout; stdout and stderr are drained as they come (only the
last ``output_bytes`` of each are kept), so flooding them never blocks the child. At the wall
limit, or when a watchdog counts more than ``max_procs`` processes, the whole sandbox (session,
process group and pid namespace) is killed with SIGKILL.

Not covered: disk use inside the scratch folder is bounded per file (``RLIMIT_FSIZE``) and by
the wall clock, not in total; memory is bounded per process (``RLIMIT_AS``), so the total of a
run is at most ``max_procs`` times that; and a task's result is computed in a process the
submission controls, so it is the submission's claim, to be checked against reference values
computed in the grader.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
import selectors
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

ISOLATION_ENV = "PIDRONE_SANDBOX"
ISOLATION_MODES = ("bwrap", "unshare", "plain")
STATUSES = ("ok", "timeout", "cpu", "memory", "crashed", "exited", "bad_result", "error")
# Statuses the child's envelope may carry.
_CHILD_STATUSES = {"ok", "error", "memory", "exited", "bad_result"}
# Never copied into the scratch folder: history and caches are not part of a submission.
_SKIP_NAMES = {".git", "__pycache__", ".venv", ".mypy_cache", ".pytest_cache"}
_WATCHDOG_S = 0.05
_EXIT_GRACE_S = 1.0
_TMPFS_BYTES = 4 << 20
_CHILD_CODE = "from pidrone.grader.child import main; main()"


@dataclass(frozen=True)
class SandboxLimits:
    """Limits of one run. The defaults suit the 2D UKF tasks with a wide margin.

    ``memory_mb`` is address space (``RLIMIT_AS``), not resident memory: the child with numpy,
    scipy (through filterpy), the Zenoh bindings and the Node runtime imported and one BLAS
    thread maps 274 MB when the submission's import starts and 275 MB once the reference
    solution is built and has run (VmPeak, Python 3.11, x86_64; with a BLAS thread per core it
    would be more, hence one), so 1024 MB leaves about 750 MB to the submission. ``wall_s``
    and ``cpu_s`` are the submission's own: the wall clock starts when the child, confined,
    imports the submission (the child's own start has ``startup_s``, and missing that is the
    grader's failure, a SandboxError), and the CPU the child used for its imports is added to
    the CPU limit.
    ``max_procs`` counts the submission's processes (``RLIMIT_NPROC``, where it is in force,
    counts its threads too): a few are plenty, fork bombs stop there. ``file_mb`` caps each
    file written in the scratch folder, ``submission_bytes`` the copy.
    """

    wall_s: float = 20.0
    cpu_s: float = 15.0
    memory_mb: int = 1024
    output_bytes: int = 64_000
    result_bytes: int = 4_000_000
    max_procs: int = 32
    startup_s: float = 60.0
    file_mb: int = 64
    open_files: int = 256
    submission_bytes: int = 50_000_000
    # For a run of several parts (the ``batch`` task): the wall clock of each part, which
    # restarts when the child reports the one before done; ``wall_s`` bounds the whole.
    part_wall_s: tuple[float, ...] = ()


@dataclass
class SandboxOutcome:
    """What one run produced: a status from ``STATUSES``, the task's raw result (``ok`` only)
    and the evidence a person needs to see why (detail, the tails of stdout and stderr).

    ``elapsed_s`` runs from the child's start to its end, its own start-up included, and
    ``submission_s`` from the moment it was confined (when ``wall_s`` starts) to its end;
    ``isolation`` says which mode and which of the child's layers were in force. ``loaded``
    says the submission's file was imported: a failed run without it failed while loading the
    file, not in its task (the child's claim, like the result).
    """

    status: str
    result: Any | None
    detail: str
    stdout_tail: str
    stderr_tail: str
    elapsed_s: float
    isolation: str = ""
    loaded: bool = False
    submission_s: float | None = None  # None when the child never got as far as confined
    # The answers of the parts the child reported done, in order (a batch's, whatever became
    # of the run: after a hang or a crash they are what the earlier parts gave).
    parts: tuple[dict[str, Any], ...] = ()


class SandboxError(RuntimeError):
    """The sandbox itself could not be set up (never a verdict on the submission): grading
    without confinement must not happen silently."""


# -- choosing the isolation ---------------------------------------------------------------
def _run_probe(cmd: list[str]) -> tuple[bool, str]:
    """Whether ``cmd`` succeeds, and what it printed on stderr when it did not."""
    try:
        done = subprocess.run(
            cmd, stdin=subprocess.DEVNULL, capture_output=True, timeout=10, check=False
        )
    except (OSError, subprocess.SubprocessError) as exc:
        return False, str(exc)
    return done.returncode == 0, "" if done.returncode == 0 else done.stderr.decode(
        errors="replace"
    )


def _works(cmd: list[str]) -> bool:
    return _run_probe(cmd)[0]


@cache
def _bwrap_prefix() -> tuple[str, ...] | None:
    """bwrap's namespace options, or None where bubblewrap is missing or cannot run."""
    bwrap = shutil.which("bwrap")
    if bwrap is None:
        return None
    prefix = _bwrap_options(bwrap)
    return prefix if _bwrap_probe(prefix)[0] else None


def _bwrap_options(bwrap: str) -> tuple[str, ...]:
    return (
        bwrap,
        "--die-with-parent",
        "--new-session",
        "--unshare-pid",
        "--unshare-net",
        "--unshare-ipc",
        "--unshare-uts",
        "--unshare-cgroup-try",
    )


@cache
def _bwrap_probe(prefix: tuple[str, ...]) -> tuple[bool, str]:
    probe = [*prefix, "--ro-bind", "/", "/", "--dev", "/dev", "--proc", "/proc"]
    probe += ["--size", str(_TMPFS_BYTES), "--tmpfs", "/tmp", "true"]
    return _run_probe(probe)


# Ubuntu 24.04 (and so GitHub's ubuntu-latest runners) restricts unprivileged user namespaces
# with AppArmor; bubblewrap then fails with "setting up uid map: Permission denied".
USERNS_SYSCTL = "kernel.apparmor_restrict_unprivileged_userns"
_USERNS_REFUSED = ("uid map", "Permission denied", "Operation not permitted", "No permissions")


def bwrap_trouble() -> str:
    """Why bubblewrap, though installed, cannot run here, with what to do; '' when it runs
    or is not installed at all."""
    bwrap = shutil.which("bwrap")
    if bwrap is None or _bwrap_prefix() is not None:
        return ""
    _, stderr = _bwrap_probe(_bwrap_options(bwrap))
    said = next((line.strip() for line in stderr.splitlines() if line.strip()), "no message")
    if any(words in stderr for words in _USERNS_REFUSED):
        return (
            f"bubblewrap is installed but may not create user namespaces here ({said}); on "
            f"Ubuntu 24.04 AppArmor restricts them: run `sudo sysctl -w {USERNS_SYSCTL}=0` "
            "(the template's workflow does), or grade as root"
        )
    return f"bubblewrap is installed but does not run here ({said})"


@cache
def _unshare_prefix() -> tuple[str, ...] | None:
    """unshare's options, or None where namespaces are not available to us."""
    unshare = shutil.which("unshare")
    if unshare is None:
        return None
    options = ("--net", "--pid", "--fork", "--kill-child", "--mount-proc", "--ipc", "--uts")
    candidates = [(unshare, *options)] if os.geteuid() == 0 else []
    candidates.append((unshare, "--map-root-user", *options))
    for prefix in candidates:
        if _works([*prefix, "--", "true"]):
            return prefix
    return None


@cache
def _fallback_is_safe(mode: str) -> bool:
    """Whether ``unshare`` or ``plain`` can keep a submission in without bubblewrap.

    Without a private mount tree, what stops writes outside the scratch folder is either a
    uid switch (root, with an interpreter others may read) or Landlock; ``plain`` has no pid
    namespace either, so its Landlock must also scope signals (ABI 6), or ``kill(-1, 9)``
    would reach every process of the uid. Where neither holds the mode is not offered.
    """
    from pidrone.grader import sandbox_confine

    if _sandbox_uid(_needed_paths(), []) is not None:
        return True
    return sandbox_confine.landlock_abi() >= (6 if mode == "plain" else 1)


def available_isolation() -> list[str]:
    """The modes this machine supports safely, strongest first (may be empty)."""
    modes = ["bwrap"] if _bwrap_prefix() else []
    if _unshare_prefix() and _fallback_is_safe("unshare"):
        modes.append("unshare")
    if _fallback_is_safe("plain"):
        modes.append("plain")
    return modes


def choose_isolation(requested: str | None = None) -> str:
    """Resolve ``requested`` (or ``$PIDRONE_SANDBOX``, or ``auto``) to an available mode.

    Asking for a mode the machine cannot give raises SandboxError rather than quietly using a
    weaker one: a test or a grading run that asked for bubblewrap must not run without it.
    """
    wanted = (requested or os.environ.get(ISOLATION_ENV) or "auto").strip().lower()
    available = available_isolation()
    trouble = bwrap_trouble()
    if wanted == "auto":
        if not available:
            raise SandboxError(
                f"no safe isolation here: {trouble}"
                if trouble
                else "no safe isolation here: install bubblewrap, or use a kernel with Landlock"
            )
        return available[0]
    if wanted not in ISOLATION_MODES:
        raise SandboxError(f"unknown isolation {wanted!r}: use auto or one of {ISOLATION_MODES}")
    if wanted not in available:
        why = f"; {trouble}" if trouble and wanted == "bwrap" else ""
        raise SandboxError(f"isolation {wanted!r} is not available here (have: {available}){why}")
    return wanted


# -- what the child needs and what it must not see ------------------------------------------
def _grader_dir() -> Path:
    return Path(__file__).resolve().parent


def _project_root() -> Path | None:
    """The source checkout this package runs from, if it is one (editable install)."""
    root = _grader_dir().parent
    markers = ("pyproject.toml", ".git", "solutions")
    return root if any((root / marker).exists() for marker in markers) else None


def _needed_paths() -> list[Path]:
    """Paths the child reads: interpreter, virtualenv, the pidrone packages it imports."""
    import pidrone.interfaces
    import pidrone.services
    from pidrone.grader.child import CHILD_FILES

    paths = {Path(p) for p in (sys.prefix, sys.base_prefix, sys.exec_prefix, sys.base_exec_prefix)}
    paths.add(Path(sys.executable).resolve().parent)
    paths |= {Path(p) for p in (*pidrone.interfaces.__path__, *pidrone.services.__path__)}
    paths |= {_grader_dir() / name for name in CHILD_FILES}
    resolved = {p.resolve() for p in paths} | {p.absolute() for p in paths}
    return sorted(p for p in resolved if p.exists())


def _hidden_paths(submission_dir: Path, extra: Iterable[Path]) -> list[Path]:
    """Directories covered with an empty tmpfs in bwrap mode."""
    hidden = {_grader_dir(), submission_dir.resolve(), Path("/tmp"), Path("/run"), Path("/var/tmp")}
    root = _project_root()
    if root is not None:
        hidden.add(root)
    try:
        home = Path.home().resolve()
    except (RuntimeError, KeyError, OSError):  # no HOME and no passwd entry
        home = Path("/")
    if home != Path("/"):
        hidden.add(home)
    hidden |= {Path(p).resolve() for p in extra}
    system = {
        Path(p) for p in ("/", "/usr", "/etc", "/lib", "/lib64", "/bin", "/sbin", "/proc", "/dev")
    }
    return sorted(p for p in hidden if p.is_dir() and not p.is_symlink() and p not in system)


def _within(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def _others_can_use(path: Path, hidden: list[Path]) -> bool:
    """Whether an unprivileged uid could reach and read ``path`` (dirs need r-x, files r).

    In bwrap mode the ancestors that lie under a tmpfs cover are made by bwrap (mode 0755),
    so only the ones outside the covers count.
    """
    try:
        mode = path.stat().st_mode
        if stat.S_ISDIR(mode):
            if mode & 0o005 != 0o005:
                return False
        elif not mode & stat.S_IROTH:
            return False
        for parent in path.parents:
            if any(_within(parent, cover) for cover in hidden):
                continue
            if not parent.stat().st_mode & stat.S_IXOTH:
                return False
    except OSError:
        return False
    return True


def _sandbox_uid(needed: list[Path], hidden: list[Path]) -> int | None:
    """A fresh uid for this run, when we are root and that uid can still run Python."""
    if os.geteuid() != 0:
        return None
    if not all(_others_can_use(path, hidden) for path in needed):
        return None
    return 1_000_000_000 + secrets.randbelow(1_000_000_000)


def _deepest(folders: Iterable[Path]) -> Path | None:
    return max(folders, key=lambda folder: len(folder.parts), default=None)


def _bwrap_mounts(needed: list[Path], hidden: list[Path], scratch: Path) -> list[str]:
    """Mount options, shallowest path first (a cover before what is bound back inside it).

    A needed path is visible when no cover lies over it, or when a path bound back lies
    between it and the deepest cover over it; otherwise it is bound back itself. (In a wheel
    install the grader's folder, a cover, sits inside the virtualenv, a needed path that is
    visible as it is: the child's own files inside that cover must still be bound back.)
    bwrap would create the folders leading to a bind inside a cover with mode 0700, which a
    run with its own uid could not cross; they are made 0755 first.
    """
    ops: list[tuple[int, int, tuple[str, ...]]] = []
    for path in hidden:
        ops.append((len(path.parts), 0, ("--size", str(_TMPFS_BYTES), "--tmpfs", str(path))))
    bound: list[Path] = []
    binds = [(path, "--ro-bind") for path in sorted(needed, key=lambda p: len(p.parts))]
    for path, how in [*binds, (scratch, "--bind")]:
        cover = _deepest(c for c in hidden if _within(path, c))
        if how == "--ro-bind":
            if cover is None:
                continue  # visible through the read-only root as it is
            if any(_within(path, b) and _within(b, cover) for b in bound):
                continue  # bound back already with a folder around it
        if cover is not None:
            for folder in path.parents:
                if folder != cover and _within(folder, cover):
                    ops.append((len(folder.parts), 1, ("--perms", "0755", "--dir", str(folder))))
        ops.append((len(path.parts), 2, (how, str(path), str(path))))
        bound.append(path)
    mounts = ["--ro-bind", "/", "/", "--dev", "/dev", "--proc", "/proc"]
    for _, _, args in sorted(set(ops)):
        mounts += args
    return mounts


def _child_env(scratch: Path) -> dict[str, str]:
    """The whole environment of the child: nothing of the grader's leaks in."""
    return {
        "PATH": "/usr/bin:/bin",
        "HOME": str(scratch),
        "TMPDIR": str(scratch),
        "LANG": "C.UTF-8",
        "LC_ALL": "C.UTF-8",
        "MPLBACKEND": "Agg",
        "OPENBLAS_NUM_THREADS": "1",
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
        "NUMEXPR_NUM_THREADS": "1",
    }


# -- the scratch copy ---------------------------------------------------------------------
class _TooLarge(Exception):
    pass


def _copy_submission(src: Path, dst: Path, budget: int, max_entries: int = 20_000) -> None:
    """Copy regular files, folders and symlinks (as links, never followed) of ``src``.

    Following a link would let a submission make the grader, which may be root, copy any file
    of the machine into the scratch folder; fifos and devices are skipped (opening a fifo
    would block). Iterative, so deep nesting cannot exhaust the grader's stack.
    """
    used = entries_seen = 0
    stack = [(src, dst)]
    while stack:
        source, target = stack.pop()
        with os.scandir(source) as entries:
            for entry in entries:
                if entry.name in _SKIP_NAMES:
                    continue
                entries_seen += 1
                if entries_seen > max_entries:
                    raise _TooLarge(f"the submission has more than {max_entries} files")
                out = target / entry.name
                if entry.is_symlink():
                    os.symlink(os.readlink(entry.path), out)
                elif entry.is_dir(follow_symlinks=False):
                    out.mkdir()
                    stack.append((Path(entry.path), out))
                elif entry.is_file(follow_symlinks=False):
                    used += entry.stat(follow_symlinks=False).st_size
                    if used > budget:
                        raise _TooLarge(f"the submission is larger than {budget} bytes")
                    shutil.copyfile(entry.path, out, follow_symlinks=False)


def _chown_tree(root: Path, uid: int) -> None:
    os.chown(root, uid, uid, follow_symlinks=False)
    for folder, dirs, files in os.walk(root):
        for name in dirs + files:
            os.chown(os.path.join(folder, name), uid, uid, follow_symlinks=False)


def _remove_tree(root: Path) -> None:
    """Delete the scratch folder even where the submission made parts of it read-only."""

    def unlock(_function: object, path: str, _exc: object) -> None:
        for target in (os.path.dirname(path), path):
            with contextlib.suppress(OSError, NotImplementedError):
                os.chmod(target, 0o700, follow_symlinks=False)
        try:
            if os.path.isdir(path) and not os.path.islink(path):
                shutil.rmtree(path, ignore_errors=True)
            else:
                os.unlink(path)
        except OSError:
            pass

    if sys.version_info >= (3, 12):
        shutil.rmtree(root, onexc=unlock)
    else:
        shutil.rmtree(root, onerror=unlock)


# -- watching the processes ---------------------------------------------------------------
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


def _stat_fields(pid: int) -> tuple[int, int, int] | None:
    """(ppid, pgid, sid) of a process, or None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            data = f.read()
    except OSError:
        return None
    fields = data[data.rfind(b")") + 2 :].split()
    return int(fields[1]), int(fields[2]), int(fields[3])


_CLOCK_TICK = os.sysconf("SC_CLK_TCK")


def _cpu_of(pid: int) -> float | None:
    """CPU seconds of a process and of the children it has reaped, or None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            data = f.read()
    except OSError:
        return None
    fields = data[data.rfind(b")") + 2 :].split()
    return sum(int(v) for v in fields[11:15]) / _CLOCK_TICK


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(p) for p in f.read().split()]
    except OSError:
        return [p for p in _proc_pids() if (_stat_fields(p) or (0,))[0] == pid]


class _Processes:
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
        sample their CPU time.

        The samples stand in for ``wait4``'s accounting where a launcher does not reap its
        children itself (bwrap), so a child killed at the hard CPU limit still reads as
        having used its CPU; they are at most one watchdog period old.
        """
        members = self.members()
        for pid in members:
            used = _cpu_of(pid)
            if used is not None and pid != self.init:
                self.cpu[pid] = max(used, self.cpu.get(pid, 0.0))
        return len(members) - (self.init in members)

    def cpu_seconds(self) -> float:
        return sum(self.cpu.values())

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


class _Tail:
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
class _Run:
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
    stdout: _Tail
    stderr: _Tail


def _supervise(
    proc: subprocess.Popen[bytes],
    answer_fd: int,
    params: bytes,
    limits: SandboxLimits,
    processes: _Processes,
    started: float,
    loaded_line: bytes,
) -> _Run:
    """Feed stdin, drain every pipe, watch the clock and the process count, reap the child.

    One selector loop does all of it, so nothing is left running when it returns: no reader
    thread to join, no pipe the child could block on, whatever the child writes.
    """
    assert proc.stdin and proc.stdout and proc.stderr
    stdout, stderr = _Tail(limits.output_bytes), _Tail(limits.output_bytes)
    head: bytes | None = None
    head_at: float | None = None
    loaded = False
    answer = bytearray()
    too_large = False
    sel = selectors.DefaultSelector()
    for stream in (proc.stdin, proc.stdout, proc.stderr):
        os.set_blocking(stream.fileno(), False)
    os.set_blocking(answer_fd, False)
    sel.register(proc.stdout.fileno(), selectors.EVENT_READ, "stdout")
    sel.register(proc.stderr.fileno(), selectors.EVENT_READ, "stderr")
    sel.register(answer_fd, selectors.EVENT_READ, "answer")
    if params:
        sel.register(proc.stdin.fileno(), selectors.EVENT_WRITE, "stdin")
    else:
        proc.stdin.close()
    pending = memoryview(params)
    try:
        pidfd: int | None = os.pidfd_open(proc.pid)
    except (AttributeError, OSError):
        pidfd = None
    if pidfd is not None:
        sel.register(pidfd, selectors.EVENT_READ, "exit")

    deadline = started + limits.startup_s  # until the submission starts, then wall_s
    total_deadline = math.inf
    limit_s = limits.wall_s
    parts_done, scanned = 0, 0

    def part_deadline(now: float) -> float:
        """The deadline once ``parts_done`` parts have reported: the next part's own wall
        clock, within the whole run's."""
        nonlocal limit_s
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
    status, cpu = 0, 0.0
    next_watch = time.monotonic()
    readers = {"stdout", "stderr", "answer"}
    try:
        while True:
            now = time.monotonic()
            if exited_at is None:
                pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
                if pid:
                    exited_at = now
                    cpu = usage.ru_utime + usage.ru_stime
                    proc.returncode = os.waitstatus_to_exitcode(status)
                    if pidfd is not None:
                        sel.unregister(pidfd)
                        os.close(pidfd)
                        pidfd = None
            if exited_at is not None:
                if not readers & {key.data for key in sel.get_map().values()}:
                    break
                if now > exited_at + _EXIT_GRACE_S:
                    processes.kill()  # something the child left behind still holds a pipe
                    if now > exited_at + 2 * _EXIT_GRACE_S:
                        break
            elif killed is None and now >= deadline:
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
                wait = max(0.0, min(wait, deadline - now))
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
                        proc.stdin.close()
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
                    if len(answer) > limits.result_bytes or (
                        head is None and len(answer) > 1 << 16
                    ):
                        too_large = True
                        answer.clear()
    finally:
        if exited_at is None:
            processes.kill()
            _, status, usage = os.wait4(proc.pid, 0)
            cpu = usage.ru_utime + usage.ru_stime
            proc.returncode = os.waitstatus_to_exitcode(status)
            exited_at = time.monotonic()
        if pidfd is not None:
            os.close(pidfd)
        sel.close()
        for stream in (proc.stdin, proc.stdout, proc.stderr):
            stream.close()
        os.close(answer_fd)
    return _Run(
        returncode=proc.returncode,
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


# -- judging a run ------------------------------------------------------------------------
def _signal_of(returncode: int, mode: str) -> int | None:
    """The signal that ended the child: launchers report it as 128 + signal."""
    if returncode < 0:
        return -returncode
    if mode != "plain" and 128 < returncode <= 128 + 64:
        return returncode - 128
    return None


def _signal_name(sig: int) -> str:
    try:
        return signal.Signals(sig).name
    except ValueError:
        return f"signal {sig}"


def _confinement(run: _Run) -> dict[str, Any] | None:
    """The child's first line: what confinement it applied, or None if it never got there.

    That line is written before any student code runs, so a submission can neither forge
    its absence nor turn its own failure into the grader's.
    """
    if run.head is None:
        return None
    try:
        head = json.loads(run.head)
    except ValueError:
        head = None
    if isinstance(head, dict) and head.get("status") == "sandbox_failure":
        raise SandboxError(f"the child could not confine itself: {head.get('detail')}")
    if not (isinstance(head, dict) and isinstance(head.get("confined"), dict)):
        raise SandboxError(f"unexpected first line from the child: {run.head[:200]!r}")
    return head["confined"]


def _split_answer(answer: bytes) -> tuple[tuple[dict[str, Any], ...], bytes, bool]:
    """The part lines a batch reported, in order (a contiguous run from part 0; anything
    else ends them), what follows the last newline (the envelope, if the child got that far),
    and whether every line before it was such a part: anything else on the pipe is forged."""
    *lines, final = answer.split(b"\n")
    parts: list[dict[str, Any]] = []
    for line in lines:
        try:
            entry = json.loads(line)
        except (ValueError, RecursionError):
            break
        if not (isinstance(entry, dict) and entry.get("part") == len(parts)):
            break
        parts.append(entry)
    return tuple(parts), final, len(parts) == len(lines)


def _judge(run: _Run, limits: SandboxLimits, mode: str) -> tuple[str, Any, str]:
    """(status, result, detail) of a run, from the most direct evidence first: the child's
    answer, then our own kills, then how the process ended."""
    envelope: dict[str, Any] | None = None
    problem = ""
    parts, final, clean = _split_answer(run.answer)
    if run.answer_too_large:
        problem = f"the result is larger than {limits.result_bytes} bytes"
    elif not clean:
        problem = "the result pipe carried lines that are no part's answer"
    elif final:
        try:
            envelope = json.loads(final)
        except (ValueError, RecursionError) as exc:
            problem = f"the result is not valid JSON: {str(exc)[:200]}"
        if envelope is not None and not (
            isinstance(envelope, dict) and envelope.get("status") in _CHILD_STATUSES
        ):
            envelope, problem = None, "the result is not an envelope with a known status"
    if envelope is not None:
        status = envelope["status"]
        result = envelope.get("result") if status == "ok" else None
        if status == "ok" and isinstance(result, dict) and "streamed" in result:
            if len(parts) != result["streamed"]:
                return "bad_result", None, "the parts reported do not match their count"
            result = list(parts)
        return status, result, str(envelope.get("detail", ""))[:4000]
    if run.killed == "timeout":
        if run.cpu_s >= limits.cpu_s:
            return "cpu", None, f"CPU limit of {limits.cpu_s:g} s reached"
        return "timeout", None, f"wall-clock limit of {run.limit_s:g} s reached"
    if run.killed == "procs":
        return "crashed", None, f"killed by the sandbox: more than {limits.max_procs} processes"
    if problem:
        return "bad_result", None, problem
    sig = _signal_of(run.returncode, mode)
    if sig == signal.SIGXCPU or (sig == signal.SIGKILL and run.cpu_s >= limits.cpu_s - 0.05):
        return "cpu", None, f"CPU limit of {limits.cpu_s:g} s reached (used {run.cpu_s:.1f} s)"
    if sig is not None:
        return "crashed", None, f"killed by {_signal_name(sig)} before sending a result"
    return "exited", None, f"exited with code {run.returncode} before sending a result"


def _describe_isolation(mode: str, confinement: dict[str, Any]) -> str:
    parts = [mode]
    if "uid" in confinement:
        parts.append(f"uid {confinement['uid']}")
    if "capabilities" in confinement:
        parts.append(f"capabilities: {confinement['capabilities']}")
    if "seccomp" in confinement:
        parts.append(f"seccomp: {confinement['seccomp']}")
    if "processes" in confinement:
        parts.append(f"processes: {confinement['processes']}")
    if "landlock" in confinement:
        abi = confinement["landlock"]
        parts.append(f"landlock v{abi}" if abi else "no landlock")
    if "sockets" in confinement:
        parts.append(f"sockets {confinement['sockets']}")
    return "; ".join(parts)


# -- the entry point ----------------------------------------------------------------------
def run_task(
    submission_dir: Path,
    task: str,
    params: dict[str, Any],
    limits: SandboxLimits = SandboxLimits(),
    *,
    isolation: str | None = None,
    hide: Iterable[Path] = (),
) -> SandboxOutcome:
    """Run ``task`` (a name registered in :mod:`pidrone.grader.child`) on a submission.

    Parameters
    ----------
    submission_dir
        Folder holding ``state_estimators/student_state_estimator_ukf_2d.py``; it is copied,
        never used or changed in place.
    task, params
        The task's name and its JSON-serialisable parameters.
    limits
        The run's limits (:class:`SandboxLimits`).
    isolation
        ``"auto"``, ``"bwrap"``, ``"unshare"`` or ``"plain"`` (default: ``$PIDRONE_SANDBOX``,
        else auto).
    hide
        More folders to cover in bwrap mode, e.g. the folder of everybody's submissions.

    Returns
    -------
    SandboxOutcome
        Whatever the submission did. Raises only for the grader's own mistakes (an unknown
        task, parameters that are not JSON) and SandboxError when confinement failed.
    """
    from pidrone.grader.child import LOADED, TASKS

    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; known: {sorted(TASKS)}")
    payload = json.dumps(params).encode()
    mode = choose_isolation(isolation)
    submission_dir = Path(submission_dir)
    scratch = Path(tempfile.mkdtemp(prefix="pidrone-sandbox-")).resolve()
    started = time.monotonic()
    try:
        try:
            _copy_submission(submission_dir, scratch, limits.submission_bytes)
        except (_TooLarge, OSError) as exc:
            detail = f"could not copy the submission: {exc}"
            return SandboxOutcome("error", None, detail, "", "", time.monotonic() - started, mode)
        needed = _needed_paths()
        hidden = _hidden_paths(submission_dir, hide) if mode == "bwrap" else []
        uid = _sandbox_uid(needed, hidden)
        if uid is not None:
            _chown_tree(scratch, uid)
            scratch.chmod(0o711)  # bwrap, root without capabilities, must still chdir into it
        in_user_ns = os.geteuid() != 0 and mode != "plain"
        answer_r, answer_w = os.pipe2(os.O_CLOEXEC)
        config = {
            "task": task,
            "scratch": str(scratch),
            "result_fd": answer_w,
            "cpu_s": limits.cpu_s,
            "memory_mb": limits.memory_mb,
            "file_mb": limits.file_mb,
            "open_files": limits.open_files,
            "max_procs": limits.max_procs,
            "nproc": "rlimit" if uid is not None or in_user_ns else "seccomp",
            "uid": uid,
        }
        python = [sys.executable, "-I", "-B", "-c", _CHILD_CODE, json.dumps(config)]
        if mode == "bwrap":
            prefix = list(_bwrap_prefix() or ())
            if os.geteuid() == 0:
                prefix += ["--cap-drop", "ALL"]
                if uid is not None:
                    prefix += ["--cap-add", "CAP_SETUID", "--cap-add", "CAP_SETGID"]
            cmd = [*prefix, *_bwrap_mounts(needed, hidden, scratch), "--chdir", str(scratch)]
            cmd += ["--", *python]
        elif mode == "unshare":
            cmd = [*(_unshare_prefix() or ()), "--", *python]
        else:
            cmd = python
        started = time.monotonic()
        try:
            proc = subprocess.Popen(
                cmd,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                pass_fds=(answer_w,),
                cwd=scratch,
                env=_child_env(scratch),
                start_new_session=True,
            )
        except OSError:
            os.close(answer_r)
            raise
        finally:
            os.close(answer_w)
        processes = _Processes(proc.pid, namespaced=mode != "plain", uid=uid)
        run = _supervise(proc, answer_r, payload, limits, processes, started, LOADED)
        confinement = _confinement(run)
        if confinement is None:
            stderr = run.stderr.text().strip()[-1000:]
            how = "did not start in time" if run.killed else "ended before confining itself"
            raise SandboxError(f"the child {how} ({mode}): {stderr}")
        status, result, detail = _judge(run, limits, mode)
        return SandboxOutcome(
            status=status,
            result=result,
            detail=detail,
            stdout_tail=run.stdout.text(),
            stderr_tail=run.stderr.text(),
            elapsed_s=round(run.elapsed_s, 3),
            submission_s=None if run.submission_s is None else round(run.submission_s, 3),
            isolation=_describe_isolation(mode, confinement),
            loaded=run.loaded,
            parts=() if run.answer_too_large else _split_answer(run.answer)[0],
        )
    finally:
        _remove_tree(scratch)
