"""The JSON form of the LCM types and its schemas: every message type's real messages validate
against a schema derived from lcm-gen's metadata alone (a type made by lcm-gen here, in a
scratch folder, gets one too), the schemas keep to what Foxglove's JSON Schema reader takes, a
wrong shape is refused, and a NaN is a null."""

from __future__ import annotations

import base64
import importlib
import json
import math
import subprocess
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest

from pidrone.interfaces import codec, lcm_json, lcmgen
from pidrone.interfaces.eventlog import Event
from pidrone.interfaces.lcmtypes import pidrone as lcmtypes


def validator(schema: dict[str, Any]) -> jsonschema.Draft202012Validator:
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def as_json(value: Any) -> Any:
    """``value`` as its JSON text says it (which raises on a NaN or an infinity left in)."""
    return json.loads(json.dumps(value, allow_nan=False))


def check(value: Any, schema: dict[str, Any]) -> None:
    validator(schema).validate(as_json(value))


def filled(msg_type: type, seed: float = 0.5) -> Any:
    """A message of ``msg_type`` with every field set from lcm-gen's metadata: arrays of 2 along
    each variable dimension, and through the codec, so it is what the wire carries."""
    msg = msg_type()
    sizes = {d for dims in msg_type.__dimensions__ if dims for d in dims if isinstance(d, str)}  # type: ignore[attr-defined]
    for name, typename, dims in zip(
        msg_type.__slots__,  # type: ignore[attr-defined]
        msg_type.__typenames__,  # type: ignore[attr-defined]
        msg_type.__dimensions__,  # type: ignore[attr-defined]
        strict=True,
    ):
        if name in sizes:
            one: Any = 2
        elif typename in ("double", "float"):
            one = seed
        elif typename == "string":
            one = name
        elif typename == "boolean":
            one = True
        elif "." in typename:  # a nested struct, by its module's dotted name
            module, _, type_name = typename.rpartition(".")
            one = filled(getattr(importlib.import_module(module), type_name), seed)
        else:
            one = 7
        for dim in reversed(dims or []):
            size = 2 if isinstance(dim, str) else dim
            one = [one] * size
        setattr(msg, name, one)
    payload = msg.encode()
    return codec.decode(payload, msg_type) if msg_type in codec.MESSAGE_TYPES else msg


def real_messages(events: list[Event]) -> dict[type, list[Any]]:
    found: dict[type, list[Any]] = {}
    for _, key, payload in events:
        msg_type = codec.identify(payload)
        assert msg_type is not None, key
        found.setdefault(msg_type, []).append(codec.decode(payload, msg_type, key))
    found.setdefault(lcmtypes.header_t, []).extend(m.header for m in found[lcmtypes.range_t])
    return found


@pytest.fixture(scope="module")
def recorded(demo_like_events: list[Event]) -> dict[type, list[Any]]:
    return real_messages(demo_like_events)


@pytest.mark.parametrize("msg_type", codec.MESSAGE_TYPES, ids=codec.type_name)
def test_every_message_type_validates_against_its_schema(
    msg_type: type, recorded: dict[type, list[Any]]
) -> None:
    schema = lcm_json.json_schema(msg_type)
    assert schema["title"] == msg_type.__name__
    # the recorded ones where the demo publishes the type, a filled one for every type
    messages = [*recorded.get(msg_type, [])[:50], filled(msg_type)]
    valid = validator(schema)
    for msg in messages:
        valid.validate(as_json(lcm_json.to_json_dict(msg)))


def test_a_recorded_demo_has_most_types(recorded: dict[type, list[Any]]) -> None:
    """The fixture holds real messages of the 2-D system's types, not only filled ones."""
    names = {t.__name__ for t in recorded}
    assert {"range_t", "imu_t", "ground_truth_t", "state_t", "ukf_stats_t", "innovation_t"} <= names


def test_values_are_the_fields_and_the_extras_are_right(recorded: dict[type, list[Any]]) -> None:
    state = next(s for s in recorded[lcmtypes.state_t] if s.estimator == "ukf2d")
    assert state.n == 2
    out = lcm_json.to_json_dict(state)
    assert out["header"] == {
        "utime": state.header.utime,
        "seq": state.header.seq,
        "frame_id": state.header.frame_id,
    }
    assert out["mean"] == list(state.mean)
    assert out["covariance"] == np.ravel(state.covariance).tolist()  # row-major
    assert out["sigma"] == pytest.approx(np.sqrt(np.diag(state.covariance)).tolist())
    sec, nsec = out["timestamp"]["sec"], out["timestamp"]["nsec"]
    assert sec * 1_000_000_000 + nsec == state.header.utime * 1000
    imu = lcm_json.to_json_dict(recorded[lcmtypes.imu_t][0])
    assert len(imu["orientation"]) == 4 and "sigma" not in imu


def foxglove_problems(schema: dict[str, Any], path: str = "") -> list[str]:
    """What Foxglove's JSON Schema reader (mcap-support's parseJsonSchema) would refuse: an
    object's property whose ``type`` is not one name it knows, an array of arrays, a $ref."""
    problems = []
    for name, prop in schema.get("properties", {}).items():
        where = f"{path}.{name}"
        kind = prop.get("type")
        if "$ref" in prop or kind not in (
            "boolean",
            "string",
            "number",
            "integer",
            "object",
            "array",
        ):
            problems.append(f"{where}: type {kind!r}")
        elif kind == "object":
            problems += foxglove_problems(prop, where)
        elif kind == "array":
            items = prop["items"]
            if items.get("type") not in ("boolean", "string", "number", "integer", "object"):
                problems.append(f"{where}[]: items of type {items.get('type')!r}")
            elif items["type"] == "object":
                problems += foxglove_problems(items, where + "[]")
    return problems


@pytest.mark.parametrize("msg_type", codec.MESSAGE_TYPES, ids=codec.type_name)
def test_schemas_keep_to_what_foxglove_reads(msg_type: type) -> None:
    schema = lcm_json.json_schema(msg_type)
    assert schema["type"] == "object"
    assert foxglove_problems(schema) == []


def test_the_checker_sees_what_foxglove_refuses() -> None:
    bad = {
        "type": "object",
        "properties": {
            "a": {"type": ["number", "null"]},
            "b": {"type": "array", "items": {"type": "array"}},
        },
    }
    assert len(foxglove_problems(bad)) == 2


def test_a_wrong_shape_is_refused(recorded: dict[type, list[Any]]) -> None:
    state = lcm_json.to_json_dict(recorded[lcmtypes.state_t][0])
    imu = lcm_json.to_json_dict(recorded[lcmtypes.imu_t][0])
    state_schema = lcm_json.json_schema(lcmtypes.state_t)
    imu_schema = lcm_json.json_schema(lcmtypes.imu_t)
    nested = {**state, "covariance": [[1.0, 0.0], [0.0, 1.0]]}  # not flattened
    missing = {k: v for k, v in state.items() if k != "mean"}
    wrong_type = {**state, "estimator": 3}
    extra = {**state, "nis": 1.0}
    bad_header = {**state, "header": {**state["header"], "seq": 2**31}}  # past int32
    short = {**imu, "orientation": imu["orientation"][:3]}  # a quaternion of 3
    for value, schema in [
        (nested, state_schema),
        (missing, state_schema),
        (wrong_type, state_schema),
        (extra, state_schema),
        (bad_header, state_schema),
        (short, imu_schema),
    ]:
        with pytest.raises(jsonschema.ValidationError):
            check(value, schema)


def test_non_finite_floats_are_null() -> None:
    msg = filled(lcmtypes.state_t)
    msg.mean = [math.nan, 1.0]
    msg.covariance = [[math.inf, 0.0], [0.0, -0.25]]  # a negative variance: no sigma either
    out = lcm_json.to_json_dict(msg)
    assert out["mean"] == [None, 1.0]
    assert out["covariance"] == [None, 0.0, 0.0, -0.25]
    assert out["sigma"] == [None, None]
    assert lcm_json.non_finite_count(out) == 4
    json.dumps(out, allow_nan=False)  # the JSON that Foxglove's parser takes
    # the schema says "number" (Foxglove takes one type name), so a strict validator refuses
    # the nulls; that is the documented price, and it says where
    with pytest.raises(jsonschema.ValidationError, match="None is not of type 'number'"):
        check(out, lcm_json.json_schema(lcmtypes.state_t))
    ok = lcm_json.to_json_dict(filled(lcmtypes.state_t))
    assert lcm_json.non_finite_count(ok) == 0


SCRATCH_LCM = """\
package scratch;

// Every shape lcm-gen has: nested, fixed and variable arrays of several dimensions, bytes.
struct every_t
{
    pidrone.header_t header;
    int8_t   small;
    int16_t  medium;
    int64_t  big;
    float    f;
    boolean  flag;
    byte     raw[3];
    int32_t  rows;
    double   grid[2][3];
    double   table[rows][2];
    byte     blobs[rows][2];
    string   names[rows];
    pidrone.header_t stamps[rows];
}
"""


def test_a_new_lcm_type_gets_a_schema_from_lcm_gen_alone(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    source = tmp_path / "every_t.lcm"
    source.write_text(SCRATCH_LCM)
    header = lcmgen.LCM_SOURCES_DIR / "header_t.lcm"
    gen = [lcmgen.find_lcm_gen(), "--python", "--ppath", str(tmp_path)]
    subprocess.run(
        [*gen, "--package-prefix", "lcmjson_scratch", str(header), str(source)], check=True
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    from lcmjson_scratch.scratch import every_t  # type: ignore[import-not-found]

    schema = lcm_json.json_schema(every_t)
    props = schema["properties"]
    assert lcm_json.schema_name(every_t) == "scratch.every_t"
    assert props["small"]["minimum"] == -128 and props["big"]["maximum"] == 2**63 - 1
    assert props["grid"]["minItems"] == props["grid"]["maxItems"] == 6  # [2][3], row-major
    assert (
        "minItems" not in props["table"]
        and props["table"]["description"] == "double[rows][2] (row-major)"
    )
    assert props["raw"] == {
        "type": "string",
        "contentEncoding": "base64",
        "description": "byte[3], base64",
    }
    assert props["stamps"]["items"]["title"] == "header_t"
    assert "timestamp" in props and "sigma" not in props
    assert foxglove_problems(schema) == []

    msg = filled(every_t, 1.5)
    msg.raw = b"\x00\x01\xff"
    msg.blobs = [b"ab", b"cd"]
    msg.grid = [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]
    decoded = every_t.decode(msg.encode())  # lcm-gen's own bytes and back
    out = lcm_json.to_json_dict(decoded)
    check(out, schema)
    assert out["grid"] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    assert base64.b64decode(out["raw"]) == b"\x00\x01\xff"
    assert base64.b64decode(out["blobs"]) == b"abcd"
    assert out["flag"] is True and out["names"] == ["names", "names"]
    assert out["stamps"][1]["frame_id"] == "frame_id"
