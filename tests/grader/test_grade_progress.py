"""``pidrone grade`` says what it does while it does it, on a terminal or in a log: a line when
it starts, a heartbeat line (a log) or a spinner (a terminal) while the sandbox runs, and a line
with the score when it is done."""

from __future__ import annotations

import io
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from rich.console import Console

from pidrone.grader.classroom.progress import GradeProgress
from pidrone.grader.grade import PURE_TASKS, grade_submission
from pidrone.grader.options import GradeOptions
from pidrone.grader.scenarios import SCENARIOS
from pidrone.services.tools import classroom


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_a_log_gets_a_line_at_the_start_a_heartbeat_and_the_end() -> None:
    out = io.StringIO()
    clock = Clock()
    progress = GradeProgress("ana", Console(file=out, force_terminal=False), 15.0, clock)
    progress.begin()
    clock.now = 10.0
    progress.tick()  # not due yet
    clock.now = 16.0
    progress.tick()
    clock.now = 20.0
    progress.tick()  # the last line was 4 s ago
    clock.now = 31.5
    progress.tick()
    clock.now = 32.0
    progress.end("80 / 100")
    assert out.getvalue().splitlines() == [
        "grading ana: the checks run in the sandbox ...",
        "16 s elapsed; still grading ana",
        "32 s elapsed; still grading ana",
        "graded ana in 32.0 s: 80 / 100",
    ]


def test_run_heartbeats_while_the_work_runs_and_returns_its_value() -> None:
    """The work waits until a heartbeat line has been written: a grade that takes longer than
    a heartbeat shows one while it runs, before its result."""
    seen = threading.Event()

    class Log(io.StringIO):
        def write(self, text: str) -> int:
            if "still grading bo" in text:
                seen.set()
            return super().write(text)

    out = Log()
    progress = GradeProgress("bo", Console(file=out, force_terminal=False), heartbeat_s=0.0)

    def work() -> str:
        seen.wait(30.0)
        return "done"

    assert progress.run(work, poll_s=0.01) == "done"
    assert seen.is_set()
    assert out.getvalue().startswith("grading bo: the checks run in the sandbox ...\n")
    assert "elapsed; still grading bo" in out.getvalue()


def test_run_raises_what_the_work_raised() -> None:
    progress = GradeProgress("cy", Console(file=io.StringIO(), force_terminal=False))

    def work() -> None:
        raise ValueError("grader bug")

    with pytest.raises(ValueError, match="grader bug"):
        progress.run(work, poll_s=0.01)


def test_pidrone_grade_in_a_log_says_when_it_starts_and_ends(tmp_path: Path) -> None:
    """An empty folder (nothing to grade, so it is quick): stderr, not a terminal, has the
    start line and the score; stdout has the table."""
    empty = tmp_path / "empty-repo"
    empty.mkdir()
    done = subprocess.run(
        [sys.executable, "-m", "pidrone.services.tools.cli", "grade", str(empty)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stderr.splitlines()
    assert lines[0] == f"grading {empty}: the checks run in the sandbox ...", done.stderr
    assert any(
        line.startswith(f"graded {empty} in ") and line.endswith(": 0 / 100") for line in lines
    ), done.stderr
    assert "\x1b" not in done.stderr
    # the table's title wraps at the log's 80 columns, a long path too
    assert f"{empty}" in done.stdout.replace("\n", "") and "check" in done.stdout


def test_each_part_is_said_as_it_reports_terminal_or_not() -> None:
    out = io.StringIO()
    clock = Clock()
    progress = GradeProgress("ana", Console(file=out, force_terminal=False), 15.0, clock)
    clock.now = 1.25
    progress.part_done("transition", 1, 10)
    clock.now = 4.0
    progress.part_done("hover", 7, 10)
    assert out.getvalue().splitlines() == [
        "  1/10 parts done (transition, 1.2 s)",
        "  7/10 parts done (hover, 4.0 s)",
    ]
    assert progress.parts == "7/10 parts"  # what the spinner shows on a terminal


def test_a_grade_hears_every_part_once_in_the_order_they_report() -> None:
    """The parts of one sandboxed run, each heard once with a rising count, whether it
    answered or failed (the stencil fails every part at its TODO)."""
    heard: list[tuple[str, int, int]] = []
    stencil = classroom.REPO_ROOT / "stencil"  # graded from a scratch copy, never changed
    options = GradeOptions(figures=False, part_done=lambda *said: heard.append(said))
    grade_submission(stencil, options)
    names = ["probe", *PURE_TASKS, *(s.name for s in SCENARIOS)]
    assert [name for name, _, _ in heard] == names  # in the run's order, each once
    assert [done for _, done, _ in heard] == list(range(1, len(names) + 1))
    assert {total for _, _, total in heard} == {len(names)}
