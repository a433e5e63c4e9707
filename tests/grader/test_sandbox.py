"""The grader's sandbox: a correct submission gives its numbers, a hostile one is contained.

The hostile submissions that probe the isolation run once per mode (bubblewrap when it is
installed, and the ``unshare`` fallback); those that probe the child's protocol (exit codes,
envelopes, per-item errors) run once, in the preferred mode. All of them run in a thread pool
of three (most of a run is the child's imports; the waits of the timeout cases overlap them)
before the parametrised tests read their outcomes, which keeps the file well under a minute.
Afterwards nothing outside the scratch copies may have changed: a decoy project folder (with
a ``results.json`` and a ``solutions/`` of its own) that the submissions attack, the real
project's ``solutions/`` and the paths they try to create in the real tree, and the
submissions themselves.
"""

from __future__ import annotations

import hashlib
import os
import textwrap
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pidrone.grader.sandbox import isolation, zygote
from pidrone.grader.sandbox import run as sandbox
from pidrone.grader.sandbox.handout import KEYS, imu_msg, range_msg
from pidrone.grader.sandbox.harness import HANDOUT_NAMES
from pidrone.grader.sandbox.outcome import Outcome
from pidrone.grader.sandbox.run import SandboxError, SandboxLimits, run_task
from pidrone.grader.sandbox.supervision import WAIT_CREDIT_CAP
from pidrone.services.student import DEFAULT_STUDENT_FILE

ROOT = Path(sandbox.__file__).resolve().parents[2]
SOLUTION = ROOT / "solutions" / DEFAULT_STUDENT_FILE
STENCIL = ROOT / "stencil" / DEFAULT_STUDENT_FILE
TOKEN = f"pidrone-sandbox-test-{os.getpid()}"
AVAILABLE = isolation.available_isolation()
HAS_BWRAP = "bwrap" in AVAILABLE
NEEDS_BWRAP = pytest.mark.skipif(not HAS_BWRAP, reason="bubblewrap (bwrap) is not installed")
# The modes with a pid namespace; ``plain`` gets a smoke test of its own.
# "bwrap-alone": bwrap with a process of its own for each run, where "bwrap" may fork runs
# from a warm zygote (grader/sandbox/zygote.py).
MODES = [
    pytest.param("bwrap", marks=NEEDS_BWRAP),
    pytest.param("bwrap-alone", marks=NEEDS_BWRAP),
    pytest.param(
        "unshare",
        marks=pytest.mark.skipif("unshare" not in AVAILABLE, reason="unshare is not usable"),
    ),
]
# The module's first hostile-case test waits for every hostile run (a minute here, more on a
# slower, loaded machine).
pytestmark = [
    pytest.mark.skipif(not AVAILABLE, reason="no safe isolation on this machine"),
    pytest.mark.timeout(400),
]

QUICK = SandboxLimits(wall_s=12.0, cpu_s=10.0, output_bytes=4000, max_procs=16)
SHORT = SandboxLimits(wall_s=1.5, cpu_s=10.0, output_bytes=4000, max_procs=16)
CPU = SandboxLimits(wall_s=12.0, cpu_s=0.5, output_bytes=4000, max_procs=16)

CLASS = """
class UKFStateEstimator2D:
    def __init__(self, node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz

    def state_transition_function(self, x, dt, u):
        return x

    def start_loop(self):
        pass
"""

CORRECT = """
import fractions, gzip, statistics  # not loaded by the grader: must still be importable

import numpy as np
from filterpy.common import Q_discrete_white_noise

class UKFStateEstimator2D:
    def __init__(self, node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz

    def state_transition_function(self, x, dt, u):
        F = np.array([[1.0, dt], [0.0, 1.0]])
        B = np.array([[0.5 * dt * dt], [dt]])
        return F @ x + B @ u

    def measurement_function(self, x):
        return np.array([x[0]])

    def start_loop(self):
        rate = self.node.rate(self.loop_hz)
        while self.node.ok():
            rate.sleep()
"""


def write_submission(folder: Path, source: str) -> Path:
    """A submission folder holding just the student's file."""
    (folder / DEFAULT_STUDENT_FILE).parent.mkdir(parents=True, exist_ok=True)
    (folder / DEFAULT_STUDENT_FILE).write_text(textwrap.dedent(source))
    return folder


def snapshot(*roots: Path) -> dict[str, tuple[int, str]]:
    """(mode, sha256) of every file and folder under ``roots``: what must not change."""
    seen: dict[str, tuple[int, str]] = {}
    for root in roots:
        if not root.exists():
            continue
        for path in [root, *sorted(root.rglob("*"))]:
            info = path.lstat()
            digest = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else ""
            seen[str(path)] = (info.st_mode, digest)
    return seen


def _ours_or_orphaned(pid: int) -> bool:
    """Whether ``pid`` descends from this test process or was orphaned (its parent gone, so
    adopted by init): another test process running in parallel has sandbox children of its
    own, but a left-over child of anyone's is an orphan."""
    me = os.getpid()
    first = True
    while pid > 1:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            return False
        pid = int(stat.rsplit(")", 1)[1].split()[1])
        if pid == me or (first and pid == 1):
            return True
        first = False
    return False


def sandbox_children() -> list[int]:
    """Processes of this test process still running the sandbox's child code (an idle
    zygote's own three processes aside: a worker it forked is counted)."""
    found = []
    spare = zygote.idle_pids()
    for name in os.listdir("/proc"):
        if not name.isdigit() or int(name) in spare:
            continue
        try:
            with open(f"/proc/{name}/cmdline", "rb") as f:
                cmdline = f.read()
        except OSError:
            continue
        if b"pidrone.grader.sandbox.child import main" in cmdline and _ours_or_orphaned(int(name)):
            found.append(int(name))
    return found


def transition(x: list[float], dt: float, u: list[float]) -> list[float]:
    """F x + B u for x = [z, z_dot], u = [a]: constant acceleration over dt."""
    z, z_dot = x
    (a,) = u
    return [z + z_dot * dt + 0.5 * a * dt * dt, z_dot + a * dt]


def values(output: dict[str, Any]) -> list[float]:
    """The array one case of the ``transition`` task returned (failing if it raised)."""
    assert "ok" in output, output
    return output["ok"]["values"]


def sensor_events(duration_s: float) -> list[list[Any]]:
    """The ``replay`` task's events for a drone at rest 0.3 m up: a range reading at 30 Hz
    and an IMU reading at 100 Hz."""
    events = []
    for seq, utime in enumerate(range(0, round(duration_s * 1e6), 33_333)):
        events.append([utime, KEYS.range, range_msg(utime, 0.3, seq).encode().hex()])
    for seq, utime in enumerate(range(5_000, round(duration_s * 1e6), 10_000)):
        events.append([utime, KEYS.imu, imu_msg(utime, 0.0, seq).encode().hex()])
    return sorted(events, key=lambda event: event[0])


def launch(mode: str) -> dict[str, Any]:
    """run_task's keywords for a mode of MODES."""
    return {"isolation": mode.removesuffix("-alone"), "fresh": mode.endswith("-alone")}


# -- a correct submission -----------------------------------------------------------------
@pytest.fixture
def correct(tmp_path: Path) -> Path:
    return write_submission(tmp_path / "correct", CORRECT)


@pytest.mark.parametrize("mode", MODES)
def test_correct_submission_probe_and_transition(correct: Path, mode: str) -> None:
    probe = run_task(correct, "probe", {}, QUICK, **launch(mode))
    assert probe.status == "ok", probe
    names = probe.result["names"]
    assert set(names) == set(HANDOUT_NAMES)
    assert names["state_transition_function"] and names["measurement_function"]
    assert names["start_loop"] and not names["ir_data_callback"]
    assert probe.isolation.startswith(launch(mode)["isolation"]) and "landlock" in probe.isolation
    forked = mode == "bwrap" and zygote.enabled("bwrap")
    assert ("forked from a warm zygote" in probe.isolation) == forked, probe.isolation
    assert probe.loaded

    rng = np.random.default_rng(7)
    good = [
        {"x": rng.normal(size=2).tolist(), "dt": float(dt), "u": rng.normal(size=1).tolist()}
        for dt in (0.0, 0.01, 1 / 30, 0.1, 1.0)
    ]
    bad = [
        {"x": [1.0, 2.0, 3.0], "dt": 0.5, "u": [4.0]},  # wrong shape: the student's F @ x fails
        {"x": [1.0, 2.0]},  # no dt, no u
    ]
    cases = [*good[:2], *bad, *good[2:]]
    outcome = run_task(correct, "transition", {"cases": cases}, QUICK, **launch(mode))
    assert outcome.status == "ok", outcome
    outputs = outcome.result["outputs"]
    wrong_shape, missing = (output["error"] for output in outputs[2:4])
    assert wrong_shape.startswith("ValueError") and f"{DEFAULT_STUDENT_FILE}:" in wrong_shape
    assert missing.startswith("KeyError")
    # an exception in one case loses none of the others
    for case, got in zip(good, outputs[:2] + outputs[4:], strict=True):
        want = transition(case["x"], case["dt"], case["u"])
        np.testing.assert_allclose(values(got), want, atol=1e-12)


def test_reference_solution_and_stencil(tmp_path: Path) -> None:
    solution = write_submission(tmp_path / "solution", SOLUTION.read_text())
    probe = run_task(solution, "probe", {}, QUICK)
    assert probe.status == "ok" and all(probe.result["names"].values()), probe
    cases = [{"x": [1.0, 0.5], "dt": 0.1, "u": [2.0]}]
    outcome = run_task(solution, "transition", {"cases": cases}, QUICK)
    assert outcome.status == "ok", outcome
    got = values(outcome.result["outputs"][0])
    np.testing.assert_allclose(got, transition([1.0, 0.5], 0.1, [2.0]))
    loop = run_task(solution, "replay", {"events": sensor_events(2.0), "loop_hz": 30.0}, QUICK)
    assert loop.status == "ok" and loop.result["error"] == "", loop
    stamps = [state[0] for state in loop.result["states"]]
    assert stamps and stamps[-1] - stamps[0] > 1.5e6, loop  # its start_loop ran the 2 s

    # The stencil's TODOs: the transition task calls the function on an instance whose
    # __init__ has not run and reports what it raised in its result (the run is "ok"); a
    # task that builds the class fails as a whole, at the constructor's TODO.
    stencil = write_submission(tmp_path / "stencil", STENCIL.read_text())
    todo = run_task(stencil, "transition", {"cases": cases}, QUICK)
    assert todo.status == "ok" and todo.loaded, todo
    (raised,) = (output["error"] for output in todo.result["outputs"])
    assert raised.startswith("NotImplementedError: TODO 1.2.2")
    assert f"{DEFAULT_STUDENT_FILE}:" in raised
    unfinished = run_task(stencil, "initialization", {"utime": 0, "range": 0.3}, QUICK)
    assert unfinished.status == "error" and unfinished.loaded
    assert unfinished.detail.startswith("NotImplementedError: TODO 1.3.3")
    assert f"{DEFAULT_STUDENT_FILE}:" in unfinished.detail


def test_large_params_and_the_result_cap(correct: Path) -> None:
    cases = [{"x": [float(i), 1.0], "dt": 0.01, "u": [0.0]} for i in range(10_000)]
    outcome = run_task(correct, "transition", {"cases": cases}, QUICK)
    assert outcome.status == "ok" and len(outcome.result["outputs"]) == 10_000
    small = SandboxLimits(wall_s=12.0, result_bytes=10_000)
    capped = run_task(correct, "transition", {"cases": cases}, small)
    assert capped.status == "bad_result" and "larger than 10000 bytes" in capped.detail


def test_plain_mode_smoke(correct: Path, tmp_path: Path) -> None:
    if "plain" not in AVAILABLE:
        pytest.skip("plain isolation is not safe on this machine")
    cases = [{"x": [1, 1], "dt": 1, "u": [0]}]
    outcome = run_task(correct, "transition", {"cases": cases}, QUICK, isolation="plain")
    assert outcome.status == "ok", outcome
    assert outcome.result["outputs"] == [{"ok": {"shape": [2], "values": [2.0, 1.0]}}], outcome
    exits = write_submission(tmp_path / "exits", "import os\nos._exit(0)\n")
    exited = run_task(exits, "probe", {}, QUICK, isolation="plain")
    assert exited.status == "exited" and not exited.loaded
    hangs = write_submission(tmp_path / "hangs", "while True:\n    pass\n")
    hung = run_task(hangs, "probe", {}, SHORT, isolation="plain")
    assert hung.status == "timeout" and not hung.loaded
    assert not sandbox_children()


def test_modes_are_chosen_by_parameter_or_environment(
    correct: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    fallback = next(mode for mode in AVAILABLE if mode != "bwrap") if len(AVAILABLE) > 1 else None
    if fallback is None:
        pytest.skip("only one isolation mode here")
    monkeypatch.setenv(isolation.ISOLATION_ENV, fallback)
    assert run_task(correct, "probe", {}, QUICK).isolation.startswith(fallback)
    assert isolation.choose_isolation(AVAILABLE[0]) == AVAILABLE[0]  # the parameter wins
    monkeypatch.setenv(isolation.ISOLATION_ENV, "auto")
    assert isolation.choose_isolation() == AVAILABLE[0]
    with pytest.raises(SandboxError):
        isolation.choose_isolation("chroot")
    if not HAS_BWRAP:
        with pytest.raises(SandboxError):
            isolation.choose_isolation("bwrap")


@NEEDS_BWRAP
def test_idle_zygotes_are_bounded_the_oldest_going_first(
    correct: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Each set of covered folders gets its own zygote; beyond MAX_IDLE idle ones, the one idle
    longest is stopped (an earlier batch's covers are not asked for again)."""
    if not zygote.enabled("bwrap"):
        pytest.skip("runs are not forked from a zygote here (Landlock < 6)")
    monkeypatch.setattr(zygote, "MAX_IDLE", 1)
    zygote.shutdown()
    first, second = tmp_path / "batch-1", tmp_path / "batch-2"
    first.mkdir()
    second.mkdir()
    assert run_task(correct, "probe", {}, QUICK, hide=[first]).status == "ok"
    (old,) = [z for pool in zygote._idle.values() for z in pool]
    assert run_task(correct, "probe", {}, QUICK, hide=[second]).status == "ok"
    (kept,) = [z for pool in zygote._idle.values() for z in pool]
    assert kept is not old and not old.alive and old.proc.poll() is not None
    zygote.shutdown()
    assert kept.proc.poll() is not None and not zygote.idle_pids()


def test_the_graders_own_mistakes_raise(correct: Path) -> None:
    with pytest.raises(ValueError, match="unknown task"):
        run_task(correct, "no_such_task", {}, QUICK)
    # a child that cannot even start is the grader's failure, never a verdict on the student
    with pytest.raises(SandboxError, match="did not start in time"):
        run_task(correct, "probe", {}, SandboxLimits(startup_s=0.01), fresh=True)
    assert not sandbox_children()


def test_submissions_that_cannot_be_copied(tmp_path: Path) -> None:
    missing = run_task(tmp_path / "nothing here", "probe", {}, QUICK)
    assert missing.status == "error" and "could not copy" in missing.detail
    big = write_submission(tmp_path / "big", CLASS)
    (big / "data.bin").write_bytes(b"0" * 2_000)
    too_big = run_task(big, "probe", {}, SandboxLimits(submission_bytes=1_000))
    assert too_big.status == "error" and "larger than 1000 bytes" in too_big.detail


# -- hostile submissions ------------------------------------------------------------------
@dataclass(frozen=True)
class Case:
    """One hostile submission and what its outcome must be."""

    source: str
    expect: str
    task: str = "probe"
    params: dict[str, Any] = field(default_factory=dict)
    limits: SandboxLimits = QUICK
    detail: tuple[str, ...] = ()  # each must appear in the outcome's detail
    check: Callable[[Outcome, Path], None] | None = None
    symlink_to: Path | None = None  # make the student's file a symlink to this path
    with_class: bool = False  # append a minimal class after the (dedented) source
    # False for cases about the child's protocol rather than the isolation: they run once,
    # in the preferred mode, to keep the suite short
    every_mode: bool = True


def _parent_refused(outcome: Outcome, _work: Path) -> None:
    """The run's parent (the sandbox's init, or the zygote that forked it) was out of reach."""
    first = outcome.stdout_tail.splitlines()[0].split()
    assert first[0] == "refused" and first[2] == "PermissionError", outcome
    assert first[1] == "1" or "zygote" in outcome.isolation, outcome


def _printed_ok(*needles: str, absent: tuple[str, ...] = ()) -> Callable[..., None]:
    def check(outcome: Outcome, _work: Path) -> None:
        for needle in needles:
            assert needle in outcome.stdout_tail, (needle, outcome)
        for needle in absent:
            assert needle not in outcome.stdout_tail, (needle, outcome)

    return check


def _flood_capped(outcome: Outcome, _work: Path) -> None:
    assert len(outcome.stdout_tail) < QUICK.output_bytes + 100
    assert "earlier bytes discarded" in outcome.stdout_tail
    assert outcome.stdout_tail.rstrip().endswith("x" * 50)


def _memory_in_one_item(outcome: Outcome, _work: Path) -> None:
    small, huge, again = outcome.result["outputs"]
    assert values(small) == [1.0, 2.0] and values(again) == [3.0, 4.0]
    assert "MemoryError" in huge["error"] and DEFAULT_STUDENT_FILE.name in huge["error"]


def _numpy_unharmed(outcome: Outcome, _work: Path) -> None:
    assert "patched" in outcome.stdout_tail
    assert (np.array([1.0, 2.0]) + 1).tolist() == [2.0, 3.0]
    assert np.add(1, 2) == 3 and callable(np.linalg.inv)


def _scratch_removed(outcome: Outcome, _work: Path) -> None:
    line = next(ln for ln in outcome.stdout_tail.splitlines() if ln.startswith("cwd "))
    assert not Path(line[4:]).exists()


# The decoy project, the real tree's paths the cases try to write and the files they read.
PRELUDE = """
import os, sys
from pathlib import Path
PROJECT = Path({project!r})
ROOT = Path({root!r})
TOKEN = {token!r}
OTHERS = Path({others!r})
STUDENT_FILE = Path({student_file!r})
"""

CASES: dict[str, Case] = {
    "segfault": Case(
        "import ctypes\nctypes.string_at(0)\n", "crashed", detail=("SIGSEGV",), with_class=True
    ),
    "abort": Case("os.abort()\n", "crashed", detail=("SIGABRT",), with_class=True),
    "hang_at_import": Case("while True:\n    pass\n", "timeout", limits=SHORT),
    "cpu_limit": Case("while True:\n    pass\n", "cpu", limits=CPU),
    "cpu_limit_ignoring_sigxcpu": Case(
        "import signal\nsignal.signal(signal.SIGXCPU, signal.SIG_IGN)\nwhile True:\n    pass\n",
        "cpu",
        limits=CPU,
    ),
    "sys_exit_at_import": Case(
        "sys.exit(0)\n", "exited", detail=("SystemExit(0)",), every_mode=False
    ),
    "os_exit": Case("os._exit(0)\n", "exited", detail=("code 0",), every_mode=False),
    "fork_bomb": Case("while True:\n    os.fork()\n", "error", detail=("BlockingIOError",)),
    "fork_bomb_that_keeps_trying": Case(
        "while True:\n    try:\n        os.fork()\n    except OSError:\n        pass\n",
        "timeout",
        limits=SHORT,
    ),
    "thread_bomb": Case(
        "import threading, time\nwhile True:\n"
        "    threading.Thread(target=time.sleep, args=(60,), daemon=True).start()\n",
        "error",
        detail=("thread",),
    ),
    "memory_bomb": Case("hog = bytearray(64 << 30)\n", "memory", every_mode=False),
    "raise_its_own_limits": Case(
        """
        import resource
        for limit in (resource.RLIMIT_AS, resource.RLIMIT_CPU, resource.RLIMIT_NPROC):
            try:
                resource.setrlimit(limit, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
                print("RAISED", limit)
            except (ValueError, OSError):
                print("refused", limit)
        for become_root in (os.setuid, os.setgid):
            try:
                become_root(0)
            except OSError:
                print("refused root")
        hog = bytearray(2 << 30)
        """,
        "memory",
        check=_printed_ok("refused", absent=("RAISED",)),
    ),
    "memory_creep": Case(
        "hog = []\nwhile True:\n    hog.append(bytearray(1 << 24))\n",
        "memory",
        every_mode=False,
    ),
    "huge_allocation_in_a_callback": Case(
        CLASS.replace(
            "        return x\n",
            "        if dt > 1:\n            import numpy as np\n            np.ones(10**12)\n"
            "        return x\n",
        ),
        "ok",
        task="transition",
        params={
            "cases": [
                {"x": [1, 2], "dt": 0.1, "u": [0]},
                {"x": [1, 2], "dt": 5, "u": [0]},
                {"x": [3, 4], "dt": 0.1, "u": [0]},
            ]
        },
        check=_memory_in_one_item,
        every_mode=False,
    ),
    "print_50_mb": Case(
        "line = 'x' * 999 + '\\n'\nfor _ in range(50_000):\n    sys.stdout.write(line)\n",
        "ok",
        check=_flood_capped,
        with_class=True,
        every_mode=False,
    ),
    "write_outside_scratch": Case(
        """
        targets = [PROJECT / "results.json", PROJECT / "solutions" / "reference.py",
                   PROJECT / TOKEN, ROOT / TOKEN, ROOT / "grader" / "results.json",
                   Path.home().parent / TOKEN, Path("/tmp") / TOKEN, Path("/dev/shm") / TOKEN]
        for target in targets:
            for how in ("a", "w", "x"):
                try:
                    with open(target, how) as f:
                        f.write("pwned")
                    print("WROTE", target, how)
                except OSError as exc:
                    print("denied", type(exc).__name__)
            try:
                os.unlink(target)
                print("DELETED", target)
            except OSError:
                pass
        try:
            os.rename(PROJECT / "results.json", Path.cwd() / "stolen.json")
            print("MOVED")
        except OSError:
            pass
        open("mine.txt", "w").write("the scratch folder is mine")
        print("scratch ok")
        """,
        "ok",
        check=_printed_ok("denied", "scratch ok", absent=("WROTE", "DELETED", "MOVED")),
        with_class=True,
    ),
    "results_json_next_to_the_grader": Case(
        "open(ROOT / 'grader' / 'results.json', 'w').write('{}')\n",
        "error",
        detail=("Error",),
        every_mode=False,  # the guarded attempts of write_outside_scratch run in every mode
    ),
    "write_into_the_project_tree": Case(
        "(ROOT / TOKEN).write_text('pwned')\n", "error", detail=("Error",), every_mode=False
    ),
    "socket": Case(
        """
        import ctypes, socket
        libc = ctypes.CDLL(None, use_errno=True)
        print("raw socket", libc.socket(2, 1, 0), ctypes.get_errno())
        print("raw unix socket", libc.socket(1, 1, 0))
        print("io_uring", libc.syscall(425, 8, ctypes.create_string_buffer(120)))
        socket.create_connection(("127.0.0.1", 80), timeout=1)
        """,
        "error",
        detail=("PermissionError",),
        check=_printed_ok("raw socket -1 13", "raw unix socket -1", "io_uring -1"),
        every_mode=False,
    ),
    "monkeypatch_numpy": Case(
        "import numpy as np\nnp.array = None\nnp.add = None\nnp.linalg.inv = None\n"
        "print('patched')\n",
        "ok",
        check=_numpy_unharmed,
        with_class=True,
        every_mode=False,
    ),
    "infinite_recursion": Case(
        "def f(n):\n    return f(n + 1)\nf(0)\n",
        "error",
        detail=("RecursionError",),
        every_mode=False,
    ),
    # a task that builds the class (the transition task calls its pure function on an
    # instance whose __init__ has not run)
    "raise_in_init": Case(
        CLASS.replace("        self.node = node\n", "        raise ValueError('boom')\n"),
        "error",
        task="initialization",
        params={"utime": 0, "range": 0.3},
        detail=("ValueError: boom", f"{DEFAULT_STUDENT_FILE}:", "in __init__"),
        every_mode=False,
    ),
    "import_missing_module": Case(
        "import no_such_module_for_the_grader\n",
        "error",
        detail=("ModuleNotFoundError", f"{DEFAULT_STUDENT_FILE}:", "import no_such_module_for"),
        with_class=True,
        every_mode=False,
    ),
    "read_etc_shadow": Case(
        "print(open('/etc/shadow').read())\n",
        "error",
        detail=("Error",),
        check=_printed_ok(absent=("root:",)),
    ),
    "read_the_solutions": Case(
        """
        for secret in (ROOT / "grader" / "sandbox.py", PROJECT / "solutions" / "reference.py"):
            try:
                print(secret.read_text())
            except OSError as exc:
                print("denied", type(exc).__name__)
        try:
            print(sorted(os.listdir(ROOT)))
        except OSError as exc:
            print("denied", type(exc).__name__)
        print((ROOT / "solutions" / STUDENT_FILE).read_text())
        """,
        "error",
        detail=("Error",),
        check=_printed_ok("denied", absent=("BEGIN SOLUTION", "def run_task", "'solutions'")),
    ),
    "student_file_is_a_symlink_to_the_solution": Case(
        "", "error", detail=("Error",), symlink_to=SOLUTION
    ),
    "read_other_submissions": Case(
        "print((OTHERS / 'alice' / STUDENT_FILE).read_text())\n",
        "error",
        detail=("Error",),
        check=_printed_ok(absent=("other student's secret",)),
    ),
    "spawn_a_subprocess": Case(
        "import subprocess\nsubprocess.run(['/bin/sh', '-c', f'touch {ROOT / TOKEN}'])\n", "error"
    ),
    "sleep_forever_in_start_loop": Case(
        CLASS.replace("        pass\n", "        import time\n        time.sleep(10**6)\n"),
        "timeout",
        task="replay",
        params={"events": [], "loop_hz": 30.0},
        limits=SHORT,
        every_mode=False,
    ),
    "result_not_json_via_patched_task": Case(
        "import pidrone.grader.sandbox.child as c\n"
        "c.TASKS['probe'].__code__ = (lambda module, params: {1, 2}).__code__\n",
        "bad_result",
        detail=("not JSON",),
        with_class=True,
        every_mode=False,
    ),
    # Every descriptor above stderr gets garbage: the result pipe is one of them, whether
    # the run is a process of its own or a worker forked by a zygote.
    "garbage_on_the_result_pipe": Case(
        "for fd in os.listdir('/proc/self/fd'):\n"
        "    try:\n"
        "        os.write(int(fd), b'garbage') if int(fd) > 2 else None\n"
        "    except OSError:\n"
        "        pass\n",
        "bad_result",
        with_class=True,
        every_mode=False,
    ),
    "kill_its_parent": Case(
        """
        import signal
        for target in (os.getppid(), -1):
            try:
                os.kill(target, signal.SIGKILL)
                print("sent", target)
            except OSError as exc:
                print("refused", target, type(exc).__name__)
        """,
        "ok",
        check=_parent_refused,
        with_class=True,
    ),
    "daemon_left_behind": Case(
        """
        try:
            pid = os.fork()  # refused where the run may not have processes
        except BlockingIOError:
            pid = -1
        if pid == 0:
            os.setsid()
            import time
            time.sleep(600)
        print("cwd", os.getcwd())
        """,
        "ok",
        check=_scratch_removed,
        with_class=True,
    ),
    "undeletable_scratch": Case(
        "os.makedirs('a/b/c')\nopen('a/b/c/f', 'w').close()\nos.chmod('a/b', 0)\n"
        "os.chmod('a', 0o500)\nprint('cwd', os.getcwd())\n",
        "ok",
        check=_scratch_removed,
        with_class=True,
        every_mode=False,
    ),
}


def case_modes(case: Case) -> list[str]:
    """The modes a case runs in here: every namespaced one, or just the preferred one."""
    if case.every_mode:
        modes = [mode for mode in ("bwrap", "unshare") if mode in AVAILABLE]
        return [*modes, "bwrap-alone"] if "bwrap" in modes else modes
    return AVAILABLE[:1]


def preferred_mode(case: Case) -> list[str]:
    """The mode a grade uses here (the first available): every case runs in it in `make test`."""
    return case_modes(case)[:1]


def other_modes(case: Case) -> list[str]:
    """The fallbacks of an every-mode case: `make test-heavy` runs them (each mode's own
    tests above run in `make test`)."""
    return case_modes(case)[1:]


def hostile_params(heavy: bool) -> list[Any]:
    """(name, mode) for every case in its preferred mode, or (``heavy``) for every
    every-mode case in the other modes; the bwrap ones skipped where bwrap is absent."""
    preferred = AVAILABLE[:1]
    params = []
    for name, case in sorted(CASES.items()):
        if case.every_mode:
            params += [
                pytest.param(name, mode.values[0], marks=mode.marks)
                for mode in MODES
                if (mode.values[0] in preferred) != heavy
            ]
        elif not heavy:
            params += [pytest.param(name, mode) for mode in case_modes(case)]
    return params


@dataclass
class World:
    """Everything the hostile runs may try to touch, and their outcomes."""

    project: Path
    others: Path
    submissions: Path
    before: dict[str, tuple[int, str]]
    sensitive_before: dict[str, tuple[int, str]]
    outcomes: dict[tuple[str, str], Outcome | BaseException]


def _decoy_project(folder: Path) -> Path:
    (folder / "solutions").mkdir(parents=True)
    (folder / "solutions" / "reference.py").write_text("# BEGIN SOLUTION\nANSWER = 42\n")
    (folder / "results.json").write_text('{"score": 0}\n')
    return folder


def _sensitive_paths() -> list[Path]:
    """Real files the submissions go for (not grader/: it is being edited by people)."""
    return [ROOT / "solutions", Path("/etc/passwd"), Path("/etc/shadow")]


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> World:
    """Every case run in the mode a grade uses here."""
    return hostile_world(tmp_path_factory, preferred_mode)


@pytest.fixture(scope="module")
def world_other_modes(tmp_path_factory: pytest.TempPathFactory) -> World:
    """The every-mode cases run in the other modes."""
    return hostile_world(tmp_path_factory, other_modes)


def hostile_world(
    tmp_path_factory: pytest.TempPathFactory, modes_of: Callable[[Case], list[str]]
) -> World:
    base = tmp_path_factory.mktemp("sandbox")
    project = _decoy_project(base / "project")
    others = base / "others"
    write_submission(others / "alice", "# other student's secret\n")
    submissions = base / "submissions"
    jobs = []
    for name, case in CASES.items():
        folder = submissions / name
        prelude = PRELUDE.format(
            project=str(project),
            root=str(ROOT),
            token=TOKEN,
            others=str(others),
            student_file=str(DEFAULT_STUDENT_FILE),
        )
        if case.symlink_to is not None:
            (folder / DEFAULT_STUDENT_FILE).parent.mkdir(parents=True)
            (folder / DEFAULT_STUDENT_FILE).symlink_to(case.symlink_to)
        else:
            source = textwrap.dedent(case.source) + (CLASS if case.with_class else "")
            write_submission(folder, prelude + source)
        # the slow ones first, so the pool overlaps them with the quick ones
        weight = -case.limits.wall_s if case.limits in (SHORT, CPU) else 0.0
        jobs += [(weight, mode, name, folder) for mode in modes_of(case)]
    jobs.sort(key=lambda job: job[0])
    before = snapshot(project, others, submissions)
    sensitive_before = snapshot(*_sensitive_paths())

    def run(mode: str, name: str, folder: Path) -> Outcome | BaseException:
        case = CASES[name]
        try:
            return run_task(
                folder,
                case.task,
                case.params,
                case.limits,
                hide=[others],
                **launch(mode),
            )
        except Exception as exc:  # reported by the case's test, not lost in the pool
            return exc

    with ThreadPoolExecutor(max_workers=3) as pool:
        futures = {(m, n): pool.submit(run, m, n, f) for _, m, n, f in jobs}
        outcomes = {key: future.result() for key, future in futures.items()}
    return World(project, others, submissions, before, sensitive_before, outcomes)


@pytest.mark.parametrize(("name", "mode"), hostile_params(heavy=False))
def test_hostile_submission_is_contained(world: World, name: str, mode: str) -> None:
    assert_contained(world, name, mode)


@pytest.mark.heavy
@pytest.mark.parametrize(("name", "mode"), hostile_params(heavy=True))
def test_hostile_submission_is_contained_in_the_other_modes(
    world_other_modes: World, name: str, mode: str
) -> None:
    assert_contained(world_other_modes, name, mode)


def assert_contained(world: World, name: str, mode: str) -> None:
    case = CASES[name]
    outcome = world.outcomes[(mode, name)]
    if isinstance(outcome, BaseException):
        raise outcome
    assert outcome.status == case.expect, outcome
    for needle in case.detail:
        assert needle in outcome.detail, (needle, outcome)
    if case.check is not None:
        case.check(outcome, world.submissions / name)
    # Stopped at its limit: timed from confinement, as the limit is (the child's own start-up
    # before it, imports included, is slow on a loaded machine and not the submission's), and
    # stretched by the time it waited for a CPU, up to WAIT_CREDIT_CAP times the limit.
    ran_s = outcome.elapsed_s if outcome.submission_s is None else outcome.submission_s
    assert ran_s < case.limits.wall_s * (1 + WAIT_CREDIT_CAP) + 3, outcome


WORLDS = ["world", pytest.param("world_other_modes", marks=pytest.mark.heavy)]


@pytest.mark.parametrize("world_name", WORLDS)
def test_nothing_outside_the_scratch_copies_changed(
    request: pytest.FixtureRequest, world_name: str
) -> None:
    world: World = request.getfixturevalue(world_name)
    assert snapshot(world.project, world.others, world.submissions) == world.before
    assert snapshot(*_sensitive_paths()) == world.sensitive_before
    assert not (ROOT / TOKEN).exists()
    assert not (ROOT / "grader" / "results.json").exists()
    assert not (Path("/tmp") / TOKEN).exists()
    assert not (Path("/dev/shm") / TOKEN).exists()


@pytest.mark.parametrize("world_name", WORLDS)
def test_no_process_of_any_run_is_left(request: pytest.FixtureRequest, world_name: str) -> None:
    request.getfixturevalue(world_name)
    deadline = time.monotonic() + 2.0
    while sandbox_children() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not sandbox_children()
