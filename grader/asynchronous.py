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
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TypeGuard

from pidrone.grader.results import CheckResult
from pidrone.grader.rubric import ASYNC
from pidrone.grader.task_outcome import Outcome, blocked

CALLBACKS, LOOP, NEITHER = "callbacks", "loop", "neither"
TIME_TOL_S = 1e-6
GRAVITY = (9.81, 9.80665, 9.8)


def _s(seconds: float) -> int:
    return round(seconds * 1e6)


# -- the callback trace: messages straight to the callbacks ---------------------------------
ASYNC_STEPS: list[dict] = [
    {"kind": "imu", "utime": _s(1.990), "value": 0.5, "why": "IMU before the first range"},
    {"kind": "range", "utime": _s(2.000), "value": 0.40, "why": "first range: initialise"},
    {"kind": "imu", "utime": _s(2.012), "value": 1.0, "why": "IMU: predict"},
    {"kind": "imu", "utime": _s(2.050), "value": -0.4, "why": "IMU: predict"},
    {"kind": "range", "utime": _s(2.061), "value": 0.43, "why": "range: predict, update"},
    {"kind": "range", "utime": _s(2.079), "value": 0.44, "why": "range: predict, update"},
    {"kind": "range", "utime": _s(2.070), "value": 0.44, "why": "out of order by 9 ms"},
    {"kind": "imu", "utime": _s(2.090), "value": 0.3, "blocked": True, "why": "in_callback"},
    {"kind": "range", "utime": _s(2.100), "value": 0.45, "blocked": True, "why": "in_callback"},
    {"kind": "imu", "utime": _s(2.110), "value": 0.2, "why": "IMU: predict"},
    {"kind": "imu", "utime": _s(2.120), "value": 0.1, "why": "IMU: predict"},
    {"kind": "range", "utime": _s(2.130), "value": 0.46, "why": "range after an IMU predict"},
]
# Range steps: (index, the dt since the last estimate, the reading, the dt since the previous
# handled reading, which a filter that ignores the IMU predictions in between would use).
RANGE_STEPS = ((4, 0.011, 0.43, None), (5, 0.018, 0.44, None), (11, 0.010, 0.46, 0.051))
FIRST_RANGE_S = 2.000

# -- the loop trace: start_loop() at 30 Hz in virtual time ----------------------------------
# The clock starts at the first message (1.990 s); tick k ends at 1.990 + k/30 s. "stamp" is a
# header time older than the delivery: a reading that arrived out of order.
LOOP_TRACE_HZ = 30.0
LOOP_STEPS: list[dict] = [
    {"kind": "imu", "utime": _s(1.990), "value": 0.5},  # tick 1: before the first range
    {"kind": "range", "utime": _s(2.000), "value": 0.40},  # tick 1: initialise
    {"kind": "imu", "utime": _s(2.012), "value": 1.0},  # tick 1
    {"kind": "range", "utime": _s(2.030), "value": 0.43},  # tick 2
    {"kind": "imu", "utime": _s(2.050), "value": -0.4},  # tick 2, after the reading
    {"kind": "range", "utime": _s(2.061), "value": 0.44},  # tick 3
    {"kind": "imu", "utime": _s(2.100), "value": 0.3},  # tick 4: no new reading
    {"kind": "range", "utime": _s(2.130), "value": 0.45},  # tick 5: two readings,
    {"kind": "range", "utime": _s(2.150), "value": 0.46},  # the later one must be fused
    {"kind": "range", "utime": _s(2.170), "value": 0.47},  # tick 6
    {"kind": "range", "utime": _s(2.200), "stamp": _s(2.160), "value": 0.455},  # tick 7: late
    {"kind": "imu", "utime": _s(2.230), "value": 0.2},  # tick 8
    {"kind": "range", "utime": _s(2.240), "value": 0.48},  # tick 8
]
LOOP_END_UTIME = _s(2.300)
# Readings that are the newest at the end of their tick: each must be fused exactly once (the
# first initialised the filter, 0.45 m was superseded in its tick, 0.455 m came late: those may
# be fused or not).
MUST_FUSE = (0.43, 0.44, 0.46, 0.47, 0.48)
LATE = 0.455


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


def _tick_end_s(tick: int) -> float:
    return LOOP_STEPS[0]["utime"] / 1e6 + tick / LOOP_TRACE_HZ


def _imu_delivered_by(tick: int) -> list[float]:
    end = _tick_end_s(tick) + 1e-9
    return [s["value"] for s in LOOP_STEPS if s["kind"] == "imu" and s["utime"] / 1e6 <= end]


# -- reading the traces ----------------------------------------------------------------------
def _first(value: object) -> float | None:
    if isinstance(value, list):
        value = value[0] if len(value) == 1 else None
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def _dt(call: dict) -> float | None:
    return _first(call.get("dt"))


def _filter_calls(calls: Iterable[dict]) -> list[dict]:
    return [c for c in calls if c.get("call") in ("predict", "update")]


def _ok(outcome: Outcome | None) -> TypeGuard[Outcome]:
    return outcome is not None and outcome.status == "ok" and isinstance(outcome.result, dict)


def filter_form(async_outcome: Outcome | None, loop_outcome: Outcome | None) -> str:
    """``"loop"`` when ``start_loop()`` updates outside the callbacks, ``"callbacks"`` when the
    callbacks predict or update, else ``"neither"``."""
    if _ok(loop_outcome):
        calls = _filter_calls(loop_outcome.result.get("calls", []))
        if any(c["call"] == "update" and not c.get("in_callback") for c in calls):
            return LOOP
    if _ok(async_outcome):
        steps = async_outcome.result.get("steps", [])
        if any(_filter_calls(s.get("calls", [])) for s in steps[2:]):
            return CALLBACKS
    if _ok(loop_outcome) and _filter_calls(loop_outcome.result.get("calls", [])):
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
                _first(used), passed is not None, _first(held) if isinstance(held, list) else None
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
        if len(steps) == len(ASYNC_STEPS):
            predicts = [c for c in steps[2].get("calls", []) if c.get("call") == "predict"]
            if predicts:
                dt = _dt(predicts[0])
                return dt is not None and abs(dt - 0.012) <= TIME_TOL_S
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
        if self.reading is None or self.reading.value == LATE:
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
        for call in _filter_calls(result.get("calls", [])):
            tick = int(call.get("tick", 0))
            if call.get("in_callback"):
                analysis.in_callbacks += 1
            else:
                analysis.changed_ticks.add(tick)
            if call["call"] == "predict":
                dt = _dt(call)
                analysis.dts.append(dt)
                analysis.controls.append((tick, call.get("u")))
                clock += dt if dt is not None else math.nan
                predicts += 1
                continue
            z = _first(call.get("z"))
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


def _loop_rules(check: CheckResult, result: dict) -> float:
    """Score the loop form on 20 points' worth of rules; say what is wrong."""
    points = {"fuse": 6, "time": 5, "control": 2, "publish": 3, "order": 2, "callbacks": 2}
    got = 0.0
    if result.get("error"):
        check.say(f"start_loop() raised: {result['error']}.")
    analysis = LoopAnalysis.of(result)
    readings = {r.value: r for r in _readings()}
    # Each new reading fused once.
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
    if not refused and not missed and not strangers:
        got += points["fuse"]
    # Predictions go to the fused reading's header time.
    timed = [f for f in analysis.fused if f.reading is not None and f.reading.value != LATE]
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
        first = untimed[0]
        assert first.reading is not None
        ahead = first.clock_s - first.reading.stamp_s
        tick_end = _tick_end_s(first.tick)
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
        value = _first(u) if u is not None else 0.0
        if value is None or not any(abs(value - a) < 1e-9 for a in (0.0, *held)):
            wrong_u.append((tick, u, held))
    if wrong_u:
        _, u, held = wrong_u[0]
        value = _first(u)
        gravity = value is not None and any(
            abs(abs(value - a) - g) < 1e-6 for a in held for g in GRAVITY
        )
        check.say(
            f"Predictions should hold the last IMU acceleration (or use none); one used u = "
            f"{u}"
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


# -- the callback form -----------------------------------------------------------------------
def _predicts(step: dict) -> list[dict]:
    return [c for c in step["calls"] if c["call"] == "predict"]


def _step_updates(step: dict) -> list[dict]:
    return [c for c in step["calls"] if c["call"] == "update"]


def _callback_rules(check: CheckResult, steps: list[dict]) -> float:
    """Score the callback form; say what is wrong. Returns the share of points earned."""
    errors = [(i, s["error"]) for i, s in enumerate(steps) if s["error"]]
    for i, error in errors[:2]:
        check.say(f"On message {i + 1} ({ASYNC_STEPS[i]['why']}) a callback raised: {error}.")
    points = {"imu": 5, "range": 5, "control": 2, "publish": 3, "order": 2, "blocking": 3}
    got = 0.0
    all_dts = [_dt(c) for s in steps for c in _predicts(s)]
    if any(d is not None and (d > 1e6 or 0 < d < 1e-4) for d in all_dts):
        check.say(
            "dt looks like wall-clock time (time.time()), not the messages' header "
            "times: use msg.header.utime (µs) so that replays give the same results."
        )
    # IMU callbacks after initialisation predict over the header-time step.
    imu_ok = True
    for i, expected_dt in ((2, 0.012), (3, 0.038)):
        predicts = _predicts(steps[i])
        dt = _dt(predicts[0]) if len(predicts) == 1 else None
        if dt is None or abs(dt - expected_dt) > TIME_TOL_S:
            imu_ok = False
            shown = [_dt(p) for p in predicts]
            check.say(
                f"IMU message {i + 1}: expected one predict with dt = {expected_dt} s "
                f"(from header times), got {len(predicts)} predict(s) with dt {shown}."
            )
        if _step_updates(steps[i]):
            imu_ok = False
            check.say(
                f"IMU message {i + 1}: an IMU message has no range to update with; only predict."
            )
    if _predicts(steps[0]) or _step_updates(steps[0]):
        imu_ok = False
        check.say(
            "An IMU message before the first range reading must not predict: the "
            "filter has no state yet."
        )
    got += points["imu"] if imu_ok else 0
    # Range callbacks predict to the reading's time, then update with it.
    range_ok = True
    for i, expected_dt, z, since_reading in RANGE_STEPS:
        calls = [c["call"] for c in steps[i]["calls"] if c["call"] in ("predict", "update")]
        predicts, updates = _predicts(steps[i]), _step_updates(steps[i])
        if calls != ["predict", "update"]:
            range_ok = False
            check.say(
                f"Range message {i + 1}: expected predict then update, got {calls}"
                + (
                    " (an update without a predict fuses the reading with a stale prior)"
                    if calls == ["update"]
                    else ""
                )
                + "."
            )
            continue
        dt = _dt(predicts[0])
        if dt is None or abs(dt - expected_dt) > TIME_TOL_S:
            range_ok = False
            cause = ""
            if dt is not None and since_reading and abs(dt - since_reading) <= TIME_TOL_S:
                cause = (
                    ": that is the time since the previous range reading, but an IMU "
                    "prediction has moved the estimate since; dt is the time since the last "
                    "estimate"
                )
            check.say(
                f"Range message {i + 1}: predict dt should be {expected_dt} s (time since "
                f"the last estimate), got {dt}{cause}."
            )
        got_z = _first(updates[0].get("z"))
        if got_z is None or abs(got_z - z) > 1e-9:
            range_ok = False
            check.say(
                f"Range message {i + 1}: update should get the range [{z}], got "
                f"{updates[0].get('z')}."
            )
    got += points["range"] if range_ok else 0
    # The range prediction holds the last control input (or none at all).
    control = [p.get("u") for i in (4, 5) for p in _predicts(steps[i])]
    values = [_first(u) if u is not None else 0.0 for u in control]
    if control and all(
        v is not None and any(abs(v - a) < 1e-9 for a in (-0.4, 0.0)) for v in values
    ):
        got += points["control"]
    elif control:
        gravity = any(
            v is not None and any(abs(abs(v - -0.4) - g) < 1e-6 for g in GRAVITY) for v in values
        )
        check.say(
            f"Predictions on range messages should hold the last IMU control input "
            f"([-0.4]) (or use none); they used {control}"
            + (
                ": gravity was added, but the IMU's vertical acceleration already has it removed."
                if gravity
                else "."
            )
        )
    # Every handled callback publishes once.
    expected_publish = {1: 1, 2: 1, 3: 1, 4: 1, 5: 1, 9: 1, 10: 1, 11: 1}
    wrong = [i + 1 for i, n in expected_publish.items() if steps[i]["published"] != n]
    if not wrong:
        got += points["publish"]
    else:
        first_reading = " (the first reading, too, should publish the initial estimate)"
        check.say(
            f"Each handled callback should call publish_current_state() once; messages "
            f"{wrong} published {[steps[i - 1]['published'] for i in wrong]} time(s)"
            + (first_reading if 2 in wrong else "")
            + "."
        )
    # No prediction backwards in time.
    late = _predicts(steps[6])
    if all((_dt(p) or 0.0) >= 0.0 for p in late) and all((d or 0.0) >= 0.0 for d in all_dts):
        later = _predicts(steps[9])
        later_dt = _dt(later[0]) if later else None
        if later_dt is not None and abs(later_dt - 0.031) > TIME_TOL_S:
            if abs(later_dt - 0.060) <= TIME_TOL_S:
                cause = (
                    "that is the time since the previous IMU message, but range updates have "
                    "moved the estimate since; dt is the time since the last estimate"
                )
            else:
                cause = "the filter's clock moved back in time"
            check.say(
                f"After a message 9 ms out of order, the next IMU predict used dt = "
                f"{later_dt:.4f} s instead of 0.031 s: {cause}."
            )
        else:
            got += points["order"]
    else:
        check.say(
            "A message older than the current estimate led to a predict with negative "
            "dt: clamp dt to 0 (or skip the prediction) when time goes backwards."
        )
    # in_callback blocks a second callback.
    if all(not steps[i]["calls"] and not steps[i]["published"] for i in (7, 8)):
        got += points["blocking"]
    else:
        check.say(
            "A callback that starts while in_callback is set must return at once, "
            "without predicting, updating or publishing."
        )
    return got / sum(points.values())


def check_async(
    async_outcome: Outcome, loop_outcome: Outcome | None = None, max_score: float = ASYNC.points
) -> CheckResult:
    """Asynchronous inputs, by the rules of the form the filter has (see the module doc)."""
    check = ASYNC.result(max_score)
    form = filter_form(async_outcome, loop_outcome)
    if form == LOOP:
        assert loop_outcome is not None
        check.say(
            "Your filter predicts and updates in start_loop(): graded by the loop form's "
            "rules (Tune and Test)."
        )
        share = _loop_rules(check, loop_outcome.result)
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
        share = _callback_rules(check, steps)
        if share >= 1.0:
            check.say(
                "Correct: predictions on both callbacks with dt from header times, updates "
                "with the range, one publication per message, out-of-order and concurrent "
                "messages handled."
            )
    check.score = round(share * max_score, 6)
    return check
