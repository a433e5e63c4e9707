"""How one submission is graded: one frozen, validated set of options from the command line,
a batch or a benchmark through every part of a grade."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from pidrone.grader.sandbox.parts import splitting_helps
from pidrone.grader.sandbox.run import SandboxLimits
from pidrone.grader.scenarios import SCENARIOS, Scenario

# Generous for honest code (the reference needs well under 1 s of CPU a part), short for a hang:
# a submission that hangs costs at most the combined run plus one limit per part.
PURE_LIMITS = SandboxLimits(wall_s=6.0, cpu_s=5.0)
SCENARIO_LIMITS = SandboxLimits(wall_s=8.0, cpu_s=6.0)

# Told, as each part of the sandboxed run reports, its name, how many parts are done and how many
# there are: a grade's progress as it happens.
PartDone = Callable[[str, int, int], None]


@dataclass(frozen=True)
class GradeOptions:
    """What a grade runs and how.

    ``scenarios``: the canned flights replayed through the filter (none: the checks of the
    functions alone, without the whole filter's). ``figures``: draw the
    report's figures. ``hide``: folders covered in every sandboxed run (bubblewrap mode), so
    that a batch keeps one student's code away from the others' repositories. The limits are
    per part; a test can shorten them so that a submission that hangs costs seconds.
    ``flights``: recorded flights (LCM logs, e.g. from ``pidrone log import``) the filter is
    also run on, reported in a check of their own that is not scored. ``written_points``: the
    written part's points (None: ``$PIDRONE_WRITTEN_POINTS``, else 0, reported, not scored).
    ``split_runs``: the scenario replays run two at a time, in two processes of the one
    sandboxed run (None: where there are two cores or more; a batch that already grades as
    many students at a time as there are cores says False). ``part_done``: called as each part
    of the sandboxed run reports.
    """

    scenarios: tuple[Scenario, ...] = SCENARIOS
    figures: bool = True
    hide: tuple[Path, ...] = ()
    pure_limits: SandboxLimits = PURE_LIMITS
    scenario_limits: SandboxLimits = SCENARIO_LIMITS
    flights: tuple[Path, ...] = ()
    written_points: float | None = None
    split_runs: bool | None = None
    part_done: PartDone | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "scenarios", tuple(self.scenarios))
        object.__setattr__(self, "hide", tuple(Path(p) for p in self.hide))
        object.__setattr__(self, "flights", tuple(Path(p) for p in self.flights))
        if not all(isinstance(s, Scenario) for s in self.scenarios):
            raise ValueError("scenarios must be Scenario objects (none: the checks alone)")
        names = [s.name for s in self.scenarios]
        if len(set(names)) != len(names):
            raise ValueError(f"scenario names repeat: {names}")
        points = self.written_points
        if points is not None and not (math.isfinite(points) and points >= 0):
            raise ValueError(f"written points must be a number >= 0, not {points!r}")
        for path in self.flights:
            if not path.is_file():
                raise ValueError(f"no flight log at {path}")

    @property
    def splits(self) -> bool:
        """Whether the scenario replays run in two processes (see ``split_runs``)."""
        return splitting_helps() if self.split_runs is None else self.split_runs
