"""The shape of what each sandboxed task returns, checked before any check reads it.

The child runs the student's code in its own process, so whatever it sends back is untrusted:
a submission can patch the harness, print over the answer or return nonsense. A result that
does not match its task's schema is the submission's doing and is graded as such
(``bad_result``, with the path of the first mismatch), never as the grader's failure.

The schemas are JSON Schema draft-07, compiled once per task into Python functions by
fastjsonschema: a scenario's replay answers thousands of rows, and a validator that walks them
through a generic engine cost a third of a second a grade.
"""

from __future__ import annotations

import functools
from typing import Any

import fastjsonschema

DRAFT = "http://json-schema.org/draft-07/schema#"
INT = {"type": "integer"}
NUMBER = {"type": "number"}
TEXT = {"type": "string"}
FLAG = {"type": "boolean"}
NUMBERS = {"type": "array", "items": NUMBER}
# An argument as the recorder saw it: numbers, None, or the repr of something else.
ARGUMENT = {"anyOf": [{"type": "null"}, NUMBERS, TEXT]}
ARRAY = {
    "type": "object",
    "anyOf": [
        {
            "properties": {"shape": {"type": "array", "items": INT}, "values": NUMBERS},
            "required": ["shape", "values"],
        },
        {"properties": {"none": {"const": True}}, "required": ["none"]},
        {"properties": {"error": TEXT}, "required": ["error"]},
    ],
}
OUTPUTS = {
    "type": "array",
    "items": {
        "type": "object",
        "anyOf": [
            {"properties": {"ok": ARRAY}, "required": ["ok"]},
            {"properties": {"error": TEXT}, "required": ["error"]},
        ],
    },
}
CALL = {
    "type": "object",
    "properties": {
        "call": {"enum": ["predict", "update", "initialize_input_time"]},
        "dt": ARGUMENT,
        "dt_default": ARGUMENT,
        "step": INT,
        "u": ARGUMENT,
        "z": ARGUMENT,
        "R": ARGUMENT,
        "R_held": ARGUMENT,
        "Q": ARRAY,
        "hx_passed": FLAG,
        "tick": INT,
        "in_callback": FLAG,
        "x_shape": {"type": "array", "items": INT},
    },
    "required": ["call"],
}
CALLS = {"type": "array", "items": CALL}
HX_OUTPUTS = {"anyOf": [{"type": "null"}, OUTPUTS]}


def _object(**properties: Any) -> dict[str, Any]:
    return {"type": "object", "properties": properties, "required": list(properties)}


REPLAY: dict[str, Any] = {
    "states": {
        "type": "array",
        "items": {
            "type": "array",
            "items": [INT, INT, NUMBER, NUMBER, NUMBER],
            "additionalItems": False,
            "minItems": 5,
        },
    },
    "undecodable": INT,
    "error": TEXT,
    "log": {"type": "array", "items": TEXT},
    "callback_failures": INT,
}
INNOVATIONS = {
    "type": "array",
    "items": {"type": "array", "items": [INT, NUMBER, NUMBER], "additionalItems": False},
}

SCHEMAS: dict[str, dict[str, Any]] = {
    "probe": _object(names={"type": "object", "additionalProperties": FLAG}),
    "transition": {
        **_object(outputs=OUTPUTS),
        "properties": {"outputs": OUTPUTS, "axis_outputs": OUTPUTS},
    },
    "measurement": _object(outputs=OUTPUTS),
    "initialization": _object(
        before=_object(
            dim_x={"type": ["integer", "null"]},
            dim_z={"type": ["integer", "null"]},
            Q=ARRAY,
            R=ARRAY,
        ),
        after=_object(x=ARRAY, P=ARRAY, R=ARRAY, calls=CALLS, ready_to_filter=FLAG),
        error=TEXT,
        published=INT,
        published_stamps={"type": "array", "items": INT},
    ),
    # "order" (the step of each call, in the order they were made) and "during" (how each
    # message delivered during another callback ended) are optional: hand-made outcomes omit them
    "async": {
        "type": "object",
        "properties": {
            "steps": {"type": "array", "items": _object(calls=CALLS, published=INT, error=TEXT)},
            "hx_outputs": HX_OUTPUTS,
            "order": {"type": "array", "items": INT},
            "during": {
                "type": "object",
                "additionalProperties": {"enum": ["returned", "waited", "hung"]},
            },
        },
        "required": ["steps", "hx_outputs"],
    },
    "loop": _object(
        calls=CALLS,
        published={"type": "array", "items": _object(tick=INT, in_callback=FLAG)},
        ticks=INT,
        error=TEXT,
        hx_outputs=HX_OUTPUTS,
    ),
    "replay": {
        **_object(**REPLAY),
        "properties": {**REPLAY, "innovations": INNOVATIONS},  # innovations: when asked for
    },
}


@functools.cache
def _validator(task: str) -> Any:
    return fastjsonschema.compile({"$schema": DRAFT, **SCHEMAS[task]})


def problem(task: str, result: Any) -> str | None:
    """None when ``result`` has the shape of ``task``'s answer; else where and how it does not
    (one line). Tasks without a schema are not checked."""
    if task not in SCHEMAS:
        return None
    try:
        _validator(task)(result)
    except fastjsonschema.JsonSchemaValueException as error:
        where = "/".join(str(p) for p in error.path[1:]) or "the top level"
        message = error.message.removeprefix(error.name or "").strip()
        return f"at {where}: {message[:200]}"
    except RecursionError:
        return "at the top level: nested too deeply"
    return None
