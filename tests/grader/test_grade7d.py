"""The 7-D assignment graded through the sandbox: the solution full marks, the bare stencil 0
with a cause, each mistake of the corpus caught by its own check; and ``pidrone grade`` with
both parts handed in."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from pidrone.grader.assignments import to_grade
from pidrone.grader.assignments.ukf7d import SCENARIOS_7D, grade_7d
from pidrone.grader.checks import ukf7d as ukf7d_checks
from pidrone.grader.options import GradeOptions
from pidrone.grader.results import Grade
from pidrone.services.student import DEFAULT_STUDENT_FILE, STUDENT_FILE_7D
from pidrone.services.tools.classroom import REPO_ROOT
from tests.support.corpus_tiers import entry_name, needed, tiered, uses

from .corpus7d import SCENARIOS, WRONG_7D, Variant7d

NO_FIGURES = GradeOptions(figures=False)
# 7-D filters written as students write them: data files, never imported.
REALWORLD_7D = sorted(
    p for p in (Path(__file__).parent / "realworld7d").glob("*.py") if p.name != "__init__.py"
)
pytestmark = pytest.mark.timeout(300)
# make test grades these (a mistake of the model, of a callback, of an R; the loop form); make
# test-heavy the rest
FAST = (
    "rotation-direction",
    "pose-fused-when-invalid",
    "flow-r-is-std",
    "realworld-loop_form",
    "realworld-partial_fx",
)


def _entry(value: Any) -> str:
    return f"realworld-{value.stem}" if isinstance(value, Path) else entry_name(value)


@pytest.fixture(scope="module")
def graded(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Grade]:
    root = tmp_path_factory.mktemp("corpus7d")
    wanted = needed(request, _entry)
    folders = {v.name: v.write(root) for v in WRONG_7D if v.name in wanted}
    for name, source in (
        ("solution", REPO_ROOT / "solutions" / STUDENT_FILE_7D),
        ("stencil", REPO_ROOT / "stencil" / STUDENT_FILE_7D),
        *((_entry(p), p) for p in REALWORLD_7D),
    ):
        if name not in wanted:
            continue
        (root / name / STUDENT_FILE_7D).parent.mkdir(parents=True)
        shutil.copyfile(source, root / name / STUDENT_FILE_7D)
        folders[name] = root / name

    def grade(name: str) -> Grade:
        return grade_7d(folders[name], NO_FIGURES, SCENARIOS_7D)

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(zip(folders, pool.map(grade, folders), strict=True))


@uses("solution", "stencil")
def test_the_7d_solution_scores_full_marks_and_the_stencil_0_with_a_cause(
    graded: dict[str, Grade],
) -> None:
    solution, stencil = graded["solution"], graded["stencil"]
    assert solution.score == solution.max_score == 100, solution.checks
    assert stencil.score == 0
    assert all("NotImplementedError" in " ".join(c.feedback) for c in stencil.checks)


@pytest.mark.parametrize("shape", tiered(REALWORLD_7D, FAST, _entry))
def test_each_real_world_7d_shape_scores_full_marks(shape: Path, graded: dict[str, Grade]) -> None:
    grade = graded[f"realworld-{shape.stem}"]
    assert grade.score == grade.max_score == 100, [
        (c.name, c.score, c.feedback) for c in grade.checks if not c.passed
    ]


@pytest.mark.parametrize("variant", tiered(WRONG_7D, FAST))
def test_each_7d_mistake_loses_only_its_own_checks_points(
    variant: Variant7d, graded: dict[str, Grade]
) -> None:
    """The flights run what a check found wrong as the course's, say so, and then pass: the
    rest of the filter is right."""
    checks = {c.name: c for c in graded[variant.name].checks}
    failed = {name for name, c in checks.items() if not c.passed}
    assert failed == variant.must_fail, [(n, checks[n].feedback) for n in failed]
    named = checks[next(iter(variant.must_fail))]
    assert named.feedback and named.score < named.max_score
    flights = checks[SCENARIOS].feedback
    if variant.stood_in:
        assert flights[0].startswith("These flights judge the rest of your filter: they ran ")
        assert variant.stood_in in flights[0], flights
    else:
        assert not flights, flights  # nothing was wrong that the flights could run otherwise


def test_grade_finds_each_part_handed_in(tmp_path: Path) -> None:
    for part in (DEFAULT_STUDENT_FILE, STUDENT_FILE_7D):
        (tmp_path / part).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(REPO_ROOT / "solutions" / part, tmp_path / part)
    assert [a.name for a in to_grade(tmp_path)] == ["ukf2d", "ukf7d"]
    assert [a.name for a in to_grade(tmp_path, "ukf7d")] == ["ukf7d"]
    assert [a.name for a in to_grade(tmp_path / "empty")] == ["ukf2d"]
    results = tmp_path / "results.json"
    done = subprocess.run(
        [
            str(Path(sys.executable).parent / "pidrone"),
            "grade",
            str(tmp_path),
            "--assignment",
            "ukf7d",
            "--results",
            str(results),
            "--report-dir",
            str(tmp_path / "out"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    tests = json.loads(results.read_text())["tests"]
    assert [t["name"] for t in tests] == [
        "Transition function",
        "Measurement functions",
        "Initialization",
        "Asynchronous inputs",
        "Whole filter on scenarios",
    ]
    assert (tmp_path / "out" / "report.md").read_text().startswith("# 7D UKF: feedback")


def test_a_part_still_its_stencil_is_not_graded_beside_one_begun(tmp_path: Path) -> None:
    """The template carries both parts' stencils: a 2-D student's repository holds the 7-D one
    untouched, which is not graded (nor counted in Gradescope's total) until one of its first
    functions is written; a bare stencil alone is still graded (it scores 0 and says why)."""

    def repo(name: str, two_d: str, seven_d: str, edit: str = "") -> Path:
        folder = tmp_path / name
        for part, source in ((DEFAULT_STUDENT_FILE, two_d), (STUDENT_FILE_7D, seven_d)):
            (folder / part).parent.mkdir(parents=True, exist_ok=True)
            (folder / part).write_text((REPO_ROOT / source / part).read_text())
        if edit:
            text = (folder / STUDENT_FILE_7D).read_text()
            todo = 'raise NotImplementedError("TODO 1.3.1 in measurement_function_ir")'
            assert text.count(todo) == 1
            (folder / STUDENT_FILE_7D).write_text(text.replace(todo, edit))
        return folder

    assert [a.name for a in to_grade(repo("2d-done", "solutions", "stencil"))] == ["ukf2d"]
    assert [a.name for a in to_grade(repo("both-bare", "stencil", "stencil"))] == ["ukf2d"]
    begun = repo("7d-begun", "solutions", "stencil", edit="return np.array([x[2]])")
    assert [a.name for a in to_grade(begun)] == ["ukf2d", "ukf7d"]
    only_7d = tmp_path / "only-7d"
    (only_7d / STUDENT_FILE_7D).parent.mkdir(parents=True)
    shutil.copyfile(REPO_ROOT / "stencil" / STUDENT_FILE_7D, only_7d / STUDENT_FILE_7D)
    assert [a.name for a in to_grade(only_7d)] == ["ukf7d"]


def test_a_batch_of_7d_repositories_has_the_7d_checks_as_its_columns(tmp_path: Path) -> None:
    """``pidrone grade batch DIR --assignment ukf7d``: each folder's 7-D filter graded, the
    gradebook's check columns the 7-D rubric's, in its order."""
    repos = tmp_path / "repos"
    for name, source in (("ana", "solutions"), ("ben", "stencil")):
        (repos / name / STUDENT_FILE_7D).parent.mkdir(parents=True)
        shutil.copyfile(REPO_ROOT / source / STUDENT_FILE_7D, repos / name / STUDENT_FILE_7D)
    done = subprocess.run(
        [str(Path(sys.executable).parent / "pidrone"), "grade", "batch", str(repos),
         "--assignment", "ukf7d", "--out", str(tmp_path / "out")],
        capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    with (tmp_path / "out" / "gradebook.csv").open(newline="") as f:
        reader = csv.DictReader(f)
        rows = {row["student"]: row for row in reader}
        columns = list(reader.fieldnames or ())
    rubric = [item.name for item in ukf7d_checks.RUBRIC]
    start = columns.index(rubric[0])
    assert columns[start : start + len(rubric)] == rubric
    assert rows["ana"]["score"] == "100" and rows["ben"]["score"] == "0"
    assert "7D UKF" in (tmp_path / "out" / "students" / "ben" / "report.md").read_text()
