"""Progress on the console: of a batch, a rich progress bar on a terminal, otherwise a line per
student and a heartbeat line, so that a log shows a hang while it happens; of one grade, a
line when it starts, a spinner (terminal) or a heartbeat line (log) while the sandbox runs,
and a line when it is done."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import TypeVar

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

from pidrone.grader.classroom.gradebook import Row, headline

HEARTBEAT_S = 15.0  # plain progress: a line at least this often while students are graded
T = TypeVar("T")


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


class GradeProgress:
    """One grade on the console: a line when it starts; while it runs, a spinner with the
    seconds elapsed on a terminal, otherwise a line every ``heartbeat_s`` seconds (so that a
    log shows a hang while it happens); a line when it is done."""

    def __init__(
        self,
        what: str,
        console: Console,
        heartbeat_s: float = HEARTBEAT_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.what, self.console, self.heartbeat_s, self.clock = what, console, heartbeat_s, clock
        self.started = clock()
        self.last_line = self.started
        self.parts = ""  # how many parts of the sandboxed run are done, once one is

    def _say(self, text: str) -> None:
        self.last_line = self.clock()
        if self.console.is_terminal:
            self.console.print(text, markup=False, highlight=False)
        else:
            print(text, file=self.console.file, flush=True)

    def begin(self) -> None:
        self._say(f"grading {self.what}: the checks run in the sandbox ...")

    def tick(self) -> None:
        """Called now and then while the grade runs: a heartbeat line when one is due."""
        now = self.clock()
        if not self.console.is_terminal and now - self.last_line >= self.heartbeat_s:
            self._say(f"{now - self.started:.0f} s elapsed; still grading {self.what}")

    def part_done(self, name: str, done: int, total: int) -> None:
        """A part of the sandboxed run has reported: a line each, terminal or not (on a
        terminal the spinner says it too)."""
        self.parts = f"{done}/{total} parts"
        self._say(f"  {self.parts} done ({name}, {self.clock() - self.started:.1f} s)")

    def end(self, summary: str) -> None:
        self._say(f"graded {self.what} in {self.clock() - self.started:.1f} s: {summary}")

    def run(self, work: Callable[[], T], poll_s: float = 1.0) -> T:
        """``work()`` on a thread of its own, with ``begin``, the spinner or heartbeats, and
        its exceptions raised here. ``end`` is the caller's, who knows what to say."""
        box: dict[str, T] = {}
        failure: list[BaseException] = []

        def target() -> None:
            try:
                box["value"] = work()
            except BaseException as exc:  # raised again on the calling thread
                failure.append(exc)

        self.begin()
        thread = threading.Thread(target=target, name="grade", daemon=True)
        thread.start()
        if self.console.is_terminal:
            with self.console.status(f"grading {self.what}") as status:
                while thread.is_alive():
                    thread.join(poll_s)
                    done = f", {self.parts} done" if self.parts else ""
                    status.update(
                        f"grading {self.what} ({self.clock() - self.started:.0f} s{done})"
                    )
        else:
            while thread.is_alive():
                thread.join(poll_s)
                self.tick()
        if failure:
            raise failure[0]
        return box["value"]
