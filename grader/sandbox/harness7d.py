"""The 7-D assignment's tasks in the sandbox: its class driven as the handout drives it, raw
numbers back (as :mod:`.harness` does for the 2-D filter; nothing here knows the answers).

Runs in the sandboxed child (a file of ``CHILD_FILES``); listed in the child's ``TASKS``.
"""

from __future__ import annotations

import functools
from types import ModuleType
from typing import Any

import numpy as np

from pidrone.grader.sandbox.handout import control_input, each, handout_attribute, matrix
from pidrone.grader.sandbox.harness import (
    TaskFunction,
    _published_states,
    replay_node,
    run_filter,
)
from pidrone.interfaces import ReplayNode
from pidrone.services import ukf7d_model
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
    """The class and its ``start_loop()`` over sensor events in virtual time: each 7-D estimate
    published, ``[header utime, mean (7), P's upper triangle (28)]``. Unmodified, unless
    ``params["stand_ins"]`` names parts to run as the course's (:func:`stand_in`)."""
    node, errors = replay_node(params)

    def make() -> Any:
        estimator = _build_7d(module, node, params)
        if params.get("stand_ins"):
            ukf = handout_attribute(estimator, "ukf", "the handout's FilterPy filter, self.ukf")
            stand_in(ukf, params["stand_ins"])
        return estimator

    outcome = run_filter(node, make)
    states, bad = _states_7d(node)
    return {"states": states, "undecodable": bad, "error": outcome, "log": errors.messages}


def _course_h(h: Any) -> Any:
    """A course measurement function as FilterPy calls ``hx`` (the filter's own arguments to
    it ignored: the course's needs none)."""

    def hx(x: Any, **_: Any) -> np.ndarray:
        return np.asarray(h(np.asarray(x, dtype=float)))

    return hx


# The course's measurement functions by the size of the reading an update fuses.
_COURSE_H = {
    1: ("ir", _course_h(ukf7d_model.range_measurement)),
    2: ("flow", _course_h(ukf7d_model.flow_measurement)),
    3: ("pose", _course_h(ukf7d_model.pose_measurement)),
}


def _course_transition(x: Any, dt: float, u: Any = None, **_: Any) -> np.ndarray:
    level = np.zeros(3) if u is None else np.asarray(u, dtype=float).ravel()
    return ukf7d_model.transition(np.asarray(x, dtype=float), dt, level)


def stand_in(ukf: Any, stand_ins: dict) -> None:
    """Run the parts the parent names as the course's model, in this FilterPy filter's predict
    and update (whatever the filter passes them): ``stand_ins["functions"]`` of
    ``"transition"``, ``"ir"``, ``"flow"``, ``"pose"`` (a measurement function, told by the
    size of z) and ``"residual"`` (the pose update's residual and mean), and
    ``stand_ins["noise"]``, an R by sensor."""
    functions = set(stand_ins.get("functions", ()))
    noise = {sensor: np.array(r, dtype=float) for sensor, r in stand_ins.get("noise", {}).items()}
    predict, update = ukf.predict, ukf.update
    if "transition" in functions:

        def predict_as_course(
            dt: Any = None, UT: Any = None, fx: Any = None, **fx_args: Any
        ) -> Any:
            u = control_input((dt, UT, fx), fx_args)
            return predict(dt, UT, _course_transition, **{**fx_args, "u": u})

        ukf.predict = predict_as_course

    def update_as_course(
        z: Any, R: Any = None, UT: Any = None, hx: Any = None, **hx_args: Any
    ) -> Any:
        sensor, course_hx = _COURSE_H.get(int(np.size(z)), ("", None))
        if sensor in functions:
            hx = course_hx
        R = noise.get(sensor, R)
        if sensor != "pose" or "residual" not in functions:
            return update(z, R, UT, hx, **hx_args)
        held = ukf.residual_z, ukf.z_mean
        ukf.residual_z, ukf.z_mean = ukf7d_model.pose_residual, ukf7d_model.pose_mean
        try:
            return update(z, R, UT, hx, **hx_args)
        finally:
            ukf.residual_z, ukf.z_mean = held

    if functions - {"transition"} or noise:
        ukf.update = update_as_course


class HeaderTimeNode(ReplayNode):
    """A replay node that knows, while a callback runs, the header time of the message it was
    given (None outside one: in the student's loop)."""

    delivering: int | None = None

    def _deliveries(self, key: str, payload: bytes) -> list[tuple[Any, Any]]:
        return [(self._tagged(d), item) for d, item in super()._deliveries(key, payload)]

    def _tagged(self, deliver: Any) -> Any:
        def tagged(key: str, item: Any) -> None:
            self.delivering = getattr(getattr(item, "header", None), "utime", None)
            try:
                deliver(key, item)
            finally:
                self.delivering = None

        return tagged


class FilterCalls7d:
    """Wraps the student's ``ukf.predict`` and ``ukf.update`` to record each call: the
    virtual time, the header time of the message being delivered (None in the student's
    loop), dt and u of a prediction (and x and P before it), z and R of an update (the R
    passed, or the one held) and whether its ``residual_z`` is still FilterPy's plain one."""

    def __init__(self, ukf: Any, node: HeaderTimeNode) -> None:
        self.calls: list[dict] = []
        self._ukf, self._node = ukf, node
        self._wrap("predict", self._describe_predict)
        self._wrap("update", self._describe_update)

    def _describe_predict(self, args: tuple, kwargs: dict) -> dict:
        dt = kwargs.get("dt", args[0] if args else None)
        return {
            "dt": _number(getattr(self._ukf, "_dt", None) if dt is None else dt),
            "u": matrix(control_input(args, kwargs)),
            "x": matrix(self._ukf.x),
            "P": matrix(self._ukf.P),
        }

    def _describe_update(self, args: tuple, kwargs: dict) -> dict:
        r = kwargs.get("R", args[1] if len(args) > 1 else None)
        return {
            "z": matrix(args[0] if args else kwargs.get("z")),
            "R": matrix(getattr(self._ukf, "R", None) if r is None else r),
            # FilterPy's default residual: the pose's update left without its hook
            "residual_is_subtract": getattr(self._ukf, "residual_z", None) is np.subtract,
        }

    def _wrap(self, name: str, describe_call: Any) -> None:
        original = getattr(self._ukf, name)

        def recorded(*args: Any, **kwargs: Any) -> Any:
            entry = {
                "call": name,
                "now": self._node.now_utime(),
                "header": self._node.delivering,
                **describe_call(args, kwargs),
            }
            self.calls.append(entry)
            return original(*args, **kwargs)

        setattr(self._ukf, name, recorded)


def _number(value: Any) -> float | None:
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def flight7d(module: ModuleType, params: dict) -> dict:
    """The unmodified class and its ``start_loop()`` over a short scripted flight in virtual
    time (``params["events"]``, as :func:`replay7d` takes them): every predict and update it
    makes (:class:`FilterCalls7d`), the filter's dimensions as built, and each estimate
    published as :func:`replay7d` gives them. Either form of the handout (updates in the
    callbacks, or in the loop) shows in the same record."""
    node, errors = replay_node(params, HeaderTimeNode)
    assert isinstance(node, HeaderTimeNode)
    answer: dict[str, Any] = {"calls": []}

    def make() -> Any:
        estimator = _build_7d(module, node, params)
        ukf = handout_attribute(estimator, "ukf", "the handout's FilterPy filter, self.ukf")
        answer["dim_x"] = getattr(ukf, "_dim_x", None)
        answer["calls"] = FilterCalls7d(ukf, node).calls
        return estimator

    answer["error"] = run_filter(node, make)
    answer["states"] = _states_7d(node)[0]
    answer["log"] = errors.messages
    return answer


def _build_7d(module: ModuleType, node: ReplayNode, params: dict) -> Any:
    """``UKFStateEstimator7D(node, loop_hz=..., ir_throttled=False, imu_throttled=False)``."""
    return getattr(module, CLASS_NAME_7D)(
        node, loop_hz=params.get("loop_hz", 30.0), ir_throttled=False, imu_throttled=False
    )


def _states_7d(node: ReplayNode) -> tuple[list[list[float]], int]:
    """Each 7-D estimate published, ``[header utime, mean (7), P's upper triangle (28)]``, and
    how many publications were not one."""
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
    return states, bad


TASKS_7D: dict[str, TaskFunction] = {
    "probe7d": probe7d,
    "transition7d": transition7d,
    "measurement7d": measurement7d,
    "replay7d": replay7d,
    "flight7d": flight7d,
}
