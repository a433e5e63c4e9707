"""Reading the calls a trace recorded (see
:class:`pidrone.grader.sandbox.traces.CallRecorder`): the numbers in them, and what a filter
never does, shared by the loop form's and the callback form's rules."""

from __future__ import annotations

import math
import re
from collections.abc import Iterable

TIME_TOL_S = 1e-6
GRAVITY = (9.81, 9.80665, 9.8)


def first_number(value: object) -> float | None:
    """The one finite number in ``value`` (a number, or a list of one), else None."""
    if isinstance(value, list):
        value = value[0] if len(value) == 1 else None
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def dt_of(call: dict) -> float | None:
    """The dt a prediction ran over: the one passed, else FilterPy's fallback to the dt given
    to the filter's constructor (``predict(dt=None)``), as the recorder saw it."""
    dt = first_number(call.get("dt"))
    return dt if dt is not None else first_number(call.get("dt_default"))


def control_value(u: object) -> float | None:
    """The control input a prediction held, as one number (no ``u`` is none: 0)."""
    return 0.0 if u is None else first_number(u)


def shown(value: float | None) -> str:
    """A number as a sentence shows it; a missing or non-finite one in words, never as
    "None", "nan" or "inf"."""
    if value is None:
        return "none"
    return f"{value:.4g}" if math.isfinite(value) else "not a finite number"


def filter_calls(calls: Iterable[dict]) -> list[dict]:
    return [c for c in calls if c.get("call") in ("predict", "update")]


def never_does(where: str, calls: list[dict], published: int) -> dict[str, str]:
    """One sentence for each thing a filter never does in ``where`` (``"start_loop()"`` or
    ``"Your callbacks"``), keyed by the rule it stops: ``fuse`` (never updates), ``time``
    (never predicts), ``publish`` (publishes nothing after the first estimate)."""
    plural = where.endswith("s")

    def verb(singular: str) -> str:  # "predicts" for the loop, "predict" for the callbacks
        return singular.removesuffix("s") if plural else singular

    said: dict[str, str] = {}
    kinds = {c["call"] for c in filter_calls(calls)}
    if "predict" in kinds and "update" not in kinds:
        said["fuse"] = (
            f"{where} {verb('predicts')} but never {verb('calls')} update(): after the first "
            "reading your filter never uses one."
        )
    if "update" in kinds and "predict" not in kinds:
        said["time"] = (
            f"{where} {verb('updates')} but never {verb('calls')} predict(): the estimate "
            "never moves forward in time, and each reading is fused with a stale prior."
        )
    if kinds and published <= 0:
        said["publish"] = (
            f"{where} never {verb('calls')} publish_current_state() after the first estimate: "
            "no estimate reaches the drone or the dashboard."
        )
    return said


def shown_argument(value: object) -> str:
    """An argument as the recorder saw it (numbers, None, or a repr), for a sentence: a
    non-finite or missing entry in words, never as "nan", "inf" or "None"."""
    if isinstance(value, list) and all(
        isinstance(v, int | float) and math.isfinite(v) for v in value
    ):
        return "[" + ", ".join(f"{v:g}" for v in value) + "]"
    if isinstance(value, str) and not re.search(r"\b(nan|inf|None)\b", value):
        return value  # the repr of something that is not an array
    return "a value that is not a finite number"
