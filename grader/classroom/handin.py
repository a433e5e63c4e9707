"""One student of ``pidrone grade batch`` (see :mod:`pidrone.grader.classroom.batch` for what
the command writes): fetch the repository, check out the commit the deadline and the late
policy grade, grade it, and write the student's row, report folder and ``results.json``; and
taking an earlier run's row again under ``--resume``."""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from pidrone.grader.assignments import registry
from pidrone.grader.classroom.deadlines import LatePolicy, days_late, is_late, parse_deadline
from pidrone.grader.classroom.gitfetch import (
    CLONE_TIMEOUT_S,
    checkout,
    clone,
    last_commit,
    last_commit_before,
)
from pidrone.grader.classroom.gradebook import NO_COMMIT_BEFORE_DEADLINE, Row
from pidrone.grader.classroom.roster import Entry
from pidrone.grader.grade import GRADER_FAILED
from pidrone.grader.options import GradeOptions
from pidrone.grader.reports.report import write_reports, write_results
from pidrone.grader.results import Grade
from pidrone.grader.sandbox.parts import splitting_helps

GradeFn = Callable[[Path, tuple[Path, ...]], Grade]  # grade_fn(submission, hide)


@dataclass(frozen=True)
class BatchConfig:
    """Everything a batch run needs besides its students."""

    out: Path
    jobs: int = 2
    deadline: dt.datetime | None = None
    late_policy: LatePolicy = field(default_factory=LatePolicy)  # used only with a deadline
    resume: bool = False
    clone_timeout: float = CLONE_TIMEOUT_S
    hide: tuple[Path, ...] = ()  # covered in every sandbox run, besides out/
    grade_fn: GradeFn | None = None  # default: the assignment's grade, with figures
    assignment: str = "ukf2d"  # the part of the course graded (grader.assignments)
    checkoffs: Path | None = None  # the roster's checkoffs.csv, merged into the gradebook

    @property
    def repos_dir(self) -> Path:
        return self.out / "repos"

    @property
    def students_dir(self) -> Path:
        return self.out / "students"

    @property
    def policy_name(self) -> str:
        """The policy as the gradebook writes it: empty without a deadline."""
        return str(self.late_policy) if self.deadline is not None else ""


def _short(sha: str) -> str:
    return sha[:12]


def _days(n: int | None) -> str:
    return "a day" if n == 1 else f"{n} days"


def _notes(row: Row, config: BatchConfig) -> list[str]:
    """What the student's report says about which commit was graded, and why."""
    if not row.commit:
        return [row.detail] if row.status == "graded" and row.detail else []
    graded = f"Graded commit {_short(row.commit)} (committed {row.commit_time})"
    if config.deadline is None or row.late == "":
        return [f"{graded}."]
    deadline = config.deadline.isoformat()
    if row.late == "no":
        return [f"{graded}, your last commit, made before the deadline ({deadline})."]
    later = (
        f"{_short(row.latest_commit)} (committed {row.latest_commit_time}, "
        f"{_days(row.days_late)} after the deadline, counting started days)"
    )
    policy = config.late_policy
    if policy.kind == "last-before":
        return [
            f"{graded}, your last commit before the deadline ({deadline}); your later commit "
            f"{later} was not graded."
        ]
    if policy.kind == "latest":
        return [
            f"{graded}, your last commit, which is after the deadline ({deadline}) by "
            f"{_days(row.days_late)} (counting started days): it was graded as it is, and is "
            "marked late in the gradebook."
        ]
    return [
        f"{graded}, your last commit, which is after the deadline ({deadline}) by "
        f"{_days(row.days_late)} (counting started days). The late policy takes "
        f"{policy.percent_per_day:g} % of the score per started day: the score below is "
        f"reduced to {row.final_score:g} in the gradebook."
    ]


def _no_commit_grade(row: Row, config: BatchConfig) -> Grade:
    """The report of a repository with no commit at or before the deadline: every check 0."""
    assert config.deadline is not None
    reason = (
        f"No commit at or before the deadline ({config.deadline.isoformat()}): your last "
        f"commit {_short(row.latest_commit)} (committed {row.latest_commit_time}) is after it "
        "and was not graded, so every check scores 0."
    )
    checks = registry()[config.assignment].zero("Not graded: no commit at or before the deadline.")
    return Grade(row.repo or row.student, checks=checks, notes=[reason])


def _final_score(row: Row, config: BatchConfig) -> float | None:
    """The score the late policy gives: what gradescope.csv carries."""
    if row.score is None:
        return None
    if row.status == NO_COMMIT_BEFORE_DEADLINE:
        return 0.0
    if config.deadline is None or row.late != "yes":
        return row.score
    return config.late_policy.final_score(row.score, row.days_late)


def grade_entry(entry: Entry, config: BatchConfig) -> Row:
    """Fetch, grade and write one student; never raises, whatever the repository holds."""
    started = time.monotonic()
    row = Row(
        entry.student,
        entry.repo,
        github_username=entry.github_username,
        identifier=entry.identifier,
    )
    try:
        _grade_entry(entry, config, row)
    except Exception as exc:  # one student's trouble must not end the batch
        row.status = "error"
        row.detail = f"the batch failed on this student: {type(exc).__name__}: {exc}"
    row.seconds = round(time.monotonic() - started, 2)
    if row.status != "unreachable":
        with contextlib.suppress(OSError):
            folder = config.students_dir / entry.student
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "row.json").write_text(json.dumps(asdict(row), indent=2) + "\n")
    return row


def _grade_entry(entry: Entry, config: BatchConfig, row: Row) -> None:
    folder = config.students_dir / entry.student
    if folder.exists():
        shutil.rmtree(folder)  # nothing of an earlier run may stay beside the new results
    if entry.missing:
        row.status, row.detail = "unreachable", entry.missing
        return
    row.deadline = config.deadline.isoformat() if config.deadline is not None else ""
    row.late_policy = config.policy_name
    if entry.clone:
        submission = config.repos_dir / entry.student
        if not _fetch(entry.clone, submission, config, row):
            return
        if row.late == "yes" and not config.late_policy.grades_latest:
            assert config.deadline is not None
            if not _select_commit_before(submission, config.deadline, row):
                _write_no_commit(row, config, folder)
                return
    else:
        assert entry.folder is not None
        submission = entry.folder
        row.detail = "not a git repository: graded as found, no commit time to judge"
    _grade_commit(submission, config, row, folder)


def _fetch(source: str, submission: Path, config: BatchConfig, row: Row) -> bool:
    """Clone ``source`` into ``submission`` and record its last commit and lateness in the
    row; False (the row unreachable) when the clone failed."""
    there, into = Path(source).resolve(), submission.resolve()
    if into.is_relative_to(there) or there.is_relative_to(into):
        raise ValueError(f"{source} is where its clone would go: move it out of --out")
    history = config.deadline is not None and not config.late_policy.grades_latest
    error = clone(source, submission, config.clone_timeout, history=history)
    if error:
        row.status, row.detail = "unreachable", error
        return False
    row.commit, row.commit_time = last_commit(submission)
    row.latest_commit, row.latest_commit_time = row.commit, row.commit_time
    if not row.commit:
        row.detail = "the repository has no commits: nothing to grade"
    row.late = is_late(row.commit_time, config.deadline)
    row.days_late = days_late(row.commit_time, config.deadline)
    return True


def _grade_commit(submission: Path, config: BatchConfig, row: Row, folder: Path) -> None:
    """Grade what ``submission`` holds now and write the row's scores and the report folder."""
    hide = (*config.hide, config.out.resolve())
    grade_fn = config.grade_fn or default_grade(config.jobs, config.assignment)
    grade = grade_fn(submission, hide)
    row.score, row.max_score = grade.score, grade.max_score
    row.final_score = _final_score(row, config)
    grade.notes[:0] = _notes(row, config)
    row.checks = {c.name: [round(c.score, 4), c.max_score] for c in grade.checks}
    if any(note.startswith(GRADER_FAILED) for note in grade.notes):
        row.status = "error"
        row.detail = next(n for n in grade.notes if n.startswith(GRADER_FAILED))
    write_reports(grade, folder)
    if row.status == "graded":
        _write_results(grade, folder)


def _select_commit_before(submission: Path, deadline: dt.datetime, row: Row) -> bool:
    """Check out the last commit before the deadline and make it the row's graded commit;
    False when there is none."""
    before = last_commit_before(submission, deadline)
    if before is None:
        return False
    error = checkout(submission, before.sha)
    if error:
        raise RuntimeError(
            f"cannot check out {before.sha}, the last commit before the deadline: {error}"
        )
    row.commit, row.commit_time = before.sha, before.time
    return True


def _write_no_commit(row: Row, config: BatchConfig, folder: Path) -> None:
    """A repository whose every commit is after the deadline: a row and a report, score 0."""
    grade = _no_commit_grade(row, config)
    row.status = NO_COMMIT_BEFORE_DEADLINE
    row.commit = row.commit_time = ""
    row.score, row.max_score = grade.score, grade.max_score
    row.final_score = _final_score(row, config)
    row.checks = {c.name: [c.score, c.max_score] for c in grade.checks}
    row.detail = grade.notes[0]
    write_reports(grade, folder)
    _write_results(grade, folder)


def _write_results(grade: Grade, folder: Path) -> None:
    """results.json, written last: its presence means "done" to --resume."""
    partial = folder / "results.json.partial"
    write_results(grade, partial)
    partial.replace(folder / "results.json")


def default_grade(jobs: int, assignment: str = "ukf2d") -> GradeFn:
    """A grade of ``assignment`` with figures, as a batch of ``jobs`` at a time makes it: with a
    student per core already, a grade whose run used two cores would only wait for one."""
    split = splitting_helps(jobs)
    grade_of = registry()[assignment].grade

    def grade(submission: Path, hide: tuple[Path, ...]) -> Grade:
        return grade_of(submission, GradeOptions(hide=hide, split_runs=split))

    return grade


def resumed_row(entry: Entry, config: BatchConfig) -> Row | None:
    """The row of a student graded by an earlier run, or None when they must be graded.

    A row is taken again only when it was graded against the same deadline and late policy:
    both decide which commit is graded and what the report says about it. Its roster
    identity is this run's (a roster may have been corrected since)."""
    folder = config.students_dir / entry.student
    results = folder / "results.json"
    if not results.is_file():
        return None
    row: Row | None = None
    with contextlib.suppress(OSError, ValueError, TypeError):
        row = Row.from_json(json.loads((folder / "row.json").read_text()))
    if row is None:  # results.json without row.json: what Gradescope's format tells
        if config.deadline is not None:
            return None  # no commit, no lateness: grade it again
        row = Row(entry.student, entry.repo)
        with contextlib.suppress(OSError, ValueError, TypeError, KeyError):
            data = json.loads(results.read_text())
            row.checks = {t["name"]: [t["score"], t["max_score"]] for t in data["tests"]}
            row.score = data["score"]
            row.max_score = round(sum(m for _, m in row.checks.values()), 6)
    elif not _graded_alike(row, config):
        return None
    if row.commit and not row.latest_commit:  # a row of a batch before deadlines had policies
        row.latest_commit, row.latest_commit_time = row.commit, row.commit_time
    row.github_username, row.identifier = entry.github_username, entry.identifier
    row.late = is_late(row.latest_commit_time, config.deadline)
    row.days_late = days_late(row.latest_commit_time, config.deadline)
    row.final_score = _final_score(row, config)
    row.resumed = True
    return row


def _graded_alike(row: Row, config: BatchConfig) -> bool:
    """Whether ``row`` was graded against this run's deadline and late policy. A row written
    before rows recorded them has neither: it is taken again only by a run without a
    deadline."""
    if config.deadline is None or not row.deadline:
        return config.deadline is None and not row.deadline
    try:
        same_deadline = parse_deadline(row.deadline) == config.deadline
    except argparse.ArgumentTypeError:
        return False
    return same_deadline and row.late_policy == config.policy_name
