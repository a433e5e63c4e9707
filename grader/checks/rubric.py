"""The rubric: every scored check, its points, the sandbox tasks that feed it and the handout
section its hint points to. This table is the only place points are written; the checks, the
reports, the gradebook's columns and the "everything scores 0" answers all read it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from pidrone.grader.results import CheckResult

HANDOUT_DOC = "course_docs/handout.md"


@dataclass(frozen=True)
class RubricItem:
    """One scored check.

    ``tasks`` are the sandbox tasks whose results it reads (see
    :mod:`pidrone.grader.sandbox.harness`);
    ``heading`` is a heading of ``course_docs/handout.md``, quoted exactly, and ``written`` the
    written section of the ``.tex`` it relates to, if any.
    """

    name: str
    points: float
    tasks: tuple[str, ...]
    heading: str
    written: str = ""

    @property
    def anchor(self) -> str:
        """The heading's anchor as GitHub renders it: lower case, punctuation dropped, spaces
        as hyphens."""
        text = re.sub(r"[^\w\- ]", "", self.heading.lower())
        return text.strip().replace(" ", "-")

    @property
    def hint(self) -> str:
        where = f" (Written Section {self.written})" if self.written else ""
        return f"handout: {self.heading}{where}"

    @property
    def link(self) -> str:
        """Where the section is in the student's repository (the template carries the handout
        as ``docs/handout.md``), as a path from its root, with the heading's anchor."""
        return f"docs/handout.md#{self.anchor}"

    def result(self, max_score: float | None = None) -> CheckResult:
        """An empty result of this check, to be scored and said."""
        points = self.points if max_score is None else max_score
        return CheckResult(self.name, points, hint=self.hint, link=self.link)


TRANSITION = RubricItem(
    "Transition function", 20.0, ("transition",), "State transition function", "1.2.2"
)
MEASUREMENT = RubricItem(
    "Measurement function", 10.0, ("measurement",), "Measurement function", "1.3.2"
)
INITIALIZATION = RubricItem(
    "Initialization", 20.0, ("initialization", "async", "loop"), "Initialize the filter"
)
ASYNC = RubricItem("Asynchronous inputs", 20.0, ("async", "loop"), "Asynchronous inputs")
SCENARIOS = RubricItem("Whole filter on scenarios", 30.0, ("replay",), "Tune and test the filter")
# Reported beside the scored checks, never scored.
FLIGHTS = RubricItem("Real flights (not scored)", 0.0, ("replay",), "In flight")

RUBRIC: tuple[RubricItem, ...] = (TRANSITION, MEASUREMENT, INITIALIZATION, ASYNC, SCENARIOS)
BY_NAME = {item.name: item for item in (*RUBRIC, FLIGHTS)}
TOTAL = sum(item.points for item in RUBRIC)
