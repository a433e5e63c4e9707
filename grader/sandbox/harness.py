"""What the grader does inside the sandbox: exercise a student's class, return raw numbers.

Every task here runs in the sandboxed child with the student's module already imported. It
calls the student's code on inputs the parent chose and returns plain JSON data (lists of
floats, strings describing errors). Nothing here knows the right answers: ground truth, the
reference filter and all scoring stay in the parent, so whatever the student's code does to
this process cannot raise its score. :data:`TASKS` is the registry of the tasks the parent
may ask for (:mod:`.child` adds ``batch``, which runs several of them in one process).

Adding a task
-------------
Write a function ``fn(module, params)``: it gets the student's module and the ``params``
dict given to ``run_task``, and returns anything JSON-serialisable (plain lists, dicts,
floats). List it in :data:`TASKS` under its name::

    def call_measurement(module: ModuleType, params: dict) -> dict:
        owner = build(module, ReplayNode([], drone=DRONE))
        return {"outputs": each(params["states"], lambda c: owner.measurement_function(...))}

    TASKS = {..., "call_measurement": call_measurement}

Raise to fail the whole task (the run's status becomes ``error``, with the student's line);
catch per item, as :func:`.handout.each` does for :func:`transition_outputs`, when one bad
input must not lose the others. The result is computed in a process the submission controls,
so treat it as the submission's claim: compare it with reference values computed in the
grader, never trust a verdict made here. A task may live in a module of its own, as the
scheduling traces do (:mod:`.traces`), provided that module imports nothing of the grader's
parent side and its file is listed in ``confine.CHILD_FILES``: the child can read no other.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterator
from types import ModuleType
from typing import Any

import numpy as np

from pidrone.grader.sandbox.handout import (
    DRONE,
    build,
    each,
    handout_attribute,
    matrix,
    range_msg,
)
from pidrone.grader.sandbox.tracebacks import describe
from pidrone.grader.sandbox.traces import CallRecorder, async_trace, loop_trace
from pidrone.interfaces import ReplayNode, codec, state_t
from pidrone.services.innovations import Innovation, UpdateWatcher
from pidrone.services.student import CLASS_NAME

TaskFunction = Callable[[ModuleType, dict[str, Any]], Any]

HANDOUT_NAMES = (
    "initialize_ukf",
    "initialize_ukf_matrices",
    "state_transition_function",
    "measurement_function",
    "ir_data_callback",
    "imu_data_callback",
    "initialize_input_time",
    "update_input_time",
    "publish_current_state",
    "start_loop",
)
MAX_ERRORS = 5


class ErrorLog(logging.Handler):
    """Keeps the first few distinct errors the Node logs about the student's callbacks."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        if len(self.messages) < MAX_ERRORS and text not in self.messages:
            self.messages.append(text)


def replay_node(
    params: dict, node_type: type[ReplayNode] = ReplayNode
) -> tuple[ReplayNode, ErrorLog]:
    """A replay node (of ``node_type``) over ``params["events"]`` (``[utime, key,
    payload_hex]``) on which a stencil's TODO stops the run, and the log of the errors its
    filter logs."""
    events = [(u, k, bytes.fromhex(p)) for u, k, p in params["events"]]
    node = node_type(events, drone=DRONE)
    errors = ErrorLog()
    logging.getLogger("pidrone").addHandler(errors)
    node.fatal_exceptions = (NotImplementedError,)
    return node, errors


def _method_owner(module: ModuleType, try_call: Callable[[Any], Any]) -> Any:
    """An instance to call a pure method on. A bare one (``__init__`` not run) first, so that
    an unfinished TODO elsewhere in the constructor does not hide a correct function; a built
    one when the method needs attributes that ``__init__`` sets."""
    cls = getattr(module, CLASS_NAME)
    bare = cls.__new__(cls)
    try:
        try_call(bare)
    except AttributeError:
        return build(module, ReplayNode([], drone=DRONE))
    except Exception:  # the method's own error: report it per case, on the bare instance
        return bare
    return bare


def probe(module: ModuleType, params: dict) -> dict:
    """Which of the handout's methods the class defines, without building it.

    Returns ``{"names": {name: bool}}`` for each name in ``HANDOUT_NAMES`` (True when the
    class has a callable of that name). Cheap, and it works on a submission whose
    ``__init__`` is still broken.
    """
    cls = getattr(module, CLASS_NAME)
    return {"names": {name: callable(getattr(cls, name, None)) for name in HANDOUT_NAMES}}


def transition_outputs(module: ModuleType, params: dict) -> dict:
    """``state_transition_function(x, dt, u)`` on each case, x and u as 1-D arrays."""

    def call(owner: Any, c: dict) -> Any:
        return owner.state_transition_function(
            np.array(c["x"], dtype=float), float(c["dt"]), np.array(c["u"], dtype=float)
        )

    cases = params["cases"]
    owner = _method_owner(module, lambda o: call(o, cases[0]))
    return {
        "outputs": each(cases, lambda c: call(owner, c)),
        "axis_outputs": each(params.get("axis_cases", []), lambda c: call(owner, c)),
    }


def measurement_outputs(module: ModuleType, params: dict) -> dict:
    """``measurement_function(x)`` on each state, x as a 1-D array."""

    def call(owner: Any, c: dict) -> Any:
        return owner.measurement_function(np.array(c["x"], dtype=float))

    states = params["states"]
    owner = _method_owner(module, lambda o: call(o, states[0]))
    return {"outputs": each(states, lambda c: call(owner, c))}


def initialization(module: ModuleType, params: dict) -> dict:
    """The filter's matrices after construction and after its first range reading."""
    node = ReplayNode([], drone=DRONE)
    estimator = build(module, node)
    ukf = handout_attribute(estimator, "ukf", "the handout's FilterPy filter, self.ukf")
    before = {
        "dim_x": getattr(ukf, "_dim_x", None),
        "dim_z": getattr(ukf, "_dim_z", None),
        "Q": matrix(ukf.Q),
        "R": matrix(ukf.R),
    }
    recorder = CallRecorder(estimator, node, [])
    first = range_msg(params["utime"], params["range"])
    errors = ""
    try:
        estimator.ir_data_callback(first)
    except Exception as exc:
        errors = describe(exc)
    after = {
        "x": matrix(estimator.ukf.x),
        "P": matrix(estimator.ukf.P),
        "R": matrix(estimator.ukf.R),
        "calls": recorder.calls,
        "ready_to_filter": bool(getattr(estimator, "ready_to_filter", False)),
    }
    return {
        "before": before,
        "after": after,
        "error": errors,
        "published": len(node.outputs),
        "published_stamps": _state_stamps(node),
    }


def _published_states(node: ReplayNode) -> Iterator[tuple[Any, state_t | None]]:
    """Each estimate published on ``node``: its output and the decoded message (None when
    its payload does not decode)."""
    for out in node.outputs:
        if "/state/" in out.key:
            try:
                yield out, codec.decode(out.payload, state_t, out.key)
            except codec.DecodeError:
                yield out, None


def _state_stamps(node: ReplayNode) -> list[int]:
    """The header times of the estimates published on ``node`` (the filter's clock, as its
    publish_current_state() stamps it)."""
    return [int(msg.header.utime) for _, msg in _published_states(node) if msg is not None]


def run_filter(node: ReplayNode, make: Callable[[], Any]) -> str:
    """Build the student's filter (``make()``), run its ``start_loop()`` and then every event
    left on ``node``; what stopped it, as :func:`describe` says it ("" when nothing did)."""
    outcome = ""
    try:
        make().start_loop()
        node.spin()
    except Exception as exc:
        outcome = describe(exc)
    if node.fatal_error is not None:
        outcome = describe(node.fatal_error)
    return outcome


def replay(module: ModuleType, params: dict) -> dict:
    """Run the unmodified class and its ``start_loop()`` over sensor events in virtual time.

    ``params["events"]``: ``[utime, key, payload_hex]`` (sensor messages only: the truth stays
    with the parent). Returns every state the student published, the shapes seen, and errors;
    with ``params["innovations"]``, each update's ``[reading utime, y, S]`` too (as
    ``services.innovations`` watches a live filter's ``self.ukf``).
    """
    node, errors = replay_node(params)
    updates: list[Innovation] = []
    watcher = UpdateWatcher(node, updates.append) if params.get("innovations") else None

    def make() -> Any:
        estimator = build(module, node, params.get("loop_hz", 30.0))
        if watcher is not None:
            watcher.watch(handout_attribute(estimator, "ukf", "the handout's FilterPy filter"))
        return estimator

    outcome = run_filter(node, make)
    states = []
    bad = 0
    for out, msg in _published_states(node):
        if msg is None:
            bad += 1
            continue
        mean = list(msg.mean) + [math.nan] * (2 - msg.n)
        cov = msg.covariance[0][0] if msg.n >= 1 else math.nan
        states.append([out.utime, msg.header.utime, mean[0], mean[1], cov])
    answer = {
        "states": states,
        "undecodable": bad,
        "error": outcome,
        "log": errors.messages,
        "callback_failures": sum(node.stats.failed.values()),
    }
    if watcher is not None:
        answer["innovations"] = [_innovation_row(u) for u in updates]
    return answer


def _innovation_row(update: Innovation) -> list[float]:
    """``[reading utime, y, S]`` of a 1-D update (NaN where the filter's are not 1-D numbers)."""
    y, s = np.asarray(update.innovation).ravel(), np.asarray(update.covariance).ravel()
    return [
        update.utime,
        float(y[0]) if y.size == 1 else math.nan,
        float(s[0]) if s.size == 1 else math.nan,
    ]


TASKS: dict[str, TaskFunction] = {
    "probe": probe,
    "transition": transition_outputs,
    "measurement": measurement_outputs,
    "initialization": initialization,
    "async": async_trace,
    "loop": loop_trace,
    "replay": replay,
}
