"""The gradebook: one ``Row`` per student, written as ``gradebook.csv`` and, for Gradescope's
"Import Scores", as a CSV of the graded students' scores."""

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
STATUSES = ("graded", "unreachable", "error")
GRADESCOPE_COLUMNS = ("Name", "Email", "SID", "Score")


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


def check_names(rows: Iterable[Row]) -> list[str]:
    """Every check seen, in the grader's order first."""
    names = [name for name, _ in CHECK_MAX]
    for row in rows:
        names += [n for n in row.checks if n not in names]
    return names


def number(value: float | None) -> str:
    """A score as the gradebook writes it: empty when there is none."""
    return "" if value is None else f"{value:g}"


def write_gradebook(rows: list[Row], path: Path) -> Path:
    names = check_names(rows)
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow([*BASE_COLUMNS, *names, "seconds", "detail", *IDENTITY_COLUMNS])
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
                ]
            )
    return path


def write_gradescope_csv(rows: list[Row], path: Path) -> Path:
    """The CSV Gradescope's "Import Scores" takes: one line per graded student, matched on
    Email (the roster identifier when it is an address) or else SID (the identifier as it is),
    the score in points. Students with no score (unreachable, grader errors) are left out, so
    that an import never overwrites a score with nothing."""
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(GRADESCOPE_COLUMNS)
        for r in rows:
            if r.status != "graded" or r.score is None:
                continue
            email = r.identifier if "@" in r.identifier else ""
            sid = "" if email else r.identifier
            writer.writerow([r.github_username or r.student, email, sid, number(r.score)])
    return path
