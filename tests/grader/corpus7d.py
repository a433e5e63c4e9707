"""The 7-D grader's mistake corpus: the 7-D solution with one deliberate change each, as
:mod:`.corpus` is the 2-D one's (each edit must match the solution exactly once)."""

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
    local: bool  # fails these checks and no other

    def write(self, root: Path) -> Path:
        text = SOLUTION_7D.read_text()
        old, new = self.edit
        if text.count(old) != 1:
            raise AssertionError(f"{self.name}: edit matches {text.count(old)} times: {old!r}")
        path = root / self.name / STUDENT_FILE_7D
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text.replace(old, new))
        return root / self.name


def _v(name: str, old: str, new: str, *fails: str, local: bool = True) -> Variant7d:
    return Variant7d(name, (old, new), frozenset(fails), local)


WRONG_7D = [
    _v(
        "rotation-direction",
        ROTATE,
        "        a_world = frames.level_to_world(-x[YAW], u)\n",
        TRANSITION,
        local=False,  # a wrong model also flies badly
    ),
    _v(
        "body-world-mix-up",
        ROTATE,
        "        a_world = np.asarray(u, dtype=float)\n",
        TRANSITION,
        local=False,
    ),
    _v("yaw-not-wrapped", "        y[2] = frames.wrap_angle(y[2])\n", "", MEASUREMENT, local=False),
    _v(
        "flow-not-scaled",
        "        return frames.world_to_level(x[YAW], x[VELOCITY][:2])\n",
        "        return frames.world_to_level(x[YAW], x[VELOCITY][:2]) / x[Z]\n",
        MEASUREMENT,
        local=False,
    ),
    _v(
        "pose-fused-when-invalid",
        "        if not data.valid:\n            return  # the image matched",
        "        if False:\n            return  # the image matched",
        ASYNC,
        local=False,  # the flights' dropouts fuse zeros: they fly badly too
    ),
    _v(
        "u-in-the-world-frame",
        "            self.last_control_input = frames.level_acceleration(data)\n",
        "            self.last_control_input = np.array(data.linear_acceleration)\n",
        ASYNC,
        local=False,
    ),
    _v(
        "flow-r-is-std",
        "        self.measurement_cov_optical_flow = np.diag([0.05**2, 0.05**2])\n",
        "        self.measurement_cov_optical_flow = np.diag([0.05, 0.05])\n",
        INITIALIZATION,
        local=False,  # 20 times the variance: P no longer says how far off the estimate is
    ),
    _v(
        "pose-not-where-it-starts",
        "                    self.ukf.x[[X, Y, YAW]] = self.last_camera_pose\n",
        "",
        INITIALIZATION,
    ),
]
