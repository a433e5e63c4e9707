"""The course's assignments as plug-ins of one grader: each names its student file and class,
its rubric, its sandbox tasks, its scenarios and the function that grades it.

``pidrone grade DIR`` grades every assignment whose student file is in DIR (the 2-D filter's
when none is: it then scores 0 and says the file is missing, as it always did);
``--assignment NAME`` grades that one alone. Several grades of one hand-in are reported each in
its own report and, for Gradescope, in one results.json (:func:`combined`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pidrone.grader.checks.rubric import RubricItem
from pidrone.grader.options import GradeOptions
from pidrone.grader.results import Grade
from pidrone.grader.scenarios import Scenario
from pidrone.grader.submission import located
from pidrone.services.student import assignment_of

GradeFunction = Callable[[Path, GradeOptions], Grade]


@dataclass(frozen=True)
class Assignment:
    """One part of the course as the grader sees it.

    ``name``: what ``--assignment`` says (the reference filter it stands for); ``prefix``: how
    its checks are named beside another assignment's (``"7D"``: ``"7D: Transition function"``),
    empty for the 2-D filter, whose names stay what they were. ``tasks``: the sandbox tasks of
    its function checks and their parameters; ``scenarios``: the flights its whole filter is
    replayed on.
    """

    name: str
    title: str
    prefix: str
    student_file: Path
    class_name: str
    rubric: tuple[RubricItem, ...]
    tasks: Mapping[str, dict[str, Any]]
    scenarios: tuple[Scenario, ...]
    grade: GradeFunction
    written: tuple[str, ...] = ()

    def handed_in(self, submission: Path) -> bool:
        """Whether ``submission`` (a folder or a .py file) holds this assignment's file."""
        if submission.is_file():
            try:
                held = assignment_of(submission)
            except ImportError:  # both classes in one file: graded as each, and refused there
                return True
            return held is not None and held.class_name == self.class_name
        with located(submission, self.student_file, self.class_name, self.written) as where:
            return where.found


def registry() -> dict[str, Assignment]:
    """Every assignment, by name, in the order their grades are reported."""
    from pidrone.grader.assignments import ukf2d, ukf7d

    return {a.name: a for a in (ukf2d.ASSIGNMENT, ukf7d.ASSIGNMENT)}


def to_grade(submission: Path, name: str | None = None) -> list[Assignment]:
    """The assignments to grade in ``submission``: ``name``'s alone when given, else every one
    handed in, else the 2-D filter's (which says its file is missing)."""
    known = registry()
    if name is not None:
        return [known[name]]
    found = [a for a in known.values() if a.handed_in(submission)]
    return found or [next(iter(known.values()))]


def combined(graded: list[tuple[Assignment, Grade]]) -> Grade:
    """One grade of several assignments' (for a results.json): their checks and notes side by
    side, each named with its assignment's prefix; one assignment's grade is itself."""
    if len(graded) == 1:
        return graded[0][1]

    def named(prefix: str, text: str) -> str:
        return f"{prefix}: {text}" if prefix else text

    whole = Grade(
        submission=graded[0][1].submission,
        title=" and ".join(a.title for a, _ in graded),
        execution_time=sum(g.execution_time for _, g in graded),
    )
    for assignment, grade in graded:
        whole.checks += [
            dataclasses.replace(c, name=named(assignment.prefix, c.name)) for c in grade.checks
        ]
        whole.notes += [named(assignment.prefix, note) for note in grade.notes]
    return whole
