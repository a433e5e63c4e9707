"""Progress of a batch on the console: a rich progress bar on a terminal, otherwise a line per
student and a heartbeat line, so that a log shows a hang while it happens."""

from __future__ import annotations

import threading
import time

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from pidrone.grader.gradebook import Row, headline

HEARTBEAT_S = 15.0  # plain progress: a line at least this often while students are graded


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
        self.task: TaskID | None = None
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


def describe_row(row: Row) -> str:
    if row.status == "unreachable":
        return f"unreachable: {headline(row.detail)}"
    if row.status == "error":
        return f"error: {row.detail[:200]}"
    late = ", late" if row.late == "yes" else ""
    return f"{row.score:g} / {row.max_score:g}{late}"
