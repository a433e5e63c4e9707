"""The grader's mutation corpus: the reference solution with one deliberate change each.

A wrong variant names the check it must fail; ``local`` variants must fail that check and no
other (their bug cannot affect anything else), the others may also lose points elsewhere (a
wrong model also flies badly). A correct variant is written differently from the reference
and must score full marks. Each edit must match the solution text exactly once, so the corpus
cannot silently stop testing anything when the solution changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pidrone.services.student import DEFAULT_STUDENT_FILE
from pidrone.services.tools.classroom import REPO_ROOT

SOLUTION = REPO_ROOT / "solutions" / DEFAULT_STUDENT_FILE

TRANSITION = "Transition function"
MEASUREMENT = "Measurement function"
INITIALIZATION = "Initialization"
ASYNC = "Asynchronous inputs"
SCENARIOS = "Whole filter on scenarios"

PREDICT_IR = """                self.update_input_time(data)
                self.ukf.predict(dt=self.dt, u=self.last_control_input)
                self.ukf.update(self.last_measurement_vector)
"""
PREDICT_IMU = """                self.update_input_time(data)
                self.ukf.predict(dt=self.dt, u=self.last_control_input)
                self.publish_current_state()
"""
END_SOLUTION = "                # END SOLUTION\n"


@dataclass(frozen=True)
class Variant:
    name: str
    edits: tuple[tuple[str, str], ...]
    must_fail: frozenset[str] = frozenset()
    local: bool = False
    why: str = ""
    renames: tuple[tuple[str, str], ...] = ()  # replaced everywhere

    def source(self) -> str:
        text = SOLUTION.read_text()
        for old, new in self.renames:
            if old not in text:
                raise AssertionError(f"{self.name}: nothing to rename: {old!r}")
            text = text.replace(old, new)
        for old, new in self.edits:
            count = text.count(old)
            if count != 1:
                raise AssertionError(f"{self.name}: edit matches {count} times: {old!r}")
            text = text.replace(old, new)
        return text

    def write(self, root: Path) -> Path:
        path = root / self.name / DEFAULT_STUDENT_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.source())
        return root / self.name


def wrong(
    name: str, fails: str, *edits: tuple[str, str], local: bool = False, why: str = ""
) -> Variant:
    return Variant(name, tuple(edits), frozenset({fails}), local, why)


B_LINE = "        B = np.array([[0.5 * dt * dt], [dt]])\n"
F_LINE = "        F = np.array([[1.0, dt], [0.0, 1.0]])\n"
RETURN_FX = "        return F @ x + B @ u\n"
RETURN_HX = "        return H @ x\n"
R_LINE = "        self.ukf.R = np.array([[0.0005]])\n"

WRONG = [
    wrong(
        "sign-of-u",
        TRANSITION,
        (B_LINE, "        B = np.array([[-0.5 * dt * dt], [-dt]])\n"),
        why="the control input enters with the wrong sign",
    ),
    wrong("missing-half", TRANSITION, (B_LINE, "        B = np.array([[dt * dt], [dt]])\n")),
    wrong(
        "no-velocity-in-position",
        TRANSITION,
        (F_LINE, "        F = np.array([[1.0, 0.0], [0.0, 1.0]])\n"),
    ),
    wrong("u-without-dt", TRANSITION, (B_LINE, "        B = np.array([[0.5 * dt * dt], [1.0]])\n")),
    wrong(
        "velocity-without-dt",
        TRANSITION,
        (F_LINE, "        F = np.array([[1.0, 1.0], [0.0, 1.0]])\n"),
    ),
    wrong("gravity-added", TRANSITION, (RETURN_FX, "        return F @ x + B @ (u - 9.81)\n")),
    wrong(
        "returns-column", TRANSITION, (RETURN_FX, "        return (F @ x + B @ u).reshape(2, 1)\n")
    ),
    wrong("ignores-u", TRANSITION, (RETURN_FX, "        return F @ x\n")),
    wrong(
        "h-measures-velocity",
        MEASUREMENT,
        ("        H = np.array([[1.0, 0.0]])\n", "        H = np.array([[0.0, 1.0]])\n"),
    ),
    wrong("h-returns-matrix", MEASUREMENT, (RETURN_HX, "        return (H @ x).reshape(1, 1)\n")),
    wrong("h-returns-state", MEASUREMENT, (RETURN_HX, "        return x\n")),
    wrong("r-is-std", INITIALIZATION, (R_LINE, "        self.ukf.R = np.array([[0.0224]])\n")),
    wrong("r-zero", INITIALIZATION, (R_LINE, "        self.ukf.R = np.array([[0.0]])\n")),
    wrong("r-wrong-shape", INITIALIZATION, (R_LINE, "        self.ukf.R = np.eye(2) * 0.0005\n")),
    wrong(
        "q-zero",
        INITIALIZATION,
        ("        self.accel_var = 0.05\n", "        self.accel_var = 0.0\n"),
    ),
    wrong(
        "forgot-initialize-input-time",
        INITIALIZATION,
        ("                self.initialize_input_time(data)\n", ""),
    ),
    wrong(
        "x0-zero",
        INITIALIZATION,
        (
            "                self.ukf.x = np.array([data.range, 0.0])\n",
            "                self.ukf.x = np.array([0.0, 0.0])\n",
        ),
    ),
    wrong(
        "p0-not-r",
        INITIALIZATION,
        ("                self.ukf.P[0, 0] = self.ukf.R[0, 0]\n", ""),
        local=True,
    ),
    wrong(
        "velocity-starts-moving",
        INITIALIZATION,
        (
            "                self.ukf.x = np.array([data.range, 0.0])\n",
            "                self.ukf.x = np.array([data.range, 0.5])\n",
        ),
    ),
    wrong(
        "update-without-predict",
        ASYNC,
        (PREDICT_IR, "                self.ukf.update(self.last_measurement_vector)\n"),
    ),
    wrong(
        "no-predict-on-imu",
        ASYNC,
        (
            PREDICT_IMU,
            "                self.publish_current_state()\n",
        ),
    ),
    wrong(
        "wall-clock-dt",
        ASYNC,
        (
            "        time = msg.header.utime / 1e6\n        self.dt",
            "        import time as clock\n\n        time = clock.time()\n        self.dt",
        ),
    ),
    wrong(
        "ignores-in-callback",
        ASYNC,
        (
            'and update with it."""\n        if self.in_callback:\n            return\n',
            'and update with it."""\n',
        ),
        local=True,
    ),
    wrong(
        "negative-dt-allowed",
        ASYNC,
        ("        if self.dt < 0.0:\n", "        if False:  # never clamps\n"),
        local=True,
    ),
    wrong(
        "update-then-predict",
        ASYNC,
        (
            PREDICT_IR,
            "                self.update_input_time(data)\n"
            "                self.ukf.update(self.last_measurement_vector)\n"
            "                self.ukf.predict(dt=self.dt, u=self.last_control_input)\n",
        ),
    ),
    wrong(
        "no-publish-on-imu",
        ASYNC,
        (
            PREDICT_IMU,
            "                self.update_input_time(data)\n"
            "                self.ukf.predict(dt=self.dt, u=self.last_control_input)\n",
        ),
    ),
    wrong(
        "dt-in-milliseconds",
        ASYNC,
        (
            "        time = msg.header.utime / 1e6\n        self.dt",
            "        time = msg.header.utime / 1e3\n        self.dt",
        ),
        (
            "        self.last_time = msg.header.utime / 1e6\n",
            "        self.last_time = msg.header.utime / 1e3\n",
        ),
    ),
    wrong(
        "double-update",
        ASYNC,
        (
            PREDICT_IR,
            PREDICT_IR + "                self.ukf.update(self.last_measurement_vector)\n",
        ),
    ),
    wrong(
        "q-far-too-small",
        SCENARIOS,
        ("        self.accel_var = 0.05\n", "        self.accel_var = 0.0002\n"),
    ),
    wrong(
        "q-far-too-large",
        SCENARIOS,
        ("        self.accel_var = 0.05\n", "        self.accel_var = 200.0\n"),
    ),
    wrong(
        "control-from-x-axis",
        SCENARIOS,
        (
            "            self.last_control_input = np.array([data.linear_acceleration[2]])\n",
            "            self.last_control_input = np.array([data.linear_acceleration[0]])\n",
        ),
    ),
]

CORRECT = [
    Variant("reference", ()),
    Variant(
        "explicit-kinematics",
        (
            (
                F_LINE + B_LINE + RETURN_FX,
                "        z, z_dot = x\n        a = u[0]\n"
                "        return np.array([z + z_dot * dt + 0.5 * a * dt**2, z_dot + a * dt])\n",
            ),
        ),
    ),
    Variant("handout-form", ((B_LINE, "        B = np.array([[0.0], [dt]])\n"),)),
    Variant("other-q", (("        self.accel_var = 0.05\n", "        self.accel_var = 0.08\n"),)),
    Variant("measured-r", ((R_LINE, "        self.ukf.R = np.array([[4.94e-4]])\n"),)),
    Variant(
        "h-by-indexing",
        (
            (
                ("        H = np.array([[1.0, 0.0]])\n" + RETURN_HX),
                "        return np.array([x[0]])\n",
            ),
        ),
    ),
    Variant(
        "r-from-attribute",
        (
            (
                R_LINE,
                "        self.ir_variance = 5e-4\n"
                "        self.ukf.R = np.array([[self.ir_variance]])\n",
            ),
        ),
    ),
    Variant(
        "new-u-on-imu",
        (
            (
                PREDICT_IMU + END_SOLUTION + "            self.last_control_input = np.array("
                "[data.linear_acceleration[2]])\n",
                "                self.last_control_input = np.array("
                "[data.linear_acceleration[2]])\n" + PREDICT_IMU + END_SOLUTION,
            ),
        ),
    ),
    Variant(
        "other-names",
        (),
        renames=(
            ("self.last_control_input", "self.u_held"),
            ("self.last_measurement_vector", "self.z_latest"),
            ("self.ready_to_filter", "self.initialised"),
        ),
    ),
]
