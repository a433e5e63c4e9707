"""A pytest plugin: the CPU each test cost, its own process's and its subprocesses' (the ones
it waited for), and the 15 costliest at the end, beside pytest's slowest durations. On two
cores the suite is bound by CPU, not by waiting, so this is the list to shorten.

A module's fixtures count in the first test that uses them; a grader zygote's children are
counted when the zygote exits, in whichever test that is."""

from __future__ import annotations

import json
import os
import resource
from collections.abc import Generator

import pytest

SHOWN = 15
# A file to write every test's CPU to (JSON, costliest first), for finding what to shorten.
ALL_COSTS_ENV = "PIDRONE_CPU_REPORT"
_STARTED = pytest.StashKey[float]()
_costs: list[tuple[float, str]] = []


def _cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_setup(item: pytest.Item) -> Generator[None, None, None]:
    item.stash[_STARTED] = _cpu_s()
    yield


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Generator[None, pytest.TestReport, None]:
    outcome = yield
    if call.when == "teardown" and _STARTED in item.stash:
        report = outcome.get_result()
        report.user_properties.append(("cpu_s", _cpu_s() - item.stash[_STARTED]))


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    # in the controller too, under xdist: the workers' reports carry user_properties
    for name, value in report.user_properties:
        if name == "cpu_s" and report.when == "teardown":
            _costs.append((float(value), report.nodeid))


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    if not _costs:
        return
    total = sum(cpu for cpu, _ in _costs)
    if path := os.environ.get(ALL_COSTS_ENV):
        with open(path, "w") as f:
            json.dump(sorted(_costs, reverse=True), f, indent=0)
    terminalreporter.write_sep("=", f"costliest {SHOWN} in CPU (of {total:.0f} s in all)")
    for cpu, nodeid in sorted(_costs, reverse=True)[:SHOWN]:
        terminalreporter.write_line(f"{cpu:6.1f}s cpu  {nodeid}")
