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

Adding a task
-------------
The tasks so far are ``probe``, ``call_transition`` and ``start_loop`` (below). Register a
function with :func:`task`; it gets the student's module and the ``params`` dict given to
``run_task`` and returns anything JSON-serialisable (plain lists, dicts, floats)::

    @task("call_measurement")
    def call_measurement(module: ModuleType, params: dict[str, Any]) -> Any:
        estimator = build_estimator(module, params)
        return {"outputs": [as_list(estimator.measurement_function(...)) ...]}

Raise to fail the whole task (the status becomes ``error`` with the student's line); catch
per item, as :func:`call_transition` does, when one bad input must not lose the others. The
result is computed in a process the submission controls, so treat it as the submission's
claim: compare it with reference values computed in the grader, never trust a verdict made
here. A function defined elsewhere registers the same way, ``task("replay")(harness.replay)``,
provided its file is listed in ``CHILD_FILES``.

Its length is one job, the sandboxed side of a run from start to answer: everything in it
must be in the few files the sandbox lets the child read (``CHILD_FILES``), and the order of
its steps (trusted imports, confinement, the submission, the answer) is the security argument,
best read in one place.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import traceback
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any, NoReturn

from pidrone.grader.sandbox import confine as confine

TaskFunction = Callable[[ModuleType, dict[str, Any]], Any]
TASKS: dict[str, TaskFunction] = {}

CHILD_FILES = confine.CHILD_FILES  # the files of this package the sandboxed child may read

HANDOUT_NAMES = (
    "initialize_ukf",
    "initialize_ukf_matrices",
    "state_transition_function",
    "measurement_function",
    "ir_data_callback",
    "imu_data_callback",
    "initialize_input_time",
    "update_input_time",
    "publish_current_state",
    "start_loop",
)
DETAIL_CHARS = 2000
GRADER_DIR = Path(__file__).resolve().parent.parent  # the grader package
# How a description of an error raised in the grader's own code ends (no file or line of
# ours is ever shown to a student): the parent reports it as the grader's failure.
INSIDE_GRADER = "(inside the grader, not in your code)"
# Written once the submission's file has been imported: a run that fails without it failed
# while loading the file, so running its parts again one by one cannot help. Student code can
# write it too; all it decides is whether the grader spends more time on reruns.
LOADED = b'{"loaded": true}\n'

# Bound before any student code runs, so patching os or json cannot break the answer.
_write, _exit, _dumps, _getpid = os.write, os._exit, json.dumps, os.getpid
_scratch: Path | None = None
_result_fd: int | None = None
_helper: Helper | None = None  # the run's second process, when its batch has one


def task(name: str) -> Callable[[TaskFunction], TaskFunction]:
    """Register ``fn(module, params)`` as the task ``name`` (see the module docstring)."""

    def register(fn: TaskFunction) -> TaskFunction:
        if name in TASKS:
            raise ValueError(f"task {name!r} is registered twice")
        TASKS[name] = fn
        return fn

    return register


# -- helpers for tasks --------------------------------------------------------------------
def student_line(exc: BaseException) -> str:
    """``file:line, in function: source`` of the innermost frame in the submission's files.

    A student needs the line of their own code, not the library frame where numpy finally
    complained; when no frame is theirs (an error at the task's own level) the innermost
    frame is given, and a SyntaxError gives the offending line of the file it could not
    compile. Frames of frozen or generated code (``<frozen importlib._bootstrap>``) are never
    chosen, and neither is a frame of the grader's own files: that error is the grader's
    (:data:`INSIDE_GRADER`), and a student has nothing to look up there.
    """
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if _is_file(f.filename)]
    chosen = None
    for frame in reversed(frames):
        if _scratch is not None and _is_within(Path(frame.filename), _scratch):
            chosen = frame
            break
    if chosen is None and isinstance(exc, SyntaxError) and exc.filename:
        text = (exc.text or "").strip()
        return f"{_shown_path(exc.filename)}:{exc.lineno}: {text}"
    if chosen is None and frames:
        chosen = frames[-1]
    if chosen is None or _is_within(Path(chosen.filename), GRADER_DIR):
        return ""
    return f"{_shown_path(chosen.filename)}:{chosen.lineno}, in {chosen.name}: {chosen.line}"


def describe(exc: BaseException) -> str:
    """One line for an exception: type, message (shortened) and the student's line; an error
    raised in the grader's own code, with no frame of the submission's, ends with
    :data:`INSIDE_GRADER` instead of a line."""
    try:
        message = str(exc)
    except Exception:  # a student's __str__ may raise too
        message = "<message not printable>"
    if len(message) > 500:
        message = message[:500] + "..."
    text = f"{type(exc).__name__}: {message}" if message else type(exc).__name__
    line = student_line(exc)
    if line:
        return f"{text} (at {line})"
    frames = traceback.extract_tb(exc.__traceback__)
    ours = frames and _is_within(Path(frames[-1].filename), GRADER_DIR)
    if ours and not isinstance(exc, SyntaxError | HandoutNameMissing):
        return f"{text} {INSIDE_GRADER}"
    return text


class HandoutNameMissing(AttributeError):
    """The student's class lacks a name the handout fixes (``self.ukf``, a callback): raised by
    the grader's code, but the submission's to fix, so it is described as theirs."""


def _is_file(filename: str) -> bool:
    """Whether a frame's file is a real one (not ``<frozen ...>``, ``<string>``): a relative
    name like that would resolve into the working directory, the scratch copy."""
    return bool(filename) and not filename.startswith("<")


def _is_within(path: Path, folder: Path) -> bool:
    try:
        path.resolve().relative_to(folder)
    except (ValueError, OSError):
        return False
    return True


def _shown_path(filename: str) -> str:
    if _scratch is not None and _is_within(Path(filename), _scratch):
        return str(Path(filename).resolve().relative_to(_scratch))
    return filename


def build_estimator(module: ModuleType, params: dict[str, Any], node: Any = None) -> Any:
    """Build the student's class as the handout does, on a virtual-time Node.

    ``UKFStateEstimator2D(node, loop_hz=..., ir_throttled=..., imu_throttled=...)`` on
    ``node`` (default: a ``ReplayNode`` with no events), with ``loop_hz`` and the throttle
    flags from ``params`` (defaults 30 Hz, False, False).
    """
    from pidrone.interfaces import ReplayNode
    from pidrone.services.student import CLASS_NAME

    cls = getattr(module, CLASS_NAME)
    return cls(
        ReplayNode([]) if node is None else node,
        loop_hz=float(params.get("loop_hz", 30.0)),
        ir_throttled=bool(params.get("ir_throttled", False)),
        imu_throttled=bool(params.get("imu_throttled", False)),
    )


def as_list(value: Any) -> Any:
    """An array-like return value as nested lists of floats (shape kept, so a grader can tell
    a (2,) answer from a (2, 1) one); anything that is not array-like raises TypeError."""
    import numpy as np

    if value is None or isinstance(value, (str, bytes, dict)):
        raise TypeError(f"returned {type(value).__name__}, not an array")
    return np.asarray(value, dtype=float).tolist()


# -- the tasks ----------------------------------------------------------------------------
@task("probe")
def probe(module: ModuleType, params: dict[str, Any]) -> dict[str, Any]:
    """Which of the handout's methods the class defines, without building it.

    Returns ``{"names": {name: bool}}`` for each name in ``HANDOUT_NAMES`` (True when the
    class has a callable of that name). Cheap, and it works on a submission whose
    ``__init__`` is still broken.
    """
    from pidrone.services.student import CLASS_NAME

    cls = getattr(module, CLASS_NAME)
    return {"names": {name: callable(getattr(cls, name, None)) for name in HANDOUT_NAMES}}


@task("call_transition")
def call_transition(module: ModuleType, params: dict[str, Any]) -> dict[str, Any]:
    """Call ``state_transition_function(np.array(x), dt, np.array(u))`` for each item.

    ``params["items"]`` is a list of ``{"x": [...], "dt": float, "u": [...]}``; optional
    ``loop_hz``, ``ir_throttled`` and ``imu_throttled`` go to the constructor. Returns
    ``{"outputs": [...]}`` in item order, each the returned array as lists, or a string
    describing what that item raised: one failing input never loses the others. Each call
    gets fresh arrays, so a function that modifies its input cannot affect the next item.
    """
    import numpy as np

    estimator = build_estimator(module, params)
    outputs: list[Any] = []
    for item in params.get("items", []):
        try:
            x = np.array(item["x"], dtype=float)
            u = np.array(item["u"], dtype=float)
            outputs.append(as_list(estimator.state_transition_function(x, float(item["dt"]), u)))
        except Exception as exc:
            outputs.append(describe(exc))
    return {"outputs": outputs}


@task("start_loop")
def start_loop(module: ModuleType, params: dict[str, Any]) -> dict[str, Any]:
    """Run ``start_loop()`` on a replay without sensor data for ``duration_s`` virtual seconds.

    A smoke test of the loop plumbing (``node.rate``, ``node.ok``, ``rate.sleep``): returns
    ``{"published": n, "virtual_s": t}``. Replays of real data are built on the same pattern.
    """
    from pidrone.interfaces import ReplayNode

    node = ReplayNode([], end_utime=round(float(params.get("duration_s", 1.0)) * 1e6))
    estimator = build_estimator(module, params, node)
    estimator.start_loop()
    return {"published": len(node.outputs), "virtual_s": node.now()}


@task("batch")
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
        from pidrone.services.student import DEFAULT_STUDENT_FILE, load_student_module

        assert _scratch is not None
        module = load_student_module(_scratch / DEFAULT_STUDENT_FILE)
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


def _register_harness_tasks() -> None:
    """The grader's checks drive the student's code through :mod:`.harness`."""
    from pidrone.grader.sandbox import harness

    for name, fn in harness.TASKS.items():
        task(name)(fn)


_register_harness_tasks()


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
    """Import what the tasks and the handout's file use while we are still trusted, so these
    imports happen before the limits (the CPU limit adds the time they took) and before
    Landlock narrows what may be read."""
    import numpy  # noqa: F401
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter  # noqa: F401

    import pidrone.interfaces
    import pidrone.services.student  # noqa: F401


def _readable_paths() -> list[str]:
    """What Landlock lets the submission read: the interpreter, system libraries, the two
    pidrone packages a submission imports and this package's child-side files only."""
    import pidrone.interfaces
    import pidrone.services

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
    the process is a zygote instead (:func:`_serve_zygote`).
    """
    config = json.loads((sys.argv if argv is None else argv)[-1])
    if os.getpid() == 1:
        _serve_as_init()
    if config.get("serve"):
        _serve_zygote(int(config["control_fd"]))
    _work(config)


def _work(config: dict[str, Any]) -> NoReturn:
    """Read the parameters, import the framework, confine, load the submission, run the task
    and answer: the whole life of one run (in a process of its own or forked by a zygote)."""
    global _scratch, _result_fd, _helper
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
        _scratch = Path(config["scratch"]).resolve()
        _preload()
        from pidrone.services.student import DEFAULT_STUDENT_FILE, load_student_module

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
        module = load_student_module(_scratch / DEFAULT_STUDENT_FILE)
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


# -- the zygote ---------------------------------------------------------------------------
def _serve_zygote(control_fd: int) -> NoReturn:
    """Import the framework once, then fork one worker per request, one at a time.

    A request is a datagram on the control socket: the run's config (JSON) with four file
    descriptors, the run's stdin, stdout, stderr and result pipe. The worker takes them, leaves
    the control socket behind and lives exactly as a run in a process of its own would
    (:func:`_work`); the zygote waits for it and answers ``{"exit": code, "cpu": seconds}``
    (a signal as 128 + its number, as init reports one). The zygote never runs student code
    and cannot be reached from a worker: undumpable (no ptrace), and each worker is confined
    in a Landlock domain of its own that scopes signals (see :mod:`pidrone.grader.sandbox.zygote`).
    """
    import socket

    control = socket.socket(fileno=control_fd)
    try:
        _preload()
        confine.make_undumpable()
        control.sendall(b'{"ready": true}')
    except Exception as exc:
        with contextlib.suppress(OSError):
            control.sendall(_dumps({"failed": f"{type(exc).__name__}: {exc}"}).encode())
        _exit(3)
    while True:
        try:
            message, fds, _, _ = socket.recv_fds(control, 1 << 16, 4)
        except OSError:
            _exit(0)
        if not message or len(fds) != 4:
            _exit(0)  # the grader is gone (or said nothing sensible): so are we
        worker = os.fork()
        if worker == 0:
            control.close()
            _become_worker(json.loads(message), fds)
        for fd in fds:
            os.close(fd)
        while True:
            try:
                _, status, usage = os.wait4(worker, 0)
                break
            except InterruptedError:
                continue
        code = os.waitstatus_to_exitcode(status)
        report = {"exit": code if code >= 0 else 128 - code, "cpu": usage.ru_utime + usage.ru_stime}
        try:
            control.sendall(_dumps(report).encode())
        except OSError:
            _exit(0)


def _become_worker(config: dict[str, Any], fds: list[int]) -> NoReturn:
    """In a freshly forked worker: take the run's pipes as stdin, stdout, stderr and the
    result pipe, move into its scratch folder and run it."""
    import tempfile

    stdin_fd, stdout_fd, stderr_fd, result_fd = fds
    os.setsid()
    for source, target in ((stdin_fd, 0), (stdout_fd, 1), (stderr_fd, 2)):
        os.dup2(source, target)
        os.close(source)
    scratch = str(config["scratch"])
    os.chdir(scratch)
    os.environ["HOME"] = os.environ["TMPDIR"] = scratch
    tempfile.tempdir = None
    _work({**config, "result_fd": result_fd, "forked": True})


if __name__ == "__main__":
    main()
