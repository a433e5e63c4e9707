"""The student's class as the harness's tasks drive it: built as the handout builds it, the
names the handout fixes, the messages its callbacks take, its return values as JSON data.

Runs in the sandboxed child (a file of ``CHILD_FILES``), shared by :mod:`.harness` and
:mod:`.traces`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from types import ModuleType
from typing import Any

import numpy as np

from pidrone.grader.sandbox.tracebacks import HandoutNameMissing, describe
from pidrone.interfaces import ReplayNode, imu_t, range_t
from pidrone.interfaces.keys import Keys
from pidrone.services.student import CLASS_NAME

DRONE = "grader"  # the drone of the harness's nodes; the parent's scenarios use its keys
KEYS = Keys(DRONE)


def build(module: ModuleType, node: ReplayNode, loop_hz: float = 30.0) -> Any:
    """``UKFStateEstimator2D(node, loop_hz=..., ir_throttled=False, imu_throttled=False)``."""
    return getattr(module, CLASS_NAME)(
        node, loop_hz=loop_hz, ir_throttled=False, imu_throttled=False
    )


def handout_attribute(estimator: Any, name: str, what: str) -> Any:
    """``estimator.<name>``, a name the handout fixes; its absence is the submission's to fix
    (said so), not an error of the grader's."""
    try:
        return getattr(estimator, name)
    except AttributeError as exc:
        raise HandoutNameMissing(
            f"your {CLASS_NAME} has no attribute {name!r} ({what}): {exc}"
        ) from None


def control_input(args: tuple, kwargs: dict) -> Any:
    """The u of a FilterPy ``predict(dt, UT, fx, **fx_args)`` call: ``u=``, or the ``u`` bound
    into an ``fx`` passed as a ``functools.partial`` (a lambda's cannot be read); None when
    neither is there."""
    if "u" in kwargs:
        return kwargs["u"]
    fx = kwargs.get("fx", args[2] if len(args) > 2 else None)
    return fx.keywords.get("u") if isinstance(fx, functools.partial) else None


def as_list(value: Any) -> Any:
    """A student's return value as JSON data, keeping its shape visible (``{"none": true}``
    for None: a function without a ``return`` must not read as an array of NaN)."""
    if value is None:
        return {"none": True}
    array = np.asarray(value, dtype=float)
    return {"shape": list(array.shape), "values": array.ravel().tolist()}


def each(items: list[dict], call: Callable[[dict], Any]) -> list[dict]:
    """Run ``call`` on every item; an exception in one item does not lose the others."""
    results = []
    for item in items:
        try:
            results.append({"ok": as_list(call(item))})
        except Exception as exc:
            results.append({"error": describe(exc)})
    return results


def matrix(value: Any) -> Any:
    """A matrix the filter holds, as :func:`as_list` gives it, or why it is not one."""
    try:
        return as_list(value)
    except (TypeError, ValueError) as exc:
        return {"error": f"not a numeric matrix: {exc}"}


def range_msg(utime: int, z: float, seq: int = 0) -> range_t:
    msg = range_t()
    msg.header.utime, msg.header.seq, msg.header.frame_id = utime, seq, "range_sensor"
    msg.range, msg.min_range, msg.max_range = z, 0.0, 3.0
    return msg


def imu_msg(utime: int, accel_z: float, seq: int = 0) -> imu_t:
    msg = imu_t()
    msg.header.utime, msg.header.seq, msg.header.frame_id = utime, seq, "body_z_up"
    msg.orientation = [1.0, 0.0, 0.0, 0.0]
    msg.linear_acceleration = [0.0, 0.0, accel_z]
    return msg
