"""The summary of a batch: counts, mean and median score, the score histogram and how many
students failed each check, as ``summary.html`` (from ``templates/summary.html.j2``, the
histogram inline), ``summary.md`` and ``histogram.png``."""

from __future__ import annotations

import datetime as dt
import io
import statistics
from dataclasses import dataclass
from pathlib import Path

from pidrone.grader.classroom.gradebook import (
    NO_COMMIT_BEFORE_DEADLINE,
    Row,
    check_names,
    headline,
    number,
)

# The student reports' environment: one loader, autoescape and ``b64`` filter for every page.
from pidrone.grader.reports.report import TEMPLATES


@dataclass
class Summary:
    """The figures of the summary page."""

    students: int
    graded: int
    late: int
    unreachable: int
    errors: int
    mean: float | None
    median: float | None
    max_score: float | None
    failed: list[tuple[str, int]]  # (check, students who did not pass it), most failed first
    no_commit: int = 0  # repositories with no commit at or before the deadline (score 0)


@dataclass(frozen=True)
class StudentLine:
    """A student's line of the summary, the same on both pages."""

    student: str
    status: str
    score: str
    late: str
    commit: str
    detail: str  # what went wrong, for a student who was not graded
    linked: bool  # whether there is a report to link to


def summarize(rows: list[Row]) -> Summary:
    graded = [r for r in rows if r.status == "graded" and r.score is not None]
    scores = [float(r.score) for r in graded if r.score is not None]
    order = check_names(rows)
    failed = {
        name: sum(1 for r in graded if name in r.checks and r.checks[name][0] < r.checks[name][1])
        for name in order
        if any(name in r.checks for r in graded)
    }
    return Summary(
        students=len(rows),
        graded=len(graded),
        late=sum(1 for r in rows if r.late == "yes"),
        unreachable=sum(1 for r in rows if r.status == "unreachable"),
        errors=sum(1 for r in rows if r.status == "error"),
        mean=statistics.fmean(scores) if scores else None,
        median=statistics.median(scores) if scores else None,
        max_score=max((float(r.max_score or 0) for r in graded), default=None),
        failed=sorted(failed.items(), key=lambda item: (-item[1], order.index(item[0]))),
        no_commit=sum(1 for r in rows if r.status == NO_COMMIT_BEFORE_DEADLINE),
    )


def histogram_png(scores: list[float], max_score: float) -> bytes:
    """The score histogram, ten bins, the top score in the last one. Drawn with matplotlib's
    object API (no pyplot), so it needs no global figure state."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    top = max_score or 100.0
    figure = Figure(figsize=(7, 3.5), dpi=100)
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    edges = [top * i / 10 for i in range(11)]
    axes.hist(scores, bins=edges, color="tab:blue", edgecolor="white")
    axes.set_xlim(0, top)
    axes.set_xlabel(f"score (of {top:g})")
    axes.set_ylabel("students")
    axes.set_title(f"Scores of the {len(scores)} graded students")
    locator = axes.yaxis.get_major_locator()  # the default AutoLocator is a MaxNLocator
    if isinstance(locator, MaxNLocator):
        locator.set_params(integer=True)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()


POLICY_WORDS = {
    "last-before": "the last commit at or before the deadline is graded; later ones are not",
    "latest": "the last commit is graded, late or not, and marked late",
    "penalty": "the last commit is graded, and its final_score loses a share per started day late",
}


def one_decimal(value: float | None) -> str:
    """A mean or median as the summary shows it: a dash when there is none."""
    return "–" if value is None else f"{value:.1f}"


def student_line(row: Row) -> StudentLine:
    return StudentLine(
        student=row.student,
        status=row.status,
        score=number(row.score),
        late=row.late,
        commit=row.commit[:12],
        detail=headline(row.detail) if row.status != "graded" else "",
        linked=row.status != "unreachable",
    )


def write_summary(
    rows: list[Row],
    out: Path,
    deadline: dt.datetime | None,
    interrupted: bool = False,
    late_policy: str = "",
) -> Path:
    """summary.html (self-contained: the histogram inline) and summary.md (histogram.png).

    The histogram, mean and median are of the grader's scores of the graded commits; under a
    penalty policy the gradebook's final_score (and gradescope.csv) carry the reduced ones."""
    s = summarize(rows)
    scores = [float(r.score) for r in rows if r.status == "graded" and r.score is not None]
    png = histogram_png(scores, s.max_score or 100.0)
    (out / "histogram.png").write_bytes(png)
    when = deadline.isoformat() if deadline else "none"
    counts = [
        ("students", s.students),
        ("graded", s.graded),
        ("late", s.late),
        *([("no commit before the deadline", s.no_commit)] if deadline else []),
        ("unreachable", s.unreachable),
        ("grader errors", s.errors),
    ]
    stats = [("mean score", one_decimal(s.mean)), ("median score", one_decimal(s.median))]
    notes = []
    if interrupted:
        notes.append(
            "The batch was interrupted: some students are missing. Run it again with --resume."
        )
    notes.append(f"Deadline: {when}. Lateness is judged by the committer date of the last commit.")
    if deadline and late_policy:
        notes.append(
            f"Late policy: {late_policy} ({POLICY_WORDS.get(late_policy.split(':')[0], '')})."
        )
    lines = [student_line(r) for r in rows]

    md = ["# Grading summary", "", *[f"{n}" for n in notes], ""]
    md += ["| | |", "|---|---:|", *[f"| {k} | {v} |" for k, v in counts + stats], ""]
    md += ["![score histogram](histogram.png)", "", "## Checks failed", ""]
    md += ["| check | students who failed it |", "|---|---:|"]
    md += [f"| {name} | {n} of {s.graded} |" for name, n in s.failed]
    md += ["", "## Students", "", "| student | status | score | late | commit | detail |"]
    md.append("|---|---|---:|---|---|---|")
    for line in lines:
        link = line.student
        if line.linked:
            link = f"[{line.student}](students/{line.student}/report.md)"
        detail = line.detail.replace("|", "\\|")
        md.append(
            f"| {link} | {line.status} | {line.score} | {line.late} | {line.commit} | {detail} |"
        )
    (out / "summary.md").write_text("\n".join(md) + "\n")

    page = TEMPLATES.get_template("summary.html.j2").render(
        notes=notes,
        figures=counts + stats,
        png=png,
        failed=s.failed,
        graded=s.graded,
        students=lines,
    )
    path = out / "summary.html"
    path.write_text(page)
    return path
