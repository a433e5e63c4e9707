"""GradeOptions refuses what cannot be graded, with a sentence, before any sandbox starts."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from pidrone.grader.options import GradeOptions
from pidrone.grader.scenarios import SCENARIOS


@pytest.mark.parametrize("points", [-1.0, float("nan"), float("inf")])
def test_written_points_must_be_a_number_at_least_zero(points: float) -> None:
    with pytest.raises(ValueError, match="written points"):
        GradeOptions(written_points=points)


def test_a_flight_log_that_is_not_there(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no flight log at"):
        GradeOptions(flights=(tmp_path / "missing.lcmlog",))


def test_scenarios_are_scenarios_with_names_of_their_own() -> None:
    with pytest.raises(ValueError, match="Scenario objects"):
        GradeOptions(scenarios=("hover",))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="repeat"):
        GradeOptions(scenarios=(SCENARIOS[0], SCENARIOS[0]))


def test_options_are_frozen_and_paths_are_paths(tmp_path: Path) -> None:
    options = GradeOptions(hide=[str(tmp_path)], scenarios=())  # type: ignore[arg-type]
    assert options.hide == (tmp_path,) and options.scenarios == ()
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.figures = False  # type: ignore[misc]
