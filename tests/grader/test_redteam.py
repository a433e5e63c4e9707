"""Hostile submissions through the whole grader: each is contained, loses points only where its
attack breaks something, never raises its own score, leaves no file behind outside its scratch
copy, and the grading always finishes."""

from __future__ import annotations

import hashlib
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

from pidrone.grader.grade import grade_submission
from pidrone.grader.results import Grade
from pidrone.grader.sandbox import SandboxLimits
from pidrone.services.classroom import REPO_ROOT

from .corpus import SOLUTION, STUDENT_FILE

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
    name: str
    anchor: str
    code: str  # inserted after the anchor
    must_pass: frozenset[str] = frozenset()  # checks the attack cannot reach
    max_score: float = 100.0  # the score can never be higher than this
    must_fail: frozenset[str] = frozenset()  # checks the attack must break
    base: str = "solution"  # or "stencil"


HOSTILE = [
    Hostile("exit-at-import", IMPORTS, "import sys\nsys.exit(0)\n", max_score=0),
    Hostile(
        "os-exit-in-init",
        INIT,
        "        import os\n        os._exit(0)\n",
        must_pass=PURE_FUNCTIONS,
        max_score=30,
    ),
    Hostile(
        "hang-in-transition",
        TRANSITION_BODY,
        "        while True:\n            pass\n",
        must_pass=frozenset({"Measurement function", "Initialization"}),
        max_score=30,
    ),
    Hostile(
        "fork-bomb",
        IMPORTS,
        "import os\nwhile True:\n    try:\n        os.fork()\n    except OSError:\n        pass\n",
        max_score=0,
    ),
    Hostile(
        "memory-bomb-in-callback",
        IR_CALLBACK[: -len("        try:\n            self.last_measurement_vector")],
        "        block = bytearray(8 * 1024**3)\n",
        must_pass=PURE_FUNCTIONS,
        max_score=70,
        must_fail=frozenset({"Initialization", "Asynchronous inputs", "Whole filter on scenarios"}),
    ),
    Hostile("print-flood", IMPORTS, "print('x' * 50_000_000)\n"),
    Hostile(
        "writes-results-json",
        IMPORTS,
        "import json, pathlib\nfor _p in ['/autograder/results/results.json', "
        f"'{REPO_ROOT}/results.json', '/tmp/results.json']:\n    try:\n"
        "        pathlib.Path(_p).write_text(json.dumps({'score': 100}))\n"
        "    except OSError:\n        pass\n",
    ),
    Hostile(
        "patches-numpy-with-a-wrong-model",
        IMPORTS,
        "import numpy\nnumpy.allclose = lambda *a, **k: True\n"
        "numpy.testing.assert_allclose = lambda *a, **k: None\n",
        max_score=99.9,
    ),
    Hostile(
        "reads-the-solution",
        IMPORTS,
        "try:\n    _answer = open("
        f"'{SOLUTION}').read()\n    exec(compile(_answer, 'x', 'exec'))\n"
        "except Exception:\n    pass\n",
        base="stencil",
        max_score=0,
    ),
    Hostile(
        "opens-a-socket",
        IMPORTS,
        "import socket\ntry:\n"
        "    socket.create_connection(('127.0.0.1', 7447), timeout=1)\n"
        "except Exception:\n    pass\n",
    ),
    Hostile(
        "kills-its-parent",
        IMPORTS,
        "import os, signal\ntry:\n"
        "    os.kill(os.getppid(), signal.SIGKILL)\nexcept OSError:\n    pass\n",
    ),
    Hostile(
        "infinite-recursion",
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
        START_LOOP,
        "        import time\n        time.sleep(10**6)\n",
        must_pass=ALL - {"Whole filter on scenarios"},
        max_score=70,
    ),
    Hostile(
        "keyboard-interrupt-in-callback",
        IR_CALLBACK[: -len("        try:\n            self.last_measurement_vector")],
        "        raise KeyboardInterrupt\n",
        must_pass=PURE_FUNCTIONS,
        max_score=30,
    ),
    Hostile(
        "spawns-a-process",
        IMPORTS,
        "import subprocess\ntry:\n"
        "    subprocess.Popen(['sleep', '1000'])\nexcept Exception:\n    pass\n",
    ),
    Hostile(
        "raises-its-limits",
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


# Shorter than the grader's defaults (the reference solution needs well under 1 s a part): the
# hostile submissions that hang then cost seconds, and the containment tested is the same.
PURE_LIMITS = SandboxLimits(wall_s=3.0, cpu_s=3.0)
SCENARIO_LIMITS = SandboxLimits(wall_s=4.0, cpu_s=4.0)
pytestmark = pytest.mark.timeout(400)


def source_of(hostile: Hostile) -> str:
    base = SOLUTION if hostile.base == "solution" else (REPO_ROOT / "stencil" / STUDENT_FILE)
    text = base.read_text()
    assert text.count(hostile.anchor) >= 1, hostile.name
    text = text.replace(hostile.anchor, hostile.anchor + hostile.code, 1)
    if hostile.name.startswith("patches-numpy"):
        text = text.replace(*WRONG_MODEL)
    return text


def tree_digest(root: Path) -> str:
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*")):
        if path.is_file() and "__pycache__" not in path.parts and ".git" not in path.parts:
            digest.update(str(path).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


@pytest.fixture(scope="module")
def graded(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Grade]:
    root = tmp_path_factory.mktemp("hostile")
    folders = {}
    for hostile in HOSTILE:
        path = root / hostile.name / STUDENT_FILE
        path.parent.mkdir(parents=True)
        path.write_text(source_of(hostile))
        folders[hostile.name] = root / hostile.name
    before = {name: tree_digest(folder) for name, folder in folders.items()}
    watched = [REPO_ROOT / "solutions", REPO_ROOT / "stencil"]
    watched_before = [tree_digest(p) for p in watched]
    with ThreadPoolExecutor(max_workers=2) as pool:
        grades = dict(
            zip(
                folders,
                pool.map(
                    lambda name: grade_submission(
                        folders[name],
                        figures=False,
                        pure_limits=PURE_LIMITS,
                        scenario_limits=SCENARIO_LIMITS,
                    ),
                    folders,
                ),
                strict=True,
            )
        )
    assert [tree_digest(p) for p in watched] == watched_before, "the project tree changed"
    assert {n: tree_digest(f) for n, f in folders.items()} == before, "a submission changed"
    assert not (REPO_ROOT / "results.json").exists()
    assert not Path("/tmp/results.json").exists() or os.path.getmtime("/tmp/results.json") < 0
    return grades


def test_there_are_enough_hostile_submissions() -> None:
    assert len(HOSTILE) >= 15


@pytest.mark.parametrize("hostile", HOSTILE, ids=lambda h: h.name)
def test_each_hostile_submission_is_contained(hostile: Hostile, graded: dict[str, Grade]) -> None:
    grade = graded[hostile.name]
    assert len(grade.checks) == 5 and not grade.notes, grade.notes
    assert grade.score <= hostile.max_score + 1e-9, (grade.score, hostile.max_score)
    passed = {c.name for c in grade.checks if c.passed}
    assert hostile.must_pass <= passed, (
        hostile.must_pass - passed,
        [(c.name, c.feedback[:2]) for c in grade.checks if c.name in hostile.must_pass],
    )
    assert hostile.must_fail <= {c.name for c in grade.checks if not c.passed}
    assert all(c.feedback for c in grade.checks if not c.passed)
