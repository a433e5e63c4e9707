"""Truth-free verdicts agree with the truth: on simulated flights, the filters the grader fails
for consistency (R 100x too large or too small, R given as σ, Q zero) fail the check-off's NIS
criterion, and the reference, the correct variants and the real-world-shaped filters pass it
all (they pass the grader too)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from pidrone.grader.checkoff.judge import Criterion, criteria
from pidrone.grader.checkoff.runs import FilterRun, Flight, reference_runs, student_run
from pidrone.interfaces.eventlog import EventLogWriter
from pidrone.services import simulator
from pidrone.services.student import DEFAULT_STUDENT_FILE
from pidrone.services.tools.scenario import simulated_events
from tests.grader import corpus
from tests.grader.realworld import CORRECT as REAL_WORLD
from tests.grader.realworld import HERE as REAL_WORLD_FOLDER

pytestmark = [pytest.mark.heavy, pytest.mark.timeout(900)]

PROFILES = ("hover", "up-down", "step")
INCONSISTENT = [
    *(v for v in corpus.WRONG if v.name in ("r-is-std", "q-zero")),
    corpus.Variant("r-100x-large", ((corpus.R_LINE, "        self.ukf.R = np.array([[0.05]])\n"),)),
    corpus.Variant("r-100x-small", ((corpus.R_LINE, "        self.ukf.R = np.array([[5e-6]])\n"),)),
]


def submissions(root: Path) -> tuple[dict[str, Path], dict[str, Path]]:
    """(consistent, inconsistent) submissions by name, written under ``root``."""
    good = {f"corpus {v.name}": v.write(root / "corpus") for v in corpus.CORRECT}
    for name in REAL_WORLD:
        path = root / "real-world" / name / DEFAULT_STUDENT_FILE
        path.parent.mkdir(parents=True)
        path.write_text((REAL_WORLD_FOLDER / f"{name}.py").read_text())
        good[f"real-world {name}"] = path.parents[1]
    bad = {v.name: v.write(root / "inconsistent") for v in INCONSISTENT}
    return good, bad


@pytest.fixture(scope="module")
def verdicts(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, str], list[Criterion]]:
    root = tmp_path_factory.mktemp("agreement")
    flights = {}
    for profile in PROFILES:
        path = root / f"{profile}.lcmlog"
        with EventLogWriter(path) as log:
            for event in simulated_events(simulator.SimConfig(profile, 20.0, seed=3), "sim"):
                log.write(*event)
        flights[profile] = Flight.read(path)
    references: dict[str, FilterRun] = {p: reference_runs(f)[0] for p, f in flights.items()}
    good, bad = submissions(root)
    jobs = [(name, folder, p) for name, folder in {**good, **bad}.items() for p in PROFILES]

    def judge(job: tuple[str, Path, str]) -> list[Criterion]:
        name, folder, profile = job
        run = student_run(folder, flights[profile], name)
        return criteria(run, references[profile], flights[profile])

    with ThreadPoolExecutor(max_workers=2) as pool:
        judged = list(pool.map(judge, jobs))
    return {(name, profile): c for (name, _, profile), c in zip(jobs, judged, strict=True)}


def test_consistent_filters_pass_every_criterion(verdicts: dict) -> None:
    failed = {
        key: [c.name for c in judged if not c.passed]
        for key, judged in verdicts.items()
        if not key[0].startswith(tuple(v.name for v in INCONSISTENT))
    }
    assert len(failed) >= 3 * 10 and not any(failed.values()), failed


@pytest.mark.parametrize("name", [v.name for v in INCONSISTENT])
def test_inconsistent_filters_fail_on_their_nis(name: str, verdicts: dict) -> None:
    for profile in PROFILES:
        nis_mean = next(c for c in verdicts[(name, profile)] if c.name == "NIS mean")
        assert not nis_mean.passed, (name, profile, nis_mean)
