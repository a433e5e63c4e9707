"""Run one grader task against one untrusted submission in a confined child process.

:func:`run_task` copies the submission to a scratch folder, starts
:mod:`pidrone.grader.sandbox.child` there under the strongest isolation the machine offers, feeds it
the task's parameters, collects its answer and returns a :class:`Outcome`: raw data and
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
    in ``confine.CHILD_FILES``. ``--new-session``, ``--die-with-parent``, and no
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

In every mode the child (see :mod:`pidrone.grader.sandbox.confine`), before it imports the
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

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pidrone.grader.sandbox import zygote
from pidrone.grader.sandbox.isolation import (
    SandboxError,
    bwrap_mounts,
    bwrap_prefix,
    child_env,
    choose_isolation,
    hidden_paths,
    needed_paths,
    sandbox_uid,
    unshare_prefix,
)
from pidrone.grader.sandbox.outcome import Outcome, Status, child_status
from pidrone.grader.sandbox.processes import Processes
from pidrone.grader.sandbox.scratch import TooLarge, chown_tree, copy_submission, remove_tree
from pidrone.grader.sandbox.supervision import PopenChild, Run, supervise

_CHILD_CODE = "from pidrone.grader.sandbox.child import main; main()"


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


def _confinement(run: Run) -> dict[str, Any] | None:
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


def _judge(run: Run, limits: SandboxLimits, mode: str) -> tuple[Status, Any, str]:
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
            isinstance(envelope, dict) and child_status(envelope.get("status")) is not None
        ):
            envelope, problem = None, "the result is not an envelope with a known status"
    if envelope is not None:
        status = Status(envelope["status"])
        result = envelope.get("result") if status is Status.OK else None
        if status is Status.OK and isinstance(result, dict) and "streamed" in result:
            if len(parts) != result["streamed"]:
                return Status.BAD_RESULT, None, "the parts reported do not match their count"
            result = list(parts)
        return status, result, str(envelope.get("detail", ""))[:4000]
    if run.killed == "timeout":
        if run.cpu_s >= limits.cpu_s:
            return Status.CPU, None, f"CPU limit of {limits.cpu_s:g} s reached"
        return Status.TIMEOUT, None, f"wall-clock limit of {run.limit_s:g} s reached"
    if run.killed == "procs":
        return (
            Status.CRASHED,
            None,
            f"killed by the sandbox: more than {limits.max_procs} processes",
        )
    if problem:
        return Status.BAD_RESULT, None, problem
    sig = _signal_of(run.returncode, mode)
    if sig == signal.SIGXCPU or (sig == signal.SIGKILL and run.cpu_s >= limits.cpu_s - 0.05):
        return Status.CPU, None, f"CPU limit of {limits.cpu_s:g} s reached (used {run.cpu_s:.1f} s)"
    if sig is not None:
        return Status.CRASHED, None, f"killed by {_signal_name(sig)} before sending a result"
    return Status.EXITED, None, f"exited with code {run.returncode} before sending a result"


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
    if "launch" in confinement:
        parts.append(str(confinement["launch"]))
    return "; ".join(parts)


def run_task(
    submission_dir: Path,
    task: str,
    params: dict[str, Any],
    limits: SandboxLimits = SandboxLimits(),
    *,
    isolation: str | None = None,
    hide: Iterable[Path] = (),
    fresh: bool = False,
    on_part: Callable[[int], None] | None = None,
) -> Outcome:
    """Run ``task`` (a name registered in :mod:`pidrone.grader.sandbox.child`) on a submission.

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
    fresh
        Start a process of its own even where a warm zygote could fork the run
        (:mod:`pidrone.grader.sandbox.zygote`).
    on_part
        For a ``batch``: called with the number of parts done each time one reports.

    Returns
    -------
    Outcome
        Whatever the submission did. Raises only for the grader's own mistakes (an unknown
        task, parameters that are not JSON) and SandboxError when confinement failed.
    """
    from pidrone.grader.sandbox.child import TASKS

    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; known: {sorted(TASKS)}")
    payload = json.dumps(params).encode()
    mode = choose_isolation(isolation)
    submission_dir = Path(submission_dir)
    needed = needed_paths()
    hidden = hidden_paths(submission_dir, hide) if mode == "bwrap" else []
    run: Run | Outcome | None = None
    if not fresh and zygote.enabled(mode):
        # The zygote's mounts cannot depend on the submission: its own folder is kept out by
        # each worker's Landlock domain instead of a cover.
        shared = hidden_paths(None, hide)
        with zygote.borrowed(shared, sandbox_uid(needed, shared) is not None) as warm:
            if warm is not None:
                scratch = warm.new_scratch()
                try:
                    run = _run_forked(
                        warm, submission_dir, scratch, task, payload, limits, shared, on_part
                    )
                finally:
                    remove_tree(scratch)
                if isinstance(run, Run) and run.head is None and not warm.alive:
                    run = None  # the zygote failed before the submission ran: start afresh
    if run is None:
        scratch = Path(tempfile.mkdtemp(prefix="pidrone-sandbox-")).resolve()
        try:
            run = _run_alone(
                mode, submission_dir, scratch, task, payload, limits, needed, hidden, on_part
            )
        finally:
            remove_tree(scratch)
    if isinstance(run, Outcome):
        return run
    confinement = _confinement(run)
    if confinement is None:
        stderr = run.stderr.text().strip()[-1000:]
        how = "did not start in time" if run.killed else "ended before confining itself"
        raise SandboxError(f"the child {how} ({mode}): {stderr}")
    status, result, detail = _judge(run, limits, mode)
    return Outcome(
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


def warm_up(hide: Iterable[Path] = (), isolation: str | None = None) -> None:
    """Start, in the background, the zygote that :func:`run_task` with these ``hide`` folders
    will fork its runs from (where runs are forked at all), so that its imports overlap the
    caller's own preparation. Never raises: a machine without isolation finds out in run_task.
    """
    try:
        mode = choose_isolation(isolation)
    except SandboxError:
        return
    if zygote.enabled(mode):
        shared = hidden_paths(None, hide)
        zygote.warm_up(shared, sandbox_uid(needed_paths(), shared) is not None)


def _scratch_copy(
    submission_dir: Path, scratch: Path, limits: SandboxLimits, uid: int | None, mode: str
) -> Outcome | None:
    """Fill the run's scratch folder (owned by the run's uid); an outcome when it cannot be."""
    started = time.monotonic()
    try:
        copy_submission(submission_dir, scratch, limits.submission_bytes)
    except (TooLarge, OSError) as exc:
        detail = f"could not copy the submission: {exc}"
        return Outcome(
            Status.ERROR, None, detail, elapsed_s=time.monotonic() - started, isolation=mode
        )
    if uid is not None:
        chown_tree(scratch, uid)
        scratch.chmod(0o711)  # bwrap, root without capabilities, must still chdir into it
    return None


def _child_config(
    task: str, scratch: Path, limits: SandboxLimits, uid: int | None, mode: str
) -> dict[str, Any]:
    """What the child is told: the task, its folder, its limits and how to count processes."""
    in_user_ns = os.geteuid() != 0 and mode != "plain"
    return {
        "task": task,
        "scratch": str(scratch),
        "cpu_s": limits.cpu_s,
        "memory_mb": limits.memory_mb,
        "file_mb": limits.file_mb,
        "open_files": limits.open_files,
        "max_procs": limits.max_procs,
        "nproc": "rlimit" if uid is not None or in_user_ns else "seccomp",
        "uid": uid,
    }


def _run_forked(
    warm: zygote.Zygote,
    submission_dir: Path,
    scratch: Path,
    task: str,
    payload: bytes,
    limits: SandboxLimits,
    hidden: list[Path],
    on_part: Callable[[int], None] | None = None,
) -> Run | Outcome:
    """One run as a worker forked by ``warm`` (whose sandbox covers ``hidden``)."""
    from pidrone.grader.sandbox.child import LOADED

    uid = sandbox_uid(needed_paths(), hidden)
    failed = _scratch_copy(submission_dir, scratch, limits, uid, "bwrap")
    if failed is not None:
        return failed
    started = time.monotonic()
    launched, answer_r = warm.launch(_child_config(task, scratch, limits, uid, "bwrap"))
    tenant = warm.tenant()
    try:
        return supervise(launched, answer_r, payload, limits, tenant, started, LOADED, on_part)
    finally:
        if warm.alive:
            warm.settle(tenant)


def _run_alone(
    mode: str,
    submission_dir: Path,
    scratch: Path,
    task: str,
    payload: bytes,
    limits: SandboxLimits,
    needed: list[Path],
    hidden: list[Path],
    on_part: Callable[[int], None] | None = None,
) -> Run | Outcome:
    """One run in a process (and, but for ``plain``, a sandbox) of its own."""
    from pidrone.grader.sandbox.child import LOADED

    uid = sandbox_uid(needed, hidden)
    failed = _scratch_copy(submission_dir, scratch, limits, uid, mode)
    if failed is not None:
        return failed
    answer_r, answer_w = os.pipe2(os.O_CLOEXEC)
    config = {**_child_config(task, scratch, limits, uid, mode), "result_fd": answer_w}
    python = [sys.executable, "-I", "-B", "-c", _CHILD_CODE, json.dumps(config)]
    if mode == "bwrap":
        prefix = list(bwrap_prefix() or ())
        if os.geteuid() == 0:
            prefix += ["--cap-drop", "ALL"]
            if uid is not None:
                prefix += ["--cap-add", "CAP_SETUID", "--cap-add", "CAP_SETGID"]
        cmd = [*prefix, *bwrap_mounts(needed, hidden, scratch), "--chdir", str(scratch)]
        cmd += ["--", *python]
    elif mode == "unshare":
        cmd = [*(unshare_prefix() or ()), "--", *python]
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
            env=child_env(scratch),
            start_new_session=True,
        )
    except OSError:
        os.close(answer_r)
        raise
    finally:
        os.close(answer_w)
    processes = Processes(proc.pid, namespaced=mode != "plain", uid=uid)
    return supervise(
        PopenChild(proc), answer_r, payload, limits, processes, started, LOADED, on_part
    )
