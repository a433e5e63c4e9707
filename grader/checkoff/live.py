"""A check-off beside a running filter: listen on the bus while ``pidrone up --student ...
--others ukf2d ...`` runs (on the drone, or the simulator), then judge what was heard as a
recorded flight is judged.

Heard live, an estimate's time is its header time (the drone's clock, as the readings'), so
"the age of the newest estimate" is how far the last estimate lags the last reading."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pidrone.grader.checkoff.runs import FilterRun, Flight
from pidrone.interfaces import Node, innovation_t, range_t, state_t


class Listener:
    """What the bus says of the student's filter, the reference and the EMA, and the readings."""

    def __init__(self, node: Node, student: str, reference: str) -> None:
        self.node = node
        self.lock = threading.Lock()
        self.runs = {name: FilterRun(name) for name in (student, reference, "ema")}
        self.readings: list[tuple[int, float]] = []
        for name, run in self.runs.items():
            node.subscribe(node.keys.state(name), state_t, self._state_of(run))
            node.subscribe(node.keys.innovation(name), innovation_t, self._innovation_of(run))
        node.subscribe(node.keys.range, range_t, self._reading)

    def _state_of(self, run: FilterRun) -> Callable[[state_t], None]:
        def take(msg: state_t) -> None:
            if msg.n >= 1:
                with self.lock:
                    run.states.append((msg.header.utime, msg.mean[0], msg.covariance[0][0]))
                    run.published.append(msg.header.utime)

        return take

    def _innovation_of(self, run: FilterRun) -> Callable[[innovation_t], None]:
        def take(msg: innovation_t) -> None:
            if msg.m >= 1:
                update = (msg.header.utime, msg.innovation[0], msg.innovation_covariance[0][0])
                with self.lock:
                    run.innovations.append(update)

        return take

    def _reading(self, msg: range_t) -> None:
        with self.lock:
            self.readings.append((msg.header.utime, float(msg.range)))

    def heard(self) -> tuple[dict[str, FilterRun], Flight]:
        """The runs and the readings so far, each in time order."""
        with self.lock:
            for run in self.runs.values():
                run.states.sort()
                run.published.sort()
                run.innovations.sort()
            readings = sorted(self.readings)
            flight = Flight(Path(f"live on drone {self.node.drone}"), (), readings)
            return dict(self.runs), flight


def listen(
    node: Node, student: str, reference: str, seconds: float, progress: Callable[[str], Any]
) -> tuple[dict[str, FilterRun], Flight]:
    """Listen ``seconds`` long, saying every few seconds what has been heard."""
    listener = Listener(node, student, reference)
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        time.sleep(min(left, 2.0))
        runs, flight = listener.heard()
        progress(
            f"{seconds - max(left - 2.0, 0.0):.0f}/{seconds:.0f} s: {len(flight.readings)} "
            f"readings, {len(runs[student].states)} estimates and "
            f"{len(runs[student].innovations)} updates of {student}"
        )
    return listener.heard()
