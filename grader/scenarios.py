"""The flights every submission is replayed on: the canned scenarios, a recorded flight as a
scenario, and one scenario's run (the student's estimates next to ground truth and the reference
filters). Grader-side only: the sandbox sees a scenario's sensor readings, never its truth.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Scenario:
    """A canned flight: simulated deterministically, or a recorded log (``log``, the path of an
    LCM event log such as ``pidrone log import`` writes; its truth is what the log has on
    ``truth/state``, for a real flight the flight controller's own estimate)."""

    name: str
    profile: str
    seed: int
    duration: float
    log: str = ""


def flight(path: Path) -> Scenario:
    """A recorded flight as a scenario, named after its file."""
    return Scenario(f"flight {path.stem}", "", 0, 0.0, log=str(path.resolve()))


@dataclass
class ScenarioRun:
    """One scenario's student estimates next to ground truth and the reference filters."""

    scenario: Scenario
    truth: Any  # TruthTrack
    student: Any  # analytics.Track
    reference: dict[str, float | None]  # RMSE of ukf2d, ema and raw IR on the same flight
    error: str = ""
    log: tuple[str, ...] = ()
    publish_utimes: tuple[int, ...] = ()

    @functools.cached_property
    def residuals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times s, errors m, σ m) of the estimates that have truth."""
        t, err, sig = [], [], []
        for utime, z, var in zip(self.student.utime, self.student.z, self.student.var, strict=True):
            true_z = self.truth.at(utime)
            if true_z is not None and math.isfinite(z) and math.isfinite(var) and var > 0:
                t.append(utime / 1e6)
                err.append(z - true_z)
                sig.append(math.sqrt(var))
        return np.array(t), np.array(err), np.array(sig)


SCENARIOS = (
    Scenario("hover", "hover", 21, 20.0),
    Scenario("up-down", "up-down", 22, 20.0),
    Scenario("step", "step", 23, 21.0),
    Scenario("ir-dropout", "ir-dropout", 24, 20.0),
)
