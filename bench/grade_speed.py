"""Grading speed: one submission, and a classroom of 40 graded 2 at a time.

One submission is the reference solution graded as ``pidrone grade`` grades it
(``grade_submission`` with figures): one sandboxed run (the pure checks, the two traces of the
filter's scheduling and the four scenario replays), the checks and one figure. It is timed
twice, best of ``--repeats``: *cold*, as in the first ``pidrone grade`` process on a machine:
the scenario caches emptied, in memory and on disk (the flights are simulated and the reference
filters replayed on them), and no warm zygote (grader/sandbox/zygote.py), so the sandbox's
interpreter starts and imports numpy and FilterPy; *prepared*, the first grade of an image
whose cache ``pidrone grade prepare`` filled (each Gradescope submission: a fresh process, no
zygote, the cache ``setup.sh`` made); and *warm*, with both in place (every grade of a batch
after the first). **Baseline:** the bare replay of the same four
scenarios through the reference estimator, ``replay_events(events, ["ukf2d"], ...)`` on flights
simulated beforehand, in this process and in this run: the filter's own work, so the ratio is
what the sandbox (process start, imports, the copy of the submission), the checks and the
report add to it.

The same two firsts are timed as people meet them, **a fresh ``pidrone grade`` process** (the
console script, its output discarded): *command, cold* with an empty cache (``pidrone grade``
on a TA's machine the first time), *command, prepared* with the cache ``grade prepare`` filled
(a Gradescope submission: ``run_autograder`` runs exactly this). **Baseline:** a fresh
interpreter that imports the pipeline, simulates the four flights and replays them through the
reference estimator: the least a process that replays the scenarios costs from its start.

The batch is a classroom of 40 hand-ins as git repositories, graded by ``run_batch`` on 2
jobs (clones, grades, reports, gradebook and summary): in turn, the 8 real-world-shaped filters
of ``tests/grader/realworld/`` (the handout's loop form, the original course's code, a ROS 2
port, lists, column vectors, ...; read as files, nothing of the tests is imported), the
reference solution and the bare stencil. **Baseline:** 40 warm grades of the reference on one
core each (``split_runs=False``: a batch with a student per core does not split its runs) divided
by the 2 jobs, the batch if it scaled perfectly and cost nothing besides grading. A hand-in
that fails a check costs more than the reference (more figures; a part that fails in the
combined run is run again alone), so the ratio includes that.

The 7-D reference solution is graded as ``pidrone grade --assignment ukf7d`` grades it
(``grade_7d``), *first* (the cache empty: its flights simulated and the reference ukf7d
replayed on them, the zygote warm) and *warm* (both kept). **Baseline:** the 2-D reference's
warm grade of this run. Goal: a 7-D grade at most 2x a 2-D one.

Times are wall clock: what a person waits for, and most of a grade is spent in child
processes. Targets: one submission <= 10 s, 40 submissions <= 3 min.

    .venv/bin/python bench/grade_speed.py [--repeats 3] [--batch 40] [--jobs 2]
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import benchlib
from benchlib import Figure

from pidrone.grader import grade, references, scenario_cache, scenarios
from pidrone.grader.assignments import ukf7d
from pidrone.grader.classroom import batch, handin, roster
from pidrone.grader.options import GradeOptions
from pidrone.grader.sandbox import zygote
from pidrone.grader.sandbox.handout import DRONE
from pidrone.interfaces.eventlog import Event
from pidrone.services import simulator
from pidrone.services.student import DEFAULT_STUDENT_FILE, STUDENT_FILE_7D
from pidrone.services.tools import classroom
from pidrone.services.tools.scenario import replay_events, simulated_events

ONE_TARGET_S = 10.0
BATCH_TARGET_S = 180.0
ONE_CORE = GradeOptions(split_runs=False)  # as a batch with a student per core grades
T = TypeVar("T")


@dataclass
class Result:
    bare_s: float  # the four scenarios replayed through ukf2d, best of the repeats
    cold_s: float  # one grade with the scenario cache cleared, best of the repeats
    prepared_s: float  # one grade with the disk cache filled, nothing in memory, no zygote
    warm_s: float  # one grade with it filled, best of the repeats
    warm_one_core_s: float  # the same, its run not split (as a batch of 2 jobs grades)
    fresh_bare_s: float  # a fresh interpreter simulating and replaying the four scenarios
    command_cold_s: float  # `pidrone grade` in a fresh process, the cache empty
    command_prepared_s: float  # `pidrone grade` in a fresh process, the cache prepared
    first_7d_s: float  # the 7-D reference graded, its flights made for it, the zygote warm
    warm_7d_s: float  # the same with its flights kept
    score_7d: float
    score: float
    batch_size: int
    jobs: int
    batch_s: float
    graded: int
    full_marks: int

    @property
    def ideal_batch_s(self) -> float:
        return self.batch_size * self.warm_one_core_s / self.jobs

    @property
    def figures(self) -> list[Figure]:
        def met(value: float, target: float) -> str:
            return f"target <= {target:g} s {'met' if value <= target else 'NOT met'}"

        return [
            Figure(
                "grade the reference, cold",
                self.cold_s,
                self.bare_s,
                "s",
                "bare replay of the 4 scenarios",
                met(self.cold_s, ONE_TARGET_S),
            ),
            Figure(
                "grade the reference, first of a prepared image",
                self.prepared_s,
                self.bare_s,
                "s",
                "bare replay of the 4 scenarios",
                f"a Gradescope submission; {met(self.prepared_s, ONE_TARGET_S)}",
            ),
            Figure(
                "pidrone grade, a fresh process, cold",
                self.command_cold_s,
                self.fresh_bare_s,
                "s",
                "a fresh process replaying the 4 scenarios",
                f"the cache empty; {met(self.command_cold_s, ONE_TARGET_S)}",
            ),
            Figure(
                "pidrone grade, a fresh process, prepared image",
                self.command_prepared_s,
                self.fresh_bare_s,
                "s",
                "a fresh process replaying the 4 scenarios",
                f"a Gradescope submission; {met(self.command_prepared_s, ONE_TARGET_S)}",
            ),
            Figure(
                "grade the reference, warm",
                self.warm_s,
                self.bare_s,
                "s",
                "bare replay of the 4 scenarios",
                met(self.warm_s, ONE_TARGET_S),
            ),
            Figure(
                "grade the reference, warm, its run not split",
                self.warm_one_core_s,
                self.bare_s,
                "s",
                "bare replay of the 4 scenarios",
                "one core, as a batch with a student per core grades",
            ),
            Figure(
                "grade the 7-D reference, first",
                self.first_7d_s,
                self.warm_s,
                "s",
                "the 2-D reference's warm grade",
                "its flights simulated and ukf7d replayed on them first",
            ),
            Figure(
                "grade the 7-D reference, warm",
                self.warm_7d_s,
                self.warm_s,
                "s",
                "the 2-D reference's warm grade",
                f"goal <= 2x {'met' if self.warm_7d_s <= 2 * self.warm_s else 'NOT met'}",
            ),
            Figure(
                f"batch of {self.batch_size} on {self.jobs} jobs",
                self.batch_s,
                self.ideal_batch_s,
                "s",
                f"{self.batch_size} warm grades on one core / {self.jobs}",
                f"{self.batch_s / self.batch_size:.2f} s a submission; "
                f"{met(self.batch_s, BATCH_TARGET_S)}",
            ),
        ]

    def lines(self) -> list[str]:
        rows = [
            (
                f"bare replay of {len(scenarios.SCENARIOS)} scenarios (ukf2d)",
                f"{self.bare_s:.3f} s",
            ),
            ("grade the reference, cold (cache cleared)", f"{self.cold_s:.2f} s"),
            ("grade the reference, first of a prepared image", f"{self.prepared_s:.2f} s"),
            ("grade the reference, warm (cache filled)", f"{self.warm_s:.2f} s"),
            ("the same, its run not split (one core)", f"{self.warm_one_core_s:.2f} s"),
            ("a fresh process replaying the 4 scenarios", f"{self.fresh_bare_s:.2f} s"),
            ("pidrone grade, a fresh process, cold", f"{self.command_cold_s:.2f} s"),
            ("pidrone grade, a fresh process, prepared", f"{self.command_prepared_s:.2f} s"),
            ("grade the 7-D reference, first", f"{self.first_7d_s:.2f} s"),
            ("grade the 7-D reference, warm", f"{self.warm_7d_s:.2f} s"),
            (f"batch of {self.batch_size} on {self.jobs} jobs", f"{self.batch_s:.1f} s"),
        ]
        out = [
            f"## grade_speed: the reference (score {self.score:g}; the 7-D one "
            f"{self.score_7d:g}), then {self.batch_size} "
            f"classroom hand-ins on {self.jobs} jobs ({self.graded} graded, "
            f"{self.full_marks} at full marks)",
            *[f"  {label:<50}{value}" for label, value in rows],
        ]
        out += [f"  {f.line()}" for f in self.figures]
        return out


def timed(fn: Callable[[], T]) -> tuple[float, T]:
    """(wall seconds, result) of one call."""
    t0 = time.perf_counter()
    result = fn()
    return time.perf_counter() - t0, result


def bare_replay(flights: list[list[Event]]) -> None:
    for events in flights:
        replay_events(events, ["ukf2d"], references.REFERENCE_CONFIGS)


FRESH_BARE_REPLAY = """
from pidrone.grader import references, scenarios
from pidrone.grader.sandbox.handout import DRONE
from pidrone.services import simulator
from pidrone.services.tools.scenario import replay_events, simulated_events
for s in scenarios.SCENARIOS:
    events = simulated_events(simulator.SimConfig(s.profile, s.duration, seed=s.seed), DRONE)
    replay_events(events, ["ukf2d"], references.REFERENCE_CONFIGS)
"""


def fresh_process(argv: list[str], cache: Path) -> float:
    """Wall seconds of ``argv`` run to its end, with ``cache`` as the scenario cache."""
    env = {**os.environ, scenario_cache.CACHE_ENV: str(cache), "PYTHONWARNINGS": "ignore"}
    t0 = time.perf_counter()
    subprocess.run(argv, env=env, capture_output=True, timeout=300, check=True)
    return time.perf_counter() - t0


# Submissions as students write them: data files of the grader's tests, read, never imported.
REALWORLD = benchlib.ROOT / "tests" / "grader" / "realworld"


def classroom_repos(root: Path, count: int) -> Path:
    """``count`` hand-ins, one git repo each: the real-world shapes, the reference solution
    and the bare stencil, in turn."""
    shapes = sorted(p for p in REALWORLD.glob("*.py") if p.name != "__init__.py")
    kinds = [*(p.stem for p in shapes), "reference", "stencil"]
    repos = root / "repos"
    repos.mkdir()
    env = {
        **os.environ,
        "GIT_CONFIG_GLOBAL": os.devnull,
        "GIT_CONFIG_NOSYSTEM": "1",
        "GIT_AUTHOR_NAME": "bench",
        "GIT_AUTHOR_EMAIL": "bench@example.invalid",
        "GIT_COMMITTER_NAME": "bench",
        "GIT_COMMITTER_EMAIL": "bench@example.invalid",
    }
    for i in range(count):
        kind = kinds[i % len(kinds)]
        repo = repos / f"{i:02d}-{kind}"
        if kind == "reference":
            classroom.write_solution(repo)
        elif kind == "stencil":
            shutil.copytree(benchlib.ROOT / "stencil", repo)
        else:
            (repo / DEFAULT_STUDENT_FILE).parent.mkdir(parents=True)
            shutil.copyfile(REALWORLD / f"{kind}.py", repo / DEFAULT_STUDENT_FILE)
        for cmd in (
            ["git", "init", "--quiet", "--initial-branch=main"],
            ["git", "add", "--all"],
            ["git", "commit", "--quiet", "-m", kind],
        ):
            subprocess.run(cmd, cwd=repo, env=env, capture_output=True, timeout=30, check=True)
    return repos


def run(repeats: int = 3, batch_size: int = 40, jobs: int = 2) -> Result:
    """Time the bare replay and the cold and warm grade interleaved (best of ``repeats``),
    then one batch. The reference filter's warnings on the IR dropout flight are kept off
    the output."""
    logger = logging.getLogger("pidrone")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        return _run(repeats, batch_size, jobs)
    finally:
        logger.setLevel(level)


def _run(repeats: int, batch_size: int, jobs: int) -> Result:
    flights = [
        simulated_events(simulator.SimConfig(s.profile, s.duration, seed=s.seed), DRONE)
        for s in scenarios.SCENARIOS
    ]
    with tempfile.TemporaryDirectory(prefix="pidrone-grade-speed-") as scratch:
        root = Path(scratch)
        reference = classroom.write_solution(root / "reference")
        bare, cold, prepared, warm, one_core = [], [], [], [], []
        score = 0.0
        for repeat in range(repeats):
            bare.append(timed(lambda: bare_replay(flights))[0])
            references.clear_caches()
            zygote.shutdown()
            os.environ[scenario_cache.CACHE_ENV] = str(root / f"cache-{repeat}")  # empty
            wall, graded = timed(lambda: grade.grade_submission(reference))
            cold.append(wall)
            score = graded.score
            references.clear_caches()  # what the disk holds stays: as after `grade prepare`
            zygote.shutdown()
            prepared.append(timed(lambda: grade.grade_submission(reference))[0])
            warm.append(timed(lambda: grade.grade_submission(reference))[0])
            one_core.append(timed(lambda: grade.grade_submission(reference, ONE_CORE))[0])
        solution_7d = root / "reference-7d"
        (solution_7d / STUDENT_FILE_7D).parent.mkdir(parents=True)
        source_7d = benchlib.ROOT / "solutions" / STUDENT_FILE_7D
        shutil.copyfile(source_7d, solution_7d / STUDENT_FILE_7D)
        first_7d, warm_7d = [], []
        score_7d = 0.0
        for repeat in range(repeats):
            ukf7d.flight_7d.cache_clear()
            os.environ[scenario_cache.CACHE_ENV] = str(root / f"cache-7d-{repeat}")  # empty
            first_7d.append(timed(lambda: ukf7d.grade_7d(solution_7d))[0])
            wall, graded_7d = timed(lambda: ukf7d.grade_7d(solution_7d))
            warm_7d.append(wall)
            score_7d = graded_7d.score
        fresh_bare, command_cold, command_prepared = [], [], []
        # the 2-D part alone: the reference folder holds both parts' solutions, and the baseline
        # replays the 2-D flights
        command = [*benchlib.pidrone_argv(), "grade", str(reference), "--assignment", "ukf2d"]
        for repeat in range(repeats):
            cache = root / f"command-cache-{repeat}"
            fresh_bare.append(fresh_process([benchlib.PYTHON, "-c", FRESH_BARE_REPLAY], cache))
            command_cold.append(fresh_process(command, cache))
            command_prepared.append(fresh_process(command, cache))
        repos = classroom_repos(root, batch_size)
        entries = roster.entries_from_repos_dir(repos)
        config = handin.BatchConfig(out=root / "out", jobs=jobs, hide=roster.local_folders(entries))
        batch_s, rows = timed(lambda: batch.run_batch(entries, config, progress=False))
    return Result(
        bare_s=min(bare),
        cold_s=min(cold),
        prepared_s=min(prepared),
        warm_s=min(warm),
        warm_one_core_s=min(one_core),
        fresh_bare_s=min(fresh_bare),
        command_cold_s=min(command_cold),
        command_prepared_s=min(command_prepared),
        first_7d_s=min(first_7d),
        warm_7d_s=min(warm_7d),
        score_7d=score_7d,
        score=score,
        batch_size=batch_size,
        jobs=jobs,
        batch_s=batch_s,
        graded=sum(1 for r in rows if r.status == "graded"),
        full_marks=sum(1 for r in rows if r.score is not None and r.score == r.max_score),
    )


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=3, help="best of this many single grades")
    parser.add_argument("--batch", type=int, default=40, help="submissions in the batch")
    parser.add_argument("--jobs", type=int, default=2, help="batch jobs")
    args = parser.parse_args()
    print("\n".join(run(args.repeats, args.batch, args.jobs).lines()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
