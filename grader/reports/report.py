"""A student's feedback as ``report.html`` (self-contained: plots inline) and ``report.md``
(plots beside it), and as Gradescope's ``results.json``."""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

import jinja2

from pidrone.grader.results import Figure, Grade

TEMPLATES = jinja2.Environment(
    loader=jinja2.PackageLoader("pidrone.grader.reports", "templates"),
    autoescape=jinja2.select_autoescape(["html.j2"]),
    trim_blocks=True,
    lstrip_blocks=True,
    keep_trailing_newline=True,
)
TEMPLATES.filters["b64"] = lambda data: base64.b64encode(data).decode("ascii")


def write_reports(grade: Grade, out_dir: Path) -> list[Path]:
    """Write report.html, report.md and the figures the Markdown links to."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name in ("report.html", "report.md"):
        path = out_dir / name
        path.write_text(TEMPLATES.get_template(f"{name}.j2").render(grade=grade))
        written.append(path)
    for check in grade.checks:
        for figure in check.figures:
            (out_dir / figure.name).write_bytes(figure.png)
            written.append(out_dir / figure.name)
    return written


# Gradescope shows a test's output as HTML when asked, and an <img> whose source is the PNG
# itself (a data URI): the one way its page shows a figure, as it has no file of ours to link.
# A results.json this large still loads quickly; past it, the figures stay in the report only.
GRADESCOPE_FIGURE_BYTES = 1_500_000


def _with_figures(lines: list[str], figures: list[Figure]) -> str:
    """A test's output as HTML: its lines, then each figure inline with its caption."""
    parts = [f"<p>{html.escape(line)}</p>" for line in lines]
    for figure in figures:
        data = base64.b64encode(figure.png).decode("ascii")
        caption = html.escape(figure.caption)
        parts.append(
            f'<figure><img src="data:image/png;base64,{data}" alt="{caption}" '
            f'style="max-width:100%"><figcaption>{caption}</figcaption></figure>'
        )
    return "\n".join(parts)


def gradescope_results(grade: Grade) -> dict:
    """Gradescope's autograder results format: total score, per-test score and output; a test
    with figures gives its output as HTML with the figures inline (while they fit in
    ``GRADESCOPE_FIGURE_BYTES``), the others as text."""
    tests = []
    room = GRADESCOPE_FIGURE_BYTES
    for check in grade.checks:
        lines = list(check.feedback)
        if not check.passed and check.hint:
            lines.append(f"Reread the {check.hint}.")
        shown = []
        for figure in check.figures:
            if len(figure.png) * 4 // 3 <= room:
                room -= len(figure.png) * 4 // 3
                shown.append(figure)
        test = {
            "name": check.name,
            "score": round(check.score, 4),
            "max_score": check.max_score,
            "status": "passed" if check.label == "passed" else "failed",
            "output": _with_figures(lines, shown) if shown else "\n".join(lines),
            "visibility": check.visibility,
        }
        if shown:
            test["output_format"] = "html"
        tests.append(test)
    return {
        "score": round(grade.score, 4),
        "execution_time": round(grade.execution_time, 3),
        "output": "\n".join(grade.notes) or f"{grade.score:g} / {grade.max_score:g} points.",
        "visibility": "visible",
        "stdout_visibility": "hidden",
        "tests": tests,
    }


def write_results(grade: Grade, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(gradescope_results(grade), indent=2) + "\n")
    return path
