"""``pidrone grade batch``: grade a whole classroom into a gradebook, a report per student and
a summary page.

    pidrone grade batch REPOS_DIR|--roster roster.csv [--deadline ISO8601]
                        [--late-policy last-before|latest|penalty:PCT] [--jobs N] [--resume]
                        [--gradescope-csv PATH] --out DIR

Where the repositories come from
--------------------------------
``REPOS_DIR``
    Each sub-folder is a student's repository, named after the student (as GitHub Classroom
    Assistant downloads them). A git checkout is cloned into ``DIR/repos/<student>`` first, so
    exactly a commit is graded, not whatever the working tree holds; a plain folder (no
    ``.git``) is graded as it is, with no commit to record.
``--roster``
    A CSV as GitHub Classroom exports it (``github_username``, ``student_repository_url``, ...)
    or a minimal one with the columns ``student,repo``, where ``repo`` is a URL or a local
    path (relative paths are relative to the roster's folder). Each repository is cloned with
    ``git clone`` into ``DIR/repos/<student>``; a clone that fails or takes longer than
    ``--clone-timeout`` is a gradebook row with status ``unreachable`` and git's message, never
    the end of the batch. git never prompts (``GIT_TERMINAL_PROMPT=0``, ssh in batch mode), so
    private repositories need a credential helper or an ssh key set up beforehand. A URL is
    cloned shallow, except under ``last-before`` with a deadline, which needs the history.

Which commit is graded: the deadline and the late policy
--------------------------------------------------------
Without ``--deadline``, the last commit of the cloned branch (its HEAD). With it, lateness is
judged by committer dates, which whoever made the commit can set to anything (the push time
GitHub records is not in a clone); a commit at the deadline is on time. ``late`` is ``yes``
when the last commit is after the deadline, whichever commit the policy grades, and
``days_late`` counts the started days from the deadline to it (a second late is a day, 24 h
late is a day, 24 h and a second two). ``--late-policy``:

``last-before`` (the default: GitHub Classroom's convention)
    Grade the last commit at or before the deadline: HEAD when it is on time, else the commit
    reachable from HEAD with the latest committer date at or before the deadline (checked out
    in ``DIR/repos/<student>``). Later commits are not graded. A repository with no commit at
    or before the deadline is not graded at all: status ``no-commit-before-deadline``, score 0
    of 100, and a report that says so.
``latest``
    Grade the last commit and mark it late; no points are taken.
``penalty:PCT``
    Grade the last commit and take PCT % of its score per started day late, down to 0:
    ``final_score = score x max(0, 1 - PCT/100 x days_late)``.

The student's report begins with which commit was graded and why (and, under
``last-before``, which later commit was not).

What is written in DIR
----------------------
``gradebook.csv``
    One row per student: student, repo, commit and commit_time (the graded commit), late,
    status (``graded``, ``unreachable``, ``no-commit-before-deadline``, or ``error`` when the
    grader itself failed), score (the grader's, of the graded commit), max_score, one column
    per check's score, seconds, detail, the roster's github_username and roster_identifier
    (e-mail or student ID) when the roster has them, then final_score (the late policy's
    score), late_policy, days_late, latest_commit and latest_commit_time (HEAD of the cloned
    branch), and checkoff and checkoff_time: the student's latest check-off on a flight, from
    the ``checkoffs.csv`` beside the roster that ``pidrone checkoff --roster`` keeps.
``students/<student>/``
    ``results.json`` (Gradescope's format), ``report.html``, ``report.md``, the figures and
    ``row.json`` (the student's gradebook row, for ``--resume``).
``summary.html``, ``summary.md``, ``histogram.png``
    Counts, mean and median score, the score histogram, and how many students failed each
    check, most failed first.

``--gradescope-csv PATH``
    The scores as Gradescope's "Import Scores" takes them: ``Name,Email,SID,Score,Late``, one
    line per graded (or no-commit-before-deadline) student, Score being final_score. A student
    is matched on the roster identifier: as Email when it holds an ``@``, else as SID.
    Unreachable students and grader errors are left out (an import never overwrites a score
    with nothing). Students with no roster identifier cannot be matched: they are left out of
    the file too, the command names each of them with their score on stderr, and it exits
    with status 1 (the gradebook, the reports and the rest of the CSV are written all the
    same). The file is always written, so that an earlier run's CSV is never left at PATH.

Every sandbox run covers the repositories folder and DIR (bubblewrap mode), so one student's
code cannot read another's repository or report. Students are graded ``--jobs`` at a time on
threads; each grade runs its sandboxes as processes, and nothing a submission does (crash,
hang, memory or fork bomb) stops the batch: the sandbox bounds every run in time.
``--resume`` skips every student whose ``students/<student>/results.json`` exists and whose
row was graded against the same deadline and late policy (both decide the graded commit and
the report's words); the others are graded again. Unreachable students and grader failures
have no ``results.json`` and are tried again. A resumed row takes this run's roster identity,
so a roster_identifier added to the roster reaches gradescope.csv.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from pathlib import Path

from rich.console import Console

from pidrone.grader.assignments import add_assignment_argument, registry
from pidrone.grader.classroom import checkoffs
from pidrone.grader.classroom.deadlines import LatePolicy, parse_deadline, parse_late_policy
from pidrone.grader.classroom.gitfetch import CLONE_TIMEOUT_S
from pidrone.grader.classroom.gradebook import (
    Row,
    number,
    write_gradebook,
    write_gradescope_csv,
)
from pidrone.grader.classroom.handin import BatchConfig, grade_entry, resumed_row
from pidrone.grader.classroom.progress import Reporter
from pidrone.grader.classroom.roster import (
    Entry,
    RosterError,
    entries_from_repos_dir,
    entries_from_roster,
    local_folders,
)
from pidrone.grader.classroom.summary import one_decimal, summarize, write_summary
from pidrone.grader.reports.figures import drawing_in_processes


# -- the batch -----------------------------------------------------------------------------
def run_batch(
    entries: list[Entry],
    config: BatchConfig,
    console: Console | None = None,
    progress: bool = True,
) -> list[Row]:
    """Grade every entry (``config.jobs`` at a time) and write the gradebook and the summary.

    Returns the rows in the entries' order. A Ctrl-C stops handing out students, lets the
    running grades finish (each is bounded by the sandbox), writes what is done, and raises
    KeyboardInterrupt again.
    """
    console = console or Console(stderr=True)
    config.out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, Row] = {}
    todo = []
    for entry in entries:
        row = resumed_row(entry, config) if config.resume else None
        if row is None:
            todo.append(entry)
        else:
            rows[entry.student] = row
    if progress and rows:
        print(f"resuming: {len(rows)} already graded, {len(todo)} to go", file=console.file)
    assignment = registry()[config.assignment]
    if todo and config.grade_fn is None:
        assignment.prepare()  # once, before the threads would race to do it
    drawing = drawing_in_processes() if todo else contextlib.nullcontext()
    with drawing, Reporter(len(todo), console, progress) as reporter:
        interrupted = _grade_on_threads(todo, config, reporter, rows, console)
    ordered = [rows[e.student] for e in entries if e.student in rows]
    if config.checkoffs is not None:
        checkoffs.merge(ordered, config.checkoffs)
    write_gradebook(ordered, config.out / "gradebook.csv", [i.name for i in assignment.rubric])
    write_summary(
        ordered,
        config.out,
        config.deadline,
        interrupted=interrupted,
        late_policy=config.policy_name,
    )
    if interrupted:
        raise KeyboardInterrupt
    return ordered


def _grade_on_threads(
    todo: list[Entry],
    config: BatchConfig,
    reporter: Reporter,
    rows: dict[str, Row],
    console: Console,
) -> bool:
    """Grade ``todo`` ``config.jobs`` at a time into ``rows``; True when a Ctrl-C stopped it
    (the running grades finished first)."""

    def work(entry: Entry) -> Row:
        reporter.begin(entry.student)
        row = grade_entry(entry, config)
        reporter.end(row)
        return row

    pool = ThreadPoolExecutor(max_workers=max(1, config.jobs), thread_name_prefix="grade")
    futures: dict[Future[Row], Entry] = {pool.submit(work, e): e for e in todo}
    pending = set(futures)
    try:
        while pending:
            done, pending = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
            for future in done:
                rows[futures[future].student] = _row_of(future, futures[future])
            reporter.tick()
    except KeyboardInterrupt:
        running = [f for f in pending if not f.cancel()]
        print(
            f"\ninterrupted: waiting for {len(running)} running grade(s); "
            "run again with --resume to continue",
            file=console.file,
            flush=True,
        )
        for future in wait(running).done:
            rows[futures[future].student] = _row_of(future, futures[future])
        return True
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return False


def _row_of(future: Future[Row], entry: Entry) -> Row:
    """The worker's row; grade_entry does not raise, but a bug here must not lose the row."""
    error = future.exception()
    if error is None:
        return future.result()
    return Row(
        entry.student,
        entry.repo,
        status="error",
        detail=f"{type(error).__name__}: {error}",
        github_username=entry.github_username,
        identifier=entry.identifier,
    )


# -- the command ---------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.usage = (
        "%(prog)s REPOS_DIR|--roster roster.csv [--deadline ISO8601]\n"
        "       [--late-policy last-before|latest|penalty:PCT] [--jobs N] [--resume]\n"
        "       [--clone-timeout S] [--gradescope-csv PATH] [--assignment ukf2d|ukf7d]\n"
        "       --out DIR"
    )
    parser.add_argument(
        "repos_dir",
        nargs="?",
        type=Path,
        metavar="REPOS_DIR",
        help="a folder with one sub-folder (git checkout or plain folder) per student",
    )
    parser.add_argument(
        "--roster",
        type=Path,
        metavar="CSV",
        help="GitHub Classroom's roster export, or a CSV with the columns student,repo",
    )
    parser.add_argument(
        "--out", type=Path, required=True, metavar="DIR", help="where to write everything"
    )
    parser.add_argument(
        "--deadline",
        type=parse_deadline,
        metavar="ISO8601",
        help="the deadline (no offset: this machine's local time), judged by committer date; "
        "what a later commit gets is --late-policy's",
    )
    parser.add_argument(
        "--late-policy",
        type=parse_late_policy,
        metavar="POLICY",
        help="with --deadline: last-before (default) grades the last commit at or before it, "
        "and a repository with none scores 0; latest grades the last commit and marks it "
        "late; penalty:PCT grades the last commit and takes PCT %% of its score per started "
        "day late (a minute late is a day)",
    )
    parser.add_argument(
        "--jobs", type=int, default=2, metavar="N", help="students graded at a time (default 2)"
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="skip students whose DIR/students/<student>/results.json exists and who were "
        "graded against the same --deadline and --late-policy",
    )
    parser.add_argument(
        "--clone-timeout",
        type=float,
        default=CLONE_TIMEOUT_S,
        metavar="S",
        help=f"give up on a clone after S seconds (default {CLONE_TIMEOUT_S:g})",
    )
    parser.add_argument(
        "--gradescope-csv",
        type=Path,
        metavar="PATH",
        help="also write the scores as the CSV Gradescope's Import Scores takes (Name, Email, "
        "SID, Score under the late policy, Late; matched on the roster identifier). Students "
        "with no roster identifier are left out of it and listed, and the exit status is 1",
    )
    add_assignment_argument(
        parser,
        "the part of the course to grade in every repository (default ukf2d; ukf7d grades "
        "the 7-D filter, its checks the gradebook's columns)",
    )


def batch_main(args: argparse.Namespace) -> int:
    console = Console(stderr=True)
    out: Path = args.out.resolve()
    entries = _students(args, out, console)
    if entries is None:
        return 2
    if not entries:
        console.print("[yellow]nothing to grade:[/] no students found")
    config = BatchConfig(
        out=out,
        jobs=args.jobs,
        deadline=args.deadline,
        late_policy=args.late_policy or LatePolicy(),
        resume=args.resume,
        clone_timeout=args.clone_timeout,
        hide=local_folders(entries),
        checkoffs=checkoffs.checkoffs_beside(args.roster.resolve()) if args.roster else None,
        assignment=args.assignment,
    )
    started = time.monotonic()
    rows = run_batch(entries, config, console)
    s = summarize(rows)
    no_commit = f", {s.no_commit} with no commit before the deadline" if s.no_commit else ""
    print(
        f"{s.students} students: {s.graded} graded ({s.late} late){no_commit}, "
        f"{s.unreachable} unreachable, {s.errors} grader errors; mean {one_decimal(s.mean)}, "
        f"median {one_decimal(s.median)}; {time.monotonic() - started:.0f} s",
        file=sys.stdout,
    )
    print(f"gradebook: {out / 'gradebook.csv'}\nsummary:   {out / 'summary.html'}")
    if args.gradescope_csv:
        return _gradescope_csv(rows, args.gradescope_csv, console)
    return 0


def _students(args: argparse.Namespace, out: Path, console: Console) -> list[Entry] | None:
    """The students the arguments name; None, after saying why, when the arguments are wrong."""
    if (args.repos_dir is None) == (args.roster is None):
        console.print("[red]error:[/] give either REPOS_DIR or --roster CSV (one of them)")
        return None
    if args.jobs < 1:
        console.print("[red]error:[/] --jobs must be at least 1")
        return None
    try:
        if args.repos_dir is not None:
            repos_dir = args.repos_dir.resolve()
            if not repos_dir.is_dir():
                console.print(f"[red]error:[/] {args.repos_dir} is not a folder")
                return None
            if repos_dir.is_relative_to(out):
                console.print("[red]error:[/] REPOS_DIR must not be inside the --out folder")
                return None
            entries = entries_from_repos_dir(repos_dir, exclude=[out])
        else:
            entries = entries_from_roster(args.roster)
    except (RosterError, OSError) as exc:
        console.print(f"[red]error:[/] {exc}")
        return None
    if args.late_policy is not None and args.deadline is None:
        console.print("[red]error:[/] --late-policy needs a --deadline")
        return None
    return entries


def _gradescope_csv(rows: list[Row], path: Path, console: Console) -> int:
    """Write gradescope.csv; 1 when students had to be left out of it because Gradescope
    could not match them (no roster identifier), after naming each of them."""
    path.parent.mkdir(parents=True, exist_ok=True)
    refused = write_gradescope_csv(rows, path)
    print(f"gradescope: {path}")
    if not refused:
        return 0
    console.print(
        f"[red]error:[/] {len(refused)} student(s) left out of {path}: the roster gives them "
        "no roster_identifier (e-mail or student ID), so Gradescope cannot match them. Add "
        "it to the roster and run again with --resume, or enter these scores by hand:",
        soft_wrap=True,
    )
    for r in refused:
        who = f"{r.student} (github {r.github_username})" if r.github_username else r.student
        line = f"  {who}: {number(r.final_score)}"
        console.print(line, markup=False, highlight=False, soft_wrap=True)
    return 1
