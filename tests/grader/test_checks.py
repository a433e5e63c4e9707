"""The checks on their own, from hand-made outcomes (no sandbox): each feedback sentence and
the points it costs, the form detection, the rubric and the report's Markdown."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from pidrone.grader import scenarios
from pidrone.grader.checks import async_script, asynchronous, initialization, judgements, rubric
from pidrone.grader.checks.asynchronous import LOOP_STEPS, MeasurementNoise, check_async
from pidrone.grader.checks.measurement import MEASUREMENT_STATES, check_measurement
from pidrone.grader.grade import SEE_EVERY_READING_HZ, one_line_per_cause
from pidrone.grader.references import prepare
from pidrone.grader.reports.report import write_reports
from pidrone.grader.results import CheckResult, Grade
from pidrone.grader.sandbox import schemas
from pidrone.grader.sandbox.outcome import Outcome
from pidrone.services.student import DEFAULT_STUDENT_FILE

ROOT = Path(__file__).resolve().parents[2]


def array(values: list[float], shape: list[int]) -> dict:
    return {"shape": shape, "values": values}


def init_outcome(r: dict, p00: float = 5e-4, calls: tuple[str, ...] = ("initialize_input_time",)):
    q = array([1e-9, 0.0, 0.0, 1e-5], [2, 2])
    result = {
        "before": {"dim_x": 2, "dim_z": 1, "Q": q, "R": r},
        "after": {
            "x": array([0.42, 0.0], [2]),
            "P": array([p00, 0.0, 0.0, 0.1], [2, 2]),
            "R": r,
            "calls": [{"call": c} for c in calls],
            "ready_to_filter": True,
        },
        "error": "",
        "published": 1,
        "published_stamps": [],
    }
    assert schemas.problem("initialization", result) is None
    return Outcome("ok", result)


# -- initialization ---------------------------------------------------------------------------
@pytest.mark.parametrize("shape", [[], [1], [1, 1]])
def test_r_of_any_one_element_shape_is_accepted(shape: list[int]) -> None:
    check = initialization.check_initialization(init_outcome(array([5e-4], shape)))
    assert check.passed, check.feedback


def test_r_passed_to_update_is_what_counts_and_unset_ukf_r_costs_one_point() -> None:
    noise = MeasurementNoise(5e-4, passed=True, held=1.0)
    check = initialization.check_initialization(init_outcome(array([1.0], [1, 1])), noise=noise)
    assert check.score == pytest.approx(20 * 19 / 20)
    said = " ".join(check.feedback)
    assert "self.ukf.R is not set" in said and "plausible" not in said


def test_a_clock_kept_under_any_name_is_fine() -> None:
    no_call = init_outcome(array([5e-4], [1, 1]), calls=())
    assert initialization.check_initialization(no_call, clock_started=True).passed
    lost = initialization.check_initialization(no_call, clock_started=False)
    assert not lost.passed and "clock is not started" in " ".join(lost.feedback)


def test_a_wrong_start_count_never_says_once_is_right() -> None:
    twice = init_outcome(
        array([5e-4], [1, 1]), calls=("initialize_input_time", "initialize_input_time")
    )
    check = initialization.check_initialization(twice)
    assert not check.passed
    assert "called 2 times" in " ".join(check.feedback)
    assert "once is right" not in " ".join(check.feedback)


def test_r_as_a_standard_deviation_is_named() -> None:
    check = initialization.check_initialization(init_outcome(array([0.0224], [1, 1]), p00=0.0224))
    assert "standard deviation" in " ".join(check.feedback)
    assert check.score == pytest.approx(20 * 16 / 20)


# -- measurement ------------------------------------------------------------------------------
def measurement(values: list[dict]) -> Outcome:
    result = {"outputs": [{"ok": v} for v in values]}
    assert schemas.problem("measurement", result) is None
    return Outcome("ok", result)


def test_a_measurement_function_without_return_is_named() -> None:
    check = check_measurement(measurement([{"none": True}] * 4))
    assert check.score == 0
    assert check.feedback == [
        "measurement_function returns None (no return statement?): return H @ x."
    ]


def test_the_hx_passed_to_update_is_graded_instead() -> None:
    right = [array([s[0]], [1]) for s in MEASUREMENT_STATES]
    wrong = [array([s[1]], [1]) for s in MEASUREMENT_STATES]
    used = [{"ok": v} for v in right]
    check = check_measurement(measurement(wrong), used_hx=used)
    assert check.passed and "passes hx" in check.feedback[0]


# -- form detection and the loop form ---------------------------------------------------------
def loop_outcome(calls: list[dict], published: list[dict]) -> Outcome:
    result = {"calls": calls, "published": published, "ticks": 9, "error": "", "hx_outputs": None}
    assert schemas.problem("loop", result) is None
    return Outcome("ok", result)


def fused(tick: int, dt: float, z: float, u: float = 1.0) -> list[dict]:
    return [
        {"call": "predict", "dt": [dt], "u": [u], "tick": tick, "in_callback": False},
        {"call": "update", "z": [z], "tick": tick, "in_callback": False},
    ]


def good_loop() -> tuple[list[dict], list[dict]]:
    calls = [
        *fused(2, 0.030, 0.43),
        *fused(3, 0.031, 0.44, -0.4),
        *fused(5, 0.089, 0.46, 0.3),
        *fused(6, 0.020, 0.47, 0.3),
        *fused(8, 0.070, 0.48, 0.2),
    ]
    published = [{"tick": t, "in_callback": False} for t in (2, 3, 5, 6, 8)]
    return calls, published


def test_a_correct_loop_gets_every_point() -> None:
    calls, published = good_loop()
    outcome = loop_outcome(calls, published)
    assert asynchronous.filter_form(None, outcome) == asynchronous.LOOP
    check = check_async(Outcome("ok", {"steps": [], "hx_outputs": None}), outcome)
    assert check.passed, check.feedback
    assert "loop form's rules" in check.feedback[0]


def test_re_fusing_a_stale_reading_is_named_with_its_count() -> None:
    calls, published = good_loop()
    calls[4:4] = fused(4, 0.0, 0.44)  # tick 4 had no new reading
    published.append({"tick": 4, "in_callback": False})
    check = check_async(Outcome("ok", {"steps": []}), loop_outcome(calls, published))
    said = " ".join(check.feedback)
    assert "fused 2 times" in said and "1 stale update" in said
    assert check.score == pytest.approx(20 * 14 / 20)


def test_predicting_on_the_loop_clock_is_named() -> None:
    calls, published = good_loop()
    calls[0]["dt"] = [async_script.tick_end_s(2) - async_script.FIRST_RANGE_S]
    check = check_async(Outcome("ok", {"steps": []}), loop_outcome(calls, published))
    assert "loop's clock" in " ".join(check.feedback)


def test_gravity_in_the_control_input_is_named() -> None:
    calls, published = good_loop()
    calls[2]["u"] = [-0.4 + 9.81]
    check = check_async(Outcome("ok", {"steps": []}), loop_outcome(calls, published))
    assert "gravity was added" in " ".join(check.feedback)


def test_filtering_in_the_callbacks_too_costs_the_callback_points() -> None:
    calls, published = good_loop()
    calls.insert(0, {"call": "predict", "dt": [0.012], "u": [0.5], "tick": 1, "in_callback": True})
    check = check_async(Outcome("ok", {"steps": []}), loop_outcome(calls, published))
    assert "ran inside a callback" in " ".join(check.feedback)


def test_every_scenario_is_seen_whole_by_the_fast_loop() -> None:
    for scenario in scenarios.SCENARIOS:
        ranges = [u for u, k, _ in prepare(scenario).sensor_events if k.endswith("sensor/range")]
        assert min(np.diff(ranges)) / 1e6 > 1.0 / SEE_EVERY_READING_HZ, scenario.name


def test_the_loop_script_has_a_tick_for_each_reading_it_must_fuse() -> None:
    ticks = {}
    for step in LOOP_STEPS:
        if step["kind"] == "range":
            tick = int((step["utime"] / 1e6 - LOOP_STEPS[0]["utime"] / 1e6) * 30) + 1
            ticks.setdefault(tick, []).append(step["value"])
    newest = {values[-1] for values in ticks.values()}
    assert set(async_script.MUST_FUSE) <= newest


# -- scenarios --------------------------------------------------------------------------------
def test_r_far_from_the_flights_is_said_with_both_numbers() -> None:
    flights = judgements.flights_ir_variance([{"ir_raw": 0.0224}])
    text = judgements.judge_noise(2.2e-5, flights).sentence
    assert text.startswith("R = 2.2e-05 m² is 23x smaller than the variance of these flights'")
    assert judgements.judge_noise(5e-4, flights).verdict == "right"


def test_r_of_a_noisier_sensor_is_judged_once_and_never_as_a_standard_deviation() -> None:
    """R = 0.01 against flights of variance 4.9e-4 (σ 0.022): 20x too large, no one's σ."""
    flights = 4.9e-4
    judged = judgements.judge_noise(0.01, flights)
    assert judged.verdict == "implausible" and "20x larger" in judged.sentence
    assert "standard deviation" not in judged.sentence
    assert judgements.judge_noise(0.022, flights).verdict == "sigma"
    init = initialization.check_initialization(
        init_outcome(array([0.01], [1, 1]), p00=0.01), r_judgement=judged
    )
    said = " ".join(init.feedback)
    assert "20x larger" in said and "standard deviation" not in said


# -- schemas ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("task", "result"),
    [
        ("transition", {"outputs": "all correct"}),
        ("async", {"steps": [{"calls": [{"call": "rm -rf"}], "published": 1, "error": ""}]}),
        (
            "replay",
            {
                "states": [[1, 2, 3]],
                "undecodable": 0,
                "error": "",
                "log": [],
                "callback_failures": 0,
            },
        ),
        ("initialization", {"before": {}}),
    ],
)
def test_a_forged_result_is_refused_with_where(task: str, result: dict) -> None:
    problem = schemas.problem(task, result)
    assert problem is not None and problem.startswith("at ")


# -- one line per cause, the rubric, the report -----------------------------------------------
def test_one_cause_is_said_once() -> None:
    todo = "Your code stops at an unfinished TODO: TODO 1.3.3. Fill it in first."
    results = [
        CheckResult("Initialization", 20, feedback=[todo]),
        CheckResult("Asynchronous inputs", 20, feedback=[todo]),
        CheckResult("Whole filter on scenarios", 30, feedback=[f"hover: {todo}", f"step: {todo}"]),
        CheckResult("Other", 10, feedback=["hover: boom", "step: boom", "own line"]),
    ]
    first, second, third, fourth = one_line_per_cause(results)
    assert first.feedback == [todo]
    assert (
        second.feedback
        == third.feedback
        == ["Not graded: the same cause as under Initialization above."]
    )
    assert fourth.feedback == ["hover, step: boom", "own line"]


def test_rubric_is_the_only_table_of_points_and_quotes_real_headings() -> None:
    handout = (ROOT / rubric.HANDOUT_DOC).read_text()
    headings = {m.group(1).strip() for m in re.finditer(r"^#+ (.+)$", handout, re.M)}
    for item in (*rubric.RUBRIC, rubric.FLIGHTS):
        assert item.heading in headings, item.heading
        assert item.link == f"docs/handout.md#{item.heading.lower().replace(' ', '-')}"
    assert rubric.TOTAL == 100
    grader_code = "".join(p.read_text() for p in (ROOT / "grader").glob("*.py"))
    assert "max_score: float = 20.0" not in grader_code and "HANDOUT = {" not in grader_code


def test_report_md_is_valid_markdown(tmp_path: Path) -> None:
    grade = Grade("x", notes=["a note"])
    grade.checks = [
        rubric.TRANSITION.result(),
        CheckResult("Measurement function", 10, 10, ["Correct."]),
    ]
    grade.checks[0].say("first cause")
    grade.checks[0].say("second cause")
    write_reports(grade, tmp_path)
    lines = (tmp_path / "report.md").read_text().splitlines()
    for i, line in enumerate(lines):
        if line.startswith("#") and i > 0:
            assert lines[i - 1] == "", f"no blank line before {line!r}"
            assert lines[i + 1] == "", f"no blank line after {line!r}"
        if line.startswith("- ") and not lines[i - 1].startswith("- "):
            assert lines[i - 1] == "", f"no blank line before the list at {line!r}"
    assert "(`docs/handout.md#state-transition-function` in your repository)" in "\n".join(lines)


# -- the written part ---------------------------------------------------------------------------
def test_the_stencils_tex_has_every_section_still_to_answer(tmp_path: Path) -> None:
    from pidrone.grader.checks import written

    shutil.copy2(ROOT / "stencil" / written.TEX, tmp_path / written.TEX)
    check = written.check_written(tmp_path, points=6)
    assert check.score == 0
    assert "Every section of ukf2d_written_solutions.tex is still blank" in check.feedback[0]
    assert check.incomplete and check.label == "to fix"
    assert "ir_histogram.png (1.3.3)" in " ".join(check.feedback)


def test_a_written_part_never_handed_in_is_missing_not_passed(tmp_path: Path) -> None:
    from pidrone.grader.checks import written

    check = written.check_written(tmp_path, points=0)
    assert check.missing and check.label == "missing"


def test_the_solutions_tex_is_complete_and_unscored_by_default(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from pidrone.grader.checks import written

    monkeypatch.delenv(written.POINTS_ENV, raising=False)
    for name in (written.TEX, "ir_histogram.png", "height_readings.png"):
        shutil.copy2(ROOT / "solutions" / name, tmp_path / name)
    check = written.check_written(tmp_path)
    assert check.max_score == 0 and check.name == "Written solutions (not scored)"
    assert "Every section" in check.feedback[0]
    monkeypatch.setenv(written.POINTS_ENV, "12")
    assert written.check_written(tmp_path).score == 12


def test_a_half_answered_tex_names_what_is_left(tmp_path: Path) -> None:
    from pidrone.grader.checks import written

    text = (ROOT / "stencil" / written.TEX).read_text()
    text = text.replace("\\answer{}", "\\answer{Because of the timestamps.}", 2)
    (tmp_path / written.TEX).write_text(text)
    check = written.check_written(tmp_path, points=6)
    assert check.score == pytest.approx(2)
    assert "1.3.3, 2.1, 2.2, 2.3" in check.feedback[0]
    (tmp_path / written.TEX).unlink()
    (tmp_path / written.PDF).write_bytes(b"%PDF-1.4\n")
    assert written.check_written(tmp_path, points=6).score == 6


def test_the_terminal_never_cuts_the_students_file_and_line() -> None:
    import io

    from rich.console import Console

    from pidrone.grader.cli import print_grade

    where = f"{DEFAULT_STUDENT_FILE}:118, in state_transition_function"
    grade = Grade("a/very/long/path/to/the/repository/of/a/student/with/a/long/name")
    grade.checks = [
        CheckResult(
            "Transition function",
            20,
            feedback=[f"state_transition_function raised: IndexError: index 2 (at {where}: x[2])."],
        ),
        CheckResult("Measurement function", 10, 10, ["Correct."]),
    ]
    buffer = io.StringIO()
    print_grade(grade, Console(file=buffer, width=60, color_system=None))
    lines = buffer.getvalue().splitlines()
    assert f"error at {where}" in lines
