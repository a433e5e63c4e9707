"""Grade one submission: run the student's code in the sandbox, score it in this process.

Every part of a grade (the probe that the file imports and defines the class, the pure
checks, the two traces of the filter's scheduling and the scenario replays) goes to one
sandboxed run, so numpy and FilterPy are imported once a grade. Each part has its own wall
clock and is reported the moment it is done: when one hangs, crashes or exhausts memory, it
alone takes the failure, the earlier ones keep their answers and the later ones run again in a
process of their own (see :func:`run_parts`). A file that cannot even be imported scores 0 at
once. Scenarios, ground truth and the reference filters live here, in the parent.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import multiprocessing
import time
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pidrone.grader import (
    asynchronous,
    initialization,
    measurement,
    rubric,
    scenario_cache,
    schemas,
    transition,
    whole_filter,
)
from pidrone.grader.harness import DRONE
from pidrone.grader.results import CheckResult, Figure, Grade
from pidrone.grader.sandbox import SandboxLimits, run_task, warm_up
from pidrone.grader.scenarios import SCENARIOS, Scenario, ScenarioRun, flight
from pidrone.grader.submission import located
from pidrone.grader.task_outcome import Outcome, explain_failure
from pidrone.grader.written import check_written
from pidrone.interfaces import Keys
from pidrone.interfaces.eventlog import Event, EventLogError, read_events
from pidrone.interfaces.keys import STUDENT_ESTIMATOR, parse
from pidrone.services import simulator
from pidrone.services.analytics import RunCollector, Track
from pidrone.services.ema import EmaConfig
from pidrone.services.student import DEFAULT_STUDENT_FILE
from pidrone.services.tools.report import render_png
from pidrone.services.tools.scenario import EstimatorConfigs, replay_events, simulated_events
from pidrone.services.ukf2d import Ukf2dConfig

# Spelled out rather than taken from the services' defaults: the grades rest on them, so a
# changed default must not move them. They are part of the scenario cache's key.
REFERENCE_CONFIGS = EstimatorConfigs(
    ukf2d=Ukf2dConfig(ir_var=5e-4, accel_var=0.05, ir_throttled=False, imu_throttled=False),
    ema=EmaConfig(alpha=0.2),
)
# A loop-form filter's scenarios run its loop this fast, so that it sees every range reading
# (about 57 Hz; the shortest gap in the scenarios is 14.9 ms, a tick is 10 ms), as the
# reference filters it is compared with do.
SEE_EVERY_READING_HZ = 100.0
_HX_STATES = [list(x) for x in measurement.MEASUREMENT_STATES]
PURE_TASKS: dict[str, dict[str, Any]] = {
    "transition": {"cases": transition.transition_cases()},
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
# Generous for honest code (the reference needs well under 1 s of CPU a part), short for a hang:
# a submission that hangs costs at most the combined run plus one limit per part.
PURE_LIMITS = SandboxLimits(wall_s=6.0, cpu_s=5.0)
SCENARIO_LIMITS = SandboxLimits(wall_s=8.0, cpu_s=6.0)
# The whole of one combined run (each part also has its own wall clock, see run_parts).
COMBINED_WALL_CAP_S = 30.0
STUCK = ("timeout", "cpu")
GRADER_FAILED = "The grader failed"  # how a note about the grader's own failure begins
FIGURE_PROCESSES = 2


@dataclass(frozen=True)
class Prepared:
    """A scenario ready to grade against: what the student sees, and what only we know."""

    scenario: Scenario
    sensor_events: list[list]  # [utime, key, payload hex]: no truth in it
    collector: RunCollector  # truth, raw IR and the reference filters on the same flight


@dataclass(frozen=True)
class FlightInputs:
    """A scenario's flight as the student's filter is fed it, and the reference run on it when
    the on-disk cache already had one (``events`` is then not needed, and None)."""

    sensors: list[list]  # [utime, key, payload hex]: no truth in it
    events: tuple[Event, ...] | None
    collector: RunCollector | None


def _cache_name(scenario: Scenario) -> str | None:
    """The on-disk cache's name for a canned (simulated) flight; None for a recorded one."""
    if scenario.log:
        return None
    return f"{scenario.name}-{scenario.seed}-{scenario.duration:g}-{_code_digest()}"


@functools.cache
def flight_inputs(scenario: Scenario) -> FlightInputs:
    """The scenario's sensor events: from the on-disk cache (with the reference run) for a
    canned flight made by the same code, else simulated or read from its log."""
    name = _cache_name(scenario)
    if name is not None:
        cached = scenario_cache.load(name)
        if cached is not None:
            return FlightInputs(cached[0], None, cached[1])
    keys = Keys(DRONE)
    if scenario.log:
        events = list(logged_events(Path(scenario.log)))
    else:
        events = simulated_events(
            simulator.SimConfig(scenario.profile, scenario.duration, seed=scenario.seed), DRONE
        )
    sensors = [[u, k, p.hex()] for u, k, p in events if k in (keys.range, keys.imu)]
    return FlightInputs(sensors, tuple(events), None)


@functools.cache
def prepare(scenario: Scenario) -> Prepared:
    """The scenario's sensor events and the reference filters on it (replayed, and cached on
    disk, unless :func:`flight_inputs` found them there). Apart from :func:`flight_inputs`
    so that the references can replay while the submission runs."""
    found = flight_inputs(scenario)
    collector = found.collector
    if collector is None:
        assert found.events is not None
        _, collector = replay_events(list(found.events), ["ukf2d", "ema"], REFERENCE_CONFIGS)
        name = _cache_name(scenario)
        if name is not None:
            scenario_cache.store(name, found.sensors, collector)
    return Prepared(scenario, found.sensors, collector)


def clear_caches() -> None:
    """Forget the flights and reference runs of this process (the disk cache stays)."""
    flight_inputs.cache_clear()
    prepare.cache_clear()


@functools.cache
def _code_digest() -> str:
    """What the canned flights and their reference runs are made of, and how they are set."""
    from pidrone.grader import scenarios
    from pidrone.interfaces import codec, eventlog, replay_node
    from pidrone.services import analytics, ema, estimator_base, ukf2d
    from pidrone.services.tools import scenario

    modules = [simulator, ukf2d, ema, estimator_base, scenario, analytics, replay_node, codec]
    modules += [eventlog, scenarios]
    settings = json.dumps(dataclasses.asdict(REFERENCE_CONFIGS), sort_keys=True)
    return scenario_cache.source_digest(modules, extra=settings)


@functools.cache
def logged_events(path: Path) -> tuple[Event, ...]:
    """A log's sensor and truth events on the grader's keys, whichever drone recorded them
    (``EventLogError`` when it cannot be read). Read once a process: the command checks the
    log before grading, and the limits and the scenario are made from the same events."""
    keys = Keys(DRONE)
    ours = {"sensor/range": keys.range, "sensor/imu": keys.imu, "truth/state": keys.truth}
    events = []
    for utime, key, payload in read_events(path):
        parsed = parse(key)
        if parsed is not None and parsed.kind in ours:
            events.append((utime, ours[parsed.kind], payload))
    if not any(key == keys.range for _, key, _ in events):
        raise EventLogError(f"{path} has no range readings (pidrone/<drone>/sensor/range)")
    return tuple(events)


def flight_limits(path: Path) -> SandboxLimits:
    """The scenario limits, stretched for a long flight: an honest filter replays a minute of
    flight in about a second, and answers with one estimate (under 100 bytes) an input."""
    events = logged_events(path)
    minutes = (events[-1][0] - events[0][0]) / 60e6 if events else 0.0
    extra_s = 2.0 * max(0.0, minutes)
    return dataclasses.replace(
        SCENARIO_LIMITS,
        wall_s=SCENARIO_LIMITS.wall_s + extra_s,
        cpu_s=SCENARIO_LIMITS.cpu_s + extra_s,
        result_bytes=max(SCENARIO_LIMITS.result_bytes, 200 * len(events)),
    )


def _outcome(task: str, status: str, result: Any, detail: str) -> Outcome:
    """An outcome whose result has been checked against its task's schema: a malformed one is
    the submission's doing (it runs in the process that answers), graded as ``bad_result``."""
    if status == "ok":
        wrong = schemas.problem(task, result)
        if wrong is not None:
            detail = f"the result of the {task} check has the wrong shape ({wrong})"
            return Outcome(status="bad_result", result=None, detail=detail)
    return Outcome(status=status, result=result, detail=detail)


@dataclass(frozen=True)
class Part:
    """One harness task of a grade, with the limits of its own run (see :func:`run_parts`).
    ``rerun``: whether the parts after it still run when it hangs (for a scenario replay, a
    filter that hangs on one flight hangs on the next: they are not tried)."""

    task: str
    params: dict[str, Any]
    limits: SandboxLimits
    rerun: bool = True


def run_parts(
    submission: Path, parts: dict[str, Part], hide: Iterable[Path] = ()
) -> dict[str, Outcome]:
    """Run several harness tasks in one sandboxed process, each on its own wall clock.

    The child reports each part the moment it is done, so when part k hangs, crashes or runs
    out of memory, the parts before it keep their answers, part k gets the failure (it is the
    one that caused it) and the parts after it run again in a process of their own. A file that
    fails before it is imported fails every part the same way.
    """
    names = list(parts)
    hide = tuple(hide)
    walls = tuple(parts[n].limits.wall_s for n in names)
    cpus = sum(parts[n].limits.cpu_s for n in names)
    first = parts[names[0]].limits
    together = run_task(
        submission,
        "batch",
        {"tasks": [(parts[n].task, parts[n].params) for n in names]},
        dataclasses.replace(
            first,
            wall_s=min(sum(walls), COMBINED_WALL_CAP_S),
            cpu_s=min(cpus, COMBINED_WALL_CAP_S),
            result_bytes=max(parts[n].limits.result_bytes for n in names),
            part_wall_s=walls,
        ),
        hide=hide,
    )
    answers = together.result if together.status == "ok" else together.parts
    if not isinstance(answers, list | tuple):
        answers = ()
    outcomes: dict[str, Outcome] = {}
    for name, answer in zip(names, answers, strict=False):
        if not isinstance(answer, dict):
            answer = {"status": "bad_result", "detail": "a part's answer is not an object"}
        detail = answer.get("detail", "")
        outcomes[name] = _outcome(
            parts[name].task,
            str(answer.get("status", "bad_result")),
            answer.get("result"),
            detail if isinstance(detail, str) else repr(detail)[:200],
        )
    if len(outcomes) == len(names):
        return outcomes
    failed = Outcome(together.status, None, together.detail)
    if not together.loaded:
        return {**outcomes, **dict.fromkeys(names[len(outcomes) :], failed)}
    guilty = names[len(outcomes)]
    outcomes[guilty] = (
        failed
        if together.status != "ok"
        else _outcome(
            parts[guilty].task, "bad_result", None, "the run ended without this part's answer"
        )
    )
    rest = names[len(outcomes) :]
    if together.status in STUCK and not parts[guilty].rerun:
        # the same hang waits in every later part of its kind: not tried again
        skipped = [n for n in rest if not parts[n].rerun]
        outcomes |= dict.fromkeys(skipped, failed)
        rest = [n for n in rest if n not in skipped]
    if rest:
        outcomes |= run_parts(submission, {n: parts[n] for n in rest}, hide)
    return {n: outcomes[n] for n in names}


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
            "replay", {"events": flight_inputs(sc).sensors, "loop_hz": loop_hz}, limits, rerun=False
        )
        for sc in scenarios
    }


def runs_from(prepared: list[Prepared], outcomes: dict[str, Outcome]) -> list[ScenarioRun]:
    """The student's estimates of each scenario next to its truth and reference filters."""
    runs = []
    for p in prepared:
        outcome = outcomes[p.scenario.name]
        reference = {name: row["rmse"] for name, row in p.collector.summary()["estimators"].items()}
        if outcome.status != "ok" or not isinstance(outcome.result, dict):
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
                error=explain_failure(Outcome("error", None, error)) if error else "",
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


_figure_pool: ProcessPoolExecutor | None = None


@contextlib.contextmanager
def drawing_in_processes(workers: int = FIGURE_PROCESSES) -> Iterator[None]:
    """Draw every figure of the grades inside the block in ``workers`` processes.

    matplotlib holds the GIL for a whole drawing, so the threads of a batch drew their figures
    one at a time; processes draw beside each other and beside the sandboxed runs. The pool is
    forked here, before the caller starts its threads, with matplotlib already imported.
    """
    global _figure_pool
    import matplotlib.pyplot  # noqa: F401 - imported once, before the fork

    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"))
    for future in [pool.submit(int) for _ in range(workers)]:
        future.result()  # every worker forked now, while this process has no other thread
    _figure_pool = pool
    try:
        yield
    finally:
        _figure_pool = None
        pool.shutdown(wait=True, cancel_futures=True)


def scenario_figures(pairs: list[tuple[Prepared, ScenarioRun]]) -> list[Figure]:
    """Height Readings and UKF Analysis for the student's filter on each scenario, drawn at
    in the processes of :func:`drawing_in_processes` when there are any, else here."""
    jobs = []
    for prepared, run in pairs:
        collector = RunCollector()
        collector.truth = prepared.collector.truth
        collector.ir_raw = prepared.collector.ir_raw
        collector.estimators["ema"] = prepared.collector.estimators["ema"]
        collector.estimators[STUDENT_ESTIMATOR] = run.student
        title = f"Your filter on the {run.scenario.name} scenario"
        jobs.append((collector, STUDENT_ESTIMATOR, title))
    pool = _figure_pool
    try:
        if pool is None:
            raise BrokenProcessPool("no drawing processes")
        pngs = [future.result() for future in [pool.submit(render_png, *job) for job in jobs]]
    except (OSError, BrokenProcessPool):
        pngs = [render_png(*job) for job in jobs]
    return [
        Figure(
            f"scenario-{run.scenario.name}.png",
            png,
            f"{run.scenario.name}: your estimate with its ±1σ band against ground "
            "truth (top), and its error against ±1σ (bottom).",
        )
        for (_, run), png in zip(pairs, pngs, strict=True)
    ]


def grade_submission(
    submission: Path,
    scenarios: tuple[Scenario, ...] = SCENARIOS,
    figures: bool = True,
    *,
    hide: Iterable[Path] = (),
    pure_limits: SandboxLimits = PURE_LIMITS,
    scenario_limits: SandboxLimits = SCENARIO_LIMITS,
    flights: tuple[Path, ...] = (),
    written_points: float | None = None,
) -> Grade:
    """Every check of one submission; never raises for anything the submission does.

    The written part is reported after the scored checks, at ``written_points`` (default
    ``$PIDRONE_WRITTEN_POINTS``, else 0: reported, not scored).

    ``flights`` are recorded flights (LCM logs, e.g. from ``pidrone log import``) that the
    filter is also run on; they are reported in a check of their own that is not scored.

    ``hide`` is covered in every sandbox run (bubblewrap mode), so that a batch keeps one
    student's code away from the others' repositories. The limits are per part; a test can
    shorten them so that a submission that hangs costs seconds.
    """
    started = time.monotonic()
    grade = Grade(submission=str(submission))
    with located(submission) as where:
        if not where.found:
            grade.notes.append(
                f"{DEFAULT_STUDENT_FILE} not found in the submission: nothing to grade."
            )
            grade.checks = _all_zero(f"{DEFAULT_STUDENT_FILE} is missing from your repository.")
            grade.execution_time = time.monotonic() - started
            return grade
        if where.how != "repository":
            grade.notes.append(f"Graded {where.source} ({where.how} hand-in).")
        _grade_into(
            grade,
            where.folder,
            scenarios,
            figures,
            tuple(hide),
            pure_limits,
            scenario_limits,
            flights,
        )
        grade.checks.append(check_written(where.folder, written_points))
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


def _grade_into(
    grade: Grade,
    submission: Path,
    scenarios: tuple[Scenario, ...],
    figures: bool,
    hide: tuple[Path, ...],
    pure_limits: SandboxLimits,
    scenario_limits: SandboxLimits,
    flights: tuple[Path, ...],
) -> None:
    """The checks of :func:`grade_submission` on a folder laid out as a repository."""
    warm_up(hide)  # the sandbox's imports overlap the flights' simulation below
    try:
        for sc in scenarios:
            flight_inputs(sc)  # before the references' thread starts, which needs them too
        parts = {
            "probe": Part("probe", {}, pure_limits),
            **{name: Part(name, params, pure_limits) for name, params in PURE_TASKS.items()},
            # every filter's loop runs fast enough to see every reading (a callback-form
            # filter's loop only sleeps): a loop form is compared with references that fuse
            # every reading
            **scenario_parts(scenarios, scenario_limits, SEE_EVERY_READING_HZ),
        }
        # The reference filters replay (when not cached) while the submission runs: the
        # grader only waits on the sandbox meanwhile.
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="references") as pool:
            references = pool.submit(lambda: [prepare(sc) for sc in scenarios])
            answers = run_parts(submission, parts, hide)
            prepared = references.result()
        if answers["probe"].status != "ok":
            reason = explain_failure(answers["probe"])
            grade.checks = _all_zero(f"Your file could not be loaded: {reason}")
            return
        traces = (answers["async"], answers["loop"])
        form = asynchronous.filter_form(*traces)
        grade.checks += [
            transition.check_transition(answers["transition"]),
            measurement.check_measurement(
                answers["measurement"], used_hx=asynchronous.hx_outputs(*traces)
            ),
            initialization.check_initialization(
                answers["initialization"],
                noise=asynchronous.measurement_noise(*traces),
                clock_started=asynchronous.first_prediction_timed(*traces),
                predicted_q=asynchronous.first_prediction_q(*traces),
            ),
            asynchronous.check_async(*traces),
        ]
        runs = runs_from(prepared, answers)
        whole = whole_filter.check_scenarios(
            runs, SEE_EVERY_READING_HZ, noise=asynchronous.measurement_noise(*traces), form=form
        )
        if figures:
            drawn = [
                (prepare(run.scenario), run)
                for run in runs
                if run.student.z and (run.scenario.name == "up-down" or not whole.passed)
            ]
            whole.figures += scenario_figures(drawn)
        grade.checks.append(whole)
        if flights:
            grade.checks.append(flight_check(submission, flights, hide, figures))
    except Exception as exc:  # the grader's own failure must still give an answer
        grade.notes.append(
            f"{GRADER_FAILED} ({type(exc).__name__}: {exc}); the checks it "
            "did not reach score 0. Please tell the course staff."
        )
        names = {c.name for c in grade.checks}
        grade.checks += [
            c for c in _all_zero("Not graded: the grader failed.") if c.name not in names
        ]


def flight_check(
    submission: Path, flights: tuple[Path, ...], hide: tuple[Path, ...], figures: bool
) -> CheckResult:
    """The filter on each recorded flight, each in its own sandbox run with limits for its
    length, reported next to the reference filters on the same flight."""
    runs = []
    for path in flights:
        limits = flight_limits(path)
        runs += scenario_runs(submission, (flight(path),), hide, limits)
    check = whole_filter.check_flights(runs)
    if figures:
        check.figures += scenario_figures([(prepare(r.scenario), r) for r in runs if r.student.z])
    return check


CHECK_MAX = tuple((item.name, item.points) for item in rubric.RUBRIC)


def _all_zero(reason: str) -> list[CheckResult]:
    return [dataclasses.replace(item.result(), feedback=[reason]) for item in rubric.RUBRIC]
