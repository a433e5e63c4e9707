"""``pidrone grade``: grade one submission, a whole classroom, or bundle the autograder.

    pidrone grade SUBMISSION_DIR [--results results.json] [--report-dir DIR] [--flight LOG]
    pidrone grade batch REPOS_DIR|--roster roster.csv [--deadline ISO8601] [--jobs N] [--resume]
                        --out DIR
    pidrone grade gradescope-bundle OUT.zip

A submission is laid out like the stencil (``state_estimators/student_state_estimator_ukf_2d.py``).
Its code runs in a sandbox (no network, bounded time and memory, a scratch copy); every check
is scored here from the raw numbers it returns. The exit status is 0 whenever grading ran,
whatever the score, and non-zero only when the grader itself could not run.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from pidrone.grader.grade import grade_submission, logged_events
from pidrone.grader.report import write_reports, write_results
from pidrone.grader.results import Grade
from pidrone.interfaces.eventlog import EventLogError


def grade_table(grade: Grade) -> Table:
    table = Table(
        title=f"{grade.submission}: {grade.score:g} / {grade.max_score:g}", title_justify="left"
    )
    table.add_column("check")
    table.add_column("score", justify="right")
    table.add_column("feedback")
    for check in grade.checks:
        style = "green" if check.passed else "red"
        table.add_row(
            check.name,
            f"[{style}]{check.score:.1f} / {check.max_score:g}[/]",
            escape(check.feedback[0]) if check.feedback else "",
        )
    return table


_LOCATION = re.compile(r"\(at ([^()]*?\.py:\d+(?:, in [^:()]+)?)")


def error_locations(grade: Grade) -> list[str]:
    """Every ``file.py:line, in function`` the feedback names, once each, in order."""
    found: list[str] = []
    for check in grade.checks:
        for line in check.feedback:
            for where in _LOCATION.findall(line):
                if where not in found:
                    found.append(where)
    return found


def grade_main(args: argparse.Namespace) -> int:
    console = Console(stderr=True)
    submission: Path = args.submission
    if not (submission.is_dir() or (submission.is_file() and submission.suffix == ".py")):
        console.print(f"[red]error:[/] {submission} is neither a folder nor a .py file")
        return 2
    flights = tuple(path.resolve() for path in args.flight)
    for path in flights:
        try:
            logged_events(path)
        except (EventLogError, OSError) as exc:
            console.print(f"[red]error:[/] --flight {path}: {exc}")
            return 2
    grade = grade_submission(submission.resolve(), flights=flights)
    out = Console()
    out.print(grade_table(grade))
    for where in error_locations(grade):
        # on a line of its own, never wrapped: an editor or terminal can jump to it
        out.print(f"error at {escape(where)}", soft_wrap=True, highlight=False)
    if args.results:
        write_results(grade, args.results)
        console.print(f"results: {args.results}")
    if args.report_dir:
        write_reports(grade, args.report_dir)
        console.print(f"report:  {args.report_dir / 'report.html'}")
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "submission",
        type=Path,
        metavar="SUBMISSION_DIR",
        help="a student's repository (laid out like stencil/), a folder holding it one level "
        "down (a zip with its top folder), or the student's .py file alone",
    )
    parser.add_argument(
        "--results", type=Path, metavar="PATH", help="write Gradescope's results.json here"
    )
    parser.add_argument(
        "--flight",
        type=Path,
        action="append",
        default=[],
        metavar="LOG.lcmlog",
        help="also run the filter on a recorded flight (`pidrone log import` makes one from a "
        ".tlog or .bin) and report it beside the reference filters; not scored (repeatable)",
    )
    parser.add_argument(
        "--report-dir",
        type=Path,
        metavar="DIR",
        help="write report.html, report.md and their plots here",
    )


if __name__ == "__main__":  # pragma: no cover
    sys.exit("run it as: pidrone grade SUBMISSION_DIR")
