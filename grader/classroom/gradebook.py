"""The gradebook: one ``Row`` per student, written as ``gradebook.csv`` and, for Gradescope's
"Import Scores", as a CSV of the students' scores under the batch's late policy."""

from __future__ import annotations

import csv
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from pidrone.grader.grade import CHECK_MAX

BASE_COLUMNS = (
    "student",
    "repo",
    "commit",
    "commit_time",
    "late",
    "status",
    "score",
    "max_score",
)
# Added after the rest, so that tools reading the columns by position keep working.
IDENTITY_COLUMNS = ("github_username", "roster_identifier")
# The deadline's columns, after those: ``commit`` and ``commit_time`` above are the commit that
# was graded; these say which was the last one, how late it was, and the score the late policy
# gives (what gradescope.csv carries).
DEADLINE_COLUMNS = (
    "final_score",
    "late_policy",
    "days_late",
    "latest_commit",
    "latest_commit_time",
)
# The latest check-off on a flight (``pidrone checkoff --roster``), when the roster has one.
CHECKOFF_COLUMNS = ("checkoff", "checkoff_time")
# A repository whose every commit is after the deadline, under the policy "last-before": no
# commit is graded and the score is 0.
NO_COMMIT_BEFORE_DEADLINE = "no-commit-before-deadline"
STATUSES = ("graded", "unreachable", "error", NO_COMMIT_BEFORE_DEADLINE)
# Gradescope's Manage Scores > Import Scores reads a CSV with a header line; the person
# importing picks which column identifies the student (Email or SID) and which holds the
# score, and the other columns are not imported. Gradescope's help pages describe that column
# matching for roster uploads; for score imports no page we could find lists what it
# tolerates, so the four columns it is known to take come first, in this order, and ``Late``
# (yes/no, or empty without a deadline) is the last column: a reader that took the columns by
# position still finds Name, Email, SID and Score where they were.
GRADESCOPE_COLUMNS = ("Name", "Email", "SID", "Score", "Late")


@dataclass
class Row:
    """One student's line of the gradebook; ``checks`` maps a check to [score, max_score]."""

    student: str
    repo: str
    commit: str = ""
    commit_time: str = ""
    late: str = ""
    status: str = "graded"
    score: float | None = None
    max_score: float | None = None
    checks: dict[str, list[float]] = field(default_factory=dict)
    seconds: float = 0.0
    detail: str = ""
    resumed: bool = False
    github_username: str = ""
    identifier: str = ""
    latest_commit: str = ""  # HEAD of the cloned branch; ``commit`` is the one graded
    latest_commit_time: str = ""
    late_policy: str = ""  # empty without a deadline
    deadline: str = ""  # ISO 8601, the one this row was graded against (for --resume)
    days_late: int | None = None  # started days between the deadline and the latest commit
    final_score: float | None = None  # the score under the late policy
    checkoff: str = ""  # the latest check-off's verdict ("passed", "not passed"), if any
    checkoff_time: str = ""

    @property
    def exported(self) -> bool:
        """Whether the row has a score for Gradescope: graded, or 0 for no commit in time."""
        return self.status in ("graded", NO_COMMIT_BEFORE_DEADLINE) and self.final_score is not None

    @classmethod
    def from_json(cls, data: dict) -> Row:
        known = {k: data[k] for k in cls.__dataclass_fields__ if k in data}
        return cls(**known)


def headline(detail: str) -> str:
    """The line of a (git) message that says what went wrong: its ``fatal:`` line."""
    lines = [line.strip() for line in detail.splitlines() if line.strip()]
    return next((line for line in lines if line.startswith(("fatal:", "error:"))), "") or (
        lines[0] if lines else ""
    )


def check_names(rows: Iterable[Row], first: Iterable[str] | None = None) -> list[str]:
    """Every check seen, the assignment's own (``first``; the 2-D filter's when None) first,
    in the grader's order."""
    names = list(first) if first is not None else [name for name, _ in CHECK_MAX]
    for row in rows:
        names += [n for n in row.checks if n not in names]
    return names


def number(value: float | None) -> str:
    """A score as the gradebook writes it: empty when there is none."""
    return "" if value is None else f"{value:g}"


def write_gradebook(rows: list[Row], path: Path, first: Iterable[str] | None = None) -> Path:
    """The gradebook's CSV: a row per student, a column per check (``first`` first)."""
    names = check_names(rows, first)
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(
            [
                *BASE_COLUMNS,
                *names,
                "seconds",
                "detail",
                *IDENTITY_COLUMNS,
                *DEADLINE_COLUMNS,
                *CHECKOFF_COLUMNS,
            ]
        )
        for r in rows:
            scores = [number(r.checks[n][0]) if n in r.checks else "" for n in names]
            writer.writerow(
                [
                    r.student,
                    r.repo,
                    r.commit,
                    r.commit_time,
                    r.late,
                    r.status,
                    number(r.score),
                    number(r.max_score),
                    *scores,
                    f"{r.seconds:.1f}",
                    r.detail.replace("\n", " | "),
                    r.github_username,
                    r.identifier,
                    number(r.final_score),
                    r.late_policy,
                    "" if r.days_late is None else str(r.days_late),
                    r.latest_commit,
                    r.latest_commit_time,
                    r.checkoff,
                    r.checkoff_time,
                ]
            )
    return path


def unmatchable(rows: Iterable[Row]) -> list[Row]:
    """The rows gradescope.csv would carry that Gradescope cannot match to a student: no
    roster identifier, so neither an Email nor an SID (Gradescope does not match on Name)."""
    return [r for r in rows if r.exported and not r.identifier.strip()]


def write_gradescope_csv(rows: list[Row], path: Path) -> list[Row]:
    """The CSV Gradescope's "Import Scores" takes: one line per student with a score, matched
    on Email (the roster identifier when it is an address) or else SID (the identifier as it
    is); Score is the late policy's score in points, Late says whether the last commit is
    after the deadline.

    Students with no score (unreachable, grader errors) are left out, so that an import never
    overwrites a score with nothing. Students Gradescope cannot match (see ``unmatchable``)
    are left out too and returned: the caller says who they are. The file is written even
    when nobody is left, so that a CSV of an earlier run is never mistaken for this one's."""
    refused = unmatchable(rows)
    left_out = {id(r) for r in refused}
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(GRADESCOPE_COLUMNS)
        for r in rows:
            if not r.exported or id(r) in left_out:
                continue
            email = r.identifier if "@" in r.identifier else ""
            sid = "" if email else r.identifier
            name = r.github_username or r.student
            writer.writerow([name, email, sid, number(r.final_score), r.late])
    return refused
