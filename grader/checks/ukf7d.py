"""The 7-D assignment's checks, scored in the parent from the sandbox's raw numbers: the
transition function (the kinematics and the rotation of u by the estimated yaw), the three
measurement functions and the pose's yaw residual, the initialization and the asynchronous
inputs (:mod:`.ukf7d_filter`), and the whole filter on planar flights against the 7-D truth
(``services.analytics7d``: ±1σ coverage per state and NEES), beside the reference ukf7d on the
same readings.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pidrone.grader.checks.rubric import RubricItem
from pidrone.grader.checks.task_outcome import explain_failure
from pidrone.grader.results import CheckResult
from pidrone.grader.sandbox.outcome import Outcome, Status
from pidrone.interfaces.frames import level_to_world, world_to_level, wrap_angle
from pidrone.interfaces.states import STATE_7D

DOC = "course_docs/ukf7d.md"
TOLERANCE = 1e-6


def _item(name: str, points: float, tasks: tuple[str, ...], heading: str) -> RubricItem:
    return RubricItem(name, points, tasks, heading)


TRANSITION = _item("Transition function", 20.0, ("transition7d",), "State transition function")
MEASUREMENT = _item("Measurement functions", 20.0, ("measurement7d",), "Measurement functions")
INITIALIZATION = _item("Initialization", 15.0, ("flight7d",), "Initialize the filter")
ASYNC = _item("Asynchronous inputs", 15.0, ("flight7d",), "Asynchronous inputs")
SCENARIOS = _item("Whole filter on scenarios", 30.0, ("replay7d",), "Flights in the plane")
RUBRIC: tuple[RubricItem, ...] = (TRANSITION, MEASUREMENT, INITIALIZATION, ASYNC, SCENARIOS)


def hint_of(item: RubricItem) -> tuple[str, str]:
    """(hint, link) of a 7-D check: its section of docs/ukf7d.md."""
    return f"7-D model: {item.heading}", f"docs/ukf7d.md#{item.anchor}"


def empty(item: RubricItem) -> CheckResult:
    hint, link = hint_of(item)
    return CheckResult(item.name, item.points, hint=hint, link=link)


# -- the transition function --------------------------------------------------------------
X0 = [1.0, -2.0, 0.8, 0.3, -0.2, 0.1]
TRANSITION_CASES = [
    {"x": [*X0, yaw], "dt": dt, "u": u}
    for yaw, dt, u in (
        (0.0, 0.1, [0.0, 0.0, 0.0]),  # no input: the kinematics alone
        (0.0, 0.1, [1.0, 0.5, 0.2]),
        (1.1, 0.1, [1.0, 0.5, 0.2]),  # a yaw: u turned into the world frame
        (-2.4, 0.05, [-0.6, 0.9, -0.3]),
    )
]


def expected_transition(case: dict[str, Any], turn: float = 1.0, rotate: bool = True) -> np.ndarray:
    """The model's prediction; ``turn=-1`` rotates u the wrong way, ``rotate=False`` not at all
    (the body/level acceleration used as the world's)."""
    x, dt, u = np.array(case["x"]), case["dt"], np.array(case["u"])
    a = level_to_world(turn * x[6], u) if rotate else u
    out = x.copy()
    out[0:3] += x[3:6] * dt + 0.5 * a * dt * dt
    out[3:6] += a * dt
    return out


def _values(entry: dict[str, Any], size: int) -> tuple[np.ndarray | None, str]:
    """A returned array of ``size`` numbers, or why it is not one."""
    if "error" in entry:
        return None, f"raises {entry['error']}"
    ok = entry["ok"]
    if ok.get("none"):
        return None, "returns None (is its return statement missing?)"
    if "error" in ok:
        return None, ok["error"]
    if ok["shape"] != [size]:
        return None, f"returns shape {tuple(ok['shape'])}, not ({size},)"
    return np.array(ok["values"], dtype=float), ""


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.allclose(a, b, atol=TOLERANCE, rtol=TOLERANCE))


def check_transition(outcome: Outcome) -> CheckResult:
    """All or nothing, as a wrong model is wrong everywhere; the feedback names which mistake
    the outputs match."""
    check = empty(TRANSITION)
    if not outcome.answered:
        check.say(f"state_transition_function could not be run: {explain_failure(outcome)}")
        return check
    outputs = outcome.result["outputs"]
    got = [_values(e, 7) for e in outputs]
    if bad := next((why for v, why in got if v is None), ""):
        check.say(f"state_transition_function {bad}.")
        return check
    values = [v for v, _ in got if v is not None]
    cases = TRANSITION_CASES

    def matches(**how: Any) -> bool:
        return all(
            _close(v, expected_transition(c, **how)) for v, c in zip(values, cases, strict=True)
        )

    if matches():
        check.score = check.max_score
        return check
    still = _close(values[0], expected_transition(cases[0]))
    if not still:
        check.say(
            "With no control input the prediction is wrong: each position must move by its "
            "velocity times dt (p' = p + ṗ·dt) and the velocities and yaw stay."
        )
    elif matches(turn=-1.0):
        check.say(
            "The acceleration is rotated the wrong way: the level frame's u turns into the "
            "world frame by +ψ (frames.level_to_world(x[YAW], u)), not by -ψ."
        )
    elif matches(rotate=False):
        check.say(
            "At yaw 0 the prediction is right, at other yaws not: u is the level frame's "
            "acceleration and must be turned into the world frame by the state's yaw "
            "(frames.level_to_world) before the kinematics; the frames are mixed up."
        )
    elif not _close(values[1], expected_transition(cases[1])):
        check.say(
            "The control input enters the kinematics wrongly: p' = p + ṗ·dt + ½·a·dt² and "
            "ṗ' = ṗ + a·dt on each of x, y, z."
        )
    else:
        check.say("At a yaw other than 0 the prediction is wrong: check the rotation of u.")
    return check


# -- the measurement functions ------------------------------------------------------------
MEASUREMENT_STATES = [
    {"x": x}
    for x in (
        [0.5, -1.0, 0.7, 0.4, -0.3, 0.05, 0.0],
        [1.5, 2.0, 1.2, -0.2, 0.6, -0.1, 0.9],
        [-0.3, 0.4, 0.3, 0.5, 0.25, 0.0, -2.8],
    )
]
POSE_RESIDUAL_CASES = [
    {"a": [0.2, -0.1, 3.1], "b": [0.1, 0.1, -3.1]},  # across ±π: 0.083 rad, not 6.2
    {"a": [0.0, 0.0, -3.0], "b": [0.0, 0.0, 3.0]},
    {"a": [0.3, 0.2, 0.4], "b": [0.1, 0.5, 0.1]},
]


def expected_measurements(x: list[float]) -> dict[str, np.ndarray]:
    s = np.array(x)
    return {
        "ir": np.array([s[2]]),
        "flow": world_to_level(s[6], s[3:5]),
        "pose": np.array([s[0], s[1], s[6]]),
    }


def expected_residual(case: dict[str, Any]) -> np.ndarray:
    y = np.subtract(case["a"], case["b"])
    y[2] = wrap_angle(y[2])
    return y


FUNCTIONS = {
    "ir": "measurement_function_ir",
    "flow": "measurement_function_optical_flow",
    "pose": "measurement_function_camera_pose",
}
SIZES = {"ir": 1, "flow": 2, "pose": 3}


def _flow_mistake(values: list[np.ndarray]) -> str:
    states = [np.array(c["x"]) for c in MEASUREMENT_STATES]
    if all(_close(v, level_to_world(s[6], s[3:5])) for v, s in zip(values, states, strict=True)):
        return "rotates the velocity the wrong way (R_z(ψ) instead of R_z(ψ)ᵀ)"
    if all(_close(v, s[3:5]) for v, s in zip(values, states, strict=True)):
        return "returns the world frame's velocity: the flow is the level frame's, R_z(ψ)ᵀ[ẋ, ẏ]"
    if all(
        _close(v, world_to_level(s[6], s[3:5]) / s[2]) for v, s in zip(values, states, strict=True)
    ):
        return (
            "divides the velocity by the height: flow_t is already in m/s (the pixels were "
            "scaled by the altitude before it was published)"
        )
    return "does not give R_z(ψ)ᵀ[ẋ, ẏ]"


def measurement_verdicts(outcome: Outcome) -> dict[str, str]:
    """What is wrong with each of the three measurement functions and the pose's residual
    (``"ir"``, ``"flow"``, ``"pose"``, ``"residual"``): a sentence, or ``""`` when it is right.
    ``outcome`` must have answered."""
    verdicts = {}
    for sensor, function in FUNCTIONS.items():
        got = [_values(e, SIZES[sensor]) for e in outcome.result[sensor]]
        if bad := next((why for v, why in got if v is None), ""):
            verdicts[sensor] = f"{function} {bad}."
            continue
        values = [v for v, _ in got if v is not None]
        wanted = [expected_measurements(c["x"])[sensor] for c in MEASUREMENT_STATES]
        if all(_close(v, w) for v, w in zip(values, wanted, strict=True)):
            verdicts[sensor] = ""
        elif sensor == "flow":
            verdicts[sensor] = f"{function} {_flow_mistake(values)}."
        else:
            what = "[z]" if sensor == "ir" else "[x, y, ψ]"
            verdicts[sensor] = f"{function} does not return {what} of the state."
    got = [_values(e, 3) for e in outcome.result["residual"]]
    if bad := next((why for v, why in got if v is None), ""):
        verdicts["residual"] = f"residual_camera_pose {bad}."
    else:
        values = [v for v, _ in got if v is not None]
        wanted = [expected_residual(c) for c in POSE_RESIDUAL_CASES]
        if all(_close(v, w) for v, w in zip(values, wanted, strict=True)):
            verdicts["residual"] = ""
        elif _close(values[2], wanted[2]):
            verdicts["residual"] = (
                "residual_camera_pose does not wrap the yaw's difference: a heading of 3.1 rad "
                "measured as -3.1 is 0.08 rad off, not 6.2 (frames.wrap_angle)."
            )
        else:
            verdicts["residual"] = "residual_camera_pose does not give a - b of two poses."
    return verdicts


def check_measurement(outcome: Outcome) -> CheckResult:
    """A quarter of the points each: the range, the flow, the pose and the pose's residual
    (its yaw wrapped at ±π)."""
    check = empty(MEASUREMENT)
    if not outcome.answered:
        check.say(f"The measurement functions could not be run: {explain_failure(outcome)}")
        return check
    for wrong in measurement_verdicts(outcome).values():
        if wrong:
            check.say(wrong)
        else:
            check.score += check.max_score / 4
    check.score = round(check.score, 6)
    return check


# -- the whole filter on planar flights ---------------------------------------------------
COVERAGE_SLACK = 0.15  # a state's ±1σ coverage may be this far from the reference's
NEES_SLACK = 0.15  # and the share of NEES inside χ²(7)'s band this far below it
RMSE_FACTOR = 1.5  # and each RMSE this many times the reference's (plus RMSE_FLOOR)
RMSE_FLOOR = {"x": 0.01, "y": 0.01, "z": 0.005, "x_dot": 0.01, "y_dot": 0.01, "z_dot": 0.01}
YAW_FLOOR = math.radians(1.0)


def judge_flight(name: str, ours: dict[str, Any], ref: dict[str, Any], count: int) -> list[str]:
    """What is wrong with a filter's scores on one flight, beside the reference's (nothing:
    ``[]``)."""
    if not ours["count"] or count < ref["count"] // 2:
        return [
            f"{name}: only {ours['count']} estimates of {ref['count']} expected were published."
        ]
    said = []
    slow = [
        s
        for s in STATE_7D
        if ours["rmse"][s] > RMSE_FACTOR * ref["rmse"][s] + RMSE_FLOOR.get(s, YAW_FLOOR)
    ]
    if slow:
        parts = ", ".join(
            f"{s} {ours['rmse'][s]:.3g} (reference {ref['rmse'][s]:.3g})" for s in slow
        )
        said.append(f"{name}: the error is far larger than the reference filter's: RMSE {parts}.")
    off = [
        s
        for s in STATE_7D
        if ours["coverage_1sigma"][s] is None
        or abs(ours["coverage_1sigma"][s] - ref["coverage_1sigma"][s]) > COVERAGE_SLACK
    ]
    if off:
        parts = ", ".join(
            f"{s} {100 * c:.0f} %"
            if (c := ours["coverage_1sigma"][s]) is not None
            else f"{s} σ = 0"
            for s in off
        )
        said.append(
            f"{name}: the errors inside ±1σ are not what the reference's are ({parts}): the "
            "covariance P does not say how far off the estimate is."
        )
    inside, ref_inside = ours["nees"]["inside_band"], ref["nees"]["inside_band"]
    if inside is None or inside < ref_inside - NEES_SLACK:
        share = "none" if inside is None else f"{100 * inside:.0f} %"
        said.append(
            f"{name}: the NEES is inside χ²(7)'s 95 % band for {share} of the estimates "
            f"(the reference: {100 * ref_inside:.0f} %): the filter is not consistent."
        )
    return said


def check_scenarios(runs: list[tuple[str, Outcome, dict | None, dict]]) -> CheckResult:
    """Each flight an equal share: ``(name, outcome, the student's scores, the reference's)``."""
    check = empty(SCENARIOS)
    if not runs:
        check.say("Not graded: no scenario was run.")
        return check
    share = check.max_score / len(runs)
    for name, outcome, ours, ref in runs:
        if not outcome.answered or ours is None:
            check.say(f"{name}: the filter could not be run: {explain_failure(outcome)}")
            continue
        if outcome.result.get("error"):
            error = explain_failure(Outcome(Status.ERROR, None, outcome.result["error"]))
            check.say(f"{name}: the filter stopped: {error}")
            continue
        wrong = judge_flight(name, ours, ref, len(outcome.result["states"]))
        check.feedback += wrong
        if not wrong:
            check.score += share
    check.score = round(check.score, 6)
    return check
