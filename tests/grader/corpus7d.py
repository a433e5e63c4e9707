"""The 7-D grader's mistake corpus: the 7-D solution with one deliberate change each, as
:mod:`.corpus` is the 2-D one's (each edit must match the solution exactly once). Each must
lose its own check's points and no other: the flights run what a check found wrong as the
course's (``stood_in`` is what their feedback says they ran so; empty when nothing was)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pidrone.services.student import STUDENT_FILE_7D
from pidrone.services.tools.classroom import REPO_ROOT

SOLUTION_7D = REPO_ROOT / "solutions" / STUDENT_FILE_7D
TRANSITION = "Transition function"
MEASUREMENT = "Measurement functions"
INITIALIZATION = "Initialization"
ASYNC = "Asynchronous inputs"
SCENARIOS = "Whole filter on scenarios"
ROTATE = "        a_world = frames.level_to_world(x[YAW], u)\n"


@dataclass(frozen=True)
class Variant7d:
    name: str
    edit: tuple[str, str]
    must_fail: frozenset[str]
    stood_in: str  # the words of the flights' stand-in sentence that name this mistake

    def write(self, root: Path) -> Path:
        text = SOLUTION_7D.read_text()
        old, new = self.edit
        if text.count(old) != 1:
            raise AssertionError(f"{self.name}: edit matches {text.count(old)} times: {old!r}")
        path = root / self.name / STUDENT_FILE_7D
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text.replace(old, new))
        return root / self.name


def _v(name: str, old: str, new: str, fails: str, stood_in: str = "") -> Variant7d:
    return Variant7d(name, (old, new), frozenset({fails}), stood_in)


WRONG_7D = [
    _v(
        "rotation-direction",
        ROTATE,
        "        a_world = frames.level_to_world(-x[YAW], u)\n",
        TRANSITION,
        stood_in="the course's own state transition function",
    ),
    _v(
        "body-world-mix-up",
        ROTATE,
        "        a_world = np.asarray(u, dtype=float)\n",
        TRANSITION,
        stood_in="the course's own state transition function",
    ),
    _v(
        "yaw-not-wrapped",
        "        y[2] = frames.wrap_angle(y[2])\n",
        "",
        MEASUREMENT,
        stood_in="yaw-aware residual and mean for the pose's update",
    ),
    _v(
        "flow-not-scaled",
        "        return frames.world_to_level(x[YAW], x[VELOCITY][:2])\n",
        "        return frames.world_to_level(x[YAW], x[VELOCITY][:2]) / x[Z]\n",
        MEASUREMENT,
        stood_in="optical flow measurement function",
    ),
    _v(
        "pose-fused-when-invalid",
        "        if not data.valid:\n            return  # the image matched",
        "        if False:\n            return  # the image matched",
        ASYNC,
        stood_in="without the invalid camera poses",
    ),
    _v(
        "u-in-the-world-frame",
        "            self.last_control_input = frames.level_acceleration(data)\n",
        "            self.last_control_input = np.array(data.linear_acceleration)\n",
        ASYNC,
        stood_in="each IMU acceleration handed over in the level frame",
    ),
    _v(
        "flow-r-is-std",
        "        self.measurement_cov_optical_flow = np.diag([0.05**2, 0.05**2])\n",
        "        self.measurement_cov_optical_flow = np.diag([0.05, 0.05])\n",
        INITIALIZATION,
        stood_in="R for the optical flow",
    ),
    _v(
        "pose-not-where-it-starts",
        "                    self.ukf.x[[X, Y, YAW]] = self.last_camera_pose\n",
        "",
        INITIALIZATION,
    ),
]
