"""One sandboxed task's outcome as the checks read it: what it returned, why it gave nothing to
check (a TODO left, a crash, a hang, code ported from the ROS course), and whether the numbers
it returned are the expected ones.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from pidrone.grader.results import CheckResult
from pidrone.grader.sandbox.outcome import Outcome, Status
from pidrone.grader.sandbox.tracebacks import INSIDE_GRADER

TOL = 1e-7


def blocked(check: CheckResult, outcome: Outcome) -> bool:
    """Say why a task gave nothing to check, and return True when that is the case."""
    if outcome.answered:
        return False
    check.say(explain_failure(outcome))
    return True


def unfinished(error: str) -> str | None:
    """The TODO an error comes from, when it is the stencil's NotImplementedError."""
    if "NotImplementedError" not in error:
        return None
    return error.split("NotImplementedError:", 1)[-1].strip()


# Errors that code brought over from the original ROS course (Python 2, rospy, the course's
# own FilterPy) raises here, and what to change.
PORTING_HINTS = (
    (
        "unexpected keyword argument 'compute_log_likelihood'",
        "compute_log_likelihood is an argument of the course's own older FilterPy; the "
        "FilterPy that comes with the course tools does not take it: remove it",
    ),
    ("No module named 'rospy'", "the pidrone Node API replaces rospy: see the stencil"),
    ("No module named 'tf'", "tf is ROS's; for the 2D filter no quaternion maths is needed"),
    ("Missing parentheses in call to 'print'", "this is Python 3: print(...) is a function"),
    ("msg.header.stamp", "header times are msg.header.utime, in microseconds"),
)


def porting_hint(detail: str) -> str:
    """What to change, when an error is one that code ported from the ROS course raises."""
    return next((hint for pattern, hint in PORTING_HINTS if pattern in detail), "")


def explain_failure(outcome: Outcome) -> str:
    detail = outcome.detail.strip()
    if INSIDE_GRADER in detail:
        what = detail.replace(INSIDE_GRADER, "").strip()
        return (
            f"The grader itself failed on this check ({what}): not a fault of your code. "
            "Please tell the course staff."
        )
    todo = unfinished(detail)
    if todo:
        return f"Your code stops at an unfinished TODO: {todo}. Fill it in first."
    hint = porting_hint(detail)
    if hint:
        detail = f"{detail.rstrip('.')}. {hint[0].upper()}{hint[1:]}."
    messages = {
        Status.TIMEOUT: "Your code did not finish within the time limit (an endless loop, or a "
        "wait that never ends?).",
        Status.CPU: "Your code used more CPU time than allowed (an endless loop?).",
        Status.MEMORY: "Your code used more memory than allowed.",
        Status.CRASHED: "Your code crashed the Python process (killed by a signal).",
        Status.EXITED: "Your code ended the process (sys.exit or os._exit) before it returned.",
        Status.BAD_RESULT: "Your code's process returned no readable result.",
        Status.ERROR: "Your code raised an exception",
    }
    text = messages.get(outcome.status, f"The check could not run ({outcome.status}).")
    if not detail:
        return text
    if text.endswith("."):  # "... (an endless loop?): CPU limit of 5 s reached."
        return f"{text[:-1]}: {detail.rstrip('.')}."
    return f"{text}: {detail}"


def close(a: Iterable[float], b: Iterable[float], tol: float = TOL) -> bool:
    """Whether ``a`` and ``b`` have one shape and agree to ``tol``, relative to ``b``."""
    a, b = np.asarray(list(a), dtype=float), np.asarray(list(b), dtype=float)
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= tol * (1.0 + np.abs(b))))


def returned_none(results: list[dict]) -> bool:
    """Whether the function returned None on any input (no return statement)."""
    return any(isinstance(r.get("ok"), dict) and r["ok"].get("none") for r in results)
