"""The sandboxed side of the grader: confine this process, load a submission, run one task.

:func:`pidrone.grader.sandbox.run.run_task` starts it as
``python -I -B -c "from pidrone.grader.sandbox.child import main; main()" CONFIG``, inside whatever
isolation the machine offers, with the task's parameters (JSON) on stdin and a dedicated pipe
for the answer. The order below is the point of this module:

1. read the parameters and import the framework (numpy, filterpy, the Node runtime) while the
   process is still trusted, so the limits below measure the submission, not our imports;
2. apply :mod:`pidrone.grader.sandbox.confine` (limits, uid, capabilities, seccomp, Landlock)
   and replace socket creation; none of it can be undone afterwards (a ``batch`` with
   ``helper_parts`` forks its :class:`Helper` just before, and the helper confines itself
   the same way);
3. import the student's file from the scratch copy and call the task;
4. send the envelope on the result pipe and leave with ``os._exit`` (no student atexit
   handler, finaliser or thread runs after the answer).

The pipe carries one JSON line ``{"confined": {...}}`` (what step 2 applied), written before
the submission is imported, the line ``LOADED`` once its import has returned, then the
envelope ``{"status": ..., "result": ..., "detail": ...}`` with status ``ok``, ``error``
(something raised), ``memory`` (MemoryError), ``exited`` (SystemExit) or ``bad_result`` (not
JSON-serialisable). If a confinement step fails, the first line is ``{"status":
"sandbox_failure", ...}`` instead and the submission never runs. Only the process that started
the task answers: copies made by ``os.fork`` in student code exit silently.

The tasks themselves are in :mod:`.harness` (its ``TASKS``, where a task is added); this module
adds ``batch``, several tasks in one process. How an exception is described to a student is
:mod:`.tracebacks`, the zygote's loop :mod:`.zygote_child`: everything the child runs must be
in the few files the sandbox lets it read (``CHILD_FILES``), and the order of its steps
(trusted imports, confinement, the submission, the answer) is the security argument, best
read in one place: here.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
from pathlib import Path
from types import ModuleType
from typing import Any, NoReturn

import pidrone.interfaces
import pidrone.services
from pidrone.grader.sandbox import confine, harness, harness7d
from pidrone.grader.sandbox.tracebacks import GRADER_DIR, describe, set_scratch, student_line
from pidrone.grader.sandbox.zygote_child import serve_zygote
from pidrone.services.student import (
    ASSIGNMENTS,
    CLASS_NAME,
    DEFAULT_STUDENT_FILE,
    load_student_module,
)

CHILD_FILES = confine.CHILD_FILES  # the files of this package the sandboxed child may read

DETAIL_CHARS = 2000
# Written once the submission's file has been imported: a run that fails without it failed
# while loading the file, so running its parts again one by one cannot help. Student code can
# write it too; all it decides is whether the grader spends more time on reruns.
LOADED = b'{"loaded": true}\n'

# Bound before any student code runs, so patching os or json cannot break the answer.
_write, _exit, _dumps, _getpid = os.write, os._exit, json.dumps, os.getpid
_result_fd: int | None = None
_student_file: Path | None = None  # the submission's file in its scratch copy, resolved
_class_names: tuple[str, ...] = (CLASS_NAME,)  # the class that file must define
_helper: Helper | None = None  # the run's second process, when its batch has one


# -- batch: several tasks in one process --------------------------------------------------
def batch(module: ModuleType, params: dict[str, Any]) -> dict[str, Any]:
    """Run several tasks in this one process: ``params["tasks"]`` is ``[[name, params], ...]``.

    Saves a process start (and numpy's import) per task. Each part is guarded on its own, with
    the statuses a whole run would have (``ok``, ``error``, ``memory``, ``exited``), and its
    answer is sent as a line of its own the moment it is done (``{"part": i, ...}``), so that
    when a later part hangs or kills the process, the grader keeps what the earlier ones gave
    and knows which part it was; the envelope then only counts them (``{"streamed": n}``).

    The parts listed in ``params["helper_parts"]`` run in the helper (:class:`Helper`) at the
    same time, and their answers are passed on in their turn, so the grader still reads one
    part after another.
    """
    helper = _helper
    for index, (name, part) in enumerate(params["tasks"]):
        if helper is not None and index in helper.parts:
            _write_all(_result_fd, helper.answer(index))  # type: ignore[arg-type]
        else:
            _stream_part(index, run_part(module, name, part))
    if helper is not None:
        helper.reap()
    return {"streamed": len(params["tasks"])}


def run_part(module: ModuleType, name: str, params: dict[str, Any]) -> dict[str, Any]:
    """One part of a batch, guarded: its answer entry, never an exception."""
    try:
        return {"status": "ok", "result": TASKS[name](module, params)}
    except MemoryError:
        return {"status": "memory", "detail": "MemoryError"}
    except SystemExit as exc:
        return {"status": "exited", "detail": f"SystemExit({exc.code!r})"}
    except Exception as exc:
        return {"status": "error", "detail": describe(exc)}


class Helper:
    """A second process of the run that takes some of a batch's parts (the scenario replays),
    so that a grade uses two cores.

    Forked from the worker before either is confined: each then confines itself exactly as a
    run does (the seccomp filter that forbids new processes where no uid counts them is in force
    in both) and loads the submission itself. The helper sends its answers, one line per part
    as ``batch`` does, on a pipe to the worker, which passes each on in its turn. When the
    helper ends before a part's answer (killed by a limit, a crash, ``os._exit``), the worker
    ends the same way at that part, so the grader sees the run fail at the part that failed,
    as it would have in one process; a hang in the helper is the worker's wait on that part,
    which the part's own wall clock ends.
    """

    def __init__(self, pid: int, fd: int, parts: set[int]) -> None:
        self.pid = pid
        self.fd = fd
        self.parts = frozenset(parts)
        self._buffer = bytearray()

    def answer(self, index: int) -> bytes:
        """Part ``index``'s answer line from the helper (waiting for it), as it is to be sent."""
        while b"\n" not in self._buffer:
            chunk = os.read(self.fd, 1 << 16)
            if not chunk:
                self._end_as_the_helper_did()
            self._buffer += chunk
        cut = self._buffer.index(b"\n") + 1
        line = bytes(self._buffer[:cut])
        del self._buffer[:cut]
        try:
            said = json.loads(line)
            if said.get("part") == index:
                return line
        except (ValueError, AttributeError, RecursionError):
            pass
        detail = "the part's answer from the run's second process is not one"
        return _dumps({"part": index, "status": "bad_result", "detail": detail}).encode() + b"\n"

    def reap(self) -> None:
        """Wait for the helper's end (its CPU time then counts in this process's)."""
        with contextlib.suppress(ChildProcessError):
            os.waitpid(self.pid, 0)

    def _end_as_the_helper_did(self) -> NoReturn:
        try:
            _, status = os.waitpid(self.pid, 0)
        except ChildProcessError:
            _exit(1)
        code = os.waitstatus_to_exitcode(status)
        if code < 0:
            with contextlib.suppress(OSError, ValueError):  # SIGKILL takes no handler
                signal.signal(-code, signal.SIG_DFL)
            os.kill(os.getpid(), -code)
            _exit(128 - code)  # a signal this process does not die of
        _exit(code if code > 0 else 1)


def _fork_helper(config: dict[str, Any], params: dict[str, Any]) -> Helper | None:
    """Start the helper of a batch with ``helper_parts`` (before confinement: see ``Helper``);
    in the helper this never returns. None when there is nothing for it, or no fork."""
    wanted = params.get("helper_parts") if config.get("task") == "batch" else None
    if not isinstance(wanted, list) or not wanted:
        return None
    tasks = params["tasks"]
    parts = {i for i in wanted if isinstance(i, int) and 0 <= i < len(tasks)}
    if not parts:
        return None
    read_fd, write_fd = os.pipe2(os.O_CLOEXEC)
    with contextlib.suppress(OSError):  # a bigger pipe: the helper rarely waits on the worker
        import fcntl

        fcntl.fcntl(write_fd, fcntl.F_SETPIPE_SZ, 1 << 20)
    try:
        pid = os.fork()
    except OSError:
        os.close(read_fd)
        os.close(write_fd)
        return None
    if pid:
        os.close(write_fd)
        return Helper(pid, read_fd, parts)
    os.close(read_fd)
    _help(config, tasks, sorted(parts), write_fd)


def _help(config: dict[str, Any], tasks: list[Any], parts: list[int], answer_fd: int) -> NoReturn:
    """The helper's life: confine, load the submission, run its parts, answer on its pipe."""
    global _result_fd
    with contextlib.suppress(OSError):
        os.close(int(config["result_fd"]))  # the grader hears the worker alone
    _result_fd = answer_fd
    try:
        _confine(config)
        assert _student_file is not None
        module = load_student_module(_student_file, _class_names)
    except BaseException:  # the worker fails the same way, and says why
        _exit(3)
    for index in parts:
        name, part = tasks[index]
        _stream_part(index, run_part(module, name, part))
    _exit(0)


def _stream_part(index: int, entry: dict[str, Any]) -> None:
    """One part's answer as a line on the result pipe (a result that is not JSON becomes a
    ``bad_result`` of that part alone)."""
    try:
        data = _dumps({"part": index, **entry})
    except (TypeError, ValueError, RecursionError, OverflowError) as exc:
        detail = f"the part's result is not JSON-serialisable: {type(exc).__name__}: {exc}"
        data = _dumps({"part": index, "status": "bad_result", "detail": detail[:500]})
    if _result_fd is not None:
        _write_all(_result_fd, data.encode() + b"\n")


TASKS: dict[str, harness.TaskFunction] = {**harness.TASKS, **harness7d.TASKS_7D, "batch": batch}


# -- the protocol -------------------------------------------------------------------------
def _serve_as_init() -> None:
    """Be the pid namespace's init when started as pid 1; only the worker returns.

    As pid 1 a process ignores every signal it has no handler for, even ``SIGSEGV`` raised
    with ``kill`` or ``SIGXCPU`` from the CPU limit, and orphans are re-parented to it. So
    pid 1 forks the real worker (in a session of its own, out of reach of ``kill(0, ...)``),
    reaps whatever ends and, when the worker ends, exits with its status (128 + signal for a
    signal), which also makes the kernel kill everything left in the namespace.
    """
    worker = os.fork()
    if worker == 0:
        os.setsid()
        return
    confine.make_undumpable()
    devnull = os.open(os.devnull, os.O_RDWR)
    for fd in (0, 1, 2):
        os.dup2(devnull, fd)
    os.closerange(3, 1 << 16)
    while True:
        try:
            pid, status = os.waitpid(-1, 0)
        except ChildProcessError:
            _exit(0)
        except InterruptedError:
            continue
        if pid == worker:
            code = os.waitstatus_to_exitcode(status)
            _exit(code if code >= 0 else 128 - code)


def _preload() -> None:
    """Import what the handout's file uses beyond the tasks' own imports (numpy and the Node
    runtime, at the top) while we are still trusted, so these imports happen before the limits
    (the CPU limit adds the time they took) and before Landlock narrows what may be read.
    Lazy: the grader imports this module for its ``TASKS`` and needs no FilterPy."""
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter  # noqa: F401


def _readable_paths() -> list[str]:
    """What Landlock lets the submission read: the interpreter, system libraries, the two
    pidrone packages a submission imports and this package's child-side files only."""
    paths = [*confine.SYSTEM_READ, *confine.SYSTEM_READ_EXTRA]
    paths += [sys.prefix, sys.base_prefix, sys.exec_prefix, sys.base_exec_prefix]
    paths += [*pidrone.interfaces.__path__, *pidrone.services.__path__]
    paths += [str(GRADER_DIR / name) for name in CHILD_FILES]
    return sorted(set(paths))


def _confine(config: dict[str, Any]) -> dict[str, Any]:
    """Apply every confinement layer; return what was applied, for the outcome's record."""
    applied: dict[str, Any] = {}
    nproc = config["nproc"]
    confine.set_limits(
        cpu_s=config["cpu_s"],
        memory_mb=config["memory_mb"],
        file_mb=config["file_mb"],
        open_files=config["open_files"],
        max_procs=config["max_procs"] if nproc == "rlimit" else None,
    )
    applied["limits"] = True
    if config.get("uid") is not None:
        confine.drop_uid(int(config["uid"]))
    applied["uid"] = os.getuid()
    confine.drop_capabilities()
    applied["capabilities"] = "none"
    forbid = nproc == "seccomp"
    if confine.seccomp_supported():
        confine.install_seccomp(forbid_processes=forbid)
        applied["seccomp"] = "sockets" + (", processes" if forbid else "")
    if nproc == "rlimit":
        applied["processes"] = f"RLIMIT_NPROC {config['max_procs']}"
    elif forbid and confine.seccomp_supported():
        applied["processes"] = "no new processes (seccomp)"
    else:
        applied["processes"] = "watchdog only"
    abi = confine.landlock_abi()
    if abi > 0:
        confine.restrict_filesystem(abi, _readable_paths(), [config["scratch"]])
    applied["landlock"] = abi
    _block_sockets()
    applied["sockets"] = "blocked"
    return applied


def _block_sockets() -> None:
    """Make socket creation raise PermissionError, whatever the namespaces already give."""
    import _socket
    import socket

    def refuse(*args: object, **kwargs: object) -> Any:
        raise PermissionError(13, "network access is disabled in the grader's sandbox")

    class NoSocket(socket.socket):
        def __init__(self, *args: object, **kwargs: object) -> None:
            refuse()

    socket.socket = NoSocket  # type: ignore[misc]  # replacing a class of the stdlib
    socket.SocketType = NoSocket
    for name in ("socketpair", "fromfd", "create_connection", "create_server"):
        setattr(socket, name, refuse)
    _socket.socket = refuse  # type: ignore[misc, assignment]  # a class replaced by a function
    _socket.socketpair = refuse


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[_write(fd, view) :]


def _send(fd: int, pid: int, envelope: dict[str, Any]) -> NoReturn:
    """Write the envelope on the result pipe and exit at once (only the original process)."""
    if _getpid() != pid:
        _exit(0)
    try:
        data = _dumps(envelope).encode()
    except (TypeError, ValueError, RecursionError, OverflowError) as exc:
        detail = f"the task's result is not JSON-serialisable: {type(exc).__name__}: {exc}"
        data = _dumps({"status": "bad_result", "result": None, "detail": detail[:500]}).encode()
    except MemoryError:
        text = _dumps({"status": "memory", "detail": "MemoryError while encoding the result"})
        data = text.encode()
    for stream in (sys.__stdout__, sys.__stderr__):
        try:
            if stream is not None:
                stream.flush()
        except (OSError, ValueError):
            pass
    try:
        _write_all(fd, data)
    except OSError:
        _exit(2)
    _exit(0)


def main(argv: list[str] | None = None) -> NoReturn:
    """Entry point of the child (the grader gives the config as the last argument).

    The result pipe carries JSON lines: what confinement was applied, written before any
    student code runs (so the grader knows a missing line means our failure, not theirs),
    ``LOADED`` once the file is imported, then the envelope. With ``"serve"`` in the config
    the process is a zygote instead (:func:`.zygote_child.serve_zygote`), whose workers each
    live as :func:`_work`.
    """
    config = json.loads((sys.argv if argv is None else argv)[-1])
    if os.getpid() == 1:
        _serve_as_init()
    if config.get("serve"):
        serve_zygote(int(config["control_fd"]), _preload, _work)
    _work(config)


def _student_part(params: Any) -> tuple[Path, tuple[str, ...]]:
    """The student's file and class a run loads: ``params["student_file"]`` when it names one
    of the course's parts (a 7-D grade's), else the 2-D filter's, as always."""
    named = params.get("student_file") if isinstance(params, dict) else None
    for part in ASSIGNMENTS:
        if named == str(part.default_file):
            return part.default_file, (part.class_name,)
    return DEFAULT_STUDENT_FILE, (CLASS_NAME,)


def _work(config: dict[str, Any]) -> NoReturn:
    """Read the parameters, import the framework, confine, load the submission, run the task
    and answer: the whole life of one run (in a process of its own or forked by a zygote)."""
    global _result_fd, _student_file, _class_names, _helper
    pid = _getpid()
    result_fd = _result_fd = int(config["result_fd"])
    ballast: bytearray | None = bytearray(4 << 20)  # freed to report a MemoryError
    envelope: dict[str, Any] = {"status": "ok", "result": None, "detail": ""}
    try:
        params = json.loads(sys.stdin.buffer.read() or b"{}")
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        os.close(devnull)
        fn = TASKS[config["task"]]
        scratch = Path(config["scratch"]).resolve()
        set_scratch(scratch)
        student_file, _class_names = _student_part(params)
        _student_file = scratch / student_file
        _preload()
        _helper = _fork_helper(config, params)
        confinement = _confine(config)
        if config.get("forked"):
            confinement["launch"] = "forked from a warm zygote"
    except Exception as exc:
        failure = {"status": "sandbox_failure", "detail": f"{type(exc).__name__}: {exc}"}
        _write_all(result_fd, _dumps(failure).encode() + b"\n")
        _exit(3)
    _write_all(result_fd, _dumps({"confined": confinement}).encode() + b"\n")
    try:
        module = load_student_module(_student_file, _class_names)
        _write_all(result_fd, LOADED)
        envelope["result"] = fn(module, params)
    except SystemExit as exc:
        envelope.update(status="exited", detail=f"SystemExit({exc.code!r}) at {student_line(exc)}")
    except MemoryError as exc:
        ballast = None
        envelope.update(status="memory", detail=describe(exc)[:DETAIL_CHARS])
    except BaseException as exc:
        envelope.update(status="error", detail=describe(exc)[:DETAIL_CHARS])
    del ballast
    _send(result_fd, pid, envelope)


if __name__ == "__main__":
    main()
