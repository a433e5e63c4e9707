"""The filters of a check-off on one flight: the student's, replayed in the sandbox, and the
reference and the EMA, replayed here; each as its estimates and its updates' innovations."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from pidrone.grader.grade import flight_limits
from pidrone.grader.references import REFERENCE_CONFIGS, logged_events
from pidrone.grader.sandbox.handout import DRONE
from pidrone.grader.sandbox.outcome import Outcome
from pidrone.grader.sandbox.parts import Part, run_parts
from pidrone.interfaces import Keys, decode, innovation_t, range_t, state_t
from pidrone.interfaces.eventlog import Event
from pidrone.services.tools.scenario import replay_events

KEYS = Keys(DRONE)
# The student's loop runs fast enough to see every reading, as in a grade's scenarios.
LOOP_HZ = 100.0
# Each input answered with an estimate and, for a range reading, an innovation.
BYTES_PER_EVENT = 300


@dataclass
class FilterRun:
    """One filter on the flight: estimates ``(header utime, z, var(z))``, the virtual times it
    published them at, and each update's ``(reading utime, y, S)``."""

    name: str
    states: list[tuple[int, float, float]] = field(default_factory=list)
    published: list[int] = field(default_factory=list)
    innovations: list[tuple[int, float, float]] = field(default_factory=list)
    error: str = ""


@dataclass(frozen=True)
class Flight:
    """A flight: recorded (its events on the grader's keys) or heard live (no events), and its
    raw range readings ``(utime, z)``."""

    path: Path
    events: tuple[Event, ...]
    readings: list[tuple[int, float]]

    @classmethod
    def read(cls, path: Path, without_imu: bool = False) -> Flight:
        """``EventLogError`` when it is no LCM log or has no range readings."""
        events = logged_events(path.resolve())
        if without_imu:
            events = tuple(e for e in events if e[1] != KEYS.imu)
        readings = [
            (msg.header.utime, float(msg.range))
            for _, key, payload in events
            if key == KEYS.range
            for msg in (decode(payload, range_t, key),)
        ]
        return cls(path, events, readings)

    @property
    def sensor_events(self) -> list[list]:
        return [[u, k, p.hex()] for u, k, p in self.events if k in (KEYS.range, KEYS.imu)]

    @property
    def span_us(self) -> tuple[int, int]:
        """First and last time of the flight: its events', or its readings' when heard live."""
        times = [e[0] for e in self.events] or [u for u, _ in self.readings] or [0]
        return times[0], times[-1]


def student_run(submission: Path, flight: Flight, name: str) -> FilterRun:
    """The student's filter over the flight's sensor events, in the sandbox."""
    params = {"events": flight.sensor_events, "loop_hz": LOOP_HZ, "innovations": True}
    part = Part(
        "replay", params, flight_limits(flight.path.resolve(), BYTES_PER_EVENT), rerun=False
    )
    outcome = run_parts(submission, {"flight": part})["flight"]
    return _from_outcome(name, outcome)


def _from_outcome(name: str, outcome: Outcome) -> FilterRun:
    run = FilterRun(name)
    if not outcome.answered:
        run.error = outcome.detail or str(outcome.status)
        return run
    result = outcome.result
    for published, utime, z, _z_dot, var in result.get("states", []):
        run.states.append((int(utime), float(z), float(var)))
        run.published.append(int(published))
    run.innovations = [(int(u), float(y), float(s)) for u, y, s in result.get("innovations", [])]
    run.error = str(result.get("error", ""))
    return run


def reference_runs(flight: Flight, reference: str = "ukf2d") -> tuple[FilterRun, FilterRun]:
    """The reference filter and the EMA over the same events, in virtual time."""
    configs = dataclasses.replace(
        REFERENCE_CONFIGS, ukf2d=dataclasses.replace(REFERENCE_CONFIGS.ukf2d, innovations=True)
    )
    node, _ = replay_events(list(flight.events), [reference, "ema"], configs)
    runs = []
    for name in (reference, "ema"):
        run = FilterRun(name)
        for out in node.outputs_on(KEYS.state(name)):
            msg = decode(out.payload, state_t, out.key)
            if msg.n >= 1 and math.isfinite(msg.mean[0]):
                run.states.append((msg.header.utime, msg.mean[0], msg.covariance[0][0]))
                run.published.append(out.utime)
        for out in node.outputs_on(KEYS.innovation(name)):
            update = decode(out.payload, innovation_t, out.key)
            run.innovations.append(
                (update.header.utime, update.innovation[0], update.innovation_covariance[0][0])
            )
        runs.append(run)
    return runs[0], runs[1]
