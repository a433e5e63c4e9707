"""The callback form's rules (the handout's Asynchronous Inputs): ``imu_data_callback``
predicts to the message's time, ``ir_data_callback`` predicts to the reading's time and
updates with it, each publishes once, a message older than the estimate never makes time run
backwards, and a callback that starts while another is running does not interleave with it.

Every expectation comes from :func:`pidrone.grader.checks.async_script.expected_callbacks` over the
script the callbacks were given, and every sentence names a message by its sensor and header
time.
"""

from __future__ import annotations

from pidrone.grader.checks.async_script import ASYNC_STEPS, Expected, expected_callbacks
from pidrone.grader.checks.judgements import control_sentence, dt_none_sentence, vector_control
from pidrone.grader.checks.trace_reading import (
    GRAVITY,
    TIME_TOL_S,
    control_value,
    dt_of,
    filter_calls,
    first_number,
    never_does,
    shown,
    shown_argument,
)
from pidrone.grader.results import CheckResult

POINTS = {"imu": 5, "range": 5, "control": 2, "publish": 3, "order": 2, "blocking": 3}


def _predicts(step: dict) -> list[dict]:
    return [c for c in step["calls"] if c["call"] == "predict"]


def _updates(step: dict) -> list[dict]:
    return [c for c in step["calls"] if c["call"] == "update"]


def _regular(script: list[Expected]) -> list[Expected]:
    """The messages before the first one out of order or during a callback: what follows
    one is judged by the order and blocking rules."""
    out = []
    for e in script:
        if e.role in ("late", "blocked"):
            break
        out.append(e)
    return out


def callback_rules(
    check: CheckResult,
    result: dict,
    axis_read: int | None = None,
    steps_in: list[dict] = ASYNC_STEPS,
) -> float:
    """Score the callback form on ``result`` (the ``async`` trace); say what is wrong.
    Returns the share of the points earned. ``axis_read``: see ``judgements.control_sentence``;
    ``steps_in``: the script the trace was made from."""
    steps = result["steps"]
    script = expected_callbacks(steps_in)
    for e, step in [(e, s) for e, s in zip(script, steps, strict=True) if s["error"]][:2]:
        check.say(f"On {e.name} ({steps_in[e.index]['why']}) a callback raised: {step['error']}.")
    calls = [c for s in steps for c in filter_calls(s["calls"])]
    first = next((e.index for e in script if e.role == "first"), 0)
    later_publications = sum(s["published"] for s in steps[first + 1 :])
    never = never_does("Your callbacks", calls, later_publications)
    for sentence in never.values():
        check.say(sentence)
    if fallback := dt_none_sentence(calls):
        check.say(fallback)
    got = 0.0
    all_dts = [dt_of(c) for c in calls if c["call"] == "predict"]
    if any(d is not None and (d > 1e6 or 0 < d < 1e-4) for d in all_dts):
        check.say(
            "dt looks like wall-clock time (time.time()), not the messages' header "
            "times: use msg.header.utime (µs) so that replays give the same results."
        )
    regular = _regular(script)
    if "time" not in never and _imu_rule(check, steps, regular):
        got += POINTS["imu"]
    if "time" not in never and "fuse" not in never and _range_rule(check, steps, script):
        got += POINTS["range"]
    got += POINTS["control"] * _control_rule(check, steps, regular, axis_read)
    if "publish" not in never and _publish_rule(check, steps, script):
        got += POINTS["publish"]
    if _order_rule(check, steps, script, all_dts):
        got += POINTS["order"]
    if _blocking_rule(check, result, script):
        got += POINTS["blocking"]
    return got / sum(POINTS.values())


def _imu_rule(check: CheckResult, steps: list[dict], regular: list[Expected]) -> bool:
    """IMU messages after the first reading predict once over the header-time step and never
    update; one before it does nothing."""
    ok = True
    for e in regular:
        step = steps[e.index]
        if e.role == "early" and (_predicts(step) or _updates(step)):
            ok = False
            check.say(
                f"{e.name.capitalize()} came before the first range reading and must not "
                "predict: the filter has no state yet."
            )
        if e.role != "predict" or e.dt is None:
            continue
        predicts = _predicts(step)
        dt = dt_of(predicts[0]) if len(predicts) == 1 else None
        if dt is None or abs(dt - e.dt) > TIME_TOL_S:
            ok = False
            check.say(
                f"{e.name.capitalize()}: expected one predict with dt = {e.dt:g} s (from "
                f"header times), got {len(predicts)} predict(s) with dt "
                f"{[shown(dt_of(p)) for p in predicts]}."
            )
        if _updates(step):
            ok = False
            check.say(
                f"{e.name.capitalize()}: an IMU message has no range to update with; only predict."
            )
    return ok


def _range_rule(check: CheckResult, steps: list[dict], script: list[Expected]) -> bool:
    """Each range reading after the first predicts to its time, then updates with it."""
    ok = True
    for e in script:
        if e.role != "fuse" or e.dt is None:
            continue
        step = steps[e.index]
        kinds = [c["call"] for c in filter_calls(step["calls"])]
        if kinds != ["predict", "update"]:
            ok = False
            stale = " (an update without a predict fuses the reading with a stale prior)"
            check.say(
                f"{e.name.capitalize()}: expected predict then update, got {kinds}"
                + (stale if kinds == ["update"] else "")
                + "."
            )
            continue
        dt = dt_of(_predicts(step)[0])
        if dt is None or abs(dt - e.dt) > TIME_TOL_S:
            ok = False
            cause = ""
            same = e.dt_same_sensor
            if dt is not None and same is not None and abs(dt - same) <= TIME_TOL_S:
                cause = (
                    ": that is the time since the previous range reading, but an IMU "
                    "prediction has moved the estimate since; dt is the time since the last "
                    "estimate"
                )
            check.say(
                f"{e.name.capitalize()}: predict dt should be {e.dt:g} s (time since the last "
                f"estimate), got {shown(dt)}{cause}."
            )
        z = first_number(_updates(step)[0].get("z"))
        if z is None or abs(z - e.value) > 1e-9:
            ok = False
            check.say(
                f"{e.name.capitalize()}: update should get the range [{e.value:g}], got "
                f"{shown_argument(_updates(step)[0].get('z'))}."
            )
    return ok


def _control_rule(
    check: CheckResult, steps: list[dict], regular: list[Expected], axis_read: int | None
) -> float:
    """The range predictions hold the last IMU value (or none at all): 1, else 0 (and said);
    0 without such predictions."""
    held = [(e, p.get("u")) for e in regular if e.role == "fuse" for p in _predicts(steps[e.index])]
    if not held:
        return 0.0
    wrong = [(e, u) for e, u in held if control_value(u) not in (e.control, 0.0)]
    if not wrong:
        return 1.0
    imu_values = [e.value for e in regular if e.kind == "imu"]
    vector = next((u for _, u in wrong if vector_control(u, imu_values) is not None), None)
    if vector is not None:
        check.say(control_sentence(vector, axis_read))
        return 0.0
    e, u = wrong[0]
    value = first_number(u)
    gravity = value is not None and any(abs(abs(value - e.control) - g) < 1e-6 for g in GRAVITY)
    check.say(
        f"Predictions on range readings should hold the last IMU control input "
        f"([{e.control:g}]) (or use none); {e.name} used {shown_argument(u)}"
        + (
            ": gravity was added, but the IMU's vertical acceleration already has it removed."
            if gravity
            else "."
        )
    )
    return 0.0


def _publish_rule(check: CheckResult, steps: list[dict], script: list[Expected]) -> bool:
    wrong = [
        e for e in script if e.publishes is not None and steps[e.index]["published"] != e.publishes
    ]
    if not wrong:
        return True
    first_reading = " (the first reading, too, should publish the initial estimate)"
    check.say(
        "Each handled callback should call publish_current_state() once; "
        + "; ".join(f"{e.name} published {steps[e.index]['published']} time(s)" for e in wrong)
        + (first_reading if any(e.role == "first" for e in wrong) else "")
        + "."
    )
    return False


def _order_rule(
    check: CheckResult, steps: list[dict], script: list[Expected], all_dts: list[float | None]
) -> bool:
    """A message older than the estimate never makes a prediction go backwards, and the
    clock stays where it was: the next prediction starts from the estimate's time."""
    late = [e for e in script if e.role == "late"]
    late_dts = [dt_of(p) for e in late for p in _predicts(steps[e.index])]
    if any((d or 0.0) < 0.0 for d in late_dts + all_dts):
        check.say(
            f"A message older than the current estimate ({late[0].name if late else 'one'}) led "
            "to a predict with negative dt: clamp dt to 0 (or skip the prediction) when time "
            "goes backwards."
        )
        return False
    after = next((e for e in script if e.after_late and e.dt is not None), None)
    predicts = _predicts(steps[after.index]) if after else []
    dt = dt_of(predicts[0]) if predicts else None
    if after is None or after.dt is None or dt is None or abs(dt - after.dt) <= TIME_TOL_S:
        return True
    if after.dt_same_sensor is not None and abs(dt - after.dt_same_sensor) <= TIME_TOL_S:
        sensor = "IMU message" if after.kind == "imu" else "range reading"
        cause = (
            f"that is the time since the previous {sensor}, but other messages have moved the "
            "estimate since; dt is the time since the last estimate"
        )
    else:
        cause = "the filter's clock moved back in time"
    first_late = late[0] if late else None
    what = "a message out of order"
    if first_late is not None and first_late.behind_s is not None:
        what = f"{first_late.name} ({first_late.behind_s * 1e3:.0f} ms out of order)"
    check.say(
        f"After {what}, the predict on {after.name} used dt = {dt:.4f} s instead of "
        f"{after.dt:g} s: {cause}."
    )
    return False


def _blocking_rule(check: CheckResult, result: dict, script: list[Expected]) -> bool:
    """A message delivered while another callback runs either returns at once, without
    predicting, updating or publishing (the handout's flag, under any name), or waits for the
    other callback to end (a lock); it never interleaves with it, and it always returns."""
    steps, during = result["steps"], result.get("during") or {}
    ok = True
    for e in (e for e in script if e.role == "blocked"):
        step, how = steps[e.index], during.get(str(e.index), "returned")
        if how == "hung":
            ok = False
            check.say(
                f"{e.name.capitalize()}, delivered while another callback was running, never "
                "returned: a lock that is never released?"
            )
        elif how == "returned" and (step["calls"] or step["published"]):
            ok = False
            check.say(
                f"{e.name.capitalize()} arrived while another callback was still running, and "
                "its callback predicted, updated or published in the middle of that one: return "
                "at once while another callback runs (the handout's in_callback flag), or wait "
                "for it to end (a lock)."
            )
    return ok
