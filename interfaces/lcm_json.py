"""LCM messages as JSON, with a JSON Schema per type, as Foxglove reads them.

``json_schema(state_t)`` and ``to_json_dict(msg)`` are built from the lcm-gen class's own
metadata (``__slots__``, ``__typenames__``, ``__dimensions__``), never written per type, so a
new ``interfaces/lcm/*.lcm`` type gets a schema by ``make lcm`` alone. An MCAP channel or a
Foxglove WebSocket channel uses them as schema encoding ``jsonschema`` and message encoding
``json``.

The shapes follow what Foxglove's JSON Schema reader accepts (``parseJsonSchema`` of its
``mcap-support`` package, the reader Lichtblick still ships): every property has exactly one
``type`` name, nested objects are inlined (it does not follow ``$ref``), and an array's items
are a scalar or an object, never another array (it refuses ``"items": {"type": "array"}`` and
with it the whole channel). Hence:

* a nested LCM struct (``header_t``) is a nested object;
* an array of several dimensions is **flattened row-major**: ``state_t.covariance[n][n]`` is a
  list of n*n numbers, ``covariance[i * n + j]``, as the ``.lcm`` file describes it and as ROS
  and Foxglove's own schemas carry covariances; a fixed array has ``minItems = maxItems`` = the
  product of its sizes, a variable one says in its description which fields size it;
* a ``byte`` array is a base64 string (``contentEncoding: base64``, Foxglove's convention);
* **a non-finite float (NaN, +inf, -inf) is written as ``null``**: JSON has no NaN (Python's
  ``json`` would write the bare ``NaN`` that ``JSON.parse`` refuses). Its schema still says
  ``"type": "number"``: Foxglove refuses ``["number", "null"]`` (one type name per property),
  and a plot leaves a gap at a null. So a message that held a NaN does not validate strictly
  against its schema; ``non_finite_count`` counts them where that matters.

Beyond the LCM fields, two well-known Foxglove fields, added only where they fit and where the
type has no field of that name already:

* ``timestamp`` ``{sec, nsec}``, from ``header.utime``, for every type with a ``header_t``
  header: the form of Foxglove's ``Timestamp`` (the time of its ``Log``, ``PoseInFrame``, ...),
  which it reads as a time, so a plot can put the sensor's clock on its x axis even on a live
  connection, where log time is the arrival time. (None of Foxglove's message schemas fits a
  whole type here: ``PoseInFrame`` is a 3-D pose without covariance, and an altitude with its
  variance is no pose.)
* ``sigma`` for ``state_t``: the square root of the covariance's diagonal (one per state
  dimension), so ``mean[0] ± sigma[0]`` plots as the ±1σ band of the handout's UKF Analysis
  view without a user script; a negative variance gives ``null``.
"""

from __future__ import annotations

import base64
import importlib
import math
from collections.abc import Callable, Sequence
from typing import Any

# JSON Schema draft Foxglove's docs link for jsonschema channels (the reader ignores $schema).
DRAFT = "https://json-schema.org/draft/2020-12/schema"

_INTEGER_RANGES: dict[str, tuple[int, int]] = {
    "int8_t": (-(2**7), 2**7 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "byte": (0, 255),
}
_FLOATS = frozenset({"float", "double"})
_NON_FINITE = "null when not finite (JSON has no NaN or infinity)"
# The extras' names; a type with a field of the same name keeps its own field.
TIMESTAMP = "timestamp"
SIGMA = "sigma"
_HEADER_TYPE = "header_t"


def json_schema(msg_type: type) -> dict[str, Any]:
    """The JSON Schema of ``msg_type``'s JSON form (``to_json_dict``): a fresh dict.

    >>> from pidrone.interfaces.lcmtypes.pidrone import range_t
    >>> schema = json_schema(range_t)
    >>> schema["title"], schema["properties"]["range"]["type"], schema["required"][:2]
    ('range_t', 'number', ['header', 'range'])
    """
    schema = _object_schema(msg_type)
    return {"$schema": DRAFT, **schema}


def schema_name(msg_type: type) -> str:
    """LCM's full name of ``msg_type``, package first (``pidrone.state_t``): the schema's name
    on an MCAP or Foxglove channel. lcm-gen puts a type in the module
    ``<python package>.<lcm package>.<type>``.

    >>> from pidrone.interfaces.lcmtypes.pidrone import state_t
    >>> schema_name(state_t)
    'pidrone.state_t'
    """
    package = msg_type.__module__.split(".")[-2]
    return f"{package}.{msg_type.__name__}"


def to_json_dict(msg: Any) -> dict[str, Any]:
    """``msg`` as plain JSON values (dict, list, str, int, float, bool, None), no NaN.

    >>> from pidrone.interfaces.lcmtypes.pidrone import state_t
    >>> msg = state_t()
    >>> msg.header.utime, msg.n, msg.mean, msg.covariance = 1_500_000, 1, [0.5], [[0.04]]
    >>> out = to_json_dict(msg)
    >>> out["mean"], out["covariance"], out["sigma"], out["timestamp"]
    ([0.5], [0.04], [0.2], {'sec': 1, 'nsec': 500000000})
    """
    return _converter(type(msg))(msg)


def non_finite_count(value: Any) -> int:
    """How many ``None`` stand in ``value`` (a ``to_json_dict`` result) for a non-finite float:
    every null of a JSON form is one, since no LCM field is ever null otherwise."""
    if value is None:
        return 1
    if isinstance(value, dict):
        return sum(non_finite_count(v) for v in value.values())
    if isinstance(value, list):
        return sum(non_finite_count(v) for v in value)
    return 0


class _Field:
    """One field of an lcm-gen class, read from its three parallel metadata lists."""

    def __init__(self, name: str, typename: str, dims: Sequence[int | str] | None) -> None:
        self.name = name
        self.typename = typename
        self.dims: tuple[int | str, ...] = tuple(dims or ())
        self.nested: type | None = None if _is_primitive(typename) else _resolve(typename)

    @property
    def fixed_size(self) -> int | None:
        """The number of items once flattened, when every dimension is a fixed size."""
        if not all(isinstance(d, int) for d in self.dims):
            return None
        return math.prod(int(d) for d in self.dims)


def _fields(msg_type: type) -> list[_Field]:
    try:
        names = msg_type.__slots__  # type: ignore[attr-defined]  # lcm-gen's
        typenames = msg_type.__typenames__  # type: ignore[attr-defined]
        dimensions = msg_type.__dimensions__  # type: ignore[attr-defined]
    except AttributeError:
        raise TypeError(f"not an lcm-gen message type: {msg_type!r}") from None
    return [_Field(n, t, d) for n, t, d in zip(names, typenames, dimensions, strict=True)]


def _is_primitive(typename: str) -> bool:
    return typename in _INTEGER_RANGES or typename in _FLOATS or typename in ("string", "boolean")


def _resolve(typename: str) -> type:
    """The class a nested field names: lcm-gen writes its full dotted name
    (``pidrone.interfaces.lcmtypes.pidrone.header_t``), its module already imported."""
    module, _, name = typename.rpartition(".")
    found: type = getattr(importlib.import_module(module), name)
    return found


def _has_header(fields: list[_Field]) -> bool:
    return any(
        f.name == "header" and f.nested and f.nested.__name__ == _HEADER_TYPE for f in fields
    )


def _scalar_schema(field: _Field) -> dict[str, Any]:
    if field.nested is not None:
        return _object_schema(field.nested)
    if field.typename in _FLOATS:
        return {"type": "number", "description": f"{field.typename}, {_NON_FINITE}"}
    if field.typename == "string":
        return {"type": "string"}
    if field.typename == "boolean":
        return {"type": "boolean"}
    low, high = _INTEGER_RANGES[field.typename]
    return {"type": "integer", "minimum": low, "maximum": high}


def _field_schema(field: _Field) -> dict[str, Any]:
    if not field.dims:
        return _scalar_schema(field)
    shape = "][".join(str(d) for d in field.dims)
    flat = " (row-major)" if len(field.dims) > 1 else ""
    if field.typename == "byte":  # one base64 string, all dimensions' bytes in a row
        return {
            "type": "string",
            "contentEncoding": "base64",
            "description": f"byte[{shape}]{flat}, base64",
        }
    schema: dict[str, Any] = {
        "type": "array",
        "items": _scalar_schema(field),
        "description": f"{field.typename}[{shape}]{flat}",
    }
    size = field.fixed_size
    if size is not None:
        schema["minItems"] = schema["maxItems"] = size
    return schema


def _object_schema(msg_type: type) -> dict[str, Any]:
    fields = _fields(msg_type)
    properties = {f.name: _field_schema(f) for f in fields}
    names = set(properties)
    if _has_header(fields) and TIMESTAMP not in names:
        properties[TIMESTAMP] = {
            "type": "object",
            "title": "time",
            "description": "header.utime as Foxglove's Timestamp",
            "properties": {
                "sec": {"type": "integer"},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
            },
            "required": ["sec", "nsec"],
            "additionalProperties": False,
        }
    if msg_type.__name__ == "state_t" and SIGMA not in names:
        properties[SIGMA] = {
            "type": "array",
            "items": {"type": "number", "description": f"double, {_NON_FINITE}"},
            "description": "sqrt of the covariance's diagonal, one per state dimension",
        }
    schema: dict[str, Any] = {"type": "object", "title": msg_type.__name__}
    doc = (msg_type.__doc__ or "").strip()
    if doc:
        schema["description"] = " ".join(doc.split())
    schema |= {
        "properties": properties,
        "required": list(properties),
        "additionalProperties": False,
    }
    return schema


def _finite(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def _flatten(value: Any, depth: int) -> list[Any]:
    """The items of a ``depth``-dimensional nested sequence, row-major."""
    if depth <= 1:
        return list(value)
    return [item for row in value for item in _flatten(row, depth - 1)]


def _value_converter(field: _Field) -> Callable[[Any], Any]:
    if field.nested is not None:
        return _converter(field.nested)
    if field.typename in _FLOATS:
        return _finite
    if field.typename == "string":
        return str
    if field.typename == "boolean":
        return bool
    return int


def _field_converter(field: _Field) -> Callable[[Any], Any]:
    one = _value_converter(field)
    depth = len(field.dims)
    if not depth:
        return one
    if field.typename == "byte":  # lcm-gen decodes the last dimension as bytes
        return lambda value: base64.b64encode(
            b"".join(bytes(row) for row in _flatten(value, depth - 1))
            if depth > 1
            else bytes(value)
        ).decode("ascii")
    return lambda value: [one(item) for item in _flatten(value, depth)]


_CONVERTERS: dict[type, Callable[[Any], dict[str, Any]]] = {}


def _converter(msg_type: type) -> Callable[[Any], dict[str, Any]]:
    made = _CONVERTERS.get(msg_type)
    if made is None:  # two threads may both make one: they are the same function
        made = _CONVERTERS[msg_type] = _make_converter(msg_type)
    return made


def _make_converter(msg_type: type) -> Callable[[Any], dict[str, Any]]:
    fields = _fields(msg_type)
    convert = [(f.name, _field_converter(f)) for f in fields]
    names = {f.name for f in fields}
    stamp = _has_header(fields) and TIMESTAMP not in names
    sigma = msg_type.__name__ == "state_t" and SIGMA not in names

    def to_dict(msg: Any) -> dict[str, Any]:
        out = {name: conv(getattr(msg, name)) for name, conv in convert}
        if stamp:
            sec, usec = divmod(int(msg.header.utime), 1_000_000)
            out[TIMESTAMP] = {"sec": sec, "nsec": usec * 1000}
        if sigma:
            out[SIGMA] = [_sigma(msg.covariance, i) for i in range(len(msg.covariance))]
        return out

    return to_dict


def _sigma(covariance: Sequence[Sequence[float]], i: int) -> float | None:
    variance = float(covariance[i][i]) if i < len(covariance[i]) else math.nan
    return math.sqrt(variance) if math.isfinite(variance) and variance >= 0 else None
