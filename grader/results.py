"""What a grading run produces: one ``CheckResult`` per named check, collected in a ``Grade``."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class Figure:
    """A plot that explains a check's result: PNG bytes and what it shows."""

    name: str
    png: bytes
    caption: str


@dataclass
class CheckResult:
    """One named check: its score, and feedback that names the cause of every lost point."""

    name: str
    max_score: float
    score: float = 0.0
    feedback: list[str] = field(default_factory=list)
    hint: str = ""  # the handout section to reread when the check fails
    link: str = ""  # where that section is: the handout's file and the heading's anchor
    figures: list[Figure] = field(default_factory=list)
    visibility: str = "visible"
    missing: bool = False  # nothing was handed in for it (the written part, never added)
    incomplete: bool = False  # handed in, with parts left to do (an unscored check too)

    @property
    def passed(self) -> bool:
        """Whether it lost no points (an unscored check loses none)."""
        return self.score >= self.max_score - 1e-9

    @property
    def label(self) -> str:
        """The check's row in a report: ``missing`` (nothing handed in), ``passed``, or ``to
        fix`` (points lost, or an unscored part left unfinished)."""
        if self.missing:
            return "missing"
        return "passed" if self.passed and not self.incomplete else "to fix"

    def say(self, text: str) -> None:
        self.feedback.append(text)


@dataclass
class Grade:
    """Every check of one submission."""

    submission: str
    checks: list[CheckResult] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    execution_time: float = 0.0
    title: str = "2D UKF"  # the assignment, as a report's heading names it

    @property
    def score(self) -> float:
        return round(sum(c.score for c in self.checks), 6)

    @property
    def max_score(self) -> float:
        return round(sum(c.max_score for c in self.checks), 6)
