"""``pidrone grade prepare``: simulate the canned flights (the 2-D filter's and the 7-D one's)
and replay the reference filters on them once, into the on-disk scenario cache, so that no
grade has to.

    pidrone grade prepare                      # into $PIDRONE_CACHE, else ~/.cache/pidrone
    PIDRONE_CACHE=/autograder/cache pidrone grade prepare

The first ``pidrone grade`` on a machine does this work itself (about 2 s of CPU, the same
result every time); an image that many grades start from does it once when it is built. The
Gradescope bundle's ``setup.sh`` runs it, and its ``run_autograder`` grades with that cache.
A cache made by other code (another grader version) is never used: the files are named by a
hash of that code, so ``prepare`` after an upgrade writes new ones.
"""

from __future__ import annotations

import argparse
import time

from rich.console import Console

from pidrone.grader import references, scenario_cache
from pidrone.grader.assignments import ukf7d
from pidrone.grader.assignments.ukf7d import SCENARIOS_7D
from pidrone.grader.scenarios import SCENARIOS


def prepare_main(args: argparse.Namespace) -> int:
    # The reference filters' own lines (a restart after the IR dropout) are no news here.
    with references.quiet_replay():
        return _prepare()


def _prepare() -> int:
    console = Console(stderr=True)
    folder = scenario_cache.cache_dir()
    failed = []
    for scenario in SCENARIOS:
        started = time.monotonic()
        name = references.cache_name(scenario)
        already = name is not None and scenario_cache.load(name) is not None
        references.prepare(scenario)
        if name is None or scenario_cache.load(name) is None:
            failed.append(scenario.name)
            console.print(f"[red]not cached:[/] {scenario.name} (is {folder} writable?)")
            continue
        how = "already there" if already else f"made in {time.monotonic() - started:.1f} s"
        console.print(f"{scenario.name:<22} {how}")
    for scenario in SCENARIOS_7D:
        started = time.monotonic()
        name = ukf7d.cache_name_7d(scenario)
        already = scenario_cache.load_json(name) is not None
        ukf7d.flight_7d(scenario)
        if scenario_cache.load_json(name) is None:
            failed.append(scenario.name)
            console.print(f"[red]not cached:[/] 7-D {scenario.name} (is {folder} writable?)")
            continue
        how = "already there" if already else f"made in {time.monotonic() - started:.1f} s"
        console.print(f"{'7-D ' + scenario.name:<22} {how}")
    if failed:
        total = len(SCENARIOS) + len(SCENARIOS_7D)
        console.print(f"[red]error:[/] {len(failed)} of {total} scenarios not cached")
        return 1
    console.print(f"scenario cache: {folder}")
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """No options: the cache folder is ``$PIDRONE_CACHE`` (default ``~/.cache/pidrone``)."""
