"""The scheduling traces: the student's class driven message by message, every predict and
update it makes recorded with where it was made (which loop tick, in a callback or in the
loop, during another callback), for the checks of the asynchronous behaviour.

Runs in the sandboxed child (a file of ``CHILD_FILES``); :data:`.harness.TASKS` lists its
tasks, ``async`` (:func:`async_trace`) and ``loop`` (:func:`loop_trace`).
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable
from types import ModuleType
from typing import Any

import numpy as np

from pidrone.grader.sandbox.handout import (
    DRONE,
    KEYS,
    build,
    control_input,
    each,
    handout_attribute,
    imu_msg,
    matrix,
    range_msg,
)
from pidrone.grader.sandbox.tracebacks import describe
from pidrone.interfaces import ReplayNode, imu_t, range_t

# How long a message delivered during another callback may take before it counts as waiting
# for that callback to end (a lock): an honest early return takes microseconds.
CONCURRENT_WAIT_S = 0.5
AFTERWARDS_WAIT_S = 3.0  # how long a waiting callback may take once the other has ended


class _StepTag(threading.local):
    """The scripted step this thread is delivering (None outside one)."""

    step: int | None = None


class TracingReplayNode(ReplayNode):
    """A replay node that knows, at any moment, which loop tick it is in and whether it is
    delivering a message to a callback (so a call can be placed in a callback or in the
    student's loop), and which inputs it has delivered so far."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.tick = 0
        self.delivering = False
        self.published: list[dict] = []

    def _advance_to(self, target_us: float) -> None:
        self.tick += 1
        self.delivering = True
        try:
            super()._advance_to(target_us)
        finally:
            self.delivering = False

    def _put_message(self, key: str, item: Any, encode: Callable[[Any], bytes] | None) -> None:
        super()._put_message(key, item, encode)
        self.published.append({"tick": self.tick, "in_callback": self.delivering})


class CallRecorder:
    """Wraps the student's ``ukf.predict``/``ukf.update`` and ``initialize_input_time`` to
    record how they are called: the arguments (dt, u; z and any R or hx passed to update), the
    R the filter held, where the call was made (tick, in a callback or the loop) and the state
    shape after it."""

    def __init__(self, estimator: Any, node: ReplayNode, states: list[list[float]]) -> None:
        self.calls: list[dict] = []
        self.hx_outputs: list[dict] | None = None
        self.tag = _StepTag()  # the scripted step being delivered on this thread, if any
        self.on_first_call: Callable[[], None] | None = None  # run once, inside the next call
        self._node = node
        self._states = states
        self._measurement = getattr(type(estimator), "measurement_function", None)
        ukf = handout_attribute(estimator, "ukf", "the handout's FilterPy filter, self.ukf")
        self._wrap(
            ukf,
            "predict",
            lambda kw, a: {
                "dt": _plain(kw.get("dt", a[0] if a else None)),
                # what FilterPy predicts over when dt is None: the constructor's dt
                "dt_default": _plain(getattr(ukf, "_dt", None)),
                "u": _plain(control_input(a, kw)),
                "Q": matrix(getattr(ukf, "Q", None)),  # the noise this prediction adds
            },
        )
        self._wrap(ukf, "update", self._describe_update)
        if callable(getattr(estimator, "initialize_input_time", None)):
            # the handout's helper, recorded where it exists: a student may inline it
            self._wrap(estimator, "initialize_input_time", lambda kw, a: {})
        self._ukf = ukf

    def _describe_update(self, kwargs: dict, args: tuple) -> dict:
        entry = {
            "z": _plain(args[0] if args else kwargs.get("z")),
            "R": _plain(kwargs["R"]) if kwargs.get("R") is not None else None,
            "R_held": _plain(getattr(self._ukf, "R", None)),
            "hx_passed": kwargs.get("hx") is not None,
        }
        hx = kwargs.get("hx")
        if (
            hx is not None
            and getattr(hx, "__func__", None) is not self._measurement
            and self.hx_outputs is None
        ):
            # the filter measures with a function of its own: that is the one to grade
            self.hx_outputs = each(
                [{"x": x} for x in self._states], lambda c: hx(np.array(c["x"], dtype=float))
            )
        return entry

    def _wrap(self, owner: Any, name: str, describe_args: Callable[[dict, tuple], dict]) -> None:
        original = getattr(owner, name)
        node = self._node

        def recorded(*args: Any, **kwargs: Any) -> Any:
            entry = {"call": name, **describe_args(kwargs, args)}
            entry["tick"] = getattr(node, "tick", 0)
            entry["in_callback"] = bool(getattr(node, "delivering", True))
            if self.tag.step is not None:
                entry["step"] = self.tag.step
            self.calls.append(entry)
            hook, self.on_first_call = self.on_first_call, None
            if hook is not None and name != "initialize_input_time":
                hook()  # another callback starts while this one is inside the filter
            elif hook is not None:
                self.on_first_call = hook
            result = original(*args, **kwargs)
            entry["x_shape"] = list(np.shape(self._ukf.x))
            return result

        setattr(owner, name, recorded)


def _plain(value: Any) -> Any:
    if value is None:
        return None
    try:
        return np.asarray(value, dtype=float).ravel().tolist()
    except (TypeError, ValueError):
        return repr(value)[:80]


class StepTracingNode(ReplayNode):
    """A replay node that files every publication under the scripted step whose callback made
    it (per thread: a second callback runs on a thread of its own)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.tag = _StepTag()
        self.published_by: dict[int, int] = {}

    def _put_message(self, key: str, item: Any, encode: Callable[[Any], bytes] | None) -> None:
        super()._put_message(key, item, encode)
        step = self.tag.step
        if step is not None and "/state/" in key:
            self.published_by[step] = self.published_by.get(step, 0) + 1


def async_trace(module: ModuleType, params: dict) -> dict:
    """Deliver a scripted sequence of range and IMU messages straight to the callbacks and
    record every predict/update call and every publication, each filed under the step whose
    callback made it.

    A step with ``"blocked": true`` is delivered while another callback is running, as the
    transport's threads do: on a thread of its own, during the first predict or update of the
    next step that is not blocked. Whatever the filter does about it (the handout's
    ``in_callback`` flag under any name, a lock, nothing) shows in where its calls land:
    ``"during"`` says, per blocked step, whether it returned while the other callback was
    still running (``"returned"``), waited for it (``"waited"``) or never ended (``"hung"``).
    """
    steps_in = params["steps"]
    node = StepTracingNode([], drone=DRONE)
    estimator = build(module, node)
    recorder = CallRecorder(estimator, node, params.get("hx_states", []))
    callbacks = {
        "range": handout_attribute(estimator, "ir_data_callback", "the range callback"),
        "imu": handout_attribute(estimator, "imu_data_callback", "the IMU callback"),
    }
    errors: dict[int, str] = {}
    during: dict[int, str] = {}
    waiting: list[tuple[int, threading.Thread]] = []

    def deliver(index: int) -> None:
        step = steps_in[index]
        node.tag.step = recorder.tag.step = index
        make = range_msg if step["kind"] == "range" else imu_msg
        try:
            callbacks[step["kind"]](make(step["utime"], step["value"], index))
        except Exception as exc:
            errors[index] = describe(exc)
        finally:
            node.tag.step = recorder.tag.step = None

    def start_blocked(pending: list[int]) -> None:
        for index in pending:
            thread = threading.Thread(target=deliver, args=(index,), daemon=True)
            thread.start()
            thread.join(CONCURRENT_WAIT_S)
            during[index] = "waited" if thread.is_alive() else "returned"
            if thread.is_alive():
                waiting.append((index, thread))

    pending: list[int] = []
    for index, step in enumerate(steps_in):
        if step.get("blocked"):
            pending.append(index)
            continue
        if pending:
            recorder.on_first_call = functools.partial(start_blocked, list(pending))
        deliver(index)
        if recorder.on_first_call is not None:  # the host never filtered: deliver them after
            recorder.on_first_call = None
            start_blocked(pending)
        pending = []
        for blocked_index, thread in waiting:
            thread.join(AFTERWARDS_WAIT_S)
            if thread.is_alive():
                during[blocked_index] = "hung"
        waiting = []
    steps = [
        {
            "calls": [c for c in recorder.calls if c.get("step") == i],
            "published": node.published_by.get(i, 0),
            "error": errors.get(i, ""),
        }
        for i in range(len(steps_in))
    ]
    order = [c.get("step") for c in recorder.calls]
    return {
        "steps": steps,
        "hx_outputs": recorder.hx_outputs,
        "order": [i if isinstance(i, int) else -1 for i in order],
        "during": {str(i): how for i, how in during.items()},
    }


def loop_trace(module: ModuleType, params: dict) -> dict:
    """Run the unmodified class and its ``start_loop()`` at ``loop_hz`` in virtual time over
    scripted range and IMU messages, recording every predict/update call (with its tick, and
    whether it ran in a callback or in the loop) and every publication.

    ``params["steps"]``: ``{"kind": "range"|"imu", "utime": delivery time µs, "value": ...,
    "stamp": header time µs (default: the delivery time)}``. A message delivered later than
    its header time stands for one that arrived out of order.
    """
    events = []
    for seq, step in enumerate(params["steps"]):
        stamp = int(step.get("stamp", step["utime"]))
        msg: range_t | imu_t
        if step["kind"] == "range":
            key, msg = KEYS.range, range_msg(stamp, step["value"], seq)
        else:
            key, msg = KEYS.imu, imu_msg(stamp, step["value"], seq)
        events.append((int(step["utime"]), key, msg.encode()))
    node = TracingReplayNode(events, drone=DRONE, end_utime=int(params["end_utime"]))
    node.fatal_exceptions = (NotImplementedError,)
    error = ""
    recorder: CallRecorder | None = None
    try:
        estimator = build(module, node, float(params["loop_hz"]))
        recorder = CallRecorder(estimator, node, params.get("hx_states", []))
        estimator.start_loop()
    except Exception as exc:
        error = describe(exc)
    if node.fatal_error is not None:
        error = describe(node.fatal_error)
    return {
        "calls": recorder.calls if recorder else [],
        "published": node.published,
        "ticks": node.tick,
        "error": error,
        "hx_outputs": recorder.hx_outputs if recorder else None,
    }
