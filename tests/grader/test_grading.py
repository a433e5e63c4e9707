"""The grader end to end, through the sandbox: the mutation corpus, the reference solution,
the bare stencil, determinism, and the output formats."""

from __future__ import annotations

import html
import json
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from pidrone.grader.grade import grade_submission
from pidrone.grader.options import GradeOptions
from pidrone.grader.reports.report import gradescope_results, write_reports
from pidrone.grader.results import Grade
from pidrone.grader.sandbox.run import SandboxLimits
from pidrone.grader.scenarios import SCENARIOS, Scenario
from pidrone.services.student import DEFAULT_STUDENT_FILE
from pidrone.services.tools import classroom
from tests.support.corpus_tiers import needed, tiered, uses

from .corpus import CORRECT, WRONG, Variant
from .corpus import SCENARIOS as SCENARIO_CHECK

NO_FIGURES = GradeOptions(figures=False)
ALL = [*WRONG, *CORRECT]
# make test grades these of the variants its flights take long to judge (and every variant
# without flights); make test-heavy the others
FAST_CORRECT = ("reference", "handout-form", "other-names")
FAST_WRONG = {v.name for v in WRONG if not v.local and SCENARIO_CHECK not in v.must_fail}
FAST_WRONG |= {"p0-not-r", "ignores-in-callback", "q-far-too-small"}

# The module's first test waits for all 40 grades (over two minutes on a slow, loaded machine).
pytestmark = pytest.mark.timeout(600)


def flights_for(variant: Variant) -> tuple[Scenario, ...]:
    """The canned flights a variant's test needs: all four where the whole filter's verdict is
    asserted (the correct and the local variants, and those that must fail it), none where
    only a function's check is (a wrong transition also wrecks the flights; what the flights
    say of it is not what its test checks, and the flights are most of a grade's time)."""
    if variant in CORRECT or variant.local or SCENARIO_CHECK in variant.must_fail:
        return SCENARIOS
    return ()


@pytest.fixture(scope="module")
def graded(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Grade]:
    """Every variant the selected tests read graded once, two at a time (two cores)."""
    root = tmp_path_factory.mktemp("corpus")
    wanted = needed(request)
    variants = {v.name: v for v in ALL if v.name in wanted}
    folders = {name: v.write(root) for name, v in variants.items()}

    def grade(name: str) -> Grade:
        return grade_submission(
            folders[name], GradeOptions(scenarios=flights_for(variants[name]), figures=False)
        )

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(zip(folders, pool.map(grade, folders), strict=True))


def failed_checks(grade: Grade) -> set[str]:
    return {c.name for c in grade.checks if not c.passed}


def test_the_corpus_is_big_enough() -> None:
    assert len(WRONG) >= 25 and len(CORRECT) >= 8
    assert len({v.name for v in ALL}) == len(ALL)


@pytest.mark.parametrize("variant", tiered(WRONG, FAST_WRONG))
def test_each_wrong_variant_fails_its_check(variant: Variant, graded: dict[str, Grade]) -> None:
    grade = graded[variant.name]
    failed = failed_checks(grade)
    assert variant.must_fail <= failed, f"{variant.name} passed {variant.must_fail}"
    if variant.local:
        assert failed == variant.must_fail, f"{variant.name} also failed {failed}"
    named = next(c for c in grade.checks if c.name in variant.must_fail)
    assert named.feedback and named.score < named.max_score
    assert grade.score < grade.max_score


@pytest.mark.parametrize("variant", tiered(CORRECT, FAST_CORRECT))
def test_each_correct_variant_scores_full_marks(variant: Variant, graded: dict[str, Grade]) -> None:
    grade = graded[variant.name]
    assert grade.score == grade.max_score == 100, [
        (c.name, c.score, c.feedback) for c in grade.checks if not c.passed
    ]


@uses(
    "sign-of-u",
    "missing-half",
    "h-measures-velocity",
    "r-is-std",
    "forgot-initialize-input-time",
    "wall-clock-dt",
    "ignores-in-callback",
    "q-far-too-small",
    "handout-form",
)
def test_feedback_names_the_cause(graded: dict[str, Grade]) -> None:
    def feedback(name: str, check: str) -> str:
        return " ".join(next(c for c in graded[name].checks if c.name == check).feedback)

    assert "wrong sign" in feedback("sign-of-u", "Transition function")
    assert "½" in feedback("missing-half", "Transition function")
    assert "velocity ż" in feedback("h-measures-velocity", "Measurement function")
    assert "standard deviation" in feedback("r-is-std", "Initialization")
    assert "initialize_input_time" in feedback("forgot-initialize-input-time", "Initialization")
    assert "wall-clock" in feedback("wall-clock-dt", "Asynchronous inputs")
    assert "in_callback" in feedback("ignores-in-callback", "Asynchronous inputs")
    assert "overconfident" in feedback("q-far-too-small", "Whole filter on scenarios")
    assert "simplified form" in feedback("handout-form", "Transition function")


def test_the_symptoms_of_a_named_cause_get_no_advice_of_their_own(tmp_path: Path) -> None:
    """A wrong sign on u, graded on every scenario: the dishonest σ and the slow steps are
    explained by the transition function's error, not followed by advice to tune Q."""
    variant = next(v for v in WRONG if v.name == "sign-of-u")
    grade = grade_submission(variant.write(tmp_path), NO_FIGURES)
    whole = " ".join(next(c for c in grade.checks if c.name == SCENARIO_CHECK).feedback)
    assert "The error named under Transition function above explains it" in whole
    assert "Raise Q" not in whole and "Q too small" not in whole


def test_reference_solution_full_marks_and_deterministic(tmp_path: Path) -> None:
    repo = classroom.write_solution(tmp_path / "solution")
    first = gradescope_results(grade_submission(repo, NO_FIGURES))
    second = gradescope_results(grade_submission(repo, NO_FIGURES))
    assert first["score"] == 100
    first.pop("execution_time"), second.pop("execution_time")
    assert json.dumps(first, sort_keys=True) == json.dumps(second, sort_keys=True)


def test_bare_stencil_scores_zero_politely(tmp_path: Path) -> None:
    repo = classroom.write_template(tmp_path / "stencil", init_git=False)
    grade = grade_submission(repo, NO_FIGURES)
    assert grade.score == 0
    text = " ".join(line for c in grade.checks for line in c.feedback)
    assert "TODO" in text and "Traceback" not in text


def test_gradescope_format_and_reports(tmp_path: Path) -> None:
    repo = classroom.write_solution(tmp_path / "solution")
    grade = grade_submission(repo)
    results = gradescope_results(grade)
    assert set(results) >= {"score", "execution_time", "output", "tests"}
    for test in results["tests"]:
        assert set(test) >= {"name", "score", "max_score", "status", "output", "visibility"}
        assert test["status"] in ("passed", "failed")
    # the check with a figure shows it on Gradescope's page, inline; the others stay text
    (drawn,) = [c for c in grade.checks if c.figures]
    (shown,) = [t for t in results["tests"] if t.get("output_format") == "html"]
    assert shown["name"] == drawn.name
    assert shown["output"].count('<img src="data:image/png;base64,') == len(drawn.figures)
    assert html.escape(drawn.feedback[0]) in shown["output"]
    written = write_reports(grade, tmp_path / "report")
    page = (tmp_path / "report" / "report.html").read_text()
    assert "data:image/png;base64," in page and "100.0 of 100" in page
    assert any(p.suffix == ".png" for p in written)
    assert "![" in (tmp_path / "report" / "report.md").read_text()


def test_a_missing_file_is_graded_not_crashed(tmp_path: Path) -> None:
    grade = grade_submission(tmp_path)
    assert grade.score == 0 and len(grade.checks) == 5  # nothing handed in: no written part
    assert "missing" in grade.checks[0].feedback[0]


def test_a_file_that_hangs_at_import_scores_zero_after_one_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from pidrone.grader.sandbox import parts

    calls: list[str] = []
    real_run_task = parts.run_task

    def counted(submission: Path, task: str, *args: object, **kwargs: object) -> object:
        calls.append(task)
        return real_run_task(submission, task, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(parts, "run_task", counted)
    hangs = tmp_path / "hangs"
    (hangs / DEFAULT_STUDENT_FILE).parent.mkdir(parents=True)
    (hangs / DEFAULT_STUDENT_FILE).write_text("while True:\n    pass\n")
    short = SandboxLimits(wall_s=1.0, cpu_s=3.0)  # a busy loop meets the wall clock first
    grade = grade_submission(
        hangs, GradeOptions(figures=False, pure_limits=short, scenario_limits=short)
    )
    assert grade.score == 0 and len(grade.checks) == 6  # the five, and the written part
    assert calls == ["batch"], "a file that never finishes importing is not run part by part"
    # said once, as the submission's (no check's own): every check points to the note
    assert grade.notes[0].startswith("Your file could not be loaded")
    assert all("see the note above" in c.feedback[0] for c in grade.checks[:5])
    # the import has the first part's own wall clock, not the whole run's
    assert grade.notes[0].endswith("never ends?): wall-clock limit of 1 s reached.")


def test_the_grade_command_takes_the_students_file_alone(tmp_path: Path) -> None:
    from pidrone.services.tools import cli

    loose = tmp_path / "my_ukf.py"  # Gradescope's plain upload, under the student's own name
    loose.write_text((classroom.REPO_ROOT / "stencil" / DEFAULT_STUDENT_FILE).read_text())
    results = tmp_path / "results.json"
    assert cli.main(["grade", str(loose), "--results", str(results)]) == 0
    graded = json.loads(results.read_text())
    assert graded["score"] == 0
    assert "single file hand-in" in graded.get("output", ""), graded.get("output")
    assert cli.main(["grade", str(tmp_path / "notes.txt")]) == 2


GOLDEN = Path(__file__).parent / "golden"
UPDATE_GOLDEN_ENV = "PIDRONE_UPDATE_GOLDEN"


@uses("reference")
def test_the_reports_of_the_reference_and_the_stencil_are_as_kept(
    graded: dict[str, Grade], tmp_path: Path
) -> None:
    """What a student reads, byte for byte: the Markdown report and the Gradescope results
    (but their time) of the reference solution and of the bare stencil, as kept in golden/.
    A change of wording meant: ``PIDRONE_UPDATE_GOLDEN=1`` writes them again, for the diff."""
    stencil = grade_submission(
        classroom.write_template(tmp_path / "stencil", init_git=False), NO_FIGURES
    )
    for name, grade in (("reference", graded["reference"]), ("stencil", stencil)):
        write_reports(grade, tmp_path / name)
        results = gradescope_results(grade)
        del results["execution_time"]
        made = {
            f"{name}.report.md": (tmp_path / name / "report.md").read_text(),
            f"{name}.results.json": json.dumps(results, indent=1, ensure_ascii=False) + "\n",
        }
        for file, text in made.items():
            if os.environ.get(UPDATE_GOLDEN_ENV):
                (GOLDEN / file).write_text(text)
            assert text == (GOLDEN / file).read_text(), f"{file} changed: {text}"
