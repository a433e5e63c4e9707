"""The written part: is ``ukf2d_written_solutions.tex`` (or its PDF) handed in, and which of
its sections still hold the stencil's placeholders?

Only presence is checked, never the answers' content: that is the TA's to read. The check is
reported beside the scored ones at 0 points unless the TA gives it points
(``pidrone grade --written-points P``, or ``$PIDRONE_WRITTEN_POINTS`` for every grade of a
batch or of the Gradescope autograder). The ``.tex`` is only read as text, in the parent, and
no more than its first megabyte.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from pidrone.grader.checks.rubric import RubricItem
from pidrone.grader.results import CheckResult

TEX = "ukf2d_written_solutions.tex"
PDF = "ukf2d_written_solutions.pdf"
POINTS_ENV = "PIDRONE_WRITTEN_POINTS"
SECTIONS = ("1.2.2", "1.3.2", "1.3.3", "2.1", "2.2", "2.3")
FIGURES = {"1.3.3": "ir_histogram.png", "2.3": "height_readings.png"}
MAX_BYTES = 1_000_000
_HEADING = re.compile(r"\\(?:sub)*section\*?\{\s*(\d+(?:\.\d+)*)\b[^}]*\}")
_ANSWER = re.compile(r"\\answer\{")
# The stencil's blanks: an empty \answer{}, or a "\; ? \;" left where a value goes.
_BLANK = re.compile(r"\\;\s*\?\s*\\;")
_COMMENT = re.compile(r"(?<!\\)%.*")

WRITTEN = RubricItem("Written solutions", 0.0, (), "Hand-in")


def configured_points() -> float:
    """The points the TA gives the written part ($PIDRONE_WRITTEN_POINTS, default 0)."""
    try:
        return max(0.0, float(os.environ.get(POINTS_ENV, "0") or 0))
    except ValueError:
        return 0.0


def _answer_text(body: str) -> str | None:
    """The text of the first \\answer{...} in ``body`` (braces balanced), None without one."""
    match = _ANSWER.search(body)
    if match is None:
        return None
    depth, start = 1, match.end()
    for index in range(start, len(body)):
        if body[index] == "{":
            depth += 1
        elif body[index] == "}":
            depth -= 1
            if depth == 0:
                return body[start:index]
    return body[start:]


def unanswered(tex: str) -> list[str]:
    """The sections of :data:`SECTIONS` that are missing or still hold a placeholder
    (comments do not count: a commented-out answer is no answer)."""
    tex = _COMMENT.sub("", tex)
    headings = list(_HEADING.finditer(tex))
    bodies = {}
    for i, heading in enumerate(headings):
        end = headings[i + 1].start() if i + 1 < len(headings) else len(tex)
        bodies[heading.group(1)] = tex[heading.end() : end]
    left = []
    for section in SECTIONS:
        body = bodies.get(section)
        answer = _answer_text(body) if body is not None else None
        if body is None or answer is None or not answer.strip() or _BLANK.search(answer):
            left.append(section)
    return left


def check_written(folder: Path, points: float | None = None) -> CheckResult:
    """Presence of the written part in ``folder``: full points when the ``.tex`` (or the PDF)
    is there with every section answered and both figures saved, else a share per section."""
    points = configured_points() if points is None else points
    name = WRITTEN.name if points > 0 else f"{WRITTEN.name} (not scored)"
    check = CheckResult(name, points, hint=WRITTEN.hint, link=WRITTEN.link)
    tex, pdf = folder / TEX, folder / PDF
    if not tex.is_file():
        if pdf.is_file():
            check.score = points
            check.say(f"{PDF} is handed in ({TEX} is not, so its sections were not checked).")
        else:
            check.missing = True
            check.say(f"Missing: neither {TEX} nor {PDF} is in your repository.")
        return check
    with tex.open("rb") as f:
        text = f.read(MAX_BYTES).decode("utf-8", errors="replace")
    left = unanswered(text)
    missing_figures = [
        f"{FIGURES[s]} ({s})" for s in FIGURES if not (folder / FIGURES[s]).is_file()
    ]
    done = len(SECTIONS) - len(left)
    check.score = round(points * done / len(SECTIONS), 6)
    check.incomplete = bool(left or missing_figures)
    if left and not done:
        check.say(
            f"Every section of {TEX} is still blank, as in the stencil: the written part is "
            "not started."
        )
    elif left:
        check.say(
            f"Sections still to answer in {TEX}: {', '.join(left)} (the stencil's blank "
            "\\answer{} or its \\; ? \\; placeholders are still there)."
        )
    if missing_figures:
        check.say(
            f"Figures the .tex includes but that are not saved: {', '.join(missing_figures)}."
        )
    if not left and not missing_figures:
        check.say(f"Every section of {TEX} is answered and both figures are saved.")
    if not pdf.is_file():
        check.say(f"Compile it to {PDF} too (pdflatex {TEX}) and hand that in as well.")
    return check
