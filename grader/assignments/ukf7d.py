"""The 7-D UKF assignment (the second plug-in): its file and class, its sandbox tasks, its
planar flights and its checks (:mod:`pidrone.grader.checks.ukf7d`)."""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from pidrone.grader import scenario_cache
from pidrone.grader.assignments import Assignment
from pidrone.grader.checks import ukf7d as checks
from pidrone.grader.checks import ukf7d_filter
from pidrone.grader.checks.task_outcome import explain_failure
from pidrone.grader.checks.ukf7d_stand_ins import StandIns
from pidrone.grader.grade import grader_failed, one_line_per_cause
from pidrone.grader.options import GradeOptions
from pidrone.grader.references import quiet_replay
from pidrone.grader.results import CheckResult, Grade
from pidrone.grader.sandbox.handout import DRONE
from pidrone.grader.sandbox.outcome import Outcome, Status
from pidrone.grader.sandbox.parts import Part, run_parts
from pidrone.grader.sandbox.run import warm_up
from pidrone.grader.scenarios import Scenario
from pidrone.grader.submission import located
from pidrone.interfaces import Keys, codec, state_t
from pidrone.interfaces.keys import ESTIMATOR_7D
from pidrone.services import analytics7d, simulator
from pidrone.services.student import CLASS_NAME_7D, STUDENT_FILE_7D
from pidrone.services.tools.scenario import EstimatorConfigs, replay_events, simulated_events

# Short planar flights: the square (turns at each corner) and the yaw spin (its yaw crosses
# ±π); 12 s each keep a 7-D grade within twice a 2-D one.
SCENARIOS_7D = (
    Scenario("square", "square", 31, 12.0),
    Scenario("yaw-spin", "yaw-spin", 33, 12.0),
)


def script_events() -> list[list]:
    """The initialization and asynchronous checks' scripted flight as the sandbox's replay
    takes events: ``[arrival utime, key, payload hex]``."""
    keys = Keys(DRONE)
    key_of = {"range": keys.range, "imu": keys.imu, "flow": keys.flow, "pose": keys.camera_pose}
    return [
        [r.arrives or r.utime, key_of[r.kind], codec.encode(ukf7d_filter.message(r)).hex()]
        for r in ukf7d_filter.SCRIPT
    ]


TASKS_7D: dict[str, dict[str, Any]] = {
    "transition7d": {"cases": checks.TRANSITION_CASES},
    "measurement7d": {
        "states": checks.MEASUREMENT_STATES,
        "residual_cases": checks.POSE_RESIDUAL_CASES,
    },
    "flight7d": {"events": script_events(), "loop_hz": 30.0},
}
_SENSORS = ("range", "imu", "flow", "camera_pose")
_UPPER = np.triu_indices(7)


@functools.cache
def flight_7d(scenario: Scenario) -> tuple[list[list], dict[str, Any]]:
    """A planar flight's sensor events (what the student's filter is fed: no truth), the
    reference ukf7d's scores on it and the flight's 7-D truth (``[utime, key, payload hex]``
    rows), kept for the process and on disk beside the 2-D flights
    (:mod:`pidrone.grader.scenario_cache`, made by ``pidrone grade prepare``): a few seconds to
    make, the same every time."""
    name = cache_name_7d(scenario)
    cached = scenario_cache.load_json(name)
    if cached is not None and {"sensors", "scores", "truth"} <= cached.keys():
        return cached["sensors"], {"scores": cached["scores"], "truth": cached["truth"]}
    events = simulated_events(
        simulator.SimConfig(scenario.profile, scenario.duration, seed=scenario.seed), DRONE
    )
    keys = Keys(DRONE)
    sensor_keys = {getattr(keys, name) for name in _SENSORS}
    sensors = [[u, k, p.hex()] for u, k, p in events if k in sensor_keys]
    truth = [[u, k, p.hex()] for u, k, p in events if k == keys.truth_7d]
    with quiet_replay():
        reference, _ = replay_events(events, [ESTIMATOR_7D], EstimatorConfigs())
    key = reference.keys.state(ESTIMATOR_7D)
    scores = analytics7d.replay_summary(events, reference.outputs_on(key))["states_7d"]
    made = {"sensors": sensors, "scores": scores[ESTIMATOR_7D], "truth": truth}
    scenario_cache.store_json(name, made)
    return sensors, {"scores": made["scores"], "truth": truth}


def cache_name_7d(scenario: Scenario) -> str:
    """The on-disk cache's name of a planar flight: the scenario and what makes it."""
    return f"7d-{scenario.name}-{scenario.seed}-{scenario.duration:g}-{_code_digest_7d()}"


@functools.cache
def _code_digest_7d() -> str:
    from pidrone.interfaces import codec as codec_module
    from pidrone.interfaces import frames, replay_node, states
    from pidrone.services import estimator_base, heights, planar, ukf7d, ukf7d_model
    from pidrone.services.tools import scenario

    modules = [simulator, heights, planar, ukf7d, ukf7d_model, estimator_base, analytics7d]
    modules += [scenario]
    modules += [replay_node, codec_module, frames, states]
    settings = json.dumps(dataclasses.asdict(EstimatorConfigs()), sort_keys=True, default=str)
    return scenario_cache.source_digest(modules, extra=settings)


def _scores(rows: list[list[float]], truth: list[list]) -> dict[str, Any]:
    """The student's estimates (the replay's rows) against the flight's 7-D truth."""
    collector = analytics7d.Collector7d()
    for _, key, payload in truth:
        collector.add(key, bytes.fromhex(payload))
    track = collector.estimators["student"]
    for row in rows:
        cov = np.zeros((7, 7))
        cov[_UPPER] = row[8:]
        cov = cov + np.triu(cov, 1).T
        msg = state_t()
        msg.header.utime, msg.n = int(row[0]), 7
        msg.mean, msg.covariance = list(row[1:8]), cov.tolist()
        track.add(msg)
    return analytics7d.score_7d(track, collector.truth)


def grade_7d(
    submission: Path,
    options: GradeOptions | None = None,
    scenarios: tuple[Scenario, ...] = SCENARIOS_7D,
) -> Grade:
    """Every offered 7-D check of one submission; never raises for anything it does."""
    options = options or GradeOptions()
    started = time.monotonic()
    grade = Grade(submission=str(submission), title="7D UKF")
    with located(submission, STUDENT_FILE_7D, CLASS_NAME_7D) as where:
        if not where.found:
            grade.notes.append(f"{STUDENT_FILE_7D} not found in the submission: nothing to grade.")
            grade.checks = _all_zero(f"{STUDENT_FILE_7D} is missing from your repository.")
        else:
            if where.how != "repository":
                grade.notes.append(f"Graded {where.source} ({where.how} hand-in).")
            _grade_into(grade, where.folder, options, scenarios)
    grade.checks = one_line_per_cause(grade.checks)
    grade.execution_time = time.monotonic() - started
    return grade


def _grade_into(
    grade: Grade, folder: Path, options: GradeOptions, scenarios: tuple[Scenario, ...]
) -> None:
    warm_up(options.hide)
    try:
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="references") as pool:
            flights = pool.submit(lambda: [flight_7d(sc) for sc in scenarios])
            parts = {
                "probe": Part("probe7d", {}, options.pure_limits),
                **{name: Part(name, p, options.pure_limits) for name, p in TASKS_7D.items()},
            }
            made = flights.result()  # the replays need their events
            parts |= _flight_parts(scenarios, made, options)
            answers = run_parts(
                folder,
                parts,
                options.hide,
                options.splits,
                options.part_done,
                student_file=str(STUDENT_FILE_7D),
            )
        if answers["probe"].status is not Status.OK:
            reason = explain_failure(answers["probe"])
            grade.notes.append(f"Your file could not be loaded: {reason}")
            grade.checks = _all_zero(
                "Not graded: your file could not be loaded (see the note above)."
            )
            return
        transition = checks.check_transition(answers["transition7d"])
        grade.checks.append(transition)
        grade.checks.append(checks.check_measurement(answers["measurement7d"]))
        grade.checks.append(ukf7d_filter.check_initialization_7d(answers["flight7d"]))
        grade.checks.append(ukf7d_filter.check_asynchronous_7d(answers["flight7d"]))
        whole = _check_flights(scenarios, made, answers)
        # The flights judge the rest of the filter: what a check above found wrong they fly
        # again as the course's, in a second sandboxed run (only where it made them fail).
        stand_ins = StandIns.of(transition, answers["measurement7d"], answers["flight7d"])
        if stand_ins and not whole.passed:
            again = _flight_parts(scenarios, made, options, stand_ins)
            answers |= run_parts(
                folder, again, options.hide, options.splits, student_file=str(STUDENT_FILE_7D)
            )
            whole = _check_flights(scenarios, made, answers)
            whole.feedback.insert(0, stand_ins.sentence())
        if not whole.passed and any(not c.passed for c in grade.checks):
            whole.say(
                "Fix the mistakes the checks above name first, and these may well follow."
                if stand_ins
                else "The flights fly your whole filter, with the mistakes the checks above "
                "name: fix those first, and these may well follow."
            )
        grade.checks.append(whole)
    except Exception as exc:  # the grader's own failure must still give an answer
        grader_failed(grade, exc, _all_zero)


def _check_flights(
    scenarios: tuple[Scenario, ...],
    made: list[tuple[list[list], dict[str, Any]]],
    answers: dict[str, Outcome],
) -> CheckResult:
    """The whole filter on the planar flights, from their replays' outcomes."""
    runs = []
    for sc, (_, reference) in zip(scenarios, made, strict=True):
        outcome = answers[sc.name]
        ours = _scores(outcome.result["states"], reference["truth"]) if outcome.answered else None
        runs.append((sc.name, outcome, ours, reference["scores"]))
    return checks.check_scenarios(runs)


def _flight_parts(
    scenarios: tuple[Scenario, ...],
    made: list[tuple[list[list], dict[str, Any]]],
    options: GradeOptions,
    stand_ins: StandIns | None = None,
) -> dict[str, Part]:
    """One replay of the student's class a planar flight, as it is or with ``stand_ins``."""
    keys = Keys(DRONE)
    parts = {}
    for sc, (sensors, _) in zip(scenarios, made, strict=True):
        params: dict[str, Any] = {"events": sensors, "loop_hz": 30.0}
        if stand_ins:
            params |= {"events": stand_ins.events(sensors, keys), "stand_ins": stand_ins.params()}
        parts[sc.name] = Part(
            "replay7d", params, options.scenario_limits, rerun=False, parallel=True
        )
    return parts


def _all_zero(reason: str) -> list[CheckResult]:
    return [dataclasses.replace(checks.empty(item), feedback=[reason]) for item in checks.RUBRIC]


ASSIGNMENT = Assignment(
    name="ukf7d",
    title="7D UKF",
    prefix="7D",
    student_file=STUDENT_FILE_7D,
    class_name=CLASS_NAME_7D,
    rubric=checks.RUBRIC,
    tasks=TASKS_7D,
    scenarios=SCENARIOS_7D,
    grade=grade_7d,
    zero=_all_zero,
    prepare=lambda: [flight_7d(scenario) for scenario in SCENARIOS_7D],
    first_functions=(
        "state_transition_function",
        "measurement_function_ir",
        "measurement_function_optical_flow",
        "measurement_function_camera_pose",
    ),
)
