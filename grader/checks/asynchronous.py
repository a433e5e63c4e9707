"""Asynchronous inputs: how the filter schedules its predictions and updates.

The handout teaches two structures and both are right answers:

* **callbacks** (Asynchronous Inputs): ``imu_data_callback`` predicts to the message's time,
  ``ir_data_callback`` predicts to the reading's time and updates with it, each publishes once;
* **loop** (Tune and Test): the callbacks only store the inputs, and ``start_loop()`` predicts
  and updates at ``loop_hz``.

Two traces feed this module: ``async`` calls the callbacks directly with scripted messages (the
callback form's rules), and ``loop`` runs the unmodified ``start_loop()`` in virtual time over
scripted messages at 30 Hz, recording where each call was made (the loop form's rules, and
which form the filter has). Each form is graded by its own rules; the feedback says which form
was seen. The filter's clock is read from its behaviour, never from an attribute name: the
clock at an update is the first reading's time plus every prediction's ``dt`` since.

The rules of each form are in :mod:`~pidrone.grader.checks.callback_form` and
:mod:`~pidrone.grader.checks.loop_form`; this module tells the forms apart, grades by the one
seen, and reads from the traces what other checks quote (R, Q, hx, the clock's start).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeGuard

from pidrone.grader.checks.async_script import (
    ASYNC_STEPS,
    LOOP_END_UTIME,
    LOOP_STEPS,
    LOOP_TRACE_HZ,
    expected_callbacks,
)
from pidrone.grader.checks.callback_form import callback_rules
from pidrone.grader.checks.loop_form import LoopAnalysis, loop_rules, script_readings
from pidrone.grader.checks.rubric import ASYNC
from pidrone.grader.checks.task_outcome import blocked
from pidrone.grader.checks.trace_reading import TIME_TOL_S, dt_of, filter_calls, first_number
from pidrone.grader.results import CheckResult
from pidrone.grader.sandbox.outcome import Outcome

__all__ = ["ASYNC_STEPS", "LOOP_END_UTIME", "LOOP_STEPS", "LOOP_TRACE_HZ"]  # the traces' scripts

CALLBACKS, LOOP, NEITHER = "callbacks", "loop", "neither"


# -- reading the traces ----------------------------------------------------------------------
def _ok(outcome: Outcome | None) -> TypeGuard[Outcome]:
    return outcome is not None and outcome.answered


def filter_form(async_outcome: Outcome | None, loop_outcome: Outcome | None) -> str:
    """Where the filter makes its calls: ``"loop"`` when ``start_loop()`` predicts or updates
    outside the callbacks (whatever the callbacks also do), ``"callbacks"`` when only the
    callbacks do, else ``"neither"``."""
    if _ok(loop_outcome):
        calls = filter_calls(loop_outcome.result.get("calls", []))
        if any(not c.get("in_callback") for c in calls):
            return LOOP
    if _ok(async_outcome):
        steps = async_outcome.result.get("steps", [])
        if any(filter_calls(s.get("calls", [])) for s in steps[2:]):
            return CALLBACKS
    if _ok(loop_outcome) and filter_calls(loop_outcome.result.get("calls", [])):
        return CALLBACKS
    return NEITHER


@dataclass(frozen=True)
class MeasurementNoise:
    """The R the filter fused its readings with, as seen in its update calls."""

    value: float | None  # the variance used (passed to update, else the filter's R)
    passed: bool  # R was passed to update() rather than set in self.ukf.R
    held: float | None  # self.ukf.R when the update ran
    shape: tuple[int, ...] | None = None


def _updates(async_outcome: Outcome | None, loop_outcome: Outcome | None) -> list[dict]:
    calls: list[dict] = []
    if _ok(loop_outcome):
        calls += loop_outcome.result.get("calls", [])
    if _ok(async_outcome):
        calls += [c for s in async_outcome.result.get("steps", []) for c in s.get("calls", [])]
    return [c for c in calls if c.get("call") == "update"]


def measurement_noise(
    async_outcome: Outcome | None, loop_outcome: Outcome | None
) -> MeasurementNoise | None:
    """The R of the first update either trace recorded; None when the filter never updated."""
    for call in _updates(async_outcome, loop_outcome):
        passed, held = call.get("R"), call.get("R_held")
        used = passed if passed is not None else held
        if isinstance(used, list) and len(used) == 1:
            return MeasurementNoise(
                first_number(used),
                passed is not None,
                first_number(held) if isinstance(held, list) else None,
            )
        return MeasurementNoise(None, passed is not None, None)
    return None


def hx_outputs(async_outcome: Outcome | None, loop_outcome: Outcome | None) -> list[dict] | None:
    """What a measurement function passed to ``update(hx=...)`` returned, when it is not the
    class's ``measurement_function`` (the function the filter really measures with)."""
    for outcome in (loop_outcome, async_outcome):
        if _ok(outcome) and outcome.result.get("hx_outputs"):
            return outcome.result["hx_outputs"]
    return None


def refuses_stale(loop_outcome: Outcome | None) -> bool:
    """Whether the loop fuses a reading again on later ticks (a stale update)."""
    if not _ok(loop_outcome):
        return False
    analysis = LoopAnalysis.of(loop_outcome.result)
    return any(analysis.times_fused(r.value) > 1 for r in script_readings())


def first_prediction_q(async_outcome: Outcome | None, loop_outcome: Outcome | None) -> dict | None:
    """The Q (as the recorder wrote it) that the filter's first prediction added."""
    for outcome in (async_outcome, loop_outcome):
        if not _ok(outcome):
            continue
        calls = outcome.result.get("calls") or [
            c for s in outcome.result.get("steps", []) for c in s.get("calls", [])
        ]
        for call in calls:
            if call.get("call") == "predict" and isinstance(call.get("Q"), dict):
                return call["Q"]
    return None


def first_prediction_timed(async_outcome: Outcome | None, loop_outcome: Outcome | None) -> bool:
    """Whether the filter's first prediction ran from the first reading's time (its clock was
    started there, whatever the attribute is called)."""
    if _ok(async_outcome):
        steps = async_outcome.result.get("steps", [])
        first = next(e for e in expected_callbacks(ASYNC_STEPS) if e.dt is not None)
        if len(steps) == len(ASYNC_STEPS) and first.dt is not None:
            predicts = [c for c in steps[first.index].get("calls", []) if c["call"] == "predict"]
            if predicts:
                dt = dt_of(predicts[0])
                return dt is not None and abs(dt - first.dt) <= TIME_TOL_S
    if _ok(loop_outcome):
        analysis = LoopAnalysis.of(loop_outcome.result)
        return bool(analysis.fused) and analysis.fused[0].clock_ok
    return False


# -- the check -------------------------------------------------------------------------------
def check_async(
    async_outcome: Outcome,
    loop_outcome: Outcome | None = None,
    max_score: float = ASYNC.points,
    axis_read: int | None = None,
) -> CheckResult:
    """Asynchronous inputs, by the rules of the form the filter has (see the module doc).

    ``axis_read``: which entry of a three-entry u the transition function reads (named when
    the predictions hold the IMU's whole acceleration vector)."""
    check = ASYNC.result(max_score)
    form = filter_form(async_outcome, loop_outcome)
    if form == LOOP:
        assert loop_outcome is not None
        share = _graded_as_loop(check, loop_outcome.result, axis_read)
    else:
        share = _graded_as_callbacks(check, async_outcome, form, axis_read)
    check.score = round(share * max_score, 6)
    return check


def _graded_as_loop(check: CheckResult, result: dict, axis_read: int | None) -> float:
    """The share the loop form's rules give, after saying which calls put the filter there."""
    made = {c["call"] for c in filter_calls(result.get("calls", [])) if not c.get("in_callback")}
    does = " and ".join(f"{call}s" for call in ("predict", "update") if call in made)
    check.say(
        f"Your filter {does} in start_loop(): graded by the loop form's rules (Tune and Test)."
    )
    share = loop_rules(check, result, axis_read)
    if share >= 1.0:
        check.say(
            "Correct: each new reading fused once, predictions to its header time with the "
            "held control input, one publication per iteration, time never backwards."
        )
    return share


def _graded_as_callbacks(
    check: CheckResult, async_outcome: Outcome, form: str, axis_read: int | None
) -> float:
    """The share the callback form's rules give; 0 when the ``async`` trace has nothing to
    grade or the filter never runs after the first reading (said)."""
    if blocked(check, async_outcome):
        return 0.0
    if form == CALLBACKS:
        check.say(
            "Your filter predicts and updates in its callbacks: graded by the callback "
            "form's rules (Asynchronous Inputs)."
        )
    steps = async_outcome.result["steps"]
    if len(steps) != len(ASYNC_STEPS):
        check.say("The asynchronous-input check returned an unexpected number of steps.")
        return 0.0
    if form == NEITHER and not any(s["error"] for s in steps):
        check.say(
            "Neither the callbacks nor start_loop() ever call predict() or update(): after "
            "the first reading your filter never runs."
        )
        return 0.0
    share = callback_rules(check, async_outcome.result, axis_read)
    if share >= 1.0:
        check.say(
            "Correct: predictions on both callbacks with dt from header times, updates "
            "with the range, one publication per message, out-of-order and concurrent "
            "messages handled."
        )
    return share
