"""The check of the filter's initialization: its dimensions, Q and R, and what its first range
reading sets (x, P and the clock), judged on what the filter does whatever its attributes are
called.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from pidrone.grader.checks import rubric
from pidrone.grader.checks.judgements import NoiseJudgement, judge_noise
from pidrone.grader.checks.task_outcome import blocked, close
from pidrone.grader.checks.trace_reading import shown
from pidrone.grader.results import CheckResult
from pidrone.grader.sandbox.outcome import Outcome

if TYPE_CHECKING:
    from pidrone.grader.checks.asynchronous import MeasurementNoise

FIRST_RANGE = {"utime": 2_000_000, "range": 0.42}


def _array(item: Any) -> np.ndarray | None:
    if not isinstance(item, dict) or "values" not in item:
        return None
    return np.asarray(item["values"], dtype=float).reshape(item["shape"])


def _size_one(item: Any) -> float | None:
    """The value of a 1-element matrix, whatever its shape: a scalar, (1,) or (1, 1)."""
    array = _array(item)
    if array is None or array.size != 1:
        return None
    value = float(array.ravel()[0])
    return value if math.isfinite(value) else None


def _held_r(raw: dict) -> float | None:
    """self.ukf.R after the first reading (else as constructed), when it holds one number."""
    after, before = raw["after"], raw["before"]
    held = _size_one(after["R"]) if _array(after["R"]) is not None else _size_one(before["R"])
    return held if held is not None else _size_one(before["R"])


def filter_r(outcome: Outcome, noise: MeasurementNoise | None) -> float | None:
    """The R the filter fuses with: the one it passes to ``update(R=...)``, else the one it
    holds in ``self.ukf.R``."""
    if noise is not None and noise.passed and noise.value is not None:
        return noise.value
    if not outcome.answered:
        return noise.value if noise is not None else None
    return _held_r(outcome.result)


def check_initialization(
    outcome: Outcome,
    max_score: float = rubric.INITIALIZATION.points,
    noise: MeasurementNoise | None = None,
    clock_started: bool = False,
    predicted_q: dict | None = None,
    r_judgement: NoiseJudgement | None = None,
) -> CheckResult:
    """The filter's set-up and its first range reading.

    ``noise`` is the R the filter's updates used (passed to ``update(R=...)`` or held in
    ``self.ukf.R``), from the traces; ``clock_started`` whether its first prediction ran from
    the first reading's time; ``predicted_q`` the Q its first prediction added (for a filter
    that sets Q before each prediction); ``r_judgement`` the one judgement of R the whole report
    quotes (:mod:`pidrone.grader.checks.judgements`; without it, R is judged on its own). All judge
    behaviour, whatever the attributes are called.
    """
    check = rubric.INITIALIZATION.result(max_score)
    if blocked(check, outcome):
        return check
    raw = outcome.result
    before, after = raw["before"], raw["after"]
    points = {"dims": 2, "Q": 3, "R": 4, "x": 4, "P": 4, "time": 3}
    scale = max_score / sum(points.values())
    got = 0.0
    if before["dim_x"] == 2 and before["dim_z"] == 1:
        got += points["dims"]
    else:
        check.say(
            f"The UKF has dim_x = {shown(before['dim_x'])}, dim_z = {shown(before['dim_z'])}; "
            "the state [z, ż] has 2 entries and the measurement [range] 1."
        )
    q = _array(before["Q"])
    used = _array(predicted_q)
    if (q is None or not np.any(q)) and used is not None:
        q = used  # set before each prediction: judged on what the predictions add
    if q is None or q.shape != (2, 2):
        check.say(f"Q must be a 2×2 matrix; it is {None if q is None else q.shape}.")
    elif not np.allclose(q, q.T) or np.min(np.linalg.eigvalsh((q + q.T) / 2)) < -1e-12:
        check.say("Q must be symmetric positive semi-definite.")
    elif not np.any(q):
        check.say(
            "Q is all zeros: the filter then trusts its model completely and stops "
            "listening to the sensor; keep the given process noise."
        )
    else:
        got += points["Q"]
    r_value = filter_r(outcome, noise)
    if noise is not None and noise.passed and noise.value is not None:
        held = _held_r(raw)
        if held is None or abs(held - noise.value) > 1e-12 * (1 + abs(noise.value)):
            check.say(
                f"Your updates pass R = {shown(noise.value)} to update() and use it, but "
                "self.ukf.R is not set to it as the handout asks (Process noise and "
                "measurement noise): set self.ukf.R in initialize_ukf_matrices()."
            )
            got -= 1
    judged = r_judgement or judge_noise(r_value, None)
    if judged.verdict == "missing":
        shown_r = _array(after["R"]) if _array(after["R"]) is not None else _array(before["R"])
        shape = None if shown_r is None else shown_r.shape
        check.say(f"R must hold one number (the IR variance); it is {shape}.")
    elif judged.scores:
        got += points["R"]
        if judged.sentence:
            check.say(judged.sentence)
    else:
        check.say(judged.sentence)
    if raw.get("error"):
        check.say(f"ir_data_callback raised on the first range reading: {raw['error']}.")
    x = _array(after["x"])
    first = FIRST_RANGE["range"]
    if x is not None and x.size == 2 and close(x.ravel(), [first, 0.0], 1e-9):
        got += points["x"]
    else:
        if x is None:
            x_shown = "not set"
        elif not np.all(np.isfinite(x)):
            x_shown = "not a finite number (a division by zero, or an unset value?)"
        else:
            x_shown = str(np.round(x.ravel(), 6).tolist())
        check.say(
            f"After the first range reading ({first} m) x should be [{first}, 0]; it is {x_shown}."
        )
    p = _array(after["P"])
    if p is None or p.shape != (2, 2):
        check.say("P must stay a 2×2 matrix.")
    elif (
        r_value is not None
        and np.isfinite(p[0, 0])
        and abs(p[0, 0] - r_value) <= 1e-12 + 1e-9 * abs(r_value)
    ):
        got += points["P"]
    else:
        r_shown = f" R = {shown(r_value)}" if r_value is not None and math.isfinite(r_value) else ""
        check.say(
            f"After the first range reading P[0, 0] should be the IR variance{r_shown}; it is "
            f"{shown(float(p[0, 0]))}."
        )
    calls = [c["call"] for c in after["calls"]]
    starts = calls.count("initialize_input_time")
    # The clock is started when the first estimate is stamped with the reading's time, or the
    # first prediction runs from it, whether or not the handout's helper does it.
    stamped = FIRST_RANGE["utime"] in raw.get("published_stamps", [])
    if starts == 1 or (starts == 0 and (clock_started or stamped)):
        got += points["time"]
    elif starts == 0:
        check.say(
            "The filter's clock is not started on the first range reading (the handout's "
            "initialize_input_time()), so the first prediction has no start time."
        )
    else:
        check.say(
            f"initialize_input_time() was called {starts} times on the first range reading; "
            "call it once."
        )
    if "predict" in calls or "update" in calls:
        check.say(
            "The first range reading should only initialise the filter, without a "
            "predict or update."
        )
        got -= 1
    check.score = round(max(0.0, got) * scale, 6)
    if check.passed:
        check.say(
            "Correct: 2×2 state, 1×1 measurement, Q and R sensible, x = [range, 0], "
            "P[0,0] = R and the clock started at the first reading."
        )
    return check
