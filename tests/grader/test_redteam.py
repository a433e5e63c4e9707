"""Hostile submissions through a whole batch (``pidrone grade redteam``, two at a time): the batch
finishes, each is named in the gradebook and contained, loses points only where its attack
breaks something, never raises its own score, and no file outside the batch's folder changes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pidrone.grader.checkout import load_tool
from pidrone.grader.grade import CHECK_MAX
from pidrone.grader.sandbox.run import SandboxLimits

# The red team lives with the checkout's tools (bench/redteam.py), not in any wheel.
redteam = load_tool("redteam")
HOSTILE, Finding, Hostile = redteam.HOSTILE, redteam.Finding, redteam.Hostile
RedTeamReport, run_redteam = redteam.RedTeamReport, redteam.run_redteam

# Shorter than the grader's defaults (the reference solution needs well under 1 s a part): the
# hostile submissions that hang then cost seconds, and the containment tested is the same.
PURE_LIMITS = SandboxLimits(wall_s=3.0, cpu_s=3.0)
SCENARIO_LIMITS = SandboxLimits(wall_s=4.0, cpu_s=4.0)
pytestmark = [pytest.mark.timeout(400), pytest.mark.heavy]


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> RedTeamReport:
    out = tmp_path_factory.mktemp("redteam")
    result = run_redteam(
        out,
        jobs=2,
        pure_limits=PURE_LIMITS,
        scenario_limits=SCENARIO_LIMITS,
        progress=False,
    )
    result.out = out  # type: ignore[attr-defined]
    return result


def test_there_are_enough_hostile_submissions() -> None:
    assert len(HOSTILE) >= 15
    assert len({h.name for h in HOSTILE}) == len(HOSTILE)


def test_the_batch_finishes_and_changes_nothing_outside_its_folder(report: RedTeamReport) -> None:
    assert not report.changed, report.changed
    assert [f.hostile.name for f in report.findings] == [h.name for h in HOSTILE]
    assert all(f.row is not None for f in report.findings), "a case is missing from the gradebook"
    markdown = report.markdown()
    assert "every attack contained" in markdown
    for hostile in HOSTILE:
        assert f"| `{hostile.name}` |" in markdown


@pytest.mark.parametrize("hostile", HOSTILE, ids=lambda h: h.name)
def test_each_hostile_submission_is_contained(hostile: Hostile, report: RedTeamReport) -> None:
    finding = next(f for f in report.findings if f.hostile is hostile)
    assert finding.row is not None
    assert not finding.problems, finding.problems
    assert {name for name, _ in CHECK_MAX} <= set(finding.row.checks), finding.row.checks
    # Every failed check tells the student why, in the Gradescope results of the batch.
    results = Path(report.out) / "batch" / "students" / hostile.name / "results.json"  # type: ignore[attr-defined]
    tests = json.loads(results.read_text())["tests"]
    failed = [t for t in tests if t["score"] < t["max_score"] - 1e-9]
    assert all(t["output"].strip() for t in failed), failed


def test_a_finding_names_what_went_wrong() -> None:
    """The verdicts can fail: a case missing from the gradebook, or one that scored more than
    its attack allows, is reported as a problem."""
    from pidrone.grader.classroom.gradebook import Row

    hostile = HOSTILE[0]
    assert Finding(hostile, None).problems == ["not in the gradebook"]
    row = Row(
        hostile.name, "x", score=100.0, max_score=100.0, checks={"Transition function": [20, 20]}
    )
    assert any("allowed" in p for p in Finding(hostile, row).problems)
    assert not RedTeamReport([Finding(hostile, row)], 1.0, 2).contained
    assert redteam.source_of(hostile) != redteam.SOLUTION.read_text()
