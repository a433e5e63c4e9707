"""A student's feedback as ``report.html`` (self-contained: plots inline) and ``report.md``
(plots beside it), and as Gradescope's ``results.json``."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import jinja2

from pidrone.grader.results import Grade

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


def gradescope_results(grade: Grade) -> dict:
    """Gradescope's autograder results format: total score, per-test score and output."""
    tests = []
    for check in grade.checks:
        output = "\n".join(check.feedback)
        if not check.passed and check.hint:
            output += f"\nReread the {check.hint}."
        tests.append(
            {
                "name": check.name,
                "score": round(check.score, 4),
                "max_score": check.max_score,
                "status": "passed" if check.label == "passed" else "failed",
                "output": output,
                "visibility": check.visibility,
            }
        )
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
