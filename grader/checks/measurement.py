"""The check of the measurement function: h(x) on canned states must be the altitude,
h(x) = H x with H = [1, 0], as a 1-D array of shape (1,); anything else is named. A filter that
passes its own hx to ``update()`` is graded on that one.
"""

from __future__ import annotations

import numpy as np

from pidrone.grader.checks import rubric
from pidrone.grader.checks.task_outcome import TOL, blocked, returned_none, unfinished
from pidrone.grader.results import CheckResult
from pidrone.grader.sandbox.outcome import Outcome

MEASUREMENT_STATES = ([0.0, 0.0], [0.35, 0.0], [0.35, 0.8], [1.1, -0.6])


def check_measurement(
    outcome: Outcome,
    max_score: float = rubric.MEASUREMENT.points,
    used_hx: list[dict] | None = None,
) -> CheckResult:
    """h(x) on canned states. ``used_hx`` are the outputs of a function the filter passed to
    ``update(hx=...)`` instead of its ``measurement_function``: what it really measures with,
    so that is what is graded."""
    check = rubric.MEASUREMENT.result(max_score)
    if used_hx is None and blocked(check, outcome):
        return check
    results = used_hx if used_hx is not None else outcome.result.get("outputs", [])
    name = "measurement_function"
    if used_hx is not None:
        name = "the hx your update() passes"
        check.say(f"Your filter passes hx=... to update(): graded {name}.")
    errors = [r["error"] for r in results if "error" in r]
    if errors and unfinished(errors[0]):
        check.say(f"Not written yet: {unfinished(errors[0])}.")
        return check
    if errors or len(results) != len(MEASUREMENT_STATES):
        check.say(f"{name} raised: {errors[0] if errors else 'no result'}.")
        return check
    if returned_none(results):
        check.say(f"{name} returns None (no return statement?): return H @ x.")
        return check
    shapes = {tuple(r["ok"]["shape"]) for r in results}
    values = [np.asarray(r["ok"]["values"], dtype=float) for r in results]
    states = [np.array(s) for s in MEASUREMENT_STATES]
    if all(v.size == 1 for v in values):
        flat = np.array([v[0] for v in values])
        if np.allclose(flat, [s[0] for s in states], atol=TOL):
            check.score = max_score
            check.say("Correct: h(x) = H x with H = [1, 0], the range sees the altitude.")
            if shapes != {(1,)}:
                check.score = max_score * 0.5
                shape = sorted(shapes - {(1,)})[0]
                check.say(
                    f"But it returns shape {shape}; return a 1-D array of shape (1,) "
                    "like the measurement vector"
                    + (
                        ": a (1, 1) result makes FilterPy turn x into a (2, 2) array."
                        if shape == (1, 1)
                        else "."
                    )
                )
            return check
        if np.allclose(flat, [s[1] for s in states], atol=TOL):
            check.say(
                "It returns the velocity ż: H should pick the altitude, H = [1, 0], not [0, 1]."
            )
        elif not np.all(np.isfinite(flat)):
            check.say(f"{name} returns values that are not finite numbers; it should return [z].")
        else:
            a = np.array([[s[0], s[1], 1.0] for s in states])
            coef, *_ = np.linalg.lstsq(a, flat, rcond=None)
            check.say(
                f"It returns {coef[0]:.3g}·z + {coef[1]:.3g}·ż + {coef[2]:.3g}; the "
                "range sensor measures the altitude: h(x) = [z]."
            )
        return check
    if all(v.size == 2 for v in values):
        check.say(
            "It returns the whole state (2 values): the measurement is one range, "
            "so h(x) = H x with H = [1, 0] is 1-D of shape (1,)."
        )
    else:
        check.say(f"It returns shapes {sorted(shapes)}; expected (1,).")
    return check
