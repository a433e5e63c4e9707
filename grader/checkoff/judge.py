"""The check-off's criteria: what a flight says of a filter without ground truth.

Consistency from the filter's own innovations (``consistency``), agreement with the reference
filter run on the same readings, and liveness: it publishes, keeps up to the end, stays near
the readings and moves when they do. Each criterion is a value, its bound and a verdict, and
says in one sentence what a failed one means.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import asdict, dataclass

import numpy as np

from pidrone.grader.checkoff.consistency import NisSummary, nis_values, summarize
from pidrone.grader.checkoff.runs import FilterRun, Flight

# Agreement with the reference: within twice the IR's own noise (σ about 22 mm on the course's
# sensor and in the simulator) on average, and the reference inside the student's ±2σ on most
# estimates (a consistent ±2σ holds a consistent neighbour's estimate nearly always).
RMSE_BOUND_M = 0.05
REFERENCE_INSIDE_2SIGMA = 0.90
MIN_RATE_HZ = 10.0  # the handout's loop runs at 30 Hz; a callback filter publishes faster
MAX_AGE_S = 1.0  # the newest estimate at the flight's end
MAX_OFF_READINGS_M = 1.0  # farther from every reading of the last second: diverged
MAX_FROZEN_S = 1.0  # the same altitude published this long while readings change


@dataclass(frozen=True)
class Criterion:
    """One criterion: ``value`` against ``bound`` (a number, or ``[low, high]``) as
    ``comparison`` says (``within``, ``at_least``, ``at_most``)."""

    name: str
    value: float | None
    bound: float | list[float]
    comparison: str
    passed: bool
    says: str

    def as_json(self) -> dict:
        data = asdict(self)
        if data["value"] is not None and not math.isfinite(data["value"]):
            data["value"] = None  # JSON has no NaN
        return data


def _at_most(name: str, value: float | None, bound: float, says: str) -> Criterion:
    ok = value is not None and math.isfinite(value) and value <= bound
    return Criterion(name, value, bound, "at_most", ok, says)


def _at_least(name: str, value: float | None, bound: float, says: str) -> Criterion:
    ok = value is not None and math.isfinite(value) and value >= bound
    return Criterion(name, value, bound, "at_least", ok, says)


def nis_of(run: FilterRun) -> NisSummary:
    return summarize(
        nis_values([y for _, y, _ in run.innovations], [s for _, _, s in run.innovations])
    )


def consistency(run: FilterRun) -> list[Criterion]:
    nis = nis_of(run)
    low, high = nis.band
    mean_ok = nis.count > 0 and nis.mean_inside
    if nis.count and nis.mean > high:
        cause = "R or Q is too small for this flight: the filter is surer than it should be"
    else:
        cause = (
            "R (or Q) is larger than this flight's noise: measure R on this drone's sensor "
            "(ir_sample_variance_calculation.py) and use that"
        )
    return [
        Criterion(
            "NIS mean",
            nis.mean,
            [low, high],
            "within",
            mean_ok,
            f"Your innovations do not match the variance S your filter gives them "
            f"({nis.verdict}): {cause}."
            if nis.count
            else "Your filter made no update that could be watched (no self.ukf.update).",
        ),
        _at_least(
            "NIS inside the 95 % bound",
            nis.share_inside if nis.count else None,
            nis.least_share if nis.count else 0.95,
            "Too many single innovations fall outside what S allows: at those moments the "
            "filter is more sure than it should be.",
        ),
    ]


def agreement(student: FilterRun, reference: FilterRun) -> list[Criterion]:
    """The student's latest estimate at each of the reference's, compared with it."""
    times = [s[0] for s in student.states]
    pairs = []
    for utime, z_ref, _ in reference.states:
        i = bisect.bisect_right(times, utime) - 1
        if i >= 0:
            pairs.append((z_ref, student.states[i][1], student.states[i][2]))
    if pairs:
        diff = np.array([z - z_ref for z_ref, z, _ in pairs])
        rmse = float(np.sqrt(np.mean(diff**2)))
        sigma = np.sqrt(np.maximum([var for _, _, var in pairs], 0.0))
        inside = float(np.mean(np.abs(diff) <= 2.0 * sigma))
    else:
        rmse, inside = math.nan, math.nan
    return [
        _at_most(
            f"RMSE against {reference.name} (m)",
            rmse,
            RMSE_BOUND_M,
            f"Your estimate wanders from {reference.name}'s on the same readings by more than "
            "twice the IR's noise.",
        ),
        _at_least(
            f"{reference.name} inside your ±2σ",
            inside,
            REFERENCE_INSIDE_2SIGMA,
            f"{reference.name}'s estimate is often outside your ±2σ: your σ is too small for "
            "how far you are from it.",
        ),
    ]


def liveness(student: FilterRun, flight: Flight) -> list[Criterion]:
    start, end = flight.span_us
    span_s = max((end - start) / 1e6, 1e-9)
    rate = len(student.states) / span_s
    age = (end - student.published[-1]) / 1e6 if student.published else math.inf
    return [
        _at_least(
            "publication rate (Hz)",
            rate,
            MIN_RATE_HZ,
            "Your filter publishes too rarely (does start_loop() publish every tick?).",
        ),
        _at_most(
            "age of the newest estimate (s)",
            age,
            MAX_AGE_S,
            "Your filter stopped publishing before the flight ended.",
        ),
        _at_most(
            "farthest from the readings (m)",
            _farthest_from_readings(student, flight),
            MAX_OFF_READINGS_M,
            "Your estimate left the readings behind (diverged).",
        ),
        _at_most(
            "longest frozen altitude (s)",
            _longest_frozen(student, flight),
            MAX_FROZEN_S,
            "Your altitude stood still while the readings moved (is update() ever called?).",
        ),
    ]


def _farthest_from_readings(run: FilterRun, flight: Flight) -> float:
    """The largest distance of an estimate from the nearest reading of the second before it."""
    if not run.states or not flight.readings:
        return math.inf
    times = [u for u, _ in flight.readings]
    worst = 0.0
    for utime, z, _ in run.states:
        hi = bisect.bisect_right(times, utime)
        lo = bisect.bisect_left(times, utime - 1_000_000)
        near = [value for _, value in flight.readings[lo:hi]]
        if near and math.isfinite(z):
            worst = max(worst, min(abs(z - value) for value in near))
        elif not math.isfinite(z):
            return math.inf
    return worst


def _longest_frozen(run: FilterRun, flight: Flight) -> float:
    """The longest stretch of one published altitude during which the readings changed."""
    longest, since, last = 0.0, None, None
    readings = flight.readings
    for utime, z, _ in run.states:
        if z != last:
            since, last = utime, z
            continue
        assert since is not None
        lo = bisect.bisect_left(readings, (since, -math.inf))
        hi = bisect.bisect_right(readings, (utime, math.inf))
        moved = {value for _, value in readings[lo:hi]}
        if len(moved) > 1:
            longest = max(longest, (utime - since) / 1e6)
    return longest


def criteria(student: FilterRun, reference: FilterRun, flight: Flight) -> list[Criterion]:
    return [*consistency(student), *agreement(student, reference), *liveness(student, flight)]
