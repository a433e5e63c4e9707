"""Grade one submission: run the student's code in the sandbox, score it in this process.

Every part of a grade (the probe that the file imports and defines the class, the pure
checks, the two traces of the filter's scheduling and the scenario replays) goes to one
sandboxed run, so numpy and FilterPy are imported once a grade (on two cores or more, the
run's second process replays half of the scenarios beside it). Each part has its own wall
clock and is reported the moment it is done: when one hangs, crashes or exhausts memory, it
alone takes the failure, the earlier ones keep their answers and the later ones run again in a
process of their own (see :func:`run_parts`). A file that cannot even be imported scores 0 at
once. Scenarios, ground truth and the reference filters live here, in the parent.
"""

from __future__ import annotations

import dataclasses
import re
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from pidrone.grader.checks import (
    asynchronous,
    initialization,
    judgements,
    measurement,
    rubric,
    transition,
    whole_filter,
)
from pidrone.grader.checks.task_outcome import explain_failure
from pidrone.grader.checks.written import check_written
from pidrone.grader.options import SCENARIO_LIMITS, GradeOptions
from pidrone.grader.references import Prepared, flight_inputs, logged_events, prepare
from pidrone.grader.reports.figures import scenario_figures
from pidrone.grader.results import CheckResult, Grade
from pidrone.grader.sandbox.outcome import Outcome, Status
from pidrone.grader.sandbox.parts import Part, run_parts
from pidrone.grader.sandbox.run import SandboxLimits, warm_up
from pidrone.grader.scenarios import SCENARIOS, Scenario, ScenarioRun, flight
from pidrone.grader.submission import located
from pidrone.services.analytics import Track
from pidrone.services.student import DEFAULT_STUDENT_FILE

# A loop-form filter's scenarios run its loop this fast, so that it sees every range reading
# (about 57 Hz; the shortest gap in the scenarios is 14.9 ms, a tick is 10 ms), as the
# reference filters it is compared with do.
SEE_EVERY_READING_HZ = 100.0


_HX_STATES = [list(x) for x in measurement.MEASUREMENT_STATES]


PURE_TASKS: dict[str, dict[str, Any]] = {
    "transition": {"cases": transition.transition_cases(), "axis_cases": transition.AXIS_CASES},
    "measurement": {"states": [{"x": x} for x in measurement.MEASUREMENT_STATES]},
    "initialization": dict(initialization.FIRST_RANGE),
    "async": {"steps": asynchronous.ASYNC_STEPS, "hx_states": _HX_STATES},
    "loop": {
        "steps": asynchronous.LOOP_STEPS,
        "loop_hz": asynchronous.LOOP_TRACE_HZ,
        "end_utime": asynchronous.LOOP_END_UTIME,
        "hx_states": _HX_STATES,
    },
}


GRADER_FAILED = "The grader failed"  # how a note about the grader's own failure begins


def flight_limits(path: Path, bytes_per_event: int = 200) -> SandboxLimits:
    """The scenario limits, stretched for a long flight: an honest filter replays a minute of
    flight in about a second, and answers with one estimate (under 100 bytes) an input (and,
    for a check-off, an innovation too: ``bytes_per_event``)."""
    events = logged_events(path)
    minutes = (events[-1][0] - events[0][0]) / 60e6 if events else 0.0
    extra_s = 2.0 * max(0.0, minutes)
    return dataclasses.replace(
        SCENARIO_LIMITS,
        wall_s=SCENARIO_LIMITS.wall_s + extra_s,
        cpu_s=SCENARIO_LIMITS.cpu_s + extra_s,
        result_bytes=max(SCENARIO_LIMITS.result_bytes, bytes_per_event * len(events)),
    )


def _student_track(result: dict) -> tuple[Track, tuple[int, ...]]:
    track = Track()
    publish_times = []
    for published, utime, z, _z_dot, var in result.get("states", []):
        track.utime.append(int(utime))
        track.z.append(float(z))
        track.var.append(float(var))
        publish_times.append(int(published))
    return track, tuple(publish_times)


def scenario_parts(
    scenarios: Iterable[Scenario],
    limits: SandboxLimits = SCENARIO_LIMITS,
    loop_hz: float = SEE_EVERY_READING_HZ,
) -> dict[str, Part]:
    """One replay part per scenario, named after it."""
    return {
        sc.name: Part(
            "replay",
            {"events": flight_inputs(sc).sensors, "loop_hz": loop_hz},
            limits,
            rerun=False,
            parallel=True,
        )
        for sc in scenarios
    }


def runs_from(prepared: list[Prepared], outcomes: dict[str, Outcome]) -> list[ScenarioRun]:
    """The student's estimates of each scenario next to its truth and reference filters."""
    runs = []
    for p in prepared:
        outcome = outcomes[p.scenario.name]
        reference = {name: row["rmse"] for name, row in p.collector.summary()["estimators"].items()}
        if not outcome.answered:
            runs.append(
                ScenarioRun(
                    p.scenario,
                    p.collector.truth,
                    Track(),
                    reference,
                    error=explain_failure(outcome),
                )
            )
            continue
        track, publish_times = _student_track(outcome.result)
        error = outcome.result.get("error", "")
        runs.append(
            ScenarioRun(
                p.scenario,
                p.collector.truth,
                track,
                reference,
                error=explain_failure(Outcome(Status.ERROR, None, error)) if error else "",
                log=tuple(outcome.result.get("log", [])),
                publish_utimes=publish_times,
            )
        )
    return runs


def scenario_runs(
    submission: Path,
    scenarios: tuple[Scenario, ...],
    hide: Iterable[Path] = (),
    limits: SandboxLimits = SCENARIO_LIMITS,
    loop_hz: float = SEE_EVERY_READING_HZ,
) -> list[ScenarioRun]:
    """Replay ``scenarios`` through the submission in a sandboxed run of their own."""
    answers = run_parts(submission, scenario_parts(scenarios, limits, loop_hz), hide)
    return runs_from([prepare(s) for s in scenarios], answers)


def grade_submission(submission: Path, options: GradeOptions | None = None) -> Grade:
    """Every check of one submission; never raises for anything the submission does.

    The written part is reported after the scored checks; recorded flights (``options.flights``)
    in a check of their own that is not scored (see :class:`GradeOptions`).
    """
    options = options or GradeOptions()
    started = time.monotonic()
    grade = Grade(submission=str(submission))
    with located(submission) as where:
        if not where.found:
            grade.notes.append(
                f"{DEFAULT_STUDENT_FILE} not found in the submission: nothing to grade."
            )
            grade.checks = all_zero(f"{DEFAULT_STUDENT_FILE} is missing from your repository.")
            grade.execution_time = time.monotonic() - started
            return grade
        if where.how != "repository":
            grade.notes.append(f"Graded {where.source} ({where.how} hand-in).")
        _grade_into(grade, where.folder, options)
        grade.checks.append(check_written(where.folder, options.written_points))
    grade.checks = one_line_per_cause(grade.checks)
    grade.execution_time = time.monotonic() - started
    return grade


def _cause(line: str) -> tuple[str, str]:
    """(scenario prefix, the rest) of a feedback line: the rest names the cause."""
    head, sep, rest = line.partition(": ")
    if sep and head in {s.name for s in SCENARIOS}:
        return head, rest
    return "", line


def one_line_per_cause(results: list[CheckResult]) -> list[CheckResult]:
    """Say each cause once: a line that an earlier check already said is dropped (a check left
    with nothing to say points to the first), and the same line for several scenarios is
    said once with their names joined."""
    first_said: dict[str, str] = {}
    cleaned = []
    for check in results:
        lines: list[str] = []
        prefixes: dict[str, list[str]] = {}
        repeated_from = ""
        for line in check.feedback:
            prefix, cause = _cause(line)
            if cause.startswith("Not graded:"):
                lines.append(cause)  # says itself where its cause is
                prefixes[cause] = []
                continue
            if first_said.get(cause, check.name) != check.name:
                repeated_from = repeated_from or first_said[cause]
                continue
            first_said.setdefault(cause, check.name)
            if cause in prefixes:
                if prefix:
                    prefixes[cause].append(prefix)
                continue
            prefixes[cause] = [prefix] if prefix else []
            lines.append(cause)
        feedback = [f"{', '.join(prefixes[c])}: {c}" if prefixes[c] else c for c in lines]
        if repeated_from and not feedback:
            feedback = [f"Not graded: the same cause as under {repeated_from} above."]
        cleaned.append(dataclasses.replace(check, feedback=feedback))
    return cleaned


def _grade_into(grade: Grade, submission: Path, options: GradeOptions) -> None:
    """The checks of :func:`grade_submission` on a folder laid out as a repository."""
    scenarios, hide = options.scenarios, options.hide
    warm_up(hide)  # the sandbox's imports overlap the flights' simulation below
    try:
        for sc in scenarios:
            flight_inputs(sc)  # before the references' thread starts, which needs them too
        parts = {
            "probe": Part("probe", {}, options.pure_limits),
            **{
                name: Part(name, params, options.pure_limits) for name, params in PURE_TASKS.items()
            },
            # every filter's loop runs fast enough to see every reading (a callback-form
            # filter's loop only sleeps): a loop form is compared with references that fuse
            # every reading
            **scenario_parts(scenarios, options.scenario_limits, SEE_EVERY_READING_HZ),
        }
        # The reference filters replay (when not cached) while the submission runs: the
        # grader only waits on the sandbox meanwhile.
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="references") as pool:
            references = pool.submit(lambda: [prepare(sc) for sc in scenarios])
            answers = run_parts(submission, parts, hide, options.splits, options.part_done)
            prepared = references.result()
        if answers["probe"].status is not Status.OK:
            _not_loaded(grade, submission, explain_failure(answers["probe"]))
            return
        traces = (answers["async"], answers["loop"])
        form = asynchronous.filter_form(*traces)
        noise = asynchronous.measurement_noise(*traces)
        # R is judged once, against the flights' own readings, and quoted by every check
        ir_variance = judgements.flights_ir_variance(
            {n: row["rmse"] for n, row in p.collector.summary()["estimators"].items()}
            for p in prepared
            if p.scenario.name in STEADY
        )
        r_judgement = judgements.judge_noise(
            initialization.filter_r(answers["initialization"], noise), ir_variance
        )
        model = [
            transition.check_transition(answers["transition"]),
            measurement.check_measurement(
                answers["measurement"], used_hx=asynchronous.hx_outputs(*traces)
            ),
        ]
        grade.checks += [
            *model,
            initialization.check_initialization(
                answers["initialization"],
                noise=noise,
                clock_started=asynchronous.first_prediction_timed(*traces),
                predicted_q=asynchronous.first_prediction_q(*traces),
                r_judgement=r_judgement,
            ),
            asynchronous.check_async(*traces, axis_read=_axis_read(answers["transition"])),
        ]
        runs = runs_from(prepared, answers)
        wrong_model = next((c.name for c in model if not c.passed), "")
        whole = whole_filter.check_scenarios(
            runs,
            SEE_EVERY_READING_HZ,
            noise=noise,
            form=form,
            r_judgement=r_judgement,
            explained_by=f"The error named under {wrong_model} above" if wrong_model else "",
            refuses=asynchronous.refuses_stale(answers["loop"]),
        )
        if options.figures:
            drawn = [
                (prepare(run.scenario), run)
                for run in runs
                if run.student.z and (run.scenario.name == "up-down" or not whole.passed)
            ]
            whole.figures += scenario_figures(drawn)
        grade.checks.append(whole)
        if options.flights:
            grade.checks.append(flight_check(submission, options))
    except Exception as exc:  # the grader's own failure must still give an answer
        grader_failed(grade, exc, all_zero)


def grader_failed(grade: Grade, exc: Exception, zero: Callable[[str], list[CheckResult]]) -> None:
    """Say that the grader itself failed (``exc``) and score 0 every check it did not reach
    (``zero``: the assignment's all-zero checks)."""
    grade.notes.append(
        f"{GRADER_FAILED} ({type(exc).__name__}: {exc}); the checks it "
        "did not reach score 0. Please tell the course staff."
    )
    names = {c.name for c in grade.checks}
    grade.checks += [c for c in zero("Not graded: the grader failed.") if c.name not in names]


# The check that a function's code belongs to, for an error that stops the file's import there.
FUNCTION_CHECK = {
    "state_transition_function": rubric.TRANSITION,
    "measurement_function": rubric.MEASUREMENT,
    "__init__": rubric.INITIALIZATION,
    "initialize_ukf": rubric.INITIALIZATION,
    "initialize_ukf_matrices": rubric.INITIALIZATION,
    "initialize_input_time": rubric.INITIALIZATION,
    "ir_data_callback": rubric.ASYNC,
    "imu_data_callback": rubric.ASYNC,
    "update_input_time": rubric.ASYNC,
    "start_loop": rubric.ASYNC,
    "publish_current_state": rubric.SCENARIOS,
}
_LINE = re.compile(r"\.py:(\d+)")
_DEF = re.compile(r"^\s*def\s+(\w+)\s*\(")


def _not_loaded(grade: Grade, folder: Path, reason: str) -> None:
    """A file that cannot be imported: its error is the submission's, said once as a note
    (with its file:line) and in the check whose function holds the line; every other check
    says it was not graded."""
    grade.notes.append(f"Your file could not be loaded: {reason}")
    owner = _owning_check(folder / DEFAULT_STUDENT_FILE, reason)
    grade.checks = [
        dataclasses.replace(
            item.result(),
            feedback=[
                f"Your file could not be loaded: {reason}"
                if item is owner
                else "Not graded: your file could not be loaded (see the note above)."
            ],
        )
        for item in rubric.RUBRIC
    ]


def _owning_check(path: Path, reason: str) -> rubric.RubricItem | None:
    """The rubric item of the handout function whose body holds the line ``reason`` names."""
    found = _LINE.search(reason)
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return None
    if found is None or not 0 < int(found.group(1)) <= len(lines):
        return None
    for line in reversed(lines[: int(found.group(1))]):
        if match := _DEF.match(line):
            return FUNCTION_CHECK.get(match.group(1))
    return None


STEADY = ("hover", "up-down")  # the flights whose readings measure the IR variance


def _axis_read(outcome: Outcome) -> int | None:
    """Which entry of a three-entry u the transition function reads (see judgements)."""
    if not outcome.answered:
        return None
    outputs = outcome.result.get("axis_outputs") or []
    if len(outputs) != len(transition.AXIS_CASES):
        return None
    return judgements.read_axis(outputs, transition.AXIS_CASES)


def flight_check(submission: Path, options: GradeOptions) -> CheckResult:
    """The filter on each recorded flight, each in its own sandbox run with limits for its
    length, reported next to the reference filters on the same flight."""
    runs = []
    for path in options.flights:
        runs += scenario_runs(submission, (flight(path),), options.hide, flight_limits(path))
    check = whole_filter.check_flights(runs)
    if options.figures:
        check.figures += scenario_figures([(prepare(r.scenario), r) for r in runs if r.student.z])
    return check


CHECK_MAX = tuple((item.name, item.points) for item in rubric.RUBRIC)


def all_zero(reason: str) -> list[CheckResult]:
    """Every 2-D check at 0, each saying ``reason``."""
    return [dataclasses.replace(item.result(), feedback=[reason]) for item in rubric.RUBRIC]
