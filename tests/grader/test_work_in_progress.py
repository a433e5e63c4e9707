"""What students push before they are done, read the way a TA reads it: the form from where the
calls are made, behaviour rather than names, and no sentence that carries nan, inf or None as
a number. The checks from hand-made outcomes (every sentence, with hostile values), and the
harness's traces on small classes run in this process (no sandbox: the harness is what the
sandboxed child runs)."""

from __future__ import annotations

import itertools
import math
import re
import sys
import types

import pytest

from pidrone.grader.checks import (
    async_script,
    asynchronous,
    callback_form,
    initialization,
    judgements,
    transition,
)
from pidrone.grader.checks.async_script import (
    ASYNC_STEPS,
    LOOP_END_UTIME,
    LOOP_STEPS,
    LOOP_TRACE_HZ,
    expected_callbacks,
    late_readings,
)
from pidrone.grader.checks.measurement import check_measurement
from pidrone.grader.checks.task_outcome import explain_failure
from pidrone.grader.results import CheckResult
from pidrone.grader.sandbox import handout, harness
from pidrone.grader.sandbox.outcome import Outcome
from pidrone.grader.sandbox.tracebacks import INSIDE_GRADER, describe
from pidrone.services.tools.classroom import REPO_ROOT

SOLUTION = (REPO_ROOT / "solutions/state_estimators/student_state_estimator_ukf_2d.py").read_text()
# "dt=None" quotes the student's code; any other nan, inf or None stands where a number should
NOT_A_NUMBER = re.compile(r"(?<!dt=)\b(nan|inf|None)\b")


def module_of(source: str, name: str = "wip_student") -> types.ModuleType:
    module = types.ModuleType(name)
    exec(compile(source, f"<{name}>", "exec"), module.__dict__)
    sys.modules.pop(name, None)
    return module


def edited(*edits: tuple[str, str]) -> str:
    text = SOLUTION
    for old, new in edits:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    return text


def traces(module: types.ModuleType) -> tuple[Outcome, Outcome]:
    hx = [[0.5, 0.1]]
    async_result = harness.async_trace(module, {"steps": ASYNC_STEPS, "hx_states": hx})
    loop_result = harness.loop_trace(
        module,
        {
            "steps": LOOP_STEPS,
            "loop_hz": LOOP_TRACE_HZ,
            "end_utime": LOOP_END_UTIME,
            "hx_states": hx,
        },
    )
    return Outcome("ok", async_result), Outcome("ok", loop_result)


# -- the form from where the calls are made ---------------------------------------------------
# The callbacks only store; start_loop() predicts by the last IR interval and never updates.
PREDICT_ONLY_LOOP = (
    (
        """                self.update_input_time(data)
                self.ukf.predict(dt=self.dt, u=self.last_control_input)
                self.ukf.update(self.last_measurement_vector)
""",
        "                self.ir_dt = data.header.utime / 1e6 - self.last_time\n",
    ),
    (
        """                self.update_input_time(data)
                self.ukf.predict(dt=self.dt, u=self.last_control_input)
                self.publish_current_state()
""",
        "                pass\n",
    ),
    (
        """        while self.node.ok():
            rate.sleep()""",
        """        while self.node.ok():
            if self.ready_to_filter and getattr(self, "ir_dt", None):
                self.ukf.predict(dt=self.ir_dt, u=self.last_control_input)
                self.last_time += self.ir_dt
                self.publish_current_state()
            rate.sleep()""",
    ),
)


def test_a_loop_that_never_updates_is_the_loop_form_and_told_so() -> None:
    outcomes = traces(module_of(edited(*PREDICT_ONLY_LOOP)))
    assert asynchronous.filter_form(*outcomes) == asynchronous.LOOP
    check = asynchronous.check_async(*outcomes)
    said = " ".join(check.feedback)
    assert "start_loop() predicts but never calls update()" in said
    assert "callback form" not in said and "Readings that were new" not in said
    assert check.score <= 0.5 * check.max_score


INLINED_CLOCK = (
    (
        """    def initialize_input_time(self, msg):
        \"\"\"Start the filter's clock at a message's header time (seconds).\"\"\"
        self.last_time = msg.header.utime / 1e6

""",
        "",
    ),
    (
        "                self.initialize_input_time(data)\n",
        "                self.last_time = data.header.utime / 1e6\n",
    ),
)


def test_a_helper_inlined_costs_nothing() -> None:
    """The handout's initialize_input_time() removed and its line inlined: same behaviour,
    same score, and no error of the grader's own."""
    params = dict(initialization.FIRST_RANGE)
    scores = []
    for source in (SOLUTION, edited(*INLINED_CLOCK)):
        module = module_of(source)
        outcomes = traces(module)
        init = initialization.check_initialization(
            Outcome("ok", harness.initialization(module, params)),
            noise=asynchronous.measurement_noise(*outcomes),
            clock_started=asynchronous.first_prediction_timed(*outcomes),
        )
        check = asynchronous.check_async(*outcomes)
        assert not any("AttributeError" in line for line in init.feedback + check.feedback)
        scores.append((init.score, check.score))
    assert scores[0] == scores[1] == (20.0, 20.0)


def _locked(source: str) -> str:
    """The solution with both callbacks serialised by a lock instead of the flag."""
    source = source.replace(
        "        if self.in_callback:\n            return\n        self.in_callback = True\n",
        "        self.lock.acquire()\n",
    ).replace(
        "        finally:\n            self.in_callback = False\n",
        "        finally:\n            self.lock.release()\n",
    )
    source = source.replace(
        "        self.in_callback = False\n", "        self.lock = threading.Lock()\n", 1
    )
    assert "in_callback" not in source
    return "import threading\n" + source


@pytest.mark.parametrize("scheme", ["flag", "renamed flag", "lock"])
def test_any_blocking_scheme_is_judged_by_what_it_does(scheme: str) -> None:
    source = {
        "flag": SOLUTION,
        "renamed flag": SOLUTION.replace("in_callback", "busy"),
        "lock": _locked(SOLUTION),
    }[scheme]
    check = asynchronous.check_async(*traces(module_of(source)))
    assert check.passed, check.feedback


def test_no_blocking_at_all_is_caught_interleaving() -> None:
    source = SOLUTION.replace("        if self.in_callback:\n            return\n", "")
    check = asynchronous.check_async(*traces(module_of(source)))
    said = " ".join(check.feedback)
    assert "in the middle of that one" in said and not check.passed


# -- the control input and dt ----------------------------------------------------------------
def test_the_whole_acceleration_vector_is_named_with_the_axis_read() -> None:
    source = edited(
        (
            "            self.last_control_input = np.array([data.linear_acceleration[2]])\n",
            "            self.last_control_input = np.array(data.linear_acceleration)\n",
        ),
        ("        return F @ x + B @ u\n", "        return F @ x + B[:, 0] * u[0]\n"),
    )
    module = module_of(source)
    axis_outputs = harness.transition_outputs(
        module, {"cases": transition.AXIS_CASES, "axis_cases": transition.AXIS_CASES}
    )["axis_outputs"]
    axis = judgements.read_axis(axis_outputs, transition.AXIS_CASES)
    assert axis == 0
    check = asynchronous.check_async(*traces(module), axis_read=axis)
    said = " ".join(check.feedback)
    assert "linear_acceleration[2]" in said and "u[0], the x axis" in said


def test_predict_with_dt_none_names_filterpys_fallback() -> None:
    calls = [
        {"call": "predict", "dt": None, "dt_default": [1.0], "u": [0.0], "tick": 2},
        {"call": "update", "z": [0.43], "tick": 2, "in_callback": False},
    ]
    outcome = Outcome(
        "ok", {"calls": calls, "published": [], "ticks": 3, "error": "", "hx_outputs": None}
    )
    check = asynchronous.check_async(Outcome("ok", {"steps": [], "hx_outputs": None}), outcome)
    said = " ".join(check.feedback)
    assert "dt=None" in said and "constructor, 1 s" in said
    assert not NOT_A_NUMBER.search(said), said


# -- the grader's own errors ------------------------------------------------------------------
def test_an_error_in_the_grader_is_said_as_the_graders_without_its_files() -> None:
    try:
        handout.as_list(object())
    except Exception as exc:  # raised in the grader's own code, no student frame
        detail = describe(exc)
    assert INSIDE_GRADER in detail and "handout.py" not in detail
    text = explain_failure(Outcome("error", None, detail))
    assert "not a fault of your code" in text and "grader/" not in text


# -- no sentence carries nan, inf or None as a number -----------------------------------------
HOSTILE = [math.nan, math.inf, -math.inf, None]


def _hostile_numbers() -> list[object]:
    return [None, [math.nan], [math.inf], [None], "nan", [1e308 * 10]]


def _every_sentence() -> list[str]:
    said: list[str] = []
    bad = _hostile_numbers()
    for dt, u, z in itertools.product(bad, bad, bad):
        calls = [
            {"call": "predict", "dt": dt, "u": u, "tick": 2, "in_callback": False},
            {"call": "update", "z": z, "R": u, "R_held": dt, "tick": 2, "in_callback": False},
        ]
        loop = Outcome(
            "ok",
            {
                "calls": calls,
                "published": [{"tick": 2, "in_callback": False}],
                "ticks": 3,
                "error": "",
                "hx_outputs": None,
            },
        )
        steps = [
            {"calls": [dict(c, in_callback=True) for c in calls], "published": 1, "error": ""}
            for _ in ASYNC_STEPS
        ]
        callbacks = Outcome("ok", {"steps": steps, "hx_outputs": None})
        for async_outcome, loop_outcome in ((callbacks, None), (callbacks, loop)):
            said += asynchronous.check_async(async_outcome, loop_outcome).feedback
    for value in HOSTILE:
        number = math.nan if value is None else value
        matrix = {"shape": [1, 1], "values": [number]}
        pair = {"shape": [2], "values": [number, number]}
        square = {"shape": [2, 2], "values": [number] * 4}
        result = {
            "before": {"dim_x": None, "dim_z": None, "Q": square, "R": matrix},
            "after": {
                "x": pair,
                "P": square,
                "R": matrix,
                "calls": [],
                "ready_to_filter": False,
            },
            "error": "",
            "published": 0,
            "published_stamps": [],
        }
        noise = asynchronous.MeasurementNoise(number, True, number)
        said += initialization.check_initialization(Outcome("ok", result), noise=noise).feedback
        said += [judgements.judge_noise(number, math.nan).sentence]
        said += [judgements.judge_noise(5e-4, number).sentence]
        outputs = {"outputs": [{"ok": pair}] * len(transition.transition_cases())}
        said += transition.check_transition(Outcome("ok", outputs)).feedback
        said += check_measurement(Outcome("ok", {"outputs": [{"ok": matrix}] * 4})).feedback
    return said


def test_no_sentence_carries_nan_inf_or_none_as_a_number() -> None:
    sentences = _every_sentence()
    assert len(sentences) > 100
    wrong = sorted({s for s in sentences if NOT_A_NUMBER.search(s)})
    assert not wrong, wrong[:5]


# -- the rules follow the script --------------------------------------------------------------
def test_the_callback_rules_follow_an_edited_script() -> None:
    """Shift every message by 0.7 s and drop an IMU message: the solution still earns every
    point, and a filter that predicts by the last range interval still loses them, because
    every expected dt comes from the script it was given."""
    script = [dict(s, utime=s["utime"] + 700_000) for s in ASYNC_STEPS if s["utime"] != 2_050_000]
    solution = module_of(SOLUTION)
    result = harness.async_trace(solution, {"steps": script, "hx_states": [[0.5, 0.1]]})
    check = CheckResult("async", 20.0)
    assert callback_form.callback_rules(check, result, steps_in=script) == 1.0, check.feedback
    by_interval = module_of(
        edited(
            (
                """                self.update_input_time(data)
                self.ukf.predict(dt=self.dt, u=self.last_control_input)
                self.ukf.update(self.last_measurement_vector)
""",
                """                now = data.header.utime / 1e6
                dt = now - getattr(self, "last_ir", self.last_time)
                self.last_ir = self.last_time = now
                self.ukf.predict(dt=dt, u=self.last_control_input)
                self.ukf.update(self.last_measurement_vector)
""",
            ),
        )
    )
    result = harness.async_trace(by_interval, {"steps": script, "hx_states": [[0.5, 0.1]]})
    check = CheckResult("async", 20.0)
    assert callback_form.callback_rules(check, result, steps_in=script) < 1.0
    expected = {round(e.t, 3): e.dt for e in expected_callbacks(script) if e.dt is not None}
    assert expected[2.761] == pytest.approx(0.049)  # since the IMU message at 2.712 s
    assert expected[2.83] == pytest.approx(0.010)  # since the IMU message at 2.820 s
    said = " ".join(check.feedback)
    assert "The range reading at 2.830 s: predict dt should be 0.01 s" in said


def test_the_loop_readings_to_fuse_come_from_the_script() -> None:
    assert async_script.MUST_FUSE == (0.43, 0.44, 0.46, 0.47, 0.48)
    extra = [*LOOP_STEPS, {"kind": "range", "utime": 2_290_000, "value": 0.49}]
    assert async_script.must_fuse(extra)[-1] == 0.49
    assert async_script.late_readings() == (0.455,)


def test_a_loop_that_never_predicts_and_fuses_only_the_late_reading_scores_no_less_than_zero() -> (
    None
):
    """Its missing predictions cost the time rule's points once, not twice (it once scored -3
    of 20)."""
    late = next(iter(late_readings()))
    calls = [{"call": "update", "z": [late], "tick": 40, "in_callback": False}]
    trace = {"calls": calls, "published": [], "ticks": 80, "error": "", "hx_outputs": None}
    loop = Outcome("ok", trace)
    callbacks = Outcome("ok", {"steps": [], "hx_outputs": None})
    check = asynchronous.check_async(callbacks, loop)
    assert 0.0 <= check.score <= check.max_score
