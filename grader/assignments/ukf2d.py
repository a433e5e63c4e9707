"""The 2-D UKF assignment (the first plug-in): its checks are :mod:`pidrone.grader.grade`'s."""

from __future__ import annotations

from pidrone.grader.assignments import Assignment
from pidrone.grader.checks import rubric
from pidrone.grader.grade import PURE_TASKS, all_zero, grade_submission
from pidrone.grader.references import prepare
from pidrone.grader.scenarios import SCENARIOS
from pidrone.grader.submission import WRITTEN
from pidrone.services.student import CLASS_NAME, DEFAULT_STUDENT_FILE

ASSIGNMENT = Assignment(
    name="ukf2d",
    title="2D UKF",
    prefix="",
    student_file=DEFAULT_STUDENT_FILE,
    class_name=CLASS_NAME,
    rubric=rubric.RUBRIC,
    tasks=PURE_TASKS,
    scenarios=SCENARIOS,
    grade=grade_submission,
    zero=all_zero,
    prepare=lambda: [prepare(scenario) for scenario in SCENARIOS],
    written=WRITTEN,
    first_functions=("state_transition_function", "measurement_function"),
)
