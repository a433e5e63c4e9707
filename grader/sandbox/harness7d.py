"""The 7-D assignment's tasks in the sandbox: its class driven as the handout drives it, raw
numbers back (as :mod:`.harness` does for the 2-D filter; nothing here knows the answers).

Runs in the sandboxed child (a file of ``CHILD_FILES``); listed in the child's ``TASKS``.
"""

from __future__ import annotations

import functools
from types import ModuleType
from typing import Any

import numpy as np

from pidrone.grader.sandbox.handout import each
from pidrone.grader.sandbox.harness import TaskFunction, _published_states, replay_node
from pidrone.grader.sandbox.tracebacks import describe
from pidrone.services.student import CLASS_NAME_7D

HANDOUT_NAMES_7D = (
    "state_transition_function",
    "measurement_function_ir",
    "measurement_function_optical_flow",
    "measurement_function_camera_pose",
    "ir_data_callback",
    "imu_data_callback",
    "optical_flow_data_callback",
    "camera_pose_data_callback",
    "publish_current_state",
    "start_loop",
)
MEASUREMENTS_7D = {
    "ir": "measurement_function_ir",
    "flow": "measurement_function_optical_flow",
    "pose": "measurement_function_camera_pose",
}
_UPPER = np.triu_indices(7)  # a covariance travels as its upper triangle (28 numbers)


def _bare(module: ModuleType) -> Any:
    """An instance whose ``__init__`` has not run: the pure functions need none of it (an
    unfinished TODO in the constructor must not hide a correct function)."""
    cls = getattr(module, CLASS_NAME_7D)
    return cls.__new__(cls)


def _call_on_x(owner: Any, name: str, case: dict) -> Any:
    return getattr(owner, name)(np.array(case["x"], dtype=float))


def probe7d(module: ModuleType, params: dict) -> dict:
    """Which of the 7-D handout's methods the class defines, without building it."""
    cls = getattr(module, CLASS_NAME_7D)
    return {"names": {name: callable(getattr(cls, name, None)) for name in HANDOUT_NAMES_7D}}


def transition7d(module: ModuleType, params: dict) -> dict:
    """``state_transition_function(x, dt, u)`` on each case, x and u as 1-D arrays."""
    owner = _bare(module)
    return {
        "outputs": each(
            params["cases"],
            lambda c: owner.state_transition_function(
                np.array(c["x"], dtype=float), float(c["dt"]), np.array(c["u"], dtype=float)
            ),
        )
    }


def measurement7d(module: ModuleType, params: dict) -> dict:
    """Each of the three measurement functions on each state, x as a 1-D array, and the
    pose's residual ``residual_camera_pose(a, b)`` on each pair."""
    owner = _bare(module)
    outputs = {}
    for sensor, name in MEASUREMENTS_7D.items():
        outputs[sensor] = each(params["states"], functools.partial(_call_on_x, owner, name))
    outputs["residual"] = each(
        params["residual_cases"],
        lambda c: owner.residual_camera_pose(
            np.array(c["a"], dtype=float), np.array(c["b"], dtype=float)
        ),
    )
    return outputs


def replay7d(module: ModuleType, params: dict) -> dict:
    """The unmodified class and its ``start_loop()`` over sensor events in virtual time: each
    7-D estimate published, ``[header utime, mean (7), P's upper triangle (28)]``."""
    node, errors = replay_node(params)
    outcome = ""
    try:
        estimator = getattr(module, CLASS_NAME_7D)(
            node, loop_hz=params.get("loop_hz", 30.0), ir_throttled=False, imu_throttled=False
        )
        estimator.start_loop()
        node.spin()
    except Exception as exc:
        outcome = describe(exc)
    if node.fatal_error is not None:
        outcome = describe(node.fatal_error)
    states, bad = [], 0
    for _, msg in _published_states(node):
        if msg is None or msg.n != 7 or len(msg.mean) != 7 or len(msg.covariance) != 7:
            bad += 1
            continue
        cov = np.array(msg.covariance, dtype=float)
        if cov.shape != (7, 7):
            bad += 1
            continue
        states.append([int(msg.header.utime), *map(float, msg.mean), *cov[_UPPER].tolist()])
    return {"states": states, "undecodable": bad, "error": outcome, "log": errors.messages}


TASKS_7D: dict[str, TaskFunction] = {
    "probe7d": probe7d,
    "transition7d": transition7d,
    "measurement7d": measurement7d,
    "replay7d": replay7d,
}
