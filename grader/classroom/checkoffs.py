"""The check-offs a TA ran (``pidrone checkoff --roster roster.csv --student-id ID``), kept in
``checkoffs.csv`` beside the roster, one line per check-off, and merged into the gradebook by
``pidrone grade batch --roster roster.csv`` (the latest check-off of each student)."""

from __future__ import annotations

import csv
import datetime as dt
from pathlib import Path

from pidrone.grader.classroom.gradebook import Row
from pidrone.grader.classroom.roster import Entry, RosterError, entries_from_roster

FILE_NAME = "checkoffs.csv"
COLUMNS = ("student", "time", "verdict", "flight", "report")
PASSED, NOT_PASSED = "passed", "not passed"


def checkoffs_beside(roster: Path) -> Path:
    return roster.parent / FILE_NAME


def roster_student(roster: Path, student_id: str) -> Entry:
    """The roster's student that ``student_id`` names (the student column, the GitHub user
    name or the roster identifier); RosterError, with the names it knows, when none does."""
    entries = entries_from_roster(roster)
    wanted = student_id.strip().lower()
    for entry in entries:
        if wanted in {
            entry.student.lower(),
            entry.github_username.lower(),
            entry.identifier.lower(),
        }:
            return entry
    known = ", ".join(sorted(e.student for e in entries)[:8]) or "none"
    raise RosterError(f"{roster} has no student {student_id!r} (it has: {known})")


def record(roster: Path, entry: Entry, passed: bool, flight: str, report: Path) -> Path:
    """Append one check-off of ``entry`` to the roster's ``checkoffs.csv``."""
    path = checkoffs_beside(roster)
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.writer(f)
        if new:
            writer.writerow(COLUMNS)
        when = dt.datetime.now().astimezone().isoformat(timespec="seconds")
        writer.writerow([entry.student, when, PASSED if passed else NOT_PASSED, flight, report])
    return path


def latest(path: Path) -> dict[str, tuple[str, str]]:
    """Each student's latest check-off in ``path``: (time, verdict); none when it is absent."""
    if not path.is_file():
        return {}
    found: dict[str, tuple[str, str]] = {}
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            student, when = row.get("student", ""), row.get("time", "")
            if student and when >= found.get(student, ("", ""))[0]:
                found[student] = (when, row.get("verdict", ""))
    return found


def merge(rows: list[Row], path: Path) -> None:
    """Put each student's latest check-off on their gradebook row."""
    done = latest(path)
    for row in rows:
        if row.student in done:
            row.checkoff_time, row.checkoff = done[row.student]
