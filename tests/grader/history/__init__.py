"""Work-in-progress histories of a student's filter: each a sequence of pushes, from the first
functions written to a finished filter, with the detours students really take.

Each state is a complete ``student_state_estimator_ukf_2d.py`` as it was pushed (kept as
``.py.txt``, so that linters and formatters leave the students' spelling, Python 2 leftovers
and syntax errors as they are), the written part as it stood then, the commit's message and
date, the score band a TA would expect, and the causes the feedback must name.

``stencil_steps``
    A student who fills in the stencil's TODOs in order: the two models, then the
    initialisation, then the range callback, then an IMU callback that keeps the whole
    acceleration vector (the transition reads ``u[0]``, which is then x), a tuning detour.
``loop_rewrite``
    A student who inlines the stencil's time helpers, then moves the filter into
    ``start_loop()``: first a loop that predicts but never updates, then an update with a
    Python 2 ``print`` left in (a SyntaxError), then readings that arrive out of order.
``dt_none``
    A student whose first prediction passes ``dt=None`` (the clock is not started on the first
    reading), who sets ``R = 0.01`` from a noisier sensor of their own, and who sets ``P`` in
    an ``xrange`` loop.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from pidrone.grader.checks import rubric
from pidrone.services.student import DEFAULT_STUDENT_FILE
from pidrone.services.tools.classroom import REPO_ROOT

HERE = Path(__file__).resolve().parent
TRANSITION, MEASUREMENT, INIT, ASYNC, WHOLE = (item.name for item in rubric.RUBRIC)
WRITTEN = "Written solutions"  # "Written solutions (not scored)" when it has no points
ANY = ""  # a cause said anywhere in the grade: its notes or any check's feedback
TEX = "ukf2d_written_solutions.tex"
FIGURES = ("ir_histogram.png", "height_readings.png")


@dataclass(frozen=True)
class State:
    """One push: ``file`` (under the history's folder), the written part as it stood
    (``none``, ``blank``: the stencil's ``.tex`` with its placeholders, ``answered``: the
    ``.tex`` and its figures filled in), the score band and the causes."""

    file: str
    message: str
    when: str  # author and committer date, ISO 8601
    band: tuple[float, float]
    causes: tuple[tuple[str, str], ...] = ()  # (check or ANY, words said there, in any case)
    never: tuple[str, ...] = ()  # words no feedback line of this grade may contain
    written: str = "none"

    def source(self, history: str) -> str:
        return (HERE / history / f"{self.file}.py.txt").read_text()

    def write(self, history: str, folder: Path) -> Path:
        """Lay this state out in ``folder`` as the student's repository held it."""
        path = folder / DEFAULT_STUDENT_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.source(history))
        if self.written == "blank":
            shutil.copyfile(REPO_ROOT / "stencil" / TEX, folder / TEX)
        elif self.written == "answered":
            for name in (TEX, *FIGURES):
                shutil.copyfile(REPO_ROOT / "solutions" / name, folder / name)
        return folder


@dataclass(frozen=True)
class History:
    name: str
    student: str
    states: tuple[State, ...]


NO_WRITTEN = (WRITTEN, "missing")  # the written part not handed in yet
FILE_LINE = "student_state_estimator_ukf_2d.py:"

STENCIL_STEPS = History(
    "stencil_steps",
    "ana",
    (
        State(
            "01_transition_and_measurement",
            "transition and measurement functions",
            "2026-02-09T19:12:00-05:00",
            (28, 32),
            ((TRANSITION, "Correct"), (INIT, "TODO 1.3.3: set self.ukf.R"), NO_WRITTEN),
        ),
        State(
            "02_initialize_filter",
            "R and the first reading",
            "2026-02-10T21:40:00-05:00",
            (45, 60),
            (
                (INIT, "Correct"),
                (ASYNC, "TODO predict in imu_data_callback"),
                (WHOLE, "TODO predict and update in ir_data_callback"),
                NO_WRITTEN,
            ),
        ),
        State(
            "03_predict_update_on_range",
            "predict and update on range readings",
            "2026-02-12T16:05:00-05:00",
            (45, 65),
            ((ASYNC, "TODO predict in imu_data_callback"), NO_WRITTEN),
        ),
        State(
            "04_imu_keeps_whole_vector",
            "imu callback predicts",
            "2026-02-13T23:58:00-05:00",
            (60, 85),
            ((ASYNC, "linear_acceleration[2]"), (WHOLE, "overconfident")),
            written="blank",
        ),
        State(
            "05_imu_z_and_tuning",
            "only a_z from the imu; more process noise",
            "2026-02-15T14:30:00-05:00",
            (90, 99),
            ((WHOLE, "hover: RMSE"), (WRITTEN, "blank")),
            written="blank",
        ),
        State(
            "06_tuned_back",
            "accel_var back to 0.05, written part",
            "2026-02-16T11:00:00-05:00",
            (100, 100),
            ((WRITTEN, "Every section"),),
            written="answered",
        ),
    ),
)

LOOP_REWRITE = History(
    "loop_rewrite",
    "ben",
    (
        State(
            "01_models_and_r",
            "models and R",
            "2026-02-08T10:00:00-05:00",
            (35, 50),
            ((INIT, "TODO: initialize in ir_data_callback"), NO_WRITTEN),
        ),
        State(
            "02_helpers_inlined",
            "callbacks done, my own dt helper",
            "2026-02-09T22:15:00-05:00",
            (100, 100),
            ((ASYNC, "Correct"),),
            never=("AttributeError", "harness.py"),
        ),
        State(
            "03_loop_predicts_only",
            "move the filter into start_loop",
            "2026-02-11T20:45:00-05:00",
            (35, 70),
            ((ASYNC, "never calls update()"), (WHOLE, "RMSE")),
            never=("AttributeError", "harness.py"),
        ),
        State(
            "04_update_in_loop_print",
            "update in the loop, debug print",
            "2026-02-12T01:20:00-05:00",
            (0, 0),
            ((ANY, FILE_LINE + "160"), (ANY, "print(...)")),
            written="blank",
        ),
        State(
            "05_print_removed",
            "remove the print",
            "2026-02-12T09:10:00-05:00",
            (95, 99),
            ((ASYNC, "negative dt"),),
            written="blank",
        ),
        State(
            "06_skip_out_of_order",
            "skip readings older than the estimate; written part",
            "2026-02-14T17:35:00-05:00",
            (100, 100),
            ((ASYNC, "loop form"),),
            written="answered",
        ),
    ),
)

DT_NONE = History(
    "dt_none",
    "chen",
    (
        State(
            "01_models_first_try",
            "f and h",
            "2026-02-07T15:00:00-05:00",
            (5, 15),
            ((TRANSITION, "the velocity ignores the control input"), NO_WRITTEN),
        ),
        State(
            "02_first_predict_dt_none",
            "callbacks; no dt before the first message",
            "2026-02-10T10:30:00-05:00",
            (80, 95),
            (
                (INIT, "clock is not started"),
                (ASYNC, "dt=None"),
                (ASYNC, "the first reading, too, should publish"),
                NO_WRITTEN,
            ),
            never=("nan",),
        ),
        State(
            "03_clock_started_r_from_my_drone",
            "start the clock at the first reading; R from my drone",
            "2026-02-10T22:50:00-05:00",  # the same day as the state before
            (78, 92),
            ((WHOLE, "R = 0.01"), (WHOLE, "20x larger")),
            written="blank",
        ),
        State(
            "04_p_in_a_loop_xrange",
            "P diagonal in a loop",
            "2026-02-12T18:00:00-05:00",
            (25, 35),
            ((INIT, "NameError: name 'xrange' is not defined"), (INIT, FILE_LINE + "87")),
            written="blank",
        ),
        State(
            "05_range_not_xrange",
            "range, not xrange",
            "2026-02-13T09:45:00-05:00",
            (78, 92),
            ((WHOLE, "R = 0.01"), (WHOLE, "20x larger")),
            written="blank",
        ),
        State(
            "06_r_from_the_simulator",
            "R of the simulator's sensor; written part",
            "2026-02-15T20:20:00-05:00",
            (100, 100),
            ((INIT, "Correct"), (WRITTEN, "Every section")),
            written="answered",
        ),
    ),
)

HISTORIES = (STENCIL_STEPS, LOOP_REWRITE, DT_NONE)
