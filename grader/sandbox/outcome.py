"""What one sandboxed run, or one part of it, gave: the one outcome type from the sandbox to
the checks."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any


class Status(StrEnum):
    """How a run or a part ended. The child's envelope carries the first five; the parent
    decides the others from its own kills and how the process ended."""

    OK = "ok"
    ERROR = "error"  # the task raised (the detail names the student's line)
    MEMORY = "memory"  # MemoryError, or the address-space limit
    EXITED = "exited"  # SystemExit or os._exit before an answer
    BAD_RESULT = "bad_result"  # an answer that is not one (not JSON, the wrong shape, forged)
    TIMEOUT = "timeout"  # the wall clock ran out
    CPU = "cpu"  # the CPU limit ran out
    CRASHED = "crashed"  # a signal, or too many processes


CHILD_STATUSES = frozenset(
    {Status.OK, Status.ERROR, Status.MEMORY, Status.EXITED, Status.BAD_RESULT}
)
STUCK = frozenset({Status.TIMEOUT, Status.CPU})


def child_status(value: object) -> Status | None:
    """The status a child's answer names, if it is one a child may give (an answer is the
    submission's claim: anything else is not an answer)."""
    return Status(value) if isinstance(value, str) and value in CHILD_STATUSES else None


@dataclass(frozen=True)
class Outcome:
    """A status, the task's result (``ok`` only, and the submission's claim: check it, never
    trust it) and a detail a person can read. A whole run also carries its evidence: the tails
    of stdout and stderr, ``elapsed_s`` from the child's start to its end, ``submission_s``
    from the moment it was confined (when the wall clock starts; None if it never got that
    far), the isolation in force, whether the submission's file was imported (``loaded``) and
    the answers of the parts the child reported done, in order (what the earlier parts of a
    batch gave, whatever became of the run)."""

    status: Status  # a status's name is taken too, as a Status
    result: Any = None
    detail: str = ""
    stdout_tail: str = ""
    stderr_tail: str = ""
    elapsed_s: float = 0.0
    isolation: str = ""
    loaded: bool = False
    submission_s: float | None = None
    parts: tuple[dict[str, Any], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "status", Status(self.status))  # a bad name fails here

    @property
    def answered(self) -> bool:
        """Whether there is a result to check: the task returned, with an object."""
        return self.status is Status.OK and isinstance(self.result, dict)
