"""The figures of a grade: the student's filter on a scenario, drawn to PNG.

Drawn in this process, or, inside :func:`drawing_in_processes` (a batch), in forked worker
processes that draw beside each other and beside the sandboxed runs.
"""

from __future__ import annotations

import contextlib
import multiprocessing
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from pidrone.grader.references import Prepared
from pidrone.grader.results import Figure
from pidrone.grader.scenarios import ScenarioRun
from pidrone.interfaces.keys import STUDENT_ESTIMATOR
from pidrone.services.analytics import RunCollector
from pidrone.services.tools.report import render_png

FIGURE_PROCESSES = 2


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
    """Height Readings and UKF Analysis for the student's filter on each scenario, drawn in
    the processes of :func:`drawing_in_processes` when there are any, else here."""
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
