"""The 7-D checks of initialization and asynchronous inputs on hand-made flight records (what
the sandbox's ``flight7d`` task returns), and the 7-D rubric's headings; the whole chain
through the sandbox is test_grade7d.py's."""

from __future__ import annotations

import functools
import re
from typing import Any

import numpy as np
import pytest

from pidrone.grader.assignments import ukf7d as ukf7d_assignment
from pidrone.grader.checks import ukf7d, ukf7d_filter
from pidrone.grader.checks.ukf7d_filter import SCRIPT, STARTED_AT, Reading
from pidrone.grader.checks.ukf7d_stand_ins import StandIns
from pidrone.grader.results import CheckResult
from pidrone.grader.sandbox.handout import DRONE, control_input
from pidrone.grader.sandbox.outcome import Outcome, Status
from pidrone.interfaces import Keys, codec, frames, imu_t
from pidrone.services.tools.classroom import REPO_ROOT

R_IR, R_FLOW, R_POSE = 5e-4, np.diag([0.05**2] * 2), np.diag([0.03**2] * 3)


def as_list(value: Any) -> dict:
    array = np.asarray(value, dtype=float)
    return {"shape": list(array.shape), "values": array.ravel().tolist()}


def level(reading: Reading) -> np.ndarray:
    return np.array(reading.values[:3])


def good_calls(**mistakes: bool) -> list[dict]:
    """The calls the course's callback filter makes on the script; ``mistakes`` change one
    thing each: ``fuse_invalid`` (the invalid pose fused), ``world_u`` (u in the world frame),
    ``wall_dt`` (every dt 1/30 s), ``plain_residual`` (the pose's update on np.subtract)."""
    x = np.zeros(7)
    x[[0, 1, 6]], x[2] = SCRIPT[0].values, SCRIPT[1].values[0]
    p = np.diag([R_POSE[0, 0], R_POSE[1, 1], R_IR, 0.1, 0.1, 0.1, R_POSE[2, 2]])
    clock, u, calls = STARTED_AT, np.zeros(3), []
    for reading in SCRIPT[2:]:
        skip = (reading.kind == "flow" and not reading.quality) or (
            reading.kind == "pose" and not reading.valid and not mistakes.get("fuse_invalid")
        )
        if skip:
            continue
        now = reading.arrives or reading.utime
        dt = max(0.0, (reading.utime - clock) / 1e6)
        if mistakes.get("wall_dt"):
            dt = 1 / 30
        clock = max(clock, reading.utime)
        calls.append(
            {"call": "predict", "now": now, "header": reading.utime, "dt": dt,
             "u": as_list(u), "x": as_list(x), "P": as_list(p)}
        )  # fmt: skip
        if reading.kind == "imu":
            *lvl, yaw = reading.values
            u = frames.level_to_world(yaw, lvl) if mistakes.get("world_u") else np.array(lvl)
            continue
        r = {"range": [[R_IR]], "flow": R_FLOW, "pose": R_POSE}[reading.kind]
        calls.append(
            {"call": "update", "now": now, "header": reading.utime,
             "z": as_list(reading.values), "R": as_list(r),
             "residual_is_subtract": reading.kind != "pose" or bool(mistakes.get("plain_residual"))}
        )  # fmt: skip
    return calls


def outcome(calls: list[dict], **extra: Any) -> Outcome:
    return Outcome(Status.OK, {"calls": calls, "dim_x": 7, "error": "", "states": [], **extra})


def test_the_course_filter_scores_both_checks_in_full() -> None:
    init = ukf7d_filter.check_initialization_7d(outcome(good_calls()))
    asynchronous = ukf7d_filter.check_asynchronous_7d(outcome(good_calls()))
    assert (init.score, asynchronous.score) == (15.0, 15.0), (init.feedback, asynchronous.feedback)


@pytest.mark.parametrize(
    ("mistake", "said"),
    [
        ("fuse_invalid", "valid false was fused"),
        ("world_u", "in the world frame"),
        ("wall_dt", "header times' difference"),
        ("plain_residual", "residual_z to residual_camera_pose"),
    ],
)
def test_each_asynchronous_mistake_costs_its_share_and_says_why(mistake: str, said: str) -> None:
    check = ukf7d_filter.check_asynchronous_7d(outcome(good_calls(**{mistake: True})))
    assert 0 < check.score < check.max_score
    assert said in " ".join(check.feedback), check.feedback


def test_a_flight_that_stopped_in_the_constructor_says_where_and_nothing_else() -> None:
    stopped = outcome([], error="NotImplementedError: TODO 1.3.6: set the covariances")
    for check in (
        ukf7d_filter.check_initialization_7d(stopped),
        ukf7d_filter.check_asynchronous_7d(stopped),
    ):
        assert check.score == 0 and len(check.feedback) == 1
        assert "TODO 1.3.6" in check.feedback[0] and "before it predicted" in check.feedback[0]


def test_r_as_standard_deviations_is_named() -> None:
    calls = good_calls()
    for call in calls:
        if call["call"] == "update" and len(call["z"]["values"]) == 2:
            call["R"] = as_list(np.sqrt(R_FLOW))
    check = ukf7d_filter.check_initialization_7d(outcome(calls))
    assert check.score == pytest.approx(14.0)
    assert "standard deviations" in " ".join(check.feedback)


def test_the_7d_rubric_totals_100_and_quotes_the_pages_headings() -> None:
    page = (REPO_ROOT / ukf7d.DOC).read_text()
    headings = {m.group(1).strip() for m in re.finditer(r"^#+ (.+)$", page, re.M)}
    assert sum(item.points for item in ukf7d.RUBRIC) == 100
    for item in ukf7d.RUBRIC:
        assert item.heading in headings, item.heading
        assert ukf7d.empty(item).link == f"docs/ukf7d.md#{item.anchor}"


# -- what the flights run as the course's -------------------------------------------------
def _passed_transition() -> CheckResult:
    return CheckResult("Transition function", 20.0, score=20.0)


def _measurements(**wrong: bool) -> Outcome:
    """The measurement task's answer for the course's functions; ``flow=True`` divides the
    flow by the height, ``residual=True`` leaves the yaw unwrapped."""
    result: dict[str, list] = {}
    for sensor in ("ir", "flow", "pose"):
        rows = []
        for case in ukf7d.MEASUREMENT_STATES:
            value = ukf7d.expected_measurements(case["x"])[sensor]
            if sensor == "flow" and wrong.get("flow"):
                value = value / case["x"][2]
            rows.append({"ok": as_list(value)})
        result[sensor] = rows
    result["residual"] = [
        {"ok": as_list(np.subtract(c["a"], c["b"]) if wrong.get("residual") else
                       ukf7d.expected_residual(c))}
        for c in ukf7d.POSE_RESIDUAL_CASES
    ]  # fmt: skip
    return Outcome(Status.OK, result)


def test_a_right_filter_needs_no_stand_in() -> None:
    found = StandIns.of(_passed_transition(), _measurements(), outcome(good_calls()))
    assert not found and found == StandIns()


def test_each_mistake_found_is_run_as_the_courses() -> None:
    wrong_transition = CheckResult("Transition function", 20.0, score=0.0)
    calls = good_calls(fuse_invalid=True, world_u=True, plain_residual=True)
    for call in calls:
        if call["call"] == "update" and len(call["z"]["values"]) == 2:
            call["R"] = as_list(np.sqrt(R_FLOW))
    found = StandIns.of(wrong_transition, _measurements(flow=True), outcome(calls))
    assert found.functions == ("transition", "flow", "residual")
    assert (found.noise, found.withheld, found.level_imu) == (("flow",), ("pose",), True)
    said = found.sentence()
    for words in (
        "state transition function",
        "optical flow measurement function",
        "R for the optical flow",
        "without the invalid camera poses",
        "level frame",
    ):
        assert words in said, said  # fmt: skip
    assert found.params()["noise"] == {"flow": (np.eye(2) * 0.05**2).tolist()}


def test_the_flights_events_lose_the_withheld_readings_and_level_the_imu() -> None:
    keys = Keys(DRONE)
    events = ukf7d_assignment.script_events()
    changed = StandIns(withheld=("flow", "pose"), level_imu=True).events(events, keys)
    kept = {(u, k) for u, k, _ in changed}
    flow, pose = ukf7d_filter.QUALITY_0_FLOW, ukf7d_filter.INVALID_POSE
    assert (flow.utime, keys.flow) not in kept and (pose.utime, keys.camera_pose) not in kept
    assert len(changed) == len(events) - 2
    imus = [p for _, k, p in changed if k == keys.imu]
    firsts = codec.decode(bytes.fromhex(imus[0]), imu_t)
    assert np.allclose(firsts.linear_acceleration, SCRIPT[2].values[:3])  # its level values
    assert StandIns().events(events, keys) == events


def test_the_sandbox_runs_the_named_parts_as_the_courses() -> None:
    """On a FilterPy filter whose own model is wrong everywhere: a stood-in predict and update
    give what the course's model gives, whatever the filter passes them."""
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    from pidrone.grader.sandbox.harness7d import stand_in
    from pidrone.services import ukf7d_model

    def build() -> UnscentedKalmanFilter:
        ukf = UnscentedKalmanFilter(
            dim_x=7, dim_z=1, dt=0.1, hx=lambda x: np.array([0.0]),
            fx=lambda x, dt, u=None: x * 0.0,
            points=MerweScaledSigmaPoints(7, alpha=0.1, beta=2.0, kappa=-4.0),
        )  # fmt: skip
        ukf.x = np.array([0.5, -0.2, 0.4, 0.3, 0.1, 0.0, 1.0])
        ukf.P = np.eye(7) * 0.01
        return ukf

    ours, course = build(), build()
    stand_in(ours, {"functions": ["transition", "flow"], "noise": {"flow": [[4e-4, 0], [0, 4e-4]]}})
    course.fx = lambda x, dt, u=None: ukf7d_model.transition(x, dt, u)
    u = np.array([0.2, -0.1, 0.05])
    # its own fx passed, u bound into it: still the course's, with that u
    ours.predict(dt=0.1, fx=functools.partial(lambda x, dt, u=None: x, u=u))
    course.predict(dt=0.1, u=u)
    z = np.array([0.3, 0.1])
    ours.update(z, R=np.eye(2), hx=lambda x: np.zeros(2))
    course.update(z, R=np.eye(2) * 4e-4, hx=ukf7d_model.flow_measurement)
    assert np.allclose(ours.x, course.x) and np.allclose(ours.P, course.P)


def test_the_u_of_a_prediction_is_read_from_a_keyword_or_a_partial() -> None:
    def fx(x: Any, dt: float, u: Any = None) -> Any:
        return x

    u = [0.1, 0.2, 0.3]
    assert control_input((0.1,), {"u": u}) is u
    assert control_input((), {"dt": 0.1, "fx": functools.partial(fx, u=u)}) is u
    assert control_input((0.1, None, functools.partial(fx, u=u)), {}) is u
    assert control_input((0.1, None, fx), {}) is None  # fx positional, not u
    assert control_input((0.1,), {"fx": lambda x, dt: fx(x, dt, u)}) is None  # unreadable
