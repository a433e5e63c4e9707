"""Students' work-in-progress histories through the grader, push by push: each state scores
in its band and its feedback names the causes a TA would name, no feedback names the grader's
own files or prints a missing number; and ``pidrone grade history`` over one history built as
a git repository writes the table, the plot, a report per commit and marks the jumps."""

from __future__ import annotations

import csv
import json
import os
import re
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from pidrone.grader.classroom import history as grade_history
from pidrone.grader.grade import GRADER_FAILED, grade_submission
from pidrone.grader.options import GradeOptions
from pidrone.grader.results import Grade
from pidrone.services.student import DEFAULT_STUDENT_FILE
from pidrone.services.tools import cli
from pidrone.services.tools.classroom import REPO_ROOT
from tests.support.corpus_tiers import needed, tiered, uses

from .history import ANY, ASYNC, DT_NONE, HERE, HISTORIES, WRITTEN, History, State

pytestmark = pytest.mark.timeout(900)

STATES = [(h, s) for h in HISTORIES for s in h.states]
LOOP_PRINT = HERE / "loop_rewrite" / "04_update_in_loop_print.py.txt"
GRADER_PATH = re.compile(r"(?<![\w-])grader/|pidrone[/.]grader")
NOT_A_NUMBER = re.compile(r"(?i)(?<![\w.])[-+]?(?:nan|inf|infinity)(?!\w)")
# None where a number goes: after = : ≈ ±, in a list, or before a unit. ``dt=None`` is the
# argument a student passed, named as such.
NONE_NUMBER = re.compile(r"(?:[=:≈±]\s*|[\[(,]\s*)None\b|\bNone\s*(?:m|s|ms|mm|%|m²)(?!\w)")


def _id(item: tuple[History, State]) -> str:
    return f"{item[0].name}/{item[1].file}"


def _entry(value: Any) -> str:
    return _id(value) if isinstance(value, tuple) else str(value)


# make test grades one history whole (the loop rewrite) and each other's first state (without
# the written part); make test-heavy the rest
FIRSTS = [f"{h.name}/{h.states[0].file}" for h in HISTORIES]
FAST = {_id(item) for item in STATES if item[0].name == "loop_rewrite"} | set(FIRSTS)


@pytest.fixture(scope="module")
def graded(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Grade]:
    root = tmp_path_factory.mktemp("history")
    wanted = needed(request, _entry)
    folders = {
        _id(item): item[1].write(item[0].name, root / _id(item))
        for item in STATES
        if _id(item) in wanted
    }
    with ThreadPoolExecutor(max_workers=2) as pool:
        grades = pool.map(
            lambda key: grade_submission(folders[key], GradeOptions(figures=False)), folders
        )
        return dict(zip(folders, grades, strict=True))


def _feedback(grade: Grade, check: str) -> str:
    if check == ANY:
        return "\n".join(_lines(grade))
    named = [c for c in grade.checks if c.name == check or c.name.startswith(f"{check} (")]
    assert named, f"no check {check!r} in {[c.name for c in grade.checks]}"
    return "\n".join(named[0].feedback)


def _lines(grade: Grade) -> list[str]:
    return [*grade.notes, *(line for c in grade.checks for line in c.feedback)]


def test_the_corpus_has_three_histories_of_six_states() -> None:
    assert len(HISTORIES) >= 3
    for history in HISTORIES:
        assert len(history.states) >= 6, history.name
        files = {p.name.removesuffix(".py.txt") for p in (HERE / history.name).glob("*.py.txt")}
        assert files == {s.file for s in history.states}, history.name
        assert [s.when for s in history.states] == sorted(s.when for s in history.states)
        for state in history.states:
            assert state.written in ("none", "blank", "answered")
            assert state.causes, f"{history.name}/{state.file} names no cause"
            assert "class UKFStateEstimator2D" in state.source(history.name)


def test_each_history_ends_finished_and_starts_without_the_written_part() -> None:
    for history in HISTORIES:
        assert history.states[0].written == "none"
        assert history.states[-1].band == (100, 100)
        assert history.states[-1].written == "answered"


@pytest.mark.parametrize("item", tiered(STATES, FAST, _id))
def test_each_state_scores_in_its_band(item: tuple[History, State], graded: dict) -> None:
    grade = graded[_id(item)]
    lo, hi = item[1].band
    lost = {c.name: c.feedback for c in grade.checks if not c.passed}
    assert lo <= grade.score <= hi, f"{grade.score:g} not in [{lo}, {hi}]: {lost}"


@pytest.mark.parametrize("item", tiered(STATES, FAST, _id))
def test_each_state_names_its_causes(item: tuple[History, State], graded: dict) -> None:
    grade = graded[_id(item)]
    missing = []
    for check, words in item[1].causes:
        said = _feedback(grade, check)
        if words.lower() not in said.lower():
            missing.append(f"{check}: {words!r} not in:\n{said}")
    assert not missing, "\n\n".join(missing)
    for words in item[1].never:
        said = [line for line in _lines(grade) if words in line]
        assert not said, f"{words!r} in {said}"


def test_the_grader_itself_never_failed(graded: dict) -> None:
    failed = {key: g.notes for key, g in graded.items() if any(GRADER_FAILED in n for n in g.notes)}
    assert not failed, failed


def test_no_feedback_names_the_graders_files(graded: dict) -> None:
    found = [
        (key, line)
        for key, grade in graded.items()
        for line in _lines(grade)
        if GRADER_PATH.search(line)
    ]
    assert not found, found


def test_no_feedback_prints_a_missing_number(graded: dict) -> None:
    found = []
    for key, grade in graded.items():
        for line in _lines(grade):
            text = line.replace("dt=None", "")
            if NOT_A_NUMBER.search(text) or NONE_NUMBER.search(text):
                found.append((key, line))
    assert not found, found


@uses("loop_rewrite/04_update_in_loop_print")
def test_the_syntax_error_names_the_students_file_and_line(graded: dict) -> None:
    grade = graded["loop_rewrite/04_update_in_loop_print"]
    line = 1 + next(
        i
        for i, text in enumerate(LOOP_PRINT.read_text().splitlines())
        if text.strip().startswith("print ")
    )
    assert all(c.score == 0 for c in grade.checks)
    assert f"{DEFAULT_STUDENT_FILE.name}:{line}" in "\n".join(_lines(grade))


@uses("loop_rewrite/03_loop_predicts_only")
def test_the_loop_that_never_updates_is_told_so(graded: dict) -> None:
    said = _feedback(graded["loop_rewrite/03_loop_predicts_only"], ASYNC)
    assert "never calls update()" in said


@uses(*FIRSTS)
def test_the_missing_written_part_is_said_missing(graded: dict) -> None:
    for history in HISTORIES:
        said = _feedback(graded[f"{history.name}/{history.states[0].file}"], WRITTEN)
        assert "missing" in said.lower(), said


# -- the command -----------------------------------------------------------------------------
def _git(repo: Path, *args: str, env: dict[str, str] | None = None) -> str:
    ident = ["-c", "user.name=Chen Student", "-c", "user.email=chen@example.edu"]
    command = ["git", *ident, "-c", "commit.gpgsign=false", "-C", str(repo), *args]
    done = subprocess.run(command, check=True, capture_output=True, text=True, env=env)
    return done.stdout


def build_repository(history: History, repo: Path) -> list[str]:
    """A git repository holding ``history``'s states as commits with their dates; the hashes,
    oldest first."""
    repo.mkdir(parents=True)
    _git(repo, "init", "-q", "-b", "main")
    for state in history.states:
        state.write(history.name, repo)
        _git(repo, "add", "-A")
        env = dict(os.environ, GIT_AUTHOR_DATE=state.when, GIT_COMMITTER_DATE=state.when)
        _git(repo, "commit", "-q", "-m", state.message, env=env)
    return _git(repo, "log", "--reverse", "--format=%H").split()


@pytest.fixture(scope="module")
def student_repo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[str]]:
    repo = tmp_path_factory.mktemp("chen") / "ukf2d-chen"
    return repo, build_repository(DT_NONE, repo)


def test_the_commits_are_listed_oldest_first_since_a_date_and_by_day(
    student_repo: tuple[Path, list[str]],
) -> None:
    repo, hashes = student_repo
    every = grade_history.list_commits(repo)
    assert [c.sha for c in every] == hashes
    assert [c.index for c in every] == list(range(1, len(hashes) + 1))
    since = grade_history.list_commits(repo, grade_history.parse_since("2026-02-12"))
    assert [c.sha for c in since] == hashes[3:]
    noon = grade_history.parse_since("2026-02-10T12:00:00-05:00")
    assert [c.sha for c in grade_history.list_commits(repo, noon)] == hashes[2:]
    daily = grade_history.list_commits(repo, every="day")
    assert [c.sha for c in daily] == [hashes[0], *hashes[2:]]  # 10 Feb: the evening commit


def test_jumps_are_forty_points_from_the_commit_graded_before() -> None:
    scores = [10.0, 89.0, 84.0, None, 44.0, 84.0, 100.0]
    history = [
        grade_history.Graded(grade_history.Commit(i, f"{i:040x}", ""), score)
        for i, score in enumerate(scores, 1)
    ]
    grade_history.mark_jumps(history)
    assert [g.jump for g in history] == [False, True, False, False, True, True, False]


def test_clear_errors_for_what_cannot_be_graded(
    student_repo: tuple[Path, list[str]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    repo, _ = student_repo
    plain = tmp_path / "plain"
    plain.mkdir()
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder\n")
    cases = {
        "is not a git repository": [str(plain), "--out", str(tmp_path / "o1")],
        "no commits to grade": [str(repo), "--since", "2030-01-01", "--out", str(tmp_path / "o2")],
        "cannot write in": [str(repo), "--out", str(blocker / "out")],
    }
    for words, argv in cases.items():
        assert cli.main(["grade", "history", *argv]) == 2, words
        assert words in capsys.readouterr().err, words


def test_grade_history_writes_the_table_the_plot_the_reports_and_the_jumps(
    student_repo: tuple[Path, list[str]], tmp_path: Path
) -> None:
    repo, hashes = student_repo
    out = tmp_path / "history"
    head_before = _git(repo, "rev-parse", "HEAD")
    done = subprocess.run(
        [str(REPO_ROOT / "pidrone"), "grade", "history", str(repo), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
        env=dict(os.environ, PYTHONDONTWRITEBYTECODE=""),
    )
    assert done.returncode == 0, done.stderr[-3000:]
    with (out / "history.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    columns = list(rows[0])
    assert columns[:3] == ["commit", "date", "score"] and columns[-1] == "jump"
    assert {"Transition function", "Asynchronous inputs", "Whole filter on scenarios"} <= set(
        columns
    )
    assert [r["commit"] for r in rows] == hashes
    assert [r["date"] for r in rows] == [s.when for s in DT_NONE.states]
    scores = [float(r["score"]) for r in rows]
    for score, state in zip(scores, DT_NONE.states, strict=True):
        assert state.band[0] <= score <= state.band[1], (state.file, score)
    for row in rows:  # the checks add up to the total
        checks = [float(row[c]) for c in columns[3:-1]]
        assert sum(checks) == pytest.approx(float(row["score"]), abs=0.01)
    jumps = [i for i, r in enumerate(rows) if r["jump"] == "yes"]
    assert 3 in jumps and scores[2] - scores[3] >= 40  # the xrange commit
    for i in range(1, len(rows)):
        assert (i in jumps) == (abs(scores[i] - scores[i - 1]) >= 40)
    assert (out / "history.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for index, sha in enumerate(hashes, 1):
        folder = out / "commits" / f"{index:02d}-{sha[:8]}"
        for name in ("report.md", "report.html", "results.json"):
            assert (folder / name).is_file(), folder / name
        results = json.loads((folder / "results.json").read_text())
        assert results["score"] == pytest.approx(scores[index - 1])
        assert sha[:12] in (folder / "report.md").read_text()
        assert not GRADER_PATH.search((folder / "report.md").read_text())
    assert "grade history, oldest first" in done.stdout  # the table
    assert f"[{len(hashes)}/{len(hashes)}]" in done.stderr  # a progress line per commit
    ta_line = next(line for line in done.stdout.splitlines() if "for a TA to look at" in line)
    assert f"04-{hashes[3][:8]}" in ta_line
    assert not (out / "scratch").exists()
    # the student's repository is as it was: same HEAD, nothing changed, no worktree added
    assert _git(repo, "rev-parse", "HEAD") == head_before
    assert _git(repo, "status", "--porcelain") == ""
    assert len(_git(repo, "worktree", "list").splitlines()) == 1
