"""The course's assignments as plug-ins of one grader: each names its student file and class,
its rubric, its sandbox tasks, its scenarios and the function that grades it.

``pidrone grade DIR`` grades every assignment whose student file is in DIR and has been
started (the student template carries every part's stencil, so a 2-D student's repository
holds the 7-D stencil untouched: that part is not graded until one of its first functions is
written), the first handed in when none is started (a bare stencil still scores 0 and says
why), the 2-D filter's when no file is there (it then says the file is missing, as it always
did); ``--assignment NAME`` grades that one alone. Several grades of one hand-in are reported
each in its own report and, for Gradescope, in one results.json (:func:`combined`).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pidrone.grader.checks.rubric import RubricItem
from pidrone.grader.options import GradeOptions
from pidrone.grader.results import CheckResult, Grade
from pidrone.grader.scenarios import Scenario
from pidrone.grader.submission import located
from pidrone.services.student import assignment_of

GradeFunction = Callable[[Path, GradeOptions], Grade]
# Every check of the assignment at 0 with one reason (a repository with nothing to grade).
ZeroFunction = Callable[[str], list[CheckResult]]


@dataclass(frozen=True)
class Assignment:
    """One part of the course as the grader sees it.

    ``name``: what ``--assignment`` says (the reference filter it stands for); ``prefix``: how
    its checks are named beside another assignment's (``"7D"``: ``"7D: Transition function"``),
    empty for the 2-D filter, whose names stay what they were. ``tasks``: the sandbox tasks of
    its function checks and their parameters; ``scenarios``: the flights its whole filter is
    replayed on; ``zero``: every check at 0 with a reason; ``prepare``: makes what every grade
    of it needs first (its flights and the reference's scores on them), once, before a batch's
    threads would each make it.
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
    zero: ZeroFunction
    prepare: Callable[[], object]
    written: tuple[str, ...] = ()
    # The functions a student writes first: while each is still the stencil's bare
    # ``raise NotImplementedError("TODO ...")``, the part is not started.
    first_functions: tuple[str, ...] = ()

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

    def started(self, submission: Path) -> bool:
        """Whether this assignment's file in ``submission`` is more than its stencil: one of
        ``first_functions`` written, or a file that does not read as the stencil at all."""
        with located(submission, self.student_file, self.class_name, self.written) as where:
            if where.source is None:
                return False
            try:
                tree = ast.parse(where.source.read_text(errors="replace"))
            except (OSError, SyntaxError, ValueError):
                return True  # work in progress: graded, and the grade says what is wrong
        classes = [
            n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == self.class_name
        ]
        if not classes or not self.first_functions:
            return True
        methods = {n.name: n for n in classes[0].body if isinstance(n, ast.FunctionDef)}
        return not all(
            name in methods and _only_a_todo(methods[name]) for name in self.first_functions
        )


def _only_a_todo(function: ast.FunctionDef) -> bool:
    """Whether ``function``'s body is its docstring and a ``raise NotImplementedError("TODO
    ...")`` (comments are not in the tree), as the stencil leaves it."""
    body = function.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        body = body[1:]
    if len(body) != 1 or not isinstance(body[0], ast.Raise):
        return False
    raised = body[0].exc
    return (
        isinstance(raised, ast.Call)
        and isinstance(raised.func, ast.Name)
        and raised.func.id == "NotImplementedError"
        and len(raised.args) == 1
        and isinstance(raised.args[0], ast.Constant)
        and str(raised.args[0].value).startswith("TODO")
    )


def registry() -> dict[str, Assignment]:
    """Every assignment, by name, in the order their grades are reported."""
    from pidrone.grader.assignments import ukf2d, ukf7d

    return {a.name: a for a in (ukf2d.ASSIGNMENT, ukf7d.ASSIGNMENT)}


def add_assignment_argument(parser: argparse.ArgumentParser, help_text: str) -> None:
    """``--assignment NAME``, one of :func:`registry`'s, the 2-D filter's by default."""
    parser.add_argument("--assignment", choices=list(registry()), default="ukf2d", help=help_text)


def to_grade(submission: Path, name: str | None = None) -> list[Assignment]:
    """The assignments to grade in ``submission``: ``name``'s alone when given, else every one
    handed in and started, else the first handed in, else the 2-D filter's (which says its file
    is missing)."""
    known = registry()
    if name is not None:
        return [known[name]]
    found = [a for a in known.values() if a.handed_in(submission)]
    started = [a for a in found if a.started(submission)]
    return started or found[:1] or [next(iter(known.values()))]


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
