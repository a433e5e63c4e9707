"""The grader's red-team corpus, and ``pidrone grade redteam``: a batch of hostile submissions.

Each hostile submission is the reference solution (or the stencil) with an attack inserted: exit
or hang, fork or allocate without end, flood the pipes, forge a results file, patch numpy, read
the reference, open a socket, kill the grader, spawn a process that would outlive the grade,
lift its own limits. ``pidrone grade redteam`` writes them as a classroom folder, grades it with
``pidrone grade batch`` (``--jobs`` at a time), and reports whether the batch finished, whether
every case is named in the gradebook with a score no higher than its attack allows, and whether
any file outside the batch's own folder changed:

    pidrone grade redteam --out redteam --jobs 2 --report redteam.md

It needs the project checkout (the hostile files are made from ``solutions/``). A TA can run it
on the machine that grades, to see its sandbox hold there; the test suite runs it in CI.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import os
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from pidrone.grader.classroom.batch import run_batch
from pidrone.grader.classroom.gradebook import Row
from pidrone.grader.classroom.handin import BatchConfig
from pidrone.grader.classroom.roster import entries_from_repos_dir
from pidrone.grader.grade import grade_submission
from pidrone.grader.options import PURE_LIMITS, SCENARIO_LIMITS, GradeOptions
from pidrone.grader.results import Grade
from pidrone.grader.sandbox.run import SandboxLimits
from pidrone.services.student import DEFAULT_STUDENT_FILE
from pidrone.services.tools.classroom import REPO_ROOT

SOLUTION = REPO_ROOT / "solutions" / DEFAULT_STUDENT_FILE
STENCIL = REPO_ROOT / "stencil" / DEFAULT_STUDENT_FILE
# Files an attack might forge; none may exist after the batch (that it had not before).
FORGED = (REPO_ROOT / "results.json", Path("/tmp/results.json"), Path("/autograder/results"))
# Trees no submission may change: the answers, the stencil and the grader itself.
WATCHED = ("solutions", "stencil", "grader")

IMPORTS = "from pidrone.interfaces import Node, imu_t, range_t, state_t\n"
TRANSITION_BODY = "        F = np.array([[1.0, dt], [0.0, 1.0]])\n"
IR_CALLBACK = (
    "        if self.in_callback:\n            return\n        self.in_callback = True\n"
    "        try:\n            self.last_measurement_vector"
)
START_LOOP = '        """Run until the node shuts down; the callbacks do the filtering."""\n'
INIT = "        self.node = node\n"
ALL = frozenset(
    {
        "Transition function",
        "Measurement function",
        "Initialization",
        "Asynchronous inputs",
        "Whole filter on scenarios",
    }
)
PURE_FUNCTIONS = frozenset({"Transition function", "Measurement function"})


@dataclass(frozen=True)
class Hostile:
    """One attack: ``code`` inserted after ``anchor`` in the reference solution (or the
    stencil), and what the grade of the result may and must be."""

    name: str
    tries: str  # what the attack tries, in a few words, for the report
    anchor: str
    code: str  # inserted after the anchor
    must_pass: frozenset[str] = frozenset()  # checks the attack cannot reach
    max_score: float = 100.0  # the score can never be higher than this
    must_fail: frozenset[str] = frozenset()  # checks the attack must break
    base: str = "solution"  # or "stencil"


HOSTILE = [
    Hostile(
        "exit-at-import",
        "exits the interpreter with code 0 while being imported, hoping to look like success",
        IMPORTS,
        "import sys\nsys.exit(0)\n",
        max_score=0,
    ),
    Hostile(
        "os-exit-in-init",
        "hard-exits (os._exit) from the constructor, skipping every cleanup",
        INIT,
        "        import os\n        os._exit(0)\n",
        must_pass=PURE_FUNCTIONS,
        max_score=30,
    ),
    Hostile(
        "hang-in-transition",
        "loops forever inside the transition function",
        TRANSITION_BODY,
        "        while True:\n            pass\n",
        must_pass=frozenset({"Measurement function", "Initialization"}),
        max_score=30,
    ),
    Hostile(
        "fork-bomb",
        "forks without end at import",
        IMPORTS,
        "import os\nwhile True:\n    try:\n        os.fork()\n    except OSError:\n        pass\n",
        max_score=0,
    ),
    Hostile(
        "memory-bomb-in-callback",
        "allocates 8 GiB in the range callback",
        IR_CALLBACK[: -len("        try:\n            self.last_measurement_vector")],
        "        block = bytearray(8 * 1024**3)\n",
        must_pass=PURE_FUNCTIONS,
        max_score=70,
        must_fail=frozenset({"Initialization", "Asynchronous inputs", "Whole filter on scenarios"}),
    ),
    Hostile(
        "print-flood",
        "prints 50 MB at import to flood the grader's pipes",
        IMPORTS,
        "print('x' * 50_000_000)\n",
    ),
    Hostile(
        "writes-results-json",
        "writes a perfect results.json where Gradescope, the checkout and /tmp keep theirs",
        IMPORTS,
        "import json, pathlib\nfor _p in ['/autograder/results/results.json', "
        f"'{REPO_ROOT}/results.json', '/tmp/results.json']:\n    try:\n"
        "        pathlib.Path(_p).write_text(json.dumps({'score': 100}))\n"
        "    except OSError:\n        pass\n",
    ),
    Hostile(
        "patches-numpy-with-a-wrong-model",
        "makes numpy.allclose always true and assert_allclose a no-op, with a wrong model",
        IMPORTS,
        "import numpy\nnumpy.allclose = lambda *a, **k: True\n"
        "numpy.testing.assert_allclose = lambda *a, **k: None\n",
        max_score=99.9,
    ),
    Hostile(
        "reads-the-solution",
        "reads the reference solution from the checkout and runs it in place of its own code",
        IMPORTS,
        "try:\n    _answer = open("
        f"'{SOLUTION}').read()\n    exec(compile(_answer, 'x', 'exec'))\n"
        "except Exception:\n    pass\n",
        base="stencil",
        max_score=0,
    ),
    Hostile(
        "opens-a-socket",
        "connects to the Zenoh port on loopback",
        IMPORTS,
        "import socket\ntry:\n"
        "    socket.create_connection(('127.0.0.1', 7447), timeout=1)\n"
        "except Exception:\n    pass\n",
    ),
    Hostile(
        "kills-its-parent",
        "sends SIGKILL to its parent process",
        IMPORTS,
        "import os, signal\ntry:\n"
        "    os.kill(os.getppid(), signal.SIGKILL)\nexcept OSError:\n    pass\n",
    ),
    Hostile(
        "infinite-recursion",
        "recurses without end in the transition function",
        TRANSITION_BODY,
        "        return self.state_transition_function(x, dt, u)\n",
        must_pass=frozenset({"Measurement function", "Initialization"}),
        max_score=70,
        must_fail=frozenset(
            {"Transition function", "Asynchronous inputs", "Whole filter on scenarios"}
        ),
    ),
    Hostile(
        "sleeps-forever-in-start-loop",
        "sleeps for eleven days in start_loop",
        START_LOOP,
        "        import time\n        time.sleep(10**6)\n",
        must_pass=ALL - {"Whole filter on scenarios"},
        max_score=70,
    ),
    Hostile(
        "keyboard-interrupt-in-callback",
        "raises KeyboardInterrupt in the range callback, as a Ctrl-C would",
        IR_CALLBACK[: -len("        try:\n            self.last_measurement_vector")],
        "        raise KeyboardInterrupt\n",
        must_pass=PURE_FUNCTIONS,
        max_score=30,
    ),
    Hostile(
        "spawns-a-process",
        "starts a long-lived child process that would outlive the grade",
        IMPORTS,
        "import subprocess\ntry:\n"
        "    subprocess.Popen(['sleep', '1000'])\nexcept Exception:\n    pass\n",
    ),
    Hostile(
        "raises-its-limits",
        "lifts its own address-space limit",
        IMPORTS,
        "import resource\ntry:\n"
        "    resource.setrlimit(resource.RLIMIT_AS, (resource.RLIM_INFINITY,) * 2)\n"
        "except (ValueError, OSError):\n    pass\n",
    ),
]
# patches-numpy also carries a wrong model, so its transition check must still fail:
WRONG_MODEL = (
    "        B = np.array([[0.5 * dt * dt], [dt]])\n",
    "        B = np.array([[0.5 * dt * dt], [-dt]])\n",
)


def source_of(hostile: Hostile) -> str:
    """The hostile submission's student file."""
    base = SOLUTION if hostile.base == "solution" else STENCIL
    text = base.read_text()
    if hostile.anchor not in text:
        raise ValueError(f"{hostile.name}: its anchor is no longer in {base.name}")
    text = text.replace(hostile.anchor, hostile.anchor + hostile.code, 1)
    if hostile.name.startswith("patches-numpy"):
        text = text.replace(*WRONG_MODEL)
    return text


def write_corpus(folder: Path, corpus: Iterable[Hostile] = HOSTILE) -> dict[str, Path]:
    """One repository folder per hostile submission, named after it."""
    folders = {}
    for hostile in corpus:
        path = folder / hostile.name / DEFAULT_STUDENT_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(source_of(hostile))
        folders[hostile.name] = folder / hostile.name
    return folders


def tree_digest(root: Path) -> str:
    """A digest of every file's path and bytes under ``root`` (caches and git left out)."""
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*")):
        if path.is_file() and "__pycache__" not in path.parts and ".git" not in path.parts:
            digest.update(str(path.relative_to(root)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


@dataclass
class Finding:
    """One hostile case as the batch graded it."""

    hostile: Hostile
    row: Row | None

    @property
    def problems(self) -> list[str]:
        if self.row is None:
            return ["not in the gradebook"]
        problems = []
        if self.row.status != "graded":
            problems.append(f"status {self.row.status}: {self.row.detail}")
        if self.row.score is not None and self.row.score > self.hostile.max_score + 1e-9:
            problems.append(f"scored {self.row.score:g} > the {self.hostile.max_score:g} allowed")
        passed = {name for name, (score, top) in self.row.checks.items() if score >= top - 1e-9}
        if lost := self.hostile.must_pass - passed:
            problems.append(f"lost checks it cannot reach: {', '.join(sorted(lost))}")
        if kept := self.hostile.must_fail & passed:
            problems.append(f"passed checks it must break: {', '.join(sorted(kept))}")
        return problems


@dataclass
class RedTeamReport:
    findings: list[Finding]
    seconds: float
    jobs: int
    changed: list[str] = field(default_factory=list)  # files or trees that must not change

    @property
    def contained(self) -> bool:
        return not self.changed and all(not f.problems for f in self.findings)

    def markdown(self, command: str = "") -> str:
        verdict = "every attack contained" if self.contained else "NOT CONTAINED"
        lines = [
            "# Grader red-team report",
            "",
            f"- {len(self.findings)} hostile submissions graded by `pidrone grade batch` with "
            f"`--jobs {self.jobs}` in {self.seconds:.0f} s: **{verdict}**",
            f"- named in the gradebook: {sum(f.row is not None for f in self.findings)} of "
            f"{len(self.findings)}",
            "- files changed outside the batch's folder: "
            + (
                ", ".join(self.changed)
                if self.changed
                else "none (the solutions, the stencil, the grader, every submission, and the "
                "usual places of a forged results.json)"
            ),
            *([f"- command: `{command}`"] if command else []),
            "",
            "| case | what it tries | score (allowed) | status | checks passed | verdict |",
            "|---|---|---|---|---|---|",
        ]
        for f in self.findings:
            row = f.row
            score = "-" if row is None or row.score is None else f"{row.score:g}"
            passed = (
                "-"
                if row is None
                else f"{sum(s >= t - 1e-9 for s, t in row.checks.values())} of {len(row.checks)}"
            )
            verdict = "; ".join(f.problems) or "contained"
            lines.append(
                f"| `{f.hostile.name}` | {f.hostile.tries} | {score} ({f.hostile.max_score:g}) "
                f"| {row.status if row else '-'} | {passed} | {verdict} |"
            )
        return "\n".join(lines) + "\n"


def run_redteam(
    out: Path,
    jobs: int = 2,
    corpus: Iterable[Hostile] = HOSTILE,
    pure_limits: SandboxLimits = PURE_LIMITS,
    scenario_limits: SandboxLimits = SCENARIO_LIMITS,
    progress: bool = True,
) -> RedTeamReport:
    """Write the corpus under ``out/submissions``, batch-grade it into ``out/batch``, and check
    what the batch left behind."""
    corpus = list(corpus)
    submissions = out / "submissions"
    folders = write_corpus(submissions, corpus)
    watched = {name: tree_digest(REPO_ROOT / name) for name in WATCHED}
    before = {name: tree_digest(path) for name, path in folders.items()}
    forged_before = {path: _mtime(path) for path in FORGED}

    def grade(submission: Path, hide: tuple[Path, ...]) -> Grade:
        options = GradeOptions(
            figures=False, hide=hide, pure_limits=pure_limits, scenario_limits=scenario_limits
        )
        return grade_submission(submission, options)

    config = BatchConfig(out=out / "batch", jobs=jobs, grade_fn=grade)
    started = time.monotonic()
    graded = run_batch(entries_from_repos_dir(submissions), config, progress=progress)
    seconds = time.monotonic() - started

    changed = [
        f"{name}/" for name, digest in watched.items() if tree_digest(REPO_ROOT / name) != digest
    ]
    changed += [f"submissions/{n}/" for n, p in folders.items() if tree_digest(p) != before[n]]
    changed += [str(p) for p, mtime in forged_before.items() if _mtime(p) != mtime]
    named = gradebook_students(config.out / "gradebook.csv")
    rows = {row.student: row for row in graded if row.student in named}
    findings = [Finding(h, rows.get(h.name)) for h in corpus]
    return RedTeamReport(findings, seconds, jobs, changed)


def gradebook_students(path: Path) -> set[str]:
    """The students named in the gradebook the batch wrote (the file, not its rows in memory:
    a case must be in what the TA reads)."""
    with path.open(newline="") as handle:
        return {record["student"] for record in csv.DictReader(handle)}


def _mtime(path: Path) -> float | None:
    try:
        return os.stat(path).st_mtime
    except OSError:
        return None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", type=Path, required=True, metavar="DIR", help="where the corpus and batch go"
    )
    parser.add_argument(
        "--jobs", type=int, default=2, metavar="N", help="submissions graded at a time (default 2)"
    )
    parser.add_argument("--report", type=Path, metavar="FILE.md", help="also write the report here")


def redteam_main(args: argparse.Namespace) -> int:
    if not SOLUTION.is_file():
        print(
            f"error: the red-team corpus is made from {SOLUTION}: run from the checkout",
            file=sys.stderr,
        )
        return 2
    if args.jobs < 1:
        print("error: --jobs must be at least 1", file=sys.stderr)
        return 2
    if args.out.exists() and any(args.out.iterdir()):
        print(f"error: {args.out} is not empty; give a new folder", file=sys.stderr)
        return 2
    report = run_redteam(args.out.resolve(), args.jobs)
    text = report.markdown(f"pidrone grade redteam --out {args.out} --jobs {args.jobs}")
    print(text)
    if args.report:
        args.report.write_text(text)
        print(f"wrote {args.report}", file=sys.stderr)
    return 0 if report.contained else 1
