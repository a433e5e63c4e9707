"""Real-world-shaped submissions: 2D UKFs written the ways students really write them (the
handout's loop form, the original course's code style, a ROS 2 port, lists, column vectors,
FilterPy's Q helpers), none derived from ``solutions/``, and the mistakes real students make
in them, each as one edit of one of those files.

Each correct file must score full marks; each mistake must lose points only in the checks it
names, with its cause said in the feedback of the first of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pidrone.grader.checks import rubric

HERE = Path(__file__).resolve().parent
CORRECT = (
    "loop_form",
    "loop_coasting",
    "course_loop",
    "course_style",
    "ros2_port",
    "q_discrete",
    "lists_simple",
    "column_vectors",
)
TRANSITION, MEASUREMENT, INIT, ASYNC, WHOLE = (item.name for item in rubric.RUBRIC)


@dataclass(frozen=True)
class Mistake:
    """One real mistake: ``old`` replaced by ``new`` in the correct file ``base``."""

    name: str
    base: str
    old: str
    new: str
    named: str  # the check whose feedback must name the cause
    cause: str  # words that feedback must contain
    may_lose: frozenset[str]  # every check allowed to lose points (includes ``named``)

    def source(self) -> str:
        text = (HERE / f"{self.base}.py").read_text()
        if text.count(self.old) != 1:
            raise AssertionError(f"{self.name}: the edit does not apply once to {self.base}.py")
        return text.replace(self.old, self.new)


def _mistake(
    name: str, base: str, old: str, new: str, named: str, cause: str, *also: str
) -> Mistake:
    return Mistake(name, base, old, new, named, cause, frozenset({named, *also}))


MISTAKES = (
    _mistake(
        "loop-refuses-stale-readings",
        "loop_form",
        "reading, self.pending_range = self.pending_range, None",
        "reading = self.pending_range",
        ASYNC,
        "fuses old readings again",
        WHOLE,
    ),
    _mistake(
        "original-course-loop",  # re-fuses the last reading, dt between the last two readings
        "course_loop",
        "            if self.ready_to_filter and self.got_new_range:\n"
        "                self.got_new_range = False\n",
        "            if self.ready_to_filter and self.last_range_msg is not None:\n",
        ASYNC,
        "fuses old readings again",
        WHOLE,
    ),
    _mistake(
        "wall-clock-dt",
        "course_style",
        "new_time = msg.header.utime * 1e-6",
        "new_time = __import__('time').time()",
        ASYNC,
        "wall-clock",
        WHOLE,
        INIT,
    ),
    _mistake(
        "dt-between-last-two-readings",
        "course_style",
        "            self.update_input_time(data)\n            self.ukf_predict()\n"
        "            measurement_z",
        "            now = data.header.utime * 1e-6\n"
        "            last_ir = getattr(self, 'last_ir', self.last_state_transition_time)\n"
        "            self.dt = max(0.0, now - last_ir)\n"
        "            self.last_ir = max(now, last_ir)\n"
        "            self.last_state_transition_time = max(now, self.last_state_transition_time)\n"
        "            self.ukf_predict()\n            measurement_z",
        ASYNC,
        "time since the previous range reading",
        WHOLE,
    ),
    _mistake(
        "clock-moves-back-after-out-of-order",
        "course_style",
        "            self.dt = 0.0\n        else:\n            self.last_state_transition_time",
        "            self.dt = 0.0\n        if True:\n            self.last_state_transition_time",
        ASYNC,
        "clock moved back",
    ),
    _mistake(
        "r-is-a-standard-deviation",
        "q_discrete",
        "self.ukf.R *= 5e-4",
        "self.ukf.R *= 5e-4**0.5",
        INIT,
        "standard deviation",
        WHOLE,
    ),
    _mistake(
        "no-publish-on-first-reading",
        "course_style",
        "            self.check_if_ready_to_filter()\n            self.publish_current_state()\n",
        "            self.check_if_ready_to_filter()\n",
        ASYNC,
        "the first reading, too, should publish",
    ),
    _mistake(
        "gravity-added-to-u",
        "course_style",
        "self.last_control_input = np.array([data.linear_acceleration[2]])",
        "self.last_control_input = np.array([data.linear_acceleration[2] + 9.81])",
        ASYNC,
        "gravity was added",
        WHOLE,
    ),
    _mistake(
        "update-before-predict",
        "course_style",
        "            self.ukf_predict()\n            measurement_z = np.array([data.range])\n"
        "            self.ukf.update(measurement_z)\n",
        "            measurement_z = np.array([data.range])\n"
        "            self.ukf.update(measurement_z)\n            self.ukf_predict()\n",
        ASYNC,
        "expected predict then update",
        WHOLE,
    ),
    _mistake(
        "ros2-port-never-sets-ukf-r",
        "ros2_port",
        "        self.ukf.R = self.range_cov\n",
        "",
        INIT,
        "self.ukf.R is not set",
    ),
    _mistake(
        "measurement-without-return",
        "q_discrete",
        "        return x[[0]]\n",
        "        x[[0]]\n",
        MEASUREMENT,
        "returns None (no return statement?)",
        ASYNC,
        WHOLE,
    ),
    _mistake(
        "course-r-far-below-these-flights",
        "course_style",
        "self.ukf.R = np.array([5.0e-04])",
        "self.ukf.R = np.array([2.2221e-05])",
        WHOLE,
        "smaller than the variance of these flights' IR readings",
    ),
    _mistake(
        "course-filterpy-argument",
        "course_style",
        "            points=sigma_points,\n",
        "            points=sigma_points,\n            compute_log_likelihood=False,\n",
        INIT,
        "compute_log_likelihood",
        ASYNC,
        WHOLE,
    ),
)
