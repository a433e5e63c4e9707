"""``pidrone grade batch``: grade a whole classroom into a gradebook, a report per student and
a summary page.

    pidrone grade batch REPOS_DIR|--roster roster.csv [--deadline ISO8601] [--jobs N] [--resume]
                        --out DIR

Where the repositories come from
--------------------------------
``REPOS_DIR``
    Each sub-folder is a student's repository, named after the student (as GitHub Classroom
    Assistant downloads them). A git checkout is cloned into ``DIR/repos/<student>`` first, so
    exactly its last commit is graded, not whatever the working tree holds; a plain folder
    (no ``.git``) is graded as it is, with no commit to record.
``--roster``
    A CSV as GitHub Classroom exports it (``github_username``, ``student_repository_url``, ...)
    or a minimal one with the columns ``student,repo``, where ``repo`` is a URL or a local
    path (relative paths are relative to the roster's folder). Each repository is cloned with
    ``git clone`` into ``DIR/repos/<student>``; a clone that fails or takes longer than
    ``--clone-timeout`` is a gradebook row with status ``unreachable`` and git's message, never
    the end of the batch. git never prompts (``GIT_TERMINAL_PROMPT=0``, ssh in batch mode), so
    private repositories need a credential helper or an ssh key set up beforehand.

What is written in DIR
----------------------
``gradebook.csv``
    One row per student: student, repo, commit, commit_time, late, status (``graded``,
    ``unreachable``, or ``error`` when the grader itself failed), score, max_score, one column
    per check's score, seconds, detail, and the roster's github_username and
    roster_identifier (e-mail) when the roster has them. ``--gradescope-csv PATH`` also writes
    the scores of the graded students as Gradescope's "Import Scores" takes them (Name, Email,
    SID, Score).
``students/<student>/``
    ``results.json`` (Gradescope's format), ``report.html``, ``report.md``, the figures and
    ``row.json`` (the student's gradebook row, for ``--resume``).
``summary.html``, ``summary.md``, ``histogram.png``
    Counts, mean and median score, the score histogram, and how many students failed each
    check, most failed first.

Lateness is judged by the committer date of the last commit, which whoever made the commit
can set to anything; the push time that GitHub records is not in a clone. A late repository
is graded as it is; the gradebook and the student's report say that it was late.

Every sandbox run covers the repositories folder and DIR (bubblewrap mode), so one student's
code cannot read another's repository or report. Students are graded ``--jobs`` at a time on
threads; each grade runs its sandboxes as processes, and nothing a submission does (crash,
hang, memory or fork bomb) stops the batch: the sandbox bounds every run in time.
``--resume`` skips every student whose ``students/<student>/results.json`` exists, so an
interrupted batch can be continued; students that were unreachable or hit a grader failure
have no ``results.json`` and are tried again.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import csv
import datetime as dt
import html
import io
import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from pidrone.grader import checks
from pidrone.grader.grade import CHECK_MAX, GRADER_FAILED, grade_submission, prepare
from pidrone.grader.report import write_reports, write_results
from pidrone.grader.results import Grade

GradeFn = Callable[..., Grade]  # called as grade_fn(submission, hide=(...))

CLASSROOM_COLUMNS = (
    "assignment_name",
    "assignment_url",
    "starter_code_url",
    "github_username",
    "roster_identifier",
    "student_repository_name",
    "student_repository_url",
    "submission_timestamp",
    "points_awarded",
    "points_available",
)
BASE_COLUMNS = (
    "student",
    "repo",
    "commit",
    "commit_time",
    "late",
    "status",
    "score",
    "max_score",
)
# Added after the rest, so that tools reading the columns by position keep working.
IDENTITY_COLUMNS = ("github_username", "roster_identifier")
STATUSES = ("graded", "unreachable", "error")
CLONE_TIMEOUT_S = 120.0
GIT_TIMEOUT_S = 30.0
HEARTBEAT_S = 15.0  # plain progress: a line at least this often while students are graded
_SAFE_NAME = re.compile(r"[^A-Za-z0-9._-]+")
_SCP_LIKE = re.compile(r"^[\w.-]+@[\w.-]+:")  # git@github.com:org/repo.git


class RosterError(ValueError):
    """The roster cannot be read: a usage error, reported before anything is graded."""


# -- who is in the batch ---------------------------------------------------------------------
@dataclass(frozen=True)
class Entry:
    """One student to grade, before anything is fetched.

    ``clone`` is the URL or path handed to ``git clone``; without it ``folder`` is graded in
    place. ``missing`` explains why there is nothing to fetch at all (no repository in the
    roster, a local path that does not exist).
    """

    student: str
    repo: str
    clone: str = ""
    folder: Path | None = None
    missing: str = ""
    github_username: str = ""
    identifier: str = ""  # the roster's own (often the student's e-mail)


def safe_name(text: str) -> str:
    """A folder name made from a student's name: no separators, no leading dots."""
    name = _SAFE_NAME.sub("_", text.strip()).strip("._")
    return name[:100] or "student"


def _unique(names: Iterable[str]) -> list[str]:
    """The names made distinct (``alice``, ``alice-2``), so two rows never share a folder."""
    seen: set[str] = set()
    out = []
    for name in names:
        candidate, n = name, 1
        while candidate.lower() in seen:
            n += 1
            candidate = f"{name}-{n}"
        seen.add(candidate.lower())
        out.append(candidate)
    return out


def _is_url(text: str) -> bool:
    return "://" in text or bool(_SCP_LIKE.match(text))


def entries_from_repos_dir(repos_dir: Path, exclude: Iterable[Path] = ()) -> list[Entry]:
    """One entry per sub-folder of ``repos_dir`` (hidden folders and ``exclude`` skipped)."""
    skip = {p.resolve() for p in exclude}
    subs = sorted(
        p
        for p in repos_dir.iterdir()
        if p.is_dir() and not p.name.startswith(".") and p.resolve() not in skip
    )
    names = _unique(safe_name(p.name) for p in subs)
    out = []
    for name, sub in zip(names, subs, strict=True):
        if (sub / ".git").exists():
            out.append(Entry(name, str(sub), clone=str(sub.resolve())))
        else:
            out.append(Entry(name, str(sub), folder=sub.resolve()))
    return out


def entries_from_roster(roster: Path) -> list[Entry]:
    """The roster's rows as entries: GitHub Classroom's export, or ``student,repo``."""
    try:
        text = roster.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise RosterError(f"cannot read the roster {roster}: {exc}") from exc
    reader = csv.DictReader(io.StringIO(text))
    columns = {c.strip().lower() for c in reader.fieldnames or ()}
    if "student_repository_url" in columns:
        student_keys = ("github_username", "roster_identifier", "student_repository_name")
        repo_key = "student_repository_url"
    elif {"student", "repo"} <= columns:
        student_keys, repo_key = ("student",), "repo"
    else:
        raise RosterError(
            f"{roster}: expected GitHub Classroom's columns ({', '.join(CLASSROOM_COLUMNS)}) "
            f"or the columns student,repo; found {', '.join(sorted(columns)) or 'none'}"
        )
    rows = []
    for raw in reader:
        row = {(k or "").strip().lower(): (v or "").strip() for k, v in raw.items()}
        repo = row.get(repo_key, "")
        who = next((row[k] for k in student_keys if row.get(k)), "")
        if not who and repo:
            who = repo.rstrip("/").rsplit("/", 1)[-1].removesuffix(".git")
        identity = {
            "github_username": row.get("github_username", ""),
            "identifier": row.get("roster_identifier", ""),
        }
        if who or repo:
            rows.append((who, repo, identity))
    names = _unique(safe_name(who) for who, _, _ in rows)
    out = []
    for name, (_, repo, identity) in zip(names, rows, strict=True):
        if not repo:
            missing = "no repository in the roster (not accepted?)"
            out.append(Entry(name, "", missing=missing, **identity))
        elif _is_url(repo):
            out.append(Entry(name, repo, clone=repo, **identity))
        else:
            path = Path(repo).expanduser()
            path = path if path.is_absolute() else roster.parent / path
            if (path / ".git").exists():
                out.append(Entry(name, repo, clone=str(path.resolve()), **identity))
            elif path.is_dir():
                out.append(Entry(name, repo, folder=path.resolve(), **identity))
            else:
                out.append(Entry(name, repo, missing=f"{path} does not exist", **identity))
    return out


# -- git, always bounded ---------------------------------------------------------------------
def _git_env() -> dict[str, str]:
    """git that never waits for a person: no password prompt, ssh in batch mode."""
    env = dict(os.environ)
    env["GIT_TERMINAL_PROMPT"] = "0"
    env.setdefault("GIT_SSH_COMMAND", "ssh -o BatchMode=yes -o ConnectTimeout=20")
    env["GIT_LFS_SKIP_SMUDGE"] = "1"
    return env


def run_git(args: Sequence[str], timeout: float, cwd: Path | None = None) -> tuple[int, str]:
    """Run git; (exit code, output). At the timeout git and its helpers (remote-https, ssh)
    are killed as one process group, so nothing is left behind holding the clone."""
    try:
        proc = subprocess.Popen(
            ["git", *args],
            cwd=cwd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=_git_env(),
            start_new_session=True,
        )
    except OSError as exc:
        return 127, f"cannot run git: {exc}"
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate(timeout=10)
        text = out.decode("utf-8", "replace").strip()
        return -9, f"git {args[0]} took longer than {timeout:g} s" + (f": {text}" if text else "")
    return proc.returncode, out.decode("utf-8", "replace").strip()


def clone(source: str, dest: Path, timeout: float) -> str:
    """Clone ``source`` into ``dest``; the empty string when it worked, else git's message.

    Only the last commit is needed, so URLs are cloned shallow (a local path ignores
    ``--depth``; it is cloned with hardlinks, which is as cheap).
    """
    if dest.exists():
        shutil.rmtree(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    depth = ["--depth", "1"] if _is_url(source) else []
    code, out = run_git(["clone", "--quiet", "--no-tags", *depth, "--", source, str(dest)], timeout)
    if code != 0:
        shutil.rmtree(dest, ignore_errors=True)
        lines = [line for line in out.splitlines() if line.strip()]
        return "\n".join(lines[-5:]) or f"git clone exited with code {code}"
    return ""


def last_commit(repo: Path) -> tuple[str, str]:
    """(hash, committer date in ISO 8601) of HEAD, or ("", "") when there is none."""
    code, out = run_git(["log", "-1", "--format=%H%x1f%cI"], GIT_TIMEOUT_S, cwd=repo)
    if code != 0 or "\x1f" not in out:
        return "", ""
    commit, when = out.splitlines()[-1].split("\x1f", 1)
    return commit.strip(), when.strip()


def _within(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def local_folders(entries: Iterable[Entry]) -> tuple[Path, ...]:
    """The folders that hold the students' local repositories: each is hidden from every
    sandbox run, since a student's siblings are in it."""
    folders = set()
    for entry in entries:
        if entry.folder is not None:
            folders.add(entry.folder.parent)
        elif entry.clone and not _is_url(entry.clone):
            folders.add(Path(entry.clone).parent)
    return tuple(sorted(folders))


def parse_deadline(text: str) -> dt.datetime:
    """An ISO 8601 time; without an offset it is the grading machine's local time."""
    try:
        when = dt.datetime.fromisoformat(text.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(
            f"not an ISO 8601 time: {text!r} (e.g. 2026-03-01T23:59:00-05:00)"
        ) from exc
    return when if when.tzinfo else when.astimezone()


def is_late(commit_time: str, deadline: dt.datetime | None) -> str:
    """``yes``/``no``, or empty when there is no deadline or no commit time to judge."""
    if deadline is None or not commit_time:
        return ""
    try:
        when = dt.datetime.fromisoformat(commit_time)
    except ValueError:
        return ""
    when = when if when.tzinfo else when.astimezone()
    return "yes" if when > deadline else "no"


# -- one student ---------------------------------------------------------------------------
@dataclass
class Row:
    """One student's line of the gradebook; ``checks`` maps a check to [score, max_score]."""

    student: str
    repo: str
    commit: str = ""
    commit_time: str = ""
    late: str = ""
    status: str = "graded"
    score: float | None = None
    max_score: float | None = None
    checks: dict[str, list[float]] = field(default_factory=dict)
    seconds: float = 0.0
    detail: str = ""
    resumed: bool = False
    github_username: str = ""
    identifier: str = ""

    @classmethod
    def from_json(cls, data: dict) -> Row:
        known = {k: data[k] for k in cls.__dataclass_fields__ if k in data}
        return cls(**known)


@dataclass(frozen=True)
class BatchConfig:
    """Everything a batch run needs besides its students."""

    out: Path
    jobs: int = 2
    deadline: dt.datetime | None = None
    resume: bool = False
    clone_timeout: float = CLONE_TIMEOUT_S
    hide: tuple[Path, ...] = ()  # covered in every sandbox run, besides out/
    grade_fn: GradeFn | None = None  # default: grade_submission with figures

    @property
    def repos_dir(self) -> Path:
        return self.out / "repos"

    @property
    def students_dir(self) -> Path:
        return self.out / "students"


def _notes(row: Row, config: BatchConfig) -> list[str]:
    """What the student's report says about what was graded and when."""
    notes = []
    if row.commit:
        notes.append(f"Graded commit {row.commit[:12]} (committed {row.commit_time}).")
    elif row.status == "graded" and row.detail:
        notes.append(row.detail)
    if row.late == "yes" and config.deadline is not None:
        notes.append(
            f"Your last commit is after the deadline ({config.deadline.isoformat()}): it was "
            "graded as it is, and is marked late in the gradebook."
        )
    return notes


def grade_entry(entry: Entry, config: BatchConfig) -> Row:
    """Fetch, grade and write one student; never raises, whatever the repository holds."""
    started = time.monotonic()
    row = Row(
        entry.student,
        entry.repo,
        github_username=entry.github_username,
        identifier=entry.identifier,
    )
    try:
        _grade_entry(entry, config, row)
    except Exception as exc:  # one student's trouble must not end the batch
        row.status = "error"
        row.detail = f"the batch failed on this student: {type(exc).__name__}: {exc}"
    row.seconds = round(time.monotonic() - started, 2)
    if row.status != "unreachable":
        with contextlib.suppress(OSError):
            folder = config.students_dir / entry.student
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "row.json").write_text(json.dumps(asdict(row), indent=2) + "\n")
    return row


def _grade_entry(entry: Entry, config: BatchConfig, row: Row) -> None:
    folder = config.students_dir / entry.student
    if folder.exists():
        shutil.rmtree(folder)  # nothing of an earlier run may stay beside the new results
    if entry.missing:
        row.status, row.detail = "unreachable", entry.missing
        return
    if entry.clone:
        submission = config.repos_dir / entry.student
        if _within(submission.resolve(), Path(entry.clone).resolve()) or _within(
            Path(entry.clone).resolve(), submission.resolve()
        ):
            raise ValueError(f"{entry.clone} is where its clone would go: move it out of --out")
        error = clone(entry.clone, submission, config.clone_timeout)
        if error:
            row.status, row.detail = "unreachable", error
            return
        row.commit, row.commit_time = last_commit(submission)
        if not row.commit:
            row.detail = "the repository has no commits: nothing to grade"
    else:
        assert entry.folder is not None
        submission = entry.folder
        row.detail = "not a git repository: graded as found, no commit time to judge"
    row.late = is_late(row.commit_time, config.deadline)
    hide = (*config.hide, config.out.resolve())
    grade_fn = config.grade_fn or _default_grade
    grade = grade_fn(submission, hide=hide)
    grade.notes[:0] = _notes(row, config)
    row.score, row.max_score = grade.score, grade.max_score
    row.checks = {c.name: [round(c.score, 4), c.max_score] for c in grade.checks}
    if any(note.startswith(GRADER_FAILED) for note in grade.notes):
        row.status = "error"
        row.detail = next(n for n in grade.notes if n.startswith(GRADER_FAILED))
    write_reports(grade, folder)
    if row.status == "graded":  # results.json last: its presence means "done" to --resume
        partial = folder / "results.json.partial"
        write_results(grade, partial)
        partial.replace(folder / "results.json")


def _default_grade(submission: Path, hide: tuple[Path, ...]) -> Grade:
    return grade_submission(submission, figures=True, hide=hide)


def resumed_row(entry: Entry, config: BatchConfig) -> Row | None:
    """The row of a student graded by an earlier run, or None when they must be graded."""
    folder = config.students_dir / entry.student
    results = folder / "results.json"
    if not results.is_file():
        return None
    row: Row | None = None
    with contextlib.suppress(OSError, ValueError, TypeError):
        row = Row.from_json(json.loads((folder / "row.json").read_text()))
    if row is None:  # results.json without row.json: what Gradescope's format tells
        row = Row(entry.student, entry.repo)
        with contextlib.suppress(OSError, ValueError, TypeError, KeyError):
            data = json.loads(results.read_text())
            row.checks = {t["name"]: [t["score"], t["max_score"]] for t in data["tests"]}
            row.score = data["score"]
            row.max_score = round(sum(m for _, m in row.checks.values()), 6)
    row.late = is_late(row.commit_time, config.deadline)  # the deadline may have changed
    row.resumed = True
    return row


# -- progress ------------------------------------------------------------------------------
class Reporter:
    """A rich progress bar on a terminal; otherwise a line per student and a heartbeat line
    at least every ``HEARTBEAT_S`` seconds naming who is still being graded (so a log shows
    a hang while it happens)."""

    def __init__(self, total: int, console: Console, enabled: bool = True) -> None:
        self.total, self.console, self.enabled = total, console, enabled
        self.done = 0
        self.started = time.monotonic()
        self.running: dict[str, float] = {}
        self.lock = threading.Lock()
        self.last_line = time.monotonic()
        self.progress: Progress | None = None
        self.task = None
        if enabled and console.is_terminal:
            self.progress = Progress(
                TextColumn("[bold]grading[/]"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                TextColumn("{task.description}"),
                console=console,
                transient=False,
            )

    def __enter__(self) -> Reporter:
        if self.progress is not None:
            self.progress.start()
            self.task = self.progress.add_task("", total=self.total)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.progress is not None:
            self.progress.stop()

    def begin(self, student: str) -> None:
        with self.lock:
            self.running[student] = time.monotonic()
            self._describe()

    def end(self, row: Row) -> None:
        with self.lock:
            self.running.pop(row.student, None)
            self.done += 1
            if self.progress is not None and self.task is not None:
                self.progress.advance(self.task)
                self._describe()
            if self.enabled:
                self._line(f"{row.student}: {describe_row(row)} ({row.seconds:.1f} s)")

    def tick(self) -> None:
        """Called now and then from the main thread: the heartbeat of plain output."""
        with self.lock:
            now = time.monotonic()
            quiet = now - self.last_line >= HEARTBEAT_S
            if self.progress is None and self.enabled and self.running and quiet:
                who = ", ".join(f"{s} ({now - t:.0f} s)" for s, t in self.running.items())
                self._line(f"{now - self.started:.0f} s elapsed; grading {who}")

    def _describe(self) -> None:
        if self.progress is not None and self.task is not None:
            self.progress.update(self.task, description=", ".join(self.running))

    def _line(self, text: str) -> None:
        self.last_line = time.monotonic()
        line = f"[{self.done}/{self.total}] {text}"
        if self.progress is not None:
            self.progress.console.print(line, markup=False, highlight=False)
        else:
            print(line, file=self.console.file, flush=True)


def headline(detail: str) -> str:
    """The line of a (git) message that says what went wrong: its ``fatal:`` line."""
    lines = [line.strip() for line in detail.splitlines() if line.strip()]
    return next((line for line in lines if line.startswith(("fatal:", "error:"))), "") or (
        lines[0] if lines else ""
    )


def describe_row(row: Row) -> str:
    if row.status == "unreachable":
        return f"unreachable: {headline(row.detail)}"
    if row.status == "error":
        return f"error: {row.detail[:200]}"
    late = ", late" if row.late == "yes" else ""
    return f"{row.score:g} / {row.max_score:g}{late}"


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
    if todo and config.grade_fn is None:
        for scenario in checks.SCENARIOS:  # once, before the threads would race to do it
            prepare(scenario)
    interrupted = False
    with Reporter(len(todo), console, progress) as reporter:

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
            interrupted = True
            running = [f for f in pending if not f.cancel()]
            print(
                f"\ninterrupted: waiting for {len(running)} running grade(s); "
                "run again with --resume to continue",
                file=console.file,
                flush=True,
            )
            for future in wait(running).done:
                rows[futures[future].student] = _row_of(future, futures[future])
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
    ordered = [rows[e.student] for e in entries if e.student in rows]
    write_gradebook(ordered, config.out / "gradebook.csv")
    write_summary(ordered, config, interrupted=interrupted)
    if interrupted:
        raise KeyboardInterrupt
    return ordered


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


# -- the gradebook and the summary ---------------------------------------------------------
def check_names(rows: Iterable[Row]) -> list[str]:
    """Every check seen, in the grader's order first."""
    names = [name for name, _ in CHECK_MAX]
    for row in rows:
        names += [n for n in row.checks if n not in names]
    return names


def _number(value: float | None) -> str:
    return "" if value is None else f"{value:g}"


def write_gradebook(rows: list[Row], path: Path) -> Path:
    names = check_names(rows)
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow([*BASE_COLUMNS, *names, "seconds", "detail", *IDENTITY_COLUMNS])
        for r in rows:
            scores = [_number(r.checks[n][0]) if n in r.checks else "" for n in names]
            writer.writerow(
                [
                    r.student,
                    r.repo,
                    r.commit,
                    r.commit_time,
                    r.late,
                    r.status,
                    _number(r.score),
                    _number(r.max_score),
                    *scores,
                    f"{r.seconds:.1f}",
                    r.detail.replace("\n", " | "),
                    r.github_username,
                    r.identifier,
                ]
            )
    return path


GRADESCOPE_COLUMNS = ("Name", "Email", "SID", "Score")


def write_gradescope_csv(rows: list[Row], path: Path) -> Path:
    """The CSV Gradescope's "Import Scores" takes: one line per graded student, matched on
    Email (the roster identifier when it is an address) or else SID (the identifier as it is),
    the score in points. Students with no score (unreachable, grader errors) are left out, so
    that an import never overwrites a score with nothing."""
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(GRADESCOPE_COLUMNS)
        for r in rows:
            if r.status != "graded" or r.score is None:
                continue
            email = r.identifier if "@" in r.identifier else ""
            sid = "" if email else r.identifier
            writer.writerow([r.github_username or r.student, email, sid, _number(r.score)])
    return path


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
    )


def histogram_png(scores: list[float], max_score: float) -> bytes:
    """The score histogram, ten bins, the top score in the last one. Drawn with matplotlib's
    object API (no pyplot), so it needs no global figure state."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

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
    axes.yaxis.get_major_locator().set_params(integer=True)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()


def _fmt(value: float | None) -> str:
    return "–" if value is None else f"{value:.1f}"


def write_summary(rows: list[Row], config: BatchConfig, interrupted: bool = False) -> Path:
    """summary.html (self-contained: the histogram inline) and summary.md (histogram.png)."""
    s = summarize(rows)
    scores = [float(r.score) for r in rows if r.status == "graded" and r.score is not None]
    png = histogram_png(scores, s.max_score or 100.0)
    (config.out / "histogram.png").write_bytes(png)
    deadline = config.deadline.isoformat() if config.deadline else "none"
    counts = [
        ("students", s.students),
        ("graded", s.graded),
        ("late", s.late),
        ("unreachable", s.unreachable),
        ("grader errors", s.errors),
    ]
    stats = [("mean score", _fmt(s.mean)), ("median score", _fmt(s.median))]
    notes = []
    if interrupted:
        notes.append(
            "The batch was interrupted: some students are missing. Run it again with --resume."
        )
    notes.append(
        f"Deadline: {deadline}. Lateness is judged by the committer date of the last commit."
    )

    md = ["# Grading summary", "", *[f"{n}" for n in notes], ""]
    md += ["| | |", "|---|---:|", *[f"| {k} | {v} |" for k, v in counts + stats], ""]
    md += ["![score histogram](histogram.png)", "", "## Checks failed", ""]
    md += ["| check | students who failed it |", "|---|---:|"]
    md += [f"| {name} | {n} of {s.graded} |" for name, n in s.failed]
    md += ["", "## Students", "", "| student | status | score | late | commit | detail |"]
    md.append("|---|---|---:|---|---|---|")
    for r in rows:
        link = r.student
        if r.status != "unreachable":
            link = f"[{r.student}](students/{r.student}/report.md)"
        detail = headline(r.detail).replace("|", "\\|") if r.status != "graded" else ""
        md.append(
            f"| {link} | {r.status} | {_number(r.score)} | {r.late} | {r.commit[:12]} | {detail} |"
        )
    (config.out / "summary.md").write_text("\n".join(md) + "\n")

    e = html.escape
    cells = "".join(f"<tr><th>{e(k)}</th><td>{e(str(v))}</td></tr>" for k, v in counts + stats)
    failed = "".join(
        f"<tr><td>{e(name)}</td><td>{n} of {s.graded}</td></tr>" for name, n in s.failed
    )
    students = []
    for r in rows:
        name = e(r.student)
        if r.status != "unreachable":
            name = f'<a href="students/{e(r.student)}/report.html">{name}</a>'
        detail = e(headline(r.detail)) if r.status != "graded" else ""
        students.append(
            f'<tr class="{e(r.status)}"><td>{name}</td><td>{e(r.status)}</td>'
            f"<td>{e(_number(r.score))}</td><td>{e(r.late)}</td>"
            f"<td><code>{e(r.commit[:12])}</code></td><td>{detail}</td></tr>"
        )
    image = base64.b64encode(png).decode("ascii")
    page = f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>Grading summary</title>
<style>
body {{ font-family: system-ui, sans-serif; max-width: 60rem; margin: 2rem auto; padding: 0 1rem; }}
table {{ border-collapse: collapse; margin: 1rem 0; }}
th, td {{ border: 1px solid #ccc; padding: 0.25rem 0.6rem; text-align: left; }}
tr.unreachable td, tr.error td {{ color: #a00; }}
</style>
</head>
<body>
<h1>Grading summary</h1>
{"".join(f"<p>{e(n)}</p>" for n in notes)}
<table>{cells}</table>
<img alt="score histogram" src="data:image/png;base64,{image}">
<h2>Checks failed</h2>
<table><tr><th>check</th><th>students who failed it</th></tr>{failed}</table>
<h2>Students</h2>
<table><tr><th>student</th><th>status</th><th>score</th><th>late</th><th>commit</th>
<th>detail</th></tr>
{"".join(students)}
</table>
</body>
</html>
"""
    path = config.out / "summary.html"
    path.write_text(page)
    return path


# -- the command ---------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.usage = (
        "%(prog)s REPOS_DIR|--roster roster.csv [--deadline ISO8601] [--jobs N] [--resume]\n"
        "       [--clone-timeout S] --out DIR"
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
        help="mark repos whose last commit is later as late (no offset: local time)",
    )
    parser.add_argument(
        "--jobs", type=int, default=2, metavar="N", help="students graded at a time (default 2)"
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="skip students whose DIR/students/<student>/results.json exists",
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
        "SID, Score; matched on the roster identifier)",
    )


def batch_main(args: argparse.Namespace) -> int:
    console = Console(stderr=True)
    if (args.repos_dir is None) == (args.roster is None):
        console.print("[red]error:[/] give either REPOS_DIR or --roster CSV (one of them)")
        return 2
    if args.jobs < 1:
        console.print("[red]error:[/] --jobs must be at least 1")
        return 2
    out: Path = args.out.resolve()
    try:
        if args.repos_dir is not None:
            repos_dir = args.repos_dir.resolve()
            if not repos_dir.is_dir():
                console.print(f"[red]error:[/] {args.repos_dir} is not a folder")
                return 2
            if _within(repos_dir, out):
                console.print("[red]error:[/] REPOS_DIR must not be inside the --out folder")
                return 2
            entries = entries_from_repos_dir(repos_dir, exclude=[out])
        else:
            entries = entries_from_roster(args.roster)
    except (RosterError, OSError) as exc:
        console.print(f"[red]error:[/] {exc}")
        return 2
    if not entries:
        console.print("[yellow]nothing to grade:[/] no students found")
    config = BatchConfig(
        out=out,
        jobs=args.jobs,
        deadline=args.deadline,
        resume=args.resume,
        clone_timeout=args.clone_timeout,
        hide=local_folders(entries),
    )
    started = time.monotonic()
    rows = run_batch(entries, config, console)
    s = summarize(rows)
    print(
        f"{s.students} students: {s.graded} graded ({s.late} late), {s.unreachable} "
        f"unreachable, {s.errors} grader errors; mean {_fmt(s.mean)}, median {_fmt(s.median)}; "
        f"{time.monotonic() - started:.0f} s",
        file=sys.stdout,
    )
    print(f"gradebook: {out / 'gradebook.csv'}\nsummary:   {out / 'summary.html'}")
    if args.gradescope_csv:
        write_gradescope_csv(rows, args.gradescope_csv)
        print(f"gradescope: {args.gradescope_csv}")
    return 0
