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

Its length is one job: one rubric item, whose two forms share the traces, the rules both must
keep (each reading fused once, dt never negative, publication), the sentences and the one table
of deductions; split, a rule would be stated twice.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TypeGuard

from pidrone.grader.checks.async_script import (
    ASYNC_STEPS,
    FIRST_RANGE_S,
    LOOP_END_UTIME,
    LOOP_STEPS,
    LOOP_TRACE_HZ,
    MUST_FUSE,
    expected_callbacks,
    late_readings,
    tick_end_s,
)
from pidrone.grader.checks.callback_form import callback_rules
from pidrone.grader.checks.judgements import control_sentence, dt_none_sentence, vector_control
from pidrone.grader.checks.rubric import ASYNC
from pidrone.grader.checks.task_outcome import blocked
from pidrone.grader.checks.trace_reading import (
    GRAVITY,
    TIME_TOL_S,
    dt_of,
    filter_calls,
    first_number,
    never_does,
    shown_argument,
)
from pidrone.grader.results import CheckResult
from pidrone.grader.sandbox.outcome import Outcome

__all__ = ["ASYNC_STEPS", "LOOP_END_UTIME", "LOOP_STEPS", "LOOP_TRACE_HZ"]  # the traces' scripts

CALLBACKS, LOOP, NEITHER = "callbacks", "loop", "neither"
LATE_READINGS = late_readings()  # may be fused or not; their clock is not judged


@dataclass(frozen=True)
class Reading:
    value: float
    stamp_s: float
    delivered_s: float


def _readings() -> list[Reading]:
    return [
        Reading(s["value"], s.get("stamp", s["utime"]) / 1e6, s["utime"] / 1e6)
        for s in LOOP_STEPS
        if s["kind"] == "range"
    ]


def _imu_delivered_by(tick: int) -> list[float]:
    end = tick_end_s(tick) + 1e-9
    return [s["value"] for s in LOOP_STEPS if s["kind"] == "imu" and s["utime"] / 1e6 <= end]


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
    return any(analysis.times_fused(r.value) > 1 for r in _readings())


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


# -- the loop form ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Fusion:
    """One update of the loop trace: which reading it fused and what the clock said."""

    reading: Reading | None
    tick: int
    clock_s: float
    predicts_before: int

    @property
    def clock_ok(self) -> bool:
        if self.reading is None or self.reading.value in LATE_READINGS:
            return True
        return abs(self.clock_s - self.reading.stamp_s) <= TIME_TOL_S


@dataclass
class LoopAnalysis:
    fused: list[Fusion] = field(default_factory=list)
    dts: list[float | None] = field(default_factory=list)
    controls: list[tuple[int, list[float] | None]] = field(default_factory=list)
    in_callbacks: int = 0
    published: dict[int, int] = field(default_factory=dict)
    changed_ticks: set[int] = field(default_factory=set)

    @classmethod
    def of(cls, result: dict) -> LoopAnalysis:
        analysis = cls()
        readings = _readings()
        clock = FIRST_RANGE_S
        predicts = 0
        for call in filter_calls(result.get("calls", [])):
            tick = int(call.get("tick", 0))
            if call.get("in_callback"):
                analysis.in_callbacks += 1
            else:
                analysis.changed_ticks.add(tick)
            if call["call"] == "predict":
                dt = dt_of(call)
                analysis.dts.append(dt)
                analysis.controls.append((tick, call.get("u")))
                clock += dt if dt is not None else math.nan
                predicts += 1
                continue
            z = first_number(call.get("z"))
            reading = next((r for r in readings if z is not None and abs(r.value - z) < 1e-9), None)
            analysis.fused.append(Fusion(reading, tick, clock, predicts))
            predicts = 0
        for publication in result.get("published", []):
            if publication.get("in_callback"):
                continue  # the first reading's estimate, published where it initialised
            tick = int(publication.get("tick", 0))
            analysis.published[tick] = analysis.published.get(tick, 0) + 1
        return analysis

    def times_fused(self, value: float) -> int:
        return sum(1 for f in self.fused if f.reading is not None and f.reading.value == value)


def _loop_rules(check: CheckResult, result: dict, axis_read: int | None = None) -> float:
    """Score the loop form on 20 points' worth of rules; say what is wrong."""
    points = {"fuse": 6, "time": 5, "control": 2, "publish": 3, "order": 2, "callbacks": 2}
    got = 0.0
    if result.get("error"):
        check.say(f"start_loop() raised: {result['error']}.")
    analysis = LoopAnalysis.of(result)
    readings = {r.value: r for r in _readings()}
    never = never_does(
        "start_loop()", filter_calls(result.get("calls", [])), len(result.get("published", [])) - 1
    )
    for sentence in never.values():
        check.say(sentence)
    if fallback := dt_none_sentence(result.get("calls", [])):
        check.say(fallback)
    # Each new reading fused once.
    refused = {v: n for v in readings if (n := analysis.times_fused(v)) > 1}
    missed = [v for v in MUST_FUSE if analysis.times_fused(v) == 0]
    strangers = [f for f in analysis.fused if f.reading is None]
    if "fuse" in never:
        refused, missed, strangers = {}, [], []
        got -= points["fuse"]  # the sentence above says it: no reading after the first is fused
    if refused:
        worst = max(refused, key=lambda v: refused[v])
        reading = readings[worst]
        check.say(
            f"The loop fuses old readings again: the reading of {worst} m "
            f"(at {reading.stamp_s:.3f} s) was fused {refused[worst]} times, "
            f"{sum(n - 1 for n in refused.values())} stale update(s) in all. Fuse a reading "
            "once, when it is new (keep a flag or the last fused header time), and only "
            "predict on ticks without one."
        )
    if missed:
        check.say(
            f"Readings that were new at a loop tick were never fused: {missed} m. Each tick "
            "should update with the newest reading received since the last update."
        )
    if strangers:
        check.say(
            f"update() got {len(strangers)} value(s) that are no range reading "
            "(pass the reading's range, np.array([msg.range]))."
        )
    if not refused and not missed and not strangers:
        got += points["fuse"]
    # Predictions go to the fused reading's header time.
    timed = [
        f for f in analysis.fused if f.reading is not None and f.reading.value not in LATE_READINGS
    ]
    untimed = [f for f in timed if not f.clock_ok]
    no_predict = [
        f.reading
        for f in timed
        if f.reading is not None and f.predicts_before == 0 and f.reading.value in MUST_FUSE
    ]
    if "time" in never:
        no_predict, untimed = [], []
        got -= points["time"]
    if no_predict:
        check.say(
            f"The update with the reading of {no_predict[0].value} m had no "
            "prediction before it: predict to the reading's time first, then update."
        )
    if untimed:
        first = untimed[0]
        assert first.reading is not None
        ahead = first.clock_s - first.reading.stamp_s
        tick_end = tick_end_s(first.tick)
        if math.isfinite(first.clock_s) and abs(first.clock_s - tick_end) <= 1e-4:
            cause = (
                "the predictions follow the loop's clock (node.now() or the tick), not the "
                "readings' header times"
            )
        else:
            cause = (
                "dt is not the time since the last estimate: it should be the reading's "
                "header time minus the time of the estimate it starts from"
            )
        check.say(
            f"When the reading of {first.reading.value} m (header time "
            f"{first.reading.stamp_s:.3f} s) was fused, the filter's predictions had taken "
            f"it to {first.clock_s:.3f} s ({ahead * 1e3:+.1f} ms): {cause}."
        )
    if not untimed and not no_predict and timed:
        got += points["time"]
    # The held control input.
    wrong_u = []
    for tick, u in analysis.controls:
        held = _imu_delivered_by(tick)
        value = first_number(u) if u is not None else 0.0
        if value is None or not any(abs(value - a) < 1e-9 for a in (0.0, *held)):
            wrong_u.append((tick, u, held))
    vector = next((u for t, u, h in wrong_u if vector_control(u, h) is not None), None)
    if vector is not None:
        check.say(control_sentence(vector, axis_read))
    elif wrong_u:
        _, u, held = wrong_u[0]
        value = first_number(u)
        gravity = value is not None and any(
            abs(abs(value - a) - g) < 1e-6 for a in held for g in GRAVITY
        )
        check.say(
            f"Predictions should hold the last IMU acceleration (or use none); one used u = "
            f"{shown_argument(u)}"
            + (
                ": gravity was added, but the IMU's vertical acceleration already has it removed."
                if gravity
                else f", which is no IMU value received ({held})."
            )
        )
    elif analysis.controls:
        got += points["control"]
    # One publication per tick that changed the estimate.
    silent = sorted(t for t in analysis.changed_ticks if analysis.published.get(t, 0) == 0)
    repeated = sorted(t for t, n in analysis.published.items() if n > 1)
    if "publish" in never:
        silent, repeated = [], []
        got -= points["publish"]
    if silent:
        check.say(
            f"Loop iterations that changed the estimate published nothing (ticks {silent}): "
            "call publish_current_state() once after predicting and updating."
        )
    if repeated:
        check.say(
            f"Loop iterations published more than once (ticks {repeated}): publish once per "
            "iteration."
        )
    if not silent and not repeated and analysis.changed_ticks:
        got += points["publish"]
    # Time never runs backwards.
    negative = [d for d in analysis.dts if d is not None and d < 0]
    wall = [d for d in analysis.dts if d is not None and (d > 1e6 or 0 < d < 1e-4)]
    if negative:
        check.say(
            f"A prediction had a negative dt ({min(negative) * 1e3:.1f} ms) after a reading "
            "that arrived out of order: skip a reading older than the estimate, or clamp dt "
            "to 0 and keep the clock where it was."
        )
    if wall:
        check.say(
            "dt looks like wall-clock time (time.time()), not the messages' header times: "
            "use msg.header.utime (µs) so that replays give the same results."
        )
    if not negative and not wall and analysis.dts:
        got += points["order"]
    # The callbacks only store.
    if analysis.in_callbacks:
        check.say(
            f"In the loop form the callbacks only store the inputs, but {analysis.in_callbacks} "
            "prediction(s) or update(s) ran inside a callback as well."
        )
    else:
        got += points["callbacks"]
    return got / sum(points.values())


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
        made = {
            c["call"]
            for c in filter_calls(loop_outcome.result.get("calls", []))
            if not c.get("in_callback")
        }
        does = " and ".join(f"{call}s" for call in ("predict", "update") if call in made)
        check.say(
            f"Your filter {does} in start_loop(): graded by the loop form's rules (Tune and Test)."
        )
        share = _loop_rules(check, loop_outcome.result, axis_read)
        if share >= 1.0:
            check.say(
                "Correct: each new reading fused once, predictions to its header time with the "
                "held control input, one publication per iteration, time never backwards."
            )
    else:
        if blocked(check, async_outcome):
            return check
        if form == CALLBACKS:
            check.say(
                "Your filter predicts and updates in its callbacks: graded by the callback "
                "form's rules (Asynchronous Inputs)."
            )
        steps = async_outcome.result["steps"]
        if len(steps) != len(ASYNC_STEPS):
            check.say("The asynchronous-input check returned an unexpected number of steps.")
            return check
        if form == NEITHER and not any(s["error"] for s in steps):
            check.say(
                "Neither the callbacks nor start_loop() ever call predict() or update(): after "
                "the first reading your filter never runs."
            )
            check.score = 0.0
            return check
        share = callback_rules(check, async_outcome.result, axis_read)
        if share >= 1.0:
            check.say(
                "Correct: predictions on both callbacks with dt from header times, updates "
                "with the range, one publication per message, out-of-order and concurrent "
                "messages handled."
            )
    check.score = round(share * max_score, 6)
    return check
