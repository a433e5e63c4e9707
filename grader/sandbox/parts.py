"""Several harness tasks of one grade in one sandboxed run, each on its own wall clock.

The child reports each part the moment it is done, so when one hangs, crashes or runs out of
memory it alone takes the failure, the parts before it keep their answers and the parts after
it run again in a process of their own (:func:`run_parts`).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pidrone.grader.sandbox import schemas
from pidrone.grader.sandbox.outcome import STUCK, Outcome, Status, child_status
from pidrone.grader.sandbox.run import SandboxLimits, run_task

# The whole of one combined run (each part also has its own wall clock, see run_parts).
COMBINED_WALL_CAP_S = 30.0


def _outcome(task: str, status: Status, result: Any, detail: str) -> Outcome:
    """An outcome whose result has been checked against its task's schema: a malformed one is
    the submission's doing (it runs in the process that answers), graded as ``bad_result``."""
    if status is Status.OK:
        wrong = schemas.problem(task, result)
        if wrong is not None:
            detail = f"the result of the {task} check has the wrong shape ({wrong})"
            return Outcome(Status.BAD_RESULT, None, detail)
    return Outcome(status, result, detail)


@dataclass(frozen=True)
class Part:
    """One harness task of a grade, with the limits of its own run (see :func:`run_parts`).
    ``rerun``: whether the parts after it still run when it hangs (for a scenario replay, a
    filter that hangs on one flight hangs on the next: they are not tried). ``parallel``: a
    long part that may run beside the others, in the run's second process (a split run)."""

    task: str
    params: dict[str, Any]
    limits: SandboxLimits
    rerun: bool = True
    parallel: bool = False


def splitting_helps(grades_at_once: int = 1) -> bool:
    """Whether a split run gains anything: only with a core free beside each grade's run."""
    return grades_at_once < (os.cpu_count() or 1)


def helper_parts(parts: list[Part]) -> list[int]:
    """The indices a split run gives its second process: every other parallel part, from the
    second, so that each process has half of the long parts and the first answers early."""
    return [i for i, p in enumerate(parts) if p.parallel][1::2]


def run_parts(
    submission: Path,
    parts: dict[str, Part],
    hide: Iterable[Path] = (),
    split: bool = False,
    part_done: Callable[[str, int, int], None] | None = None,
    student_file: str = "",
) -> dict[str, Outcome]:
    """Run several harness tasks in one sandboxed process, each on its own wall clock.

    The child reports each part the moment it is done, so when part k hangs, crashes or runs
    out of memory, the parts before it keep their answers, part k gets the failure (it is the
    one that caused it) and the parts after it run again in a process of their own. A file that
    fails before it is imported fails every part the same way.

    ``split``: half of the parallel parts run at the same time in a second process of the same
    sandboxed run (``child.Helper``), which answers through the first, in order.
    ``part_done(name, done, total)`` hears each part as it reports (a part that fails is
    heard when its outcome is known). ``student_file``: the file the run loads, for another
    part of the course than the 2-D filter's (see ``child._student_part``).
    """
    total = len(parts)
    heard: list[str] = []

    def hear(name: str) -> None:
        if part_done is not None and name not in heard:
            heard.append(name)
            part_done(name, len(heard), total)

    outcomes = _run_together(submission, parts, tuple(hide), split, hear, student_file)
    for name in parts:
        hear(name)  # the failed part and those its failure decided
    return outcomes


def _run_together(
    submission: Path,
    parts: dict[str, Part],
    hide: tuple[Path, ...],
    split: bool,
    hear: Callable[[str], None],
    student_file: str = "",
) -> dict[str, Outcome]:
    """:func:`run_parts` without its count: one combined run, and the runs again of the
    parts after a failed one."""
    names = list(parts)

    def hear_all(done: list[str]) -> None:
        for name in done:
            hear(name)

    walls = tuple(parts[n].limits.wall_s for n in names)
    cpus = sum(parts[n].limits.cpu_s for n in names)
    first = parts[names[0]].limits
    together = run_task(
        submission,
        "batch",
        {
            "tasks": [(parts[n].task, parts[n].params) for n in names],
            "helper_parts": helper_parts([parts[n] for n in names]) if split else [],
            # absent for the 2-D filter: its runs' parameters stay what they were
            **({"student_file": student_file} if student_file else {}),
        },
        dataclasses.replace(
            first,
            wall_s=min(sum(walls), COMBINED_WALL_CAP_S),
            cpu_s=min(cpus, COMBINED_WALL_CAP_S),
            result_bytes=max(parts[n].limits.result_bytes for n in names),
            part_wall_s=walls,
        ),
        hide=hide,
        on_part=lambda done: hear_all(names[:done]),  # answers come in bunches
    )
    answers = together.result if together.status is Status.OK else together.parts
    if not isinstance(answers, list | tuple):
        answers = ()
    outcomes: dict[str, Outcome] = {}
    for name, answer in zip(names, answers, strict=False):
        status = child_status(answer.get("status")) if isinstance(answer, dict) else None
        if not isinstance(answer, dict) or status is None:
            answer = {"detail": "a part's answer is not an object with a known status"}
        detail = answer.get("detail", "")
        outcomes[name] = _outcome(
            parts[name].task,
            status or Status.BAD_RESULT,
            answer.get("result"),
            detail if isinstance(detail, str) else repr(detail)[:200],
        )
    if len(outcomes) == len(names):
        return outcomes
    failed = Outcome(together.status, None, together.detail)
    if not together.loaded:
        return {**outcomes, **dict.fromkeys(names[len(outcomes) :], failed)}
    guilty = names[len(outcomes)]
    outcomes[guilty] = (
        failed
        if together.status is not Status.OK
        else _outcome(
            parts[guilty].task, Status.BAD_RESULT, None, "the run ended without this part's answer"
        )
    )
    rest = names[len(outcomes) :]
    if together.status in STUCK and not parts[guilty].rerun:
        # the same hang waits in every later part of its kind: not tried again
        skipped = [n for n in rest if not parts[n].rerun]
        outcomes |= dict.fromkeys(skipped, failed)
        rest = [n for n in rest if n not in skipped]
    if rest:
        rerun = {n: parts[n] for n in rest}
        outcomes |= _run_together(submission, rerun, hide, split, hear, student_file)
    return {n: outcomes[n] for n in names}
