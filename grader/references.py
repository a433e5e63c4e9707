"""The flights a grade replays and the reference filters on them.

Canned flights are simulated (recorded ones read from their logs) on the grader's drone keys;
the student's filter is fed their sensor events (:func:`flight_inputs`), the reference filters,
set up as :data:`REFERENCE_CONFIGS` says, are replayed over the same events (:func:`prepare`).
Both are deterministic, so they are kept in memory for the process and on disk between
processes (:mod:`pidrone.grader.scenario_cache`), under a key that changes with their code.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import logging
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from pidrone.grader import scenario_cache
from pidrone.grader.sandbox.handout import DRONE
from pidrone.grader.scenarios import Scenario
from pidrone.interfaces import Keys
from pidrone.interfaces.eventlog import Event, EventLogError, read_events
from pidrone.interfaces.keys import Kind, parse
from pidrone.services import simulator
from pidrone.services.analytics import RunCollector
from pidrone.services.ema import EmaConfig
from pidrone.services.tools.scenario import EstimatorConfigs, replay_events, simulated_events
from pidrone.services.ukf2d import Ukf2dConfig

# Spelled out rather than taken from the services' defaults: the grades rest on them, so a
# changed default must not move them. They are part of the scenario cache's key.
REFERENCE_CONFIGS = EstimatorConfigs(
    ukf2d=Ukf2dConfig(
        ir_var=5e-4, accel_var=0.05, ir_throttled=False, imu_throttled=False, innovations=False
    ),
    ema=EmaConfig(alpha=0.2),
)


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


def cache_name(scenario: Scenario) -> str | None:
    """The on-disk cache's name for a canned (simulated) flight; None for a recorded one."""
    if scenario.log:
        return None
    return f"{scenario.name}-{scenario.seed}-{scenario.duration:g}-{_code_digest()}"


@functools.cache
def flight_inputs(scenario: Scenario) -> FlightInputs:
    """The scenario's sensor events: from the on-disk cache (with the reference run) for a
    canned flight made by the same code, else simulated or read from its log."""
    name = cache_name(scenario)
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
        with quiet_replay():
            _, collector = replay_events(list(found.events), ["ukf2d", "ema"], REFERENCE_CONFIGS)
        name = cache_name(scenario)
        if name is not None:
            scenario_cache.store(name, found.sensors, collector)
    return Prepared(scenario, found.sensors, collector)


@contextlib.contextmanager
def quiet_replay() -> Iterator[None]:
    """Keep the reference filters' own lines below ERROR (ukf2d starting over after the IR
    dropout flight's gap, as it should) off a grade's output, from this thread only: what
    the grader says meanwhile on its other threads still shows."""
    thread = threading.get_ident()

    def keep(record: logging.LogRecord) -> bool:
        return record.thread != thread or record.levelno >= logging.ERROR

    logger = logging.getLogger("pidrone")
    # lastResort prints where no handler is set up (``pidrone grade`` sets none)
    handlers = [*logger.handlers, *logging.getLogger().handlers, logging.lastResort]
    for handler in handlers:
        if handler is not None:
            handler.addFilter(keep)
    try:
        yield
    finally:
        for handler in handlers:
            if handler is not None:
                handler.removeFilter(keep)


def clear_caches() -> None:
    """Forget the flights and reference runs of this process (the disk cache stays)."""
    flight_inputs.cache_clear()
    prepare.cache_clear()


@functools.cache
def _code_digest() -> str:
    """What the canned flights and their reference runs are made of, and how they are set."""
    from pidrone.grader import scenarios
    from pidrone.interfaces import codec, eventlog, replay_node, states
    from pidrone.services import analytics, ema, estimator_base, heights, planar, ukf2d
    from pidrone.services.tools import scenario

    modules = [simulator, ukf2d, ema, estimator_base, scenario, analytics, replay_node, codec]
    # heights holds the 2-D profiles, planar their minimum-jerk moves; states says where z is
    modules += [eventlog, scenarios, heights, planar, states]
    settings = json.dumps(dataclasses.asdict(REFERENCE_CONFIGS), sort_keys=True)
    return scenario_cache.source_digest(modules, extra=settings)


@functools.cache
def logged_events(path: Path) -> tuple[Event, ...]:
    """A log's sensor and truth events on the grader's keys, whichever drone recorded them
    (``EventLogError`` when it cannot be read). Read once a process: the command checks the
    log before grading, and the limits and the scenario are made from the same events."""
    keys = Keys(DRONE)
    ours: dict[str, str] = {Kind.RANGE: keys.range, Kind.IMU: keys.imu, Kind.TRUTH: keys.truth}
    events = []
    for utime, key, payload in read_events(path):
        parsed = parse(key)
        if parsed is not None and parsed.kind in ours:
            events.append((utime, ours[parsed.kind], payload))
    if not any(key == keys.range for _, key, _ in events):
        raise EventLogError(f"{path} has no range readings (pidrone/<drone>/sensor/range)")
    return tuple(events)
