"""The loop form's rules (the handout's Tune and Test): the callbacks only store the inputs,
and ``start_loop()`` fuses each new reading once, after predicting to its header time with the
held IMU acceleration, publishes once per iteration that changed the estimate, and never makes
time run backwards.

The ``loop`` trace runs the unmodified ``start_loop()`` in virtual time over
:data:`pidrone.grader.checks.async_script.LOOP_STEPS`. The filter's clock is read from its
behaviour, never from an attribute name: the clock at an update is the first reading's time
plus every prediction's ``dt`` since.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pidrone.grader.checks.async_script import (
    FIRST_RANGE_S,
    LOOP_STEPS,
    MUST_FUSE,
    late_readings,
    tick_end_s,
)
from pidrone.grader.checks.judgements import control_sentence, dt_none_sentence, vector_control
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

POINTS = {"fuse": 6, "time": 5, "control": 2, "publish": 3, "order": 2, "callbacks": 2}
LATE_READINGS = late_readings()  # may be fused or not; their clock is not judged


@dataclass(frozen=True)
class Reading:
    value: float
    stamp_s: float
    delivered_s: float


def script_readings() -> list[Reading]:
    """The range readings of the loop script, in delivery order."""
    return [
        Reading(s["value"], s.get("stamp", s["utime"]) / 1e6, s["utime"] / 1e6)
        for s in LOOP_STEPS
        if s["kind"] == "range"
    ]


def _imu_delivered_by(tick: int) -> list[float]:
    end = tick_end_s(tick) + 1e-9
    return [s["value"] for s in LOOP_STEPS if s["kind"] == "imu" and s["utime"] / 1e6 <= end]


# -- reading the trace -----------------------------------------------------------------------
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
        readings = script_readings()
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


# -- the rules -------------------------------------------------------------------------------
def loop_rules(check: CheckResult, result: dict, axis_read: int | None = None) -> float:
    """Score the loop form on ``result`` (the ``loop`` trace); say what is wrong. Returns the
    share of the points earned; ``axis_read``: see ``judgements.control_sentence``."""
    if result.get("error"):
        check.say(f"start_loop() raised: {result['error']}.")
    analysis = LoopAnalysis.of(result)
    never = never_does(
        "start_loop()", filter_calls(result.get("calls", [])), len(result.get("published", [])) - 1
    )
    for sentence in never.values():
        check.say(sentence)
    if fallback := dt_none_sentence(result.get("calls", [])):
        check.say(fallback)
    # A rule a sentence above stops is judged on nothing more, and its points are taken back.
    got = -sum(POINTS[rule] for rule in never)
    passed = {
        "fuse": _fuse_rule(check, analysis, "fuse" in never),
        "time": _time_rule(check, analysis, "time" in never),
        "control": _control_rule(check, analysis, axis_read),
        "publish": _publish_rule(check, analysis, "publish" in never),
        "order": _order_rule(check, analysis),
        "callbacks": _callbacks_rule(check, analysis),
    }
    got += sum(POINTS[rule] for rule, ok in passed.items() if ok)
    return max(0.0, got) / sum(POINTS.values())  # a check never scores below nothing


def _fuse_rule(check: CheckResult, analysis: LoopAnalysis, never_fuses: bool) -> bool:
    """Each new reading fused once."""
    if never_fuses:
        return True  # said above; loop_rules takes the points back
    readings = {r.value: r for r in script_readings()}
    refused = {v: n for v in readings if (n := analysis.times_fused(v)) > 1}
    missed = [v for v in MUST_FUSE if analysis.times_fused(v) == 0]
    strangers = [f for f in analysis.fused if f.reading is None]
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
    return not refused and not missed and not strangers


def _time_rule(check: CheckResult, analysis: LoopAnalysis, never_predicts: bool) -> bool:
    """Predictions go to the fused reading's header time, before its update."""
    if never_predicts:
        return True  # said above; loop_rules takes the points back (once)
    timed = [
        f for f in analysis.fused if f.reading is not None and f.reading.value not in LATE_READINGS
    ]
    untimed = [f for f in timed if not f.clock_ok]
    no_predict = [
        f.reading
        for f in timed
        if f.reading is not None and f.predicts_before == 0 and f.reading.value in MUST_FUSE
    ]
    if no_predict:
        check.say(
            f"The update with the reading of {no_predict[0].value} m had no "
            "prediction before it: predict to the reading's time first, then update."
        )
    if untimed:
        check.say(_untimed_sentence(untimed[0]))
    return not untimed and not no_predict and bool(timed)


def _untimed_sentence(first: Fusion) -> str:
    """Where the filter's clock was when it fused a reading at another time, and why."""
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
    return (
        f"When the reading of {first.reading.value} m (header time "
        f"{first.reading.stamp_s:.3f} s) was fused, the filter's predictions had taken "
        f"it to {first.clock_s:.3f} s ({ahead * 1e3:+.1f} ms): {cause}."
    )


def _control_rule(check: CheckResult, analysis: LoopAnalysis, axis_read: int | None) -> bool:
    """Predictions hold the last IMU acceleration received (or none at all)."""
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
    return not wrong_u and bool(analysis.controls)


def _publish_rule(check: CheckResult, analysis: LoopAnalysis, never_publishes: bool) -> bool:
    """One publication per tick that changed the estimate."""
    if never_publishes:
        return bool(analysis.changed_ticks)  # said above; loop_rules takes the points back
    silent = sorted(t for t in analysis.changed_ticks if analysis.published.get(t, 0) == 0)
    repeated = sorted(t for t, n in analysis.published.items() if n > 1)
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
    return not silent and not repeated and bool(analysis.changed_ticks)


def _order_rule(check: CheckResult, analysis: LoopAnalysis) -> bool:
    """Time never runs backwards, and dt comes from the messages' header times."""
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
    return not negative and not wall and bool(analysis.dts)


def _callbacks_rule(check: CheckResult, analysis: LoopAnalysis) -> bool:
    """The callbacks only store the inputs."""
    if analysis.in_callbacks:
        check.say(
            f"In the loop form the callbacks only store the inputs, but {analysis.in_callbacks} "
            "prediction(s) or update(s) ran inside a callback as well."
        )
    return not analysis.in_callbacks
