"""``pidrone grade history``: grade every commit of one student's repository, oldest first.

    pidrone grade history REPO [--since DATE] [--every commit|day] [--jobs N] --out DIR

Each commit (with ``--every day``, each day's last commit, the day as the committer's clock
had it) is exported with ``git archive`` into a scratch folder under DIR and graded there in
the sandbox, ``--jobs`` at a time on threads as the batch grades students; the student's
working tree and branches are never touched. What is written in DIR:

``history.csv``
    A row per graded commit, oldest first: commit, date (committer date, ISO 8601), score, one
    column per check's score, and ``jump``: ``yes`` where the total moved by
    :data:`JUMP_POINTS` or more from the commit graded before, for a TA to look at.
``history.png``
    Each check's score and the total over the commits, the jumps marked.
``commits/<index>-<shorthash>/``
    That commit's ``report.md``, ``report.html`` (with their figures) and ``results.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import datetime as dt
import io
import shutil
import tarfile
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from pidrone.grader.assignments import add_assignment_argument, registry
from pidrone.grader.classroom.deadlines import iso_time
from pidrone.grader.classroom.gitfetch import GIT_TIMEOUT_S, run_git
from pidrone.grader.classroom.gradebook import Row, number
from pidrone.grader.classroom.handin import GradeFn, default_grade

if TYPE_CHECKING:
    pass

JUMP_POINTS = 40.0  # a change of the total this large, between graded commits, is a jump
EVERY = ("commit", "day")


class HistoryError(Exception):
    """Something about REPO that stops the command before any grading."""


@dataclass(frozen=True)
class Commit:
    """One commit to grade: its place in the history (1 = oldest graded), hash, committer
    date (ISO 8601, with the committer's offset) and subject line."""

    index: int
    sha: str
    date: str
    subject: str = ""

    @property
    def short(self) -> str:
        return self.sha[:8]

    @property
    def name(self) -> str:
        """Its folder under ``DIR/commits``: sorts oldest first."""
        return f"{self.index:02d}-{self.short}"


@dataclass
class Graded:
    """A commit's grade as the history reports it."""

    commit: Commit
    score: float | None = None
    max_score: float | None = None
    checks: dict[str, float] = field(default_factory=dict)
    jump: bool = False
    previous: float | None = None  # the score of the commit graded before, if any
    seconds: float = 0.0
    error: str = ""


# -- the commits -----------------------------------------------------------------------------
def parse_since(text: str) -> dt.datetime:
    """``--since``: a date (``YYYY-MM-DD``: its midnight) or an ISO 8601 time; without an
    offset it is the local time of the machine."""
    return iso_time(text, "2026-02-10 or 2026-02-10T18:00-05:00")


def git_repository(repo: Path) -> Path:
    """The top folder of the git repository at ``repo``; raises HistoryError when it is not
    one (a folder inside a repository is not taken for the repository)."""
    if not repo.is_dir():
        raise HistoryError(f"{repo} is not a git repository (not even a folder)")
    code, out = run_git(["rev-parse", "--show-toplevel"], GIT_TIMEOUT_S, cwd=repo)
    top = Path(out.splitlines()[-1]).resolve() if code == 0 and out else None
    if top is None or top != repo.resolve():
        raise HistoryError(f"{repo} is not a git repository (no .git at its top)")
    return top


def list_commits(
    repo: Path, since: dt.datetime | None = None, every: str = "commit"
) -> list[Commit]:
    """The commits of HEAD's history to grade, oldest first, numbered from 1.

    ``since`` keeps the commits whose committer date is at or after it; ``every="day"`` keeps
    each day's last commit (the day of the committer's own clock).
    """
    fmt = "--format=%H%x1f%cI%x1f%s"
    code, out = run_git(["log", "--reverse", fmt, "HEAD", "--"], GIT_TIMEOUT_S, cwd=repo)
    if code != 0:
        return []  # a repository without commits: HEAD names none
    found: list[tuple[str, str, str]] = []
    for line in out.splitlines():
        parts = line.split("\x1f")
        if len(parts) != 3 or len(parts[0]) < 40:
            continue
        sha, date, subject = parts
        if since is not None and dt.datetime.fromisoformat(date) < since:
            continue
        found.append((sha, date, subject))
    if every == "day":
        last_of_day: dict[str, tuple[str, str, str]] = {}
        for item in found:
            last_of_day[item[1][:10]] = item  # later commits of a day replace earlier ones
        found = [item for item in found if last_of_day[item[1][:10]] is item]
    return [Commit(i, sha, date, subject) for i, (sha, date, subject) in enumerate(found, 1)]


def export_commit(repo: Path, sha: str, dest: Path) -> None:
    """The files of commit ``sha`` into ``dest``, with ``git archive`` (nothing of the
    repository's working tree, index or branches is read or changed)."""
    dest.mkdir(parents=True, exist_ok=True)
    archive = dest.with_name(dest.name + ".tar")
    code, out = run_git(["archive", "--format=tar", "-o", str(archive), sha], 120.0, cwd=repo)
    try:
        if code != 0:
            raise HistoryError(f"git archive {sha[:12]} failed: {out}")
        with tarfile.open(archive) as tar:
            tar.extractall(dest, filter="data")  # no links out, no absolute paths
    finally:
        archive.unlink(missing_ok=True)


# -- grading -----------------------------------------------------------------------------------
def grade_commit(
    repo: Path, commit: Commit, out: Path, grade_fn: GradeFn, hide: tuple[Path, ...]
) -> Graded:
    """Export, grade and write one commit's feedback; never raises for what the commit holds."""
    from pidrone.grader.grade import GRADER_FAILED
    from pidrone.grader.reports.report import write_reports, write_results

    started = time.monotonic()
    graded = Graded(commit)
    folder = out / "commits" / commit.name
    scratch = Path(tempfile.mkdtemp(prefix=f"{commit.name}-", dir=out / "scratch"))
    try:
        if folder.exists():
            shutil.rmtree(folder)
        export_commit(repo, commit.sha, scratch / "repo")
        grade = grade_fn(scratch / "repo", hide)
        grade.submission = f"{repo.name} @ {commit.short}"
        grade.notes.insert(0, f"Graded commit {commit.sha[:12]} ({commit.date}): {commit.subject}")
        graded.score, graded.max_score = grade.score, grade.max_score
        graded.checks = {c.name: round(c.score, 4) for c in grade.checks}
        graded.error = next((n for n in grade.notes if n.startswith(GRADER_FAILED)), "")
        write_reports(grade, folder)
        write_results(grade, folder / "results.json")
    except Exception as exc:  # one commit's trouble must not end the history
        graded.error = f"{type(exc).__name__}: {exc}"
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    graded.seconds = round(time.monotonic() - started, 2)
    return graded


def mark_jumps(history: list[Graded], points: float = JUMP_POINTS) -> list[Graded]:
    """Mark each commit whose total moved by ``points`` or more from the commit graded
    before it (commits that could not be graded are skipped over)."""
    previous: float | None = None
    for graded in history:
        if graded.score is None:
            continue
        graded.previous = previous
        graded.jump = previous is not None and abs(graded.score - previous) >= points - 1e-9
        previous = graded.score
    return history


def grade_history(
    repo: Path,
    commits: list[Commit],
    out: Path,
    jobs: int = 2,
    grade_fn: GradeFn | None = None,
    console: Console | None = None,
    assignment: str = "ukf2d",
) -> list[Graded]:
    """Grade ``commits`` of ``repo`` (``jobs`` at a time, the part ``assignment``) into
    ``out``; oldest first, jumps marked. The scenarios are prepared once, before the threads,
    as the batch does."""
    from pidrone.grader.classroom.progress import Reporter
    from pidrone.grader.reports.figures import drawing_in_processes

    console = console or Console(stderr=True)
    (out / "scratch").mkdir(parents=True, exist_ok=True)
    drawing: contextlib.AbstractContextManager[None] = contextlib.nullcontext()
    if grade_fn is None:
        grade_fn = default_grade(jobs, assignment)
        registry()[assignment].prepare()
        drawing = drawing_in_processes()
    hide = (out.resolve(), repo.resolve())  # no commit's code sees the others or the reports
    with drawing, Reporter(len(commits), console) as reporter:

        def work(commit: Commit) -> Graded:
            reporter.begin(commit.name)
            graded = grade_commit(repo, commit, out, grade_fn, hide)
            row = Row(commit.name, str(repo), commit.sha, commit.date, seconds=graded.seconds)
            row.score, row.max_score = graded.score, graded.max_score
            row.status, row.detail = ("error", graded.error) if graded.error else ("graded", "")
            reporter.end(row)
            return graded

        with ThreadPoolExecutor(max(1, jobs), thread_name_prefix="history") as pool:
            history = list(pool.map(work, commits))
    shutil.rmtree(out / "scratch", ignore_errors=True)
    return mark_jumps(history)


# -- what is written -------------------------------------------------------------------------
def check_names(history: list[Graded]) -> list[str]:
    """Every check graded, in the order the grader reports them."""
    names: list[str] = []
    for graded in history:
        names += [name for name in graded.checks if name not in names]
    return names


def write_csv(history: list[Graded], path: Path) -> Path:
    names = check_names(history)
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["commit", "date", "score", *names, "jump"])
        for g in history:
            checks = [number(g.checks.get(name)) for name in names]
            jump = "yes" if g.jump else ""
            writer.writerow([g.commit.sha, g.commit.date, number(g.score), *checks, jump])
    return path


def history_png(history: list[Graded]) -> bytes:
    """Each check's score and the total over the commits (x: the commit's index, its short
    hash under it); a jump commit is shaded and its total ringed in red."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(max(7.0, 0.6 * len(history) + 3), 4.5), dpi=100)
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    xs = list(range(1, len(history) + 1))
    for name in check_names(history):
        ys = [g.checks.get(name, float("nan")) for g in history]
        axes.plot(xs, ys, marker="o", markersize=3, linewidth=1.2, label=name)
    totals = [float("nan") if g.score is None else g.score for g in history]
    axes.plot(xs, totals, color="black", marker="o", linewidth=2.4, label="total")
    jumps = [(x, t) for x, t, g in zip(xs, totals, history, strict=True) if g.jump]
    for x, _ in jumps:
        axes.axvspan(x - 0.4, x + 0.4, color="red", alpha=0.12)
    if jumps:
        jx, jy = [x for x, _ in jumps], [y for _, y in jumps]
        axes.plot(jx, jy, "o", markersize=14, markerfacecolor="none", markeredgecolor="red",
                  markeredgewidth=2, label=f"jump (≥ {JUMP_POINTS:g} points)")  # fmt: skip
    labels = [f"{g.commit.index}\n{g.commit.short[:7]}" for g in history]
    axes.set_xticks(xs, labels, fontsize=7, family="monospace")
    axes.set_xlim(0.5, len(history) + 0.5)
    axes.set_ylim(-3, 103)
    axes.set_xlabel("commit: index and short hash, oldest first")
    axes.set_ylabel("points")
    axes.grid(alpha=0.3)
    axes.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()


def history_table(history: list[Graded], width: int = 100) -> Table:
    """A row per commit; the subject is cut to what ``width`` leaves of the line."""
    rows = []
    for g in history:
        change = "" if g.score is None or g.previous is None else f"{g.score - g.previous:+g}"
        score = number(g.score) + (" !" if g.error else "")
        when = g.commit.date[:16].replace("T", " ")
        jump = "yes" if g.jump else ""
        rows.append((str(g.commit.index), g.commit.short, when, score, change, jump))
    failed = "; !: the grader failed, see its report" if any(g.error for g in history) else ""
    table = Table(title=f"grade history, oldest first{failed}", title_justify="left")
    used = 1
    for k, column in enumerate(("#", "commit", "date", "score", "change", "jump")):
        size = max(len(column), *(len(row[k]) for row in rows))
        used += size + 3
        right = column in ("#", "score", "change")
        table.add_column(column, justify="right" if right else "left", min_width=size)
    room = max(8, width - used - 3)
    table.add_column("subject", no_wrap=True, overflow="ellipsis", max_width=room)
    for row, g in zip(rows, history, strict=True):
        style = "bold red" if g.jump else None
        table.add_row(*row, escape(g.commit.subject), style=style)
    return table


def jump_line(history: list[Graded]) -> str:
    """The line that names the jump commits for a TA, or says there are none."""
    jumps = [g for g in history if g.jump]
    if not jumps:
        return f"no jumps of {JUMP_POINTS:g} points or more"
    said = [f"{g.commit.name} ({number(g.previous)} -> {number(g.score)})" for g in jumps]
    return f"jumps of {JUMP_POINTS:g} points or more, for a TA to look at: {', '.join(said)}"


# -- the command -----------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.usage = (
        "%(prog)s REPO [--since DATE] [--every commit|day] [--jobs N]\n"
        "       [--assignment ukf2d|ukf7d] --out DIR"
    )
    parser.add_argument("repo", type=Path, metavar="REPO", help="a student's git repository")
    out_help = "where to write history.csv, history.png and commits/"
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help=out_help)
    since_help = "only commits from this date or time on (YYYY-MM-DD or ISO 8601)"
    parser.add_argument("--since", type=parse_since, metavar="DATE", help=since_help)
    every_help = "grade every commit (default) or only each day's last commit"
    parser.add_argument("--every", choices=EVERY, default="commit", help=every_help)
    jobs_help = "commits graded at a time (default 2)"
    parser.add_argument("--jobs", type=int, default=2, metavar="N", help=jobs_help)
    add_assignment_argument(
        parser, "the part of the course graded at each commit (default ukf2d; ukf7d: the 7-D)"
    )


def history_main(args: argparse.Namespace) -> int:
    console = Console(stderr=True)
    if args.jobs < 1:
        console.print("[red]error:[/] --jobs must be at least 1")
        return 2
    out: Path = args.out.resolve()
    try:
        repo = git_repository(args.repo)
        if out == repo or repo in out.parents:
            raise HistoryError("--out must not be inside REPO (its working tree is not touched)")
        commits = list_commits(repo, args.since, args.every)
        if not commits:
            since = f" since {args.since.isoformat()}" if args.since else ""
            raise HistoryError(f"no commits to grade in {args.repo}{since}")
        out.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=out).close()  # DIR is writable
    except OSError as exc:
        console.print(f"[red]error:[/] cannot write in {out}: {exc.strerror}", soft_wrap=True)
        return 2
    except HistoryError as exc:
        console.print(f"[red]error:[/] {escape(str(exc))}", soft_wrap=True)
        return 2
    started = time.monotonic()
    history = grade_history(
        repo, commits, out, args.jobs, console=console, assignment=args.assignment
    )
    write_csv(history, out / "history.csv")
    (out / "history.png").write_bytes(history_png(history))
    stdout = Console()
    stdout.print(history_table(history, stdout.width))
    print(jump_line(history))
    print(f"{len(history)} commits graded in {time.monotonic() - started:.0f} s")
    print(f"history: {out / 'history.csv'}\nplot:    {out / 'history.png'}")
    print(f"reports: {out / 'commits'}/<index>-<commit>/report.html", flush=True)
    return 0
