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
import functools
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from pidrone.services.tools.command_table import Command

if TYPE_CHECKING:
    from pidrone.grader.results import Grade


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


# The names of grader.assignments.registry(), spelled here so that --help imports no grader
ASSIGNMENTS = ("ukf2d", "ukf7d")

_LOCATION = re.compile(r"\(at ([^()]*?\.py:\d+(?:, in [^:()]+)?)")


def error_locations(grade: Grade) -> list[str]:
    """Every ``file.py:line, in function`` the notes and the feedback name, once each, in
    order."""
    found: list[str] = []
    for lines in (grade.notes, *(check.feedback for check in grade.checks)):
        for line in lines:
            for where in _LOCATION.findall(line):
                if where not in found:
                    found.append(where)
    return found


def print_grade(grade: Grade, out: Console) -> None:
    """The table of checks, the grade's notes (a file that could not be loaded says why
    there), then each error's file and line on a line of its own, never wrapped or cut, so
    that an editor or a terminal can jump to it."""
    out.print(grade_table(grade))
    for note in grade.notes:
        out.print(escape(note), soft_wrap=True, highlight=False)
    for where in error_locations(grade):
        out.print(f"error at {escape(where)}", soft_wrap=True, highlight=False)


def grade_main(args: argparse.Namespace) -> int:
    console = Console(stderr=True)
    submission: Path = args.submission
    if not (submission.is_dir() or (submission.is_file() and submission.suffix == ".py")):
        console.print(f"[red]error:[/] {submission} is neither a folder nor a .py file")
        return 2
    # The sandbox's interpreter imports numpy and FilterPy (a second or more) while this one
    # imports the grader, which needs them too: started here, the two overlap.
    from pidrone.grader.sandbox.run import warm_up

    warm_up()
    from pidrone.grader.options import GradeOptions
    from pidrone.grader.references import logged_events
    from pidrone.grader.reports.report import write_reports, write_results
    from pidrone.interfaces.eventlog import EventLogError

    flights = tuple(path.resolve() for path in args.flight)
    for path in flights:
        try:
            logged_events(path)
        except (EventLogError, OSError) as exc:
            console.print(f"[red]error:[/] --flight {path}: {exc}")
            return 2
    from pidrone.grader.assignments import combined, to_grade
    from pidrone.grader.classroom.progress import GradeProgress

    graded = []
    chosen = to_grade(submission, args.assignment)
    for assignment in chosen:
        progress = GradeProgress(str(submission), console)
        options = GradeOptions(
            flights=flights if assignment.name == "ukf2d" else (),
            written_points=args.written_points,
            part_done=progress.part_done,
        )
        grade = progress.run(functools.partial(assignment.grade, submission.resolve(), options))
        progress.end(f"{grade.score:g} / {grade.max_score:g}")
        print_grade(grade, Console())
        graded.append((assignment, grade))
    if args.results:
        write_results(combined(graded), args.results)
        console.print(f"results: {args.results}")
    if args.report_dir:
        # one assignment: its report where it always was; several: each in a folder of its own
        for assignment, grade in graded:
            folder = args.report_dir if len(graded) == 1 else args.report_dir / assignment.name
            write_reports(grade, folder)
            console.print(f"report:  {folder / 'report.html'}")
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
        "--assignment",
        choices=ASSIGNMENTS,
        default=None,
        help="grade this part of the course alone (default: every part whose student file "
        "is in SUBMISSION_DIR, each with its own report; in --results, the 7-D checks' names "
        "begin with '7D: ')",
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
    parser.add_argument(
        "--written-points",
        type=float,
        default=None,
        metavar="P",
        help="points for handing in the written part (ukf2d_written_solutions.tex or .pdf, "
        "every section answered); default $PIDRONE_WRITTEN_POINTS, else 0: reported, not "
        "scored",
    )


def register() -> list[Command]:
    """The grader's ``pidrone`` commands, for the entry-point group ``pidrone.commands`` (one
    entry point per name in pyproject.toml): each module is imported only when its command
    runs, and the CLI of the drone's services never imports the grader."""
    grade_epilog = (
        "examples:\n"
        "  pidrone grade ../student-repo --results results.json --report-dir feedback\n"
        "  pidrone grade ../student-repo --assignment ukf7d --report-dir feedback7d\n"
        "see also: pidrone grade batch --help, pidrone grade gradescope-bundle --help,\n"
        "  pidrone grade prepare --help, pidrone grade history --help"
    )
    batch_epilog = (
        "examples:\n"
        "  pidrone grade batch ~/classroom/ukf2d-submissions --out grades --jobs 2\n"
        "  pidrone grade batch --roster classroom_roster.csv --deadline "
        "2026-03-01T23:59-05:00 --out grades\n"
        "  pidrone grade batch --roster classroom_roster.csv --out grades --resume"
    )
    history_epilog = (
        "Each commit is exported (git archive) and graded in the sandbox; the student's\n"
        "working tree is never touched. DIR gets history.csv (a row per commit: score, each\n"
        "check, jump), history.png and commits/<index>-<hash>/report.html for each commit.\n"
        "A change of 40 points or more from the commit before is marked as a jump, for a TA\n"
        "to look at.\n"
        "examples:\n"
        "  git clone git@github.com:ORG/ukf2d-ana.git ana  # a full clone, not a shallow one\n"
        "  pidrone grade history ana --out history/ana\n"
        "  pidrone grade history ../ana-ukf2d --since 2026-02-10 --every day --jobs 2 "
        "--out history/ana"
    )
    return [
        Command(
            "grade",
            "grade a student's filter: scores, feedback report, Gradescope results",
            "pidrone.grader.cli",
            "add_arguments",
            "grade_main",
            grade_epilog,
            on_zenoh=False,
        ),
        Command(
            "grade batch",
            "grade a whole classroom: gradebook.csv, a report per student, summary.html",
            "pidrone.grader.classroom.batch",
            "add_arguments",
            "batch_main",
            batch_epilog,
            on_zenoh=False,
        ),
        Command(
            "grade history",
            "grade every commit of one student's repository: history.csv, history.png, jumps",
            "pidrone.grader.classroom.history",
            "add_arguments",
            "history_main",
            history_epilog,
            on_zenoh=False,
        ),
        Command(
            "grade gradescope-bundle",
            "write the Gradescope autograder zip (setup.sh, run_autograder, the wheel)",
            "pidrone.grader.classroom.gradescope",
            "add_arguments",
            "bundle_main",
            "example: pidrone grade gradescope-bundle autograder.zip",
            on_zenoh=False,
        ),
        Command(
            "grade prepare",
            "simulate the canned flights and replay the reference filters into the cache, once",
            "pidrone.grader.prepare",
            "add_arguments",
            "prepare_main",
            "example: PIDRONE_CACHE=/autograder/cache pidrone grade prepare",
            on_zenoh=False,
        ),
        Command(
            "checkoff",
            "judge a student's filter on a recorded flight without ground truth (NIS, beside "
            "the reference)",
            "pidrone.grader.checkoff.command",
            "add_arguments",
            "checkoff_main",
            "example: pidrone checkoff --student . --log flight.lcmlog --out checkoff",
        ),
        Command(
            "grade redteam",
            "grade the hostile corpus as a batch: does the sandbox hold on this machine?",
            "pidrone.grader.checkout",
            "redteam_arguments",
            "redteam_main",
            "example: pidrone grade redteam --out ../redteam --jobs 2 --report redteam.md",
            on_zenoh=False,
        ),
    ]


if __name__ == "__main__":  # pragma: no cover
    sys.exit("run it as: pidrone grade SUBMISSION_DIR")
