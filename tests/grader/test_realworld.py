"""Real-world-shaped submissions through the whole grader and its sandbox: both structures the
handout teaches score full marks, the course's own style and a ROS 2 port are graded on what
they do, and each real mistake loses points only where it is named, with its cause said."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from pidrone.grader.grade import grade_submission
from pidrone.grader.options import GradeOptions
from pidrone.grader.results import Grade
from pidrone.services.student import DEFAULT_STUDENT_FILE
from tests.support.corpus_tiers import needed, tiered, uses

from .realworld import CORRECT, HERE, MISTAKES, Mistake

pytestmark = pytest.mark.timeout(600)
# make test grades these (each form, the course's code, a ROS 2 port); make test-heavy the rest
FAST = (
    "loop_form",
    "course_style",
    "ros2_port",
    "original-course-loop",
    "r-is-a-standard-deviation",
    "ros2-port-never-sets-ukf-r",
    "loop-refuses-stale-readings",
)


@pytest.fixture(scope="module")
def graded(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Grade]:
    root = tmp_path_factory.mktemp("realworld")
    wanted = needed(request)
    sources = {name: (HERE / f"{name}.py").read_text() for name in CORRECT if name in wanted}
    sources |= {m.name: m.source() for m in MISTAKES if m.name in wanted}
    folders = {}
    for name, text in sources.items():
        path = root / name / DEFAULT_STUDENT_FILE
        path.parent.mkdir(parents=True)
        path.write_text(text)
        folders[name] = root / name
    with ThreadPoolExecutor(max_workers=2) as pool:
        grades = pool.map(
            lambda n: grade_submission(folders[n], GradeOptions(figures=False)), folders
        )
        return dict(zip(folders, grades, strict=True))


def _lost(grade: Grade) -> dict[str, list[str]]:
    return {c.name: c.feedback for c in grade.checks if not c.passed}


def test_the_corpus_has_eight_of_each() -> None:
    assert len(CORRECT) >= 8 and len(MISTAKES) >= 8
    assert len({m.name for m in MISTAKES}) == len(MISTAKES)


@pytest.mark.parametrize("name", tiered(CORRECT, FAST))
def test_each_real_world_shape_scores_full_marks(name: str, graded: dict[str, Grade]) -> None:
    grade = graded[name]
    assert grade.score == grade.max_score == 100, _lost(grade)


@pytest.mark.parametrize("name", tiered(["loop_form", "loop_coasting", "course_loop"], FAST))
def test_the_report_says_the_loop_form_was_seen(name: str, graded: dict[str, Grade]) -> None:
    checks = {c.name: " ".join(c.feedback) for c in graded[name].checks}
    assert "graded by the loop form's rules" in checks["Asynchronous inputs"]
    assert "ran its loop at 100 Hz" in checks["Whole filter on scenarios"]


@pytest.mark.parametrize("name", tiered(["course_style", "ros2_port", "q_discrete"], FAST))
def test_the_report_says_the_callback_form_was_seen(name: str, graded: dict[str, Grade]) -> None:
    checks = {c.name: " ".join(c.feedback) for c in graded[name].checks}
    assert "graded by the callback form's rules" in checks["Asynchronous inputs"]


@pytest.mark.parametrize("mistake", tiered(MISTAKES, FAST))
def test_each_mistake_loses_points_only_where_named(
    mistake: Mistake, graded: dict[str, Grade]
) -> None:
    lost = _lost(graded[mistake.name])
    assert mistake.named in lost, f"{mistake.name} lost nothing in {mistake.named}: {lost}"
    assert set(lost) <= mistake.may_lose, f"{mistake.name} also lost {set(lost)}"
    said = " ".join(lost[mistake.named])
    assert mistake.cause in said, said


@uses("ros2-port-never-sets-ukf-r")
def test_a_port_that_never_sets_ukf_r_loses_one_point_and_is_told(
    graded: dict[str, Grade],
) -> None:
    grade = graded["ros2-port-never-sets-ukf-r"]
    assert grade.score == pytest.approx(99.0)
    init = next(c for c in grade.checks if c.name == "Initialization")
    assert not any("plausible" in line or "R = 1" in line for line in init.feedback)


def test_no_feedback_takes_points_while_saying_the_value_was_right(
    graded: dict[str, Grade],
) -> None:
    for name, grade in graded.items():
        for check in grade.checks:
            if check.passed:
                continue
            text = " ".join(check.feedback)
            assert "once is right" not in text, (name, check.name, text)
            assert "nan·z" not in text, (name, check.name, text)


@uses("loop-refuses-stale-readings")
def test_stale_refusing_also_costs_honesty(graded: dict[str, Grade]) -> None:
    whole = next(
        c
        for c in graded["loop-refuses-stale-readings"].checks
        if c.name == "Whole filter on scenarios"
    )
    assert not whole.passed
    assert "overconfident" in " ".join(whole.feedback) or "NEES" in " ".join(whole.feedback)


def test_the_realworld_folder_holds_only_listed_files() -> None:
    files = {p.stem for p in Path(HERE).glob("*.py") if p.stem != "__init__"}
    assert files == set(CORRECT)


@pytest.mark.heavy
@uses("measurement-without-return", "update-before-predict", "course-filterpy-argument")
def test_no_report_carries_an_answer_line(graded: dict[str, Grade], tmp_path: Path) -> None:
    from pidrone.grader.reports.report import write_reports
    from pidrone.services.tools import classroom

    answers = classroom.answer_lines()
    texts = {}
    for name in ("measurement-without-return", "update-before-predict", "course-filterpy-argument"):
        folder = tmp_path / name
        write_reports(graded[name], folder)
        texts |= {f"{name}/{p.name}": p.read_text() for p in folder.glob("report.*")}
    assert len(texts) == 6
    assert classroom.answers_in(texts, answers) == []
