"""LCM's wire format with one ``struct`` call per run of fixed-size fields.

lcm-gen's Python classes encode and decode field by field through a ``BytesIO``: a
``struct.pack`` and a ``write`` per field (a ``read`` and an ``unpack`` on the way back), and a
default instance of every nested type that decoding then overwrites. On the replay path that is
a measurable share of each message's cost. This module reads the same ``interfaces/lcm/*.lcm``
sources when it is imported, so the layouts are never a hand-kept copy, and writes for each type,
once on first use, an ``encode`` and a ``decode`` function over precompiled ``struct.Struct``
objects (``registry().codec(imu_t).source`` shows them). Nested structs are inlined, so a run of
fixed-size fields crosses their boundaries and a string's length joins the run before it:
``imu_t`` is two ``pack`` calls, or two ``unpack_from`` and a slice.

The bytes are LCM's: big-endian; the top-level type's 8-byte fingerprint first (taken from the
generated class); nested structs inline, without theirs; a string as a uint32 length that counts
its NUL, the UTF-8 bytes, then the NUL. Decoding builds instances of the generated classes
(``msg.header.utime`` as before) in lcm-gen's shapes: arrays as tuples (lists of them for more
dimensions), bytes for byte arrays, lists of bool for boolean arrays; and, as lcm-gen does, the
NUL is dropped unchecked and invalid UTF-8 is replaced, not refused.

The parser reads the subset of the LCM language the sources use: a package; structs of
primitive types (int8_t..int64_t, float, double, boolean, byte, string) and of structs of the
same package; fixed-size arrays and arrays sized by an earlier integer field; comments. Anything
else (constants, enums, other packages) is a ``ValueError`` at import, never a wrong layout.
"""

from __future__ import annotations

import functools
import itertools
import math
import re
import struct
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from types import ModuleType
from typing import Any

from pidrone.interfaces.lcmtypes import pidrone as lcmtypes

# LCM primitive -> struct code; boolean is int8 on the wire.
_CODES = {
    "int8_t": "b",
    "int16_t": "h",
    "int32_t": "i",
    "int64_t": "q",
    "float": "f",
    "double": "d",
    "boolean": "b",
    "byte": "B",
}
_INTEGERS = frozenset({"int8_t", "int16_t", "int32_t", "int64_t"})
Row = Callable[[Sequence[Any]], Any]
# The innermost row of a decoded array as lcm-gen shapes it; numbers stay unpack's tuple.
_ROWS: dict[str, Row] = {"boolean": lambda values: [bool(v) for v in values], "byte": bytes}
_U32 = struct.Struct(">I")
_NUL = b"\0"


def packed_fingerprint(cls: type) -> bytes:
    """The fingerprint lcm-gen computed for ``cls``: taken from the generated class, never
    derived again here."""
    found: bytes = cls._get_packed_fingerprint()  # type: ignore[attr-defined]  # lcm-gen's, not on `type`
    return found


@dataclass(frozen=True)
class Field:
    name: str
    type: str  # an LCM primitive, "string", or a struct of the same package
    dims: tuple[int | str, ...] = ()  # sizes, outermost first: a number or an earlier field

    @property
    def fixed(self) -> bool:
        """A fixed number of primitive values: the field can join a run."""
        return self.type in _CODES and all(isinstance(d, int) for d in self.dims)


# ---------------------------------------------------------------------------------- the parser

_COMMENT = re.compile(r"//[^\n]*|/\*.*?\*/", re.S)
_PACKAGE = re.compile(r"\s*package\s+(\w+)\s*;")
_STRUCT = re.compile(r"\s*struct\s+(\w+)\s*\{([^{}]*)\}")
_FIELD = re.compile(r"\s*([A-Za-z_][\w.]*)\s+([A-Za-z_]\w*)\s*((?:\[\s*\w+\s*\]\s*)*);")
_DIM = re.compile(r"\[\s*(\w+)\s*\]")


def parse(text: str) -> tuple[str, dict[str, tuple[Field, ...]]]:
    """(package, {struct name: fields}) of one ``.lcm`` source; ``ValueError`` on anything else."""
    text = _COMMENT.sub(" ", text)
    match = _PACKAGE.match(text)
    if match is None:
        raise ValueError("an .lcm source must start with `package NAME;`")
    package, at = match.group(1), match.end()
    structs: dict[str, tuple[Field, ...]] = {}
    while text[at:].strip():
        match = _STRUCT.match(text, at)
        if match is None:
            raise ValueError(f"unsupported LCM syntax: {text[at:].strip()[:60]!r}")
        structs[match.group(1)] = _fields(package, match.group(1), match.group(2))
        at = match.end()
    return package, structs


def _fields(package: str, struct_name: str, body: str) -> tuple[Field, ...]:
    fields: dict[str, Field] = {}
    at = 0
    while body[at:].strip():
        match = _FIELD.match(body, at)
        if match is None:
            raise ValueError(f"{struct_name}: unsupported field {body[at:].strip()[:60]!r}")
        type_name, name, dims_text = match.groups()
        type_name = type_name.removeprefix(package + ".")
        dims = tuple(int(d) if d.isdigit() else d for d in _DIM.findall(dims_text))
        for dim in dims:
            size = fields.get(dim) if isinstance(dim, str) else None
            if isinstance(dim, str) and (size is None or size.type not in _INTEGERS or size.dims):
                raise ValueError(f"{struct_name}.{name}: size {dim!r} is no earlier integer field")
        fields[name] = Field(name, type_name, dims)
        at = match.end()
    return tuple(fields.values())


# ---------------------------------------------- helpers of the generated code (arrays, errors)


@lru_cache(maxsize=256)
def _array_struct(code: str, count: int) -> struct.Struct:
    return struct.Struct(f">{count}{code}")


def _rows(value: Any, dims: Sequence[int]) -> Sequence[Any]:
    """The items ``len(dims)`` levels down a nested array, in order.

    Every level must hold its full size, as lcm-gen's indexing demands: a short array is an
    error, never a short payload."""
    rows = value[: dims[0]]
    if dims[0] < 0 or len(rows) < dims[0]:
        raise ValueError(f"an array of {len(value)} items where the size says {dims[0]}")
    return rows if len(dims) == 1 else [r for row in rows for r in _rows(row, dims[1:])]


def _flatten(value: Any, dims: Sequence[int]) -> list[Any]:
    """A multi-dimensional primitive array's values, row-major (a short row fails ``pack``)."""
    size = dims[-1]
    return [v for row in _rows(value, dims[:-1]) for v in row[:size]]


def _nest(items: list[Any], dims: Sequence[int]) -> list[Any]:
    """``items`` as nested lists of sizes ``dims``."""
    if len(dims) == 1:
        return items
    step = math.prod(dims[1:])
    return [_nest(items[i * step : (i + 1) * step], dims[1:]) for i in range(dims[0])]


def _reshape(flat: tuple[Any, ...], dims: Sequence[int], row: Row | None) -> Any:
    """Unpacked values in lcm-gen's shape: lists of rows, ``row(values)`` or unpack's tuples."""
    if len(dims) == 1:
        return flat if row is None else row(flat)
    size = dims[-1]
    if size:
        rows = [flat[i : i + size] for i in range(0, len(flat), size)]
    else:
        rows = [flat] * math.prod(dims[:-1])
    return _nest(rows if row is None else [row(r) for r in rows], dims[:-1])


def _pack_array(code: str, dims: tuple[int, ...], value: Any) -> bytes:
    packer = _array_struct(code, dims[-1])  # a negative size is struct's error, as in lcm-gen
    if len(dims) == 1:
        return packer.pack(*value[: dims[0]])
    size = dims[-1]
    return b"".join([packer.pack(*row[:size]) for row in _rows(value, dims[:-1])])


def _pack_matrix(code: str, rows: int, cols: int, value: Any) -> bytes:
    """A 2-D array of numbers sized by fields, in one ``pack``."""
    return _array_struct(code, rows * cols).pack(*_matrix_values(rows, cols, value))


def _matrix_values(rows: int, cols: int, value: Any) -> list[Any]:
    """A 2-D array's values, row-major, sized by fields (state_t's covariance): a short row
    leaves ``pack`` short of values, which fails, as lcm-gen's row by row packing does."""
    picked = value[:rows]
    if rows < 0 or cols < 0 or len(picked) < rows:
        raise ValueError(f"an array of {len(value)} rows of {cols} where the sizes say {rows}")
    flat: list[Any] = []
    for row in picked:  # a plain loop: for a few short rows, cheaper than any iterator chain
        flat += row if len(row) == cols else row[:cols]
    return flat


# One-pack encoders keep a Struct for each set of sizes they meet; a type seldom meets more
# than a few (its strings and dimensions are a service's constants), so past this many the
# cache starts again rather than grow.
_SIZED_STRUCTS = 64


def _read_array(
    data: bytes, at: int, code: str, size: int, dims: tuple[int, ...], row: Row | None
) -> tuple[Any, int]:
    count = math.prod(dims)
    end = at + count * size
    # Checked first, so a hostile size never builds a Struct, nor a list, for it.
    if end > len(data) or min(dims) < 0:
        _no_room("an array", dims)
    return _reshape(_array_struct(code, count).unpack_from(data, at), dims, row), end


def _join_elements(value: Any, dims: tuple[int, ...], encode_one: Callable[[Any], bytes]) -> bytes:
    return b"".join([encode_one(item) for item in _rows(value, dims)])


def _read_elements(
    data: bytes, at: int, dims: tuple[int, ...], decode_one: Callable[[bytes, int], Any]
) -> tuple[list[Any], int]:
    items = []
    for _ in range(math.prod(dims)):  # a hostile count fails at the first item that is not there
        item, at = decode_one(data, at)
        items.append(item)
    return _nest(items, dims), at


def _encode_string(text: str) -> bytes:
    raw = text.encode("utf-8")
    return _U32.pack(len(raw) + 1) + raw + _NUL


def _decode_string(data: bytes, at: int) -> tuple[str, int]:
    (length,) = _U32.unpack_from(data, at)
    end = at + 4 + length
    if end > len(data):
        _no_room("a string", ())
    return data[at + 4 : end - 1].decode("utf-8", "replace"), end


def _no_room(what: str, sizes: tuple[int, ...]) -> None:
    size = f" of size {sizes}" if sizes else ""
    raise ValueError(f"{what}{size} does not fit in the payload")


def _wrong_type(field: str, cls: type, value: Any) -> None:
    # lcm-gen asserts nested types too: another object's fields would pack silently.
    raise TypeError(f"{field} must be a {cls.__name__}, got {type(value).__name__}")


# --------------------------------------------------------------------------- the generator


@dataclass(frozen=True)
class StructCodec:
    cls: type
    fingerprint: bytes
    encode: Callable[[Any], bytes]  # message -> fingerprint + fields
    decode: Callable[[bytes, int], tuple[Any, int]]  # (data, offset of the fields) -> (msg, end)
    source: str  # of both functions


def _size_expressions(field: Field, var: str) -> list[str]:
    """Source for each of ``field``'s sizes: a number, or the field of ``var`` that holds it."""
    return [str(d) if isinstance(d, int) else f"{var}.{d}" for d in field.dims]


def _fixed_values(at: str, dims: tuple[int, ...]) -> str:
    """Source for the values of a fixed-size array, as ``pack`` arguments."""
    return f"*{at}[:{dims[0]}]" if len(dims) == 1 else f"*flatten({at}, {dims})"


class _Writer:
    """Writes the source of one struct's ``encode`` and ``decode``, nested structs inlined.

    Fixed-size fields collect into a pending run that one ``Struct`` packs; a string, an array
    of variable size or of strings or structs ends it. Identifiers come from the parser's
    ``\\w+`` names, and every value (a ``Struct``, a class) is passed in by name, never written
    out, so the source is only ever attribute access and calls."""

    def __init__(self, registry: Registry) -> None:
        self.registry = registry
        self.env: dict[str, Any] = {
            "new": object.__new__,
            "NUL": _NUL,
            "flatten": _flatten,
            "reshape": _reshape,
            "pack_array": _pack_array,
            "pack_matrix": _pack_matrix,
            "matrix_values": _matrix_values,
            "read_array": _read_array,
            "join_elements": _join_elements,
            "read_elements": _read_elements,
            "wrong_type": _wrong_type,
            "no_room": _no_room,
            "array": _array_struct,
        }
        self.ids = itertools.count(1)  # m0 is the message itself
        self.enc: list[str] = []  # statements before encode's return
        self.parts: list[str] = []  # the bytes encode joins
        self.dec: list[str] = []
        # The pending run: its format, the values it packs, what they set once unpacked, and
        # how many there are.
        self.fmt, self.count = "", 0
        self.args: list[str] = []
        self.sets: list[str] = []

    def local(self, prefix: str) -> str:
        return f"{prefix}{next(self.ids)}"

    def const(self, prefix: str, value: Any) -> str:
        """The name the source gives ``value``, a global of the generated functions."""
        name = self.local(prefix)
        self.env[name] = value
        return name

    def flush(self) -> None:
        if not self.fmt:
            return
        packer = struct.Struct(">" + self.fmt)
        run = self.const("S", packer)
        self.parts.append(f"{run}.pack({', '.join(self.args)})")
        self.dec += [f"v = {run}.unpack_from(data, o)", *self.sets, f"o += {packer.size}"]
        self.fmt, self.args, self.sets, self.count = "", [], [], 0

    def fields(self, fields: Sequence[Field], var: str) -> None:
        for field in fields:
            at = f"{var}.{field.name}"
            if field.fixed:
                self.fixed(field, at)
            elif field.type == "string" and not field.dims:
                self.string(at)
            elif field.type in _CODES or field.dims:
                self.flush()
                sizes = _size_expressions(field, var)
                if field.type in _CODES and field.type not in _ROWS and len(sizes) <= 2:
                    self.numbers(field, at, sizes)
                else:
                    self.array(field, at, f"({', '.join(sizes)},)")
            else:
                self.nested(field, at)

    def fixed(self, field: Field, at: str) -> None:
        code, first = _CODES[field.type], self.count
        if not field.dims:
            self.fmt += code
            self.count += 1
            self.args.append(at)
            value = f"bool(v[{first}])" if field.type == "boolean" else f"v[{first}]"
            self.sets.append(f"{at} = {value}")
            return
        dims = tuple(int(d) for d in field.dims)
        count = math.prod(dims)
        self.fmt += f"{count}{code}"
        self.count += count
        self.args.append(_fixed_values(at, dims))
        values = f"v[{first}:{first + count}]"
        if len(dims) == 1 and field.type not in _ROWS:
            self.sets.append(f"{at} = {values}")
        else:
            row = self.const("R", _ROWS.get(field.type))
            self.sets.append(f"{at} = reshape({values}, {dims}, {row})")

    def string(self, at: str) -> None:
        raw = self.local("s")
        self.enc.append(f"{raw} = {at}.encode('utf-8')")
        self.fmt += "I"  # the length ends the run before the bytes
        self.args.append(f"len({raw}) + 1")
        self.flush()
        self.parts += [raw, "NUL"]
        # An overrun is caught after the last field: o past the end, or a failing unpack_from.
        self.dec += ["e = o + v[-1]", f"{at} = data[o : e - 1].decode('utf-8', 'replace')", "o = e"]

    def nested(self, field: Field, at: str) -> None:
        var, cls_name, check = self.checked_nested(field, at)
        self.enc += check
        self.dec += [f"{var} = new({cls_name})", f"{at} = {var}"]
        self.fields(self.registry.structs[field.type], var)

    def checked_nested(self, field: Field, at: str) -> tuple[str, str, list[str]]:
        """(variable, class name, statements) that take a nested struct into a variable and
        refuse another type there, as lcm-gen asserts."""
        var, cls_name = self.local("m"), self.const("C", self.registry.cls(field.type))
        refuse = f"wrong_type({field.name!r}, {cls_name}, {var})"
        return var, cls_name, [f"{var} = {at}", f"if type({var}) is not {cls_name}: {refuse}"]

    def numbers(self, field: Field, at: str, sizes: list[str]) -> None:
        """A vector or matrix of numbers, sized by earlier fields: one Struct a size, cached."""
        code = _CODES[field.type]
        if len(sizes) == 1:
            self.parts.append(f"array({code!r}, {sizes[0]}).pack(*{at}[:{sizes[0]}])")
        else:
            self.parts.append(f"pack_matrix({code!r}, {', '.join(sizes)}, {at})")
        names = [self.local("n") for _ in sizes]
        negative = " or ".join(f"{n} < 0" for n in names)
        self.dec += [
            f"{', '.join(names)} = {', '.join(sizes)}",
            f"e = o + {' * '.join(names)} * {struct.calcsize('>' + code)}",
            # Checked first, so a hostile size never builds a Struct, nor a list, for it.
            f"if e > len(data) or {negative}: no_room({field.name!r}, ({', '.join(names)},))",
        ]
        if len(names) == 1:
            self.dec.append(f"{at} = array({code!r}, {names[0]}).unpack_from(data, o)")
        else:  # rows as tuples, as lcm-gen's row-by-row unpack makes them
            rows, size = names
            read = f"list(array({code!r}, {size}).iter_unpack(data[o:e]))"
            self.dec.append(f"{at} = {read} if {size} else [()] * {rows}")
        self.dec.append("o = e")

    def array(self, field: Field, at: str, dims: str) -> None:
        if field.type in _CODES:
            code, row = _CODES[field.type], self.const("R", _ROWS.get(field.type))
            size = struct.calcsize(">" + code)
            self.parts.append(f"pack_array({code!r}, {dims}, {at})")
            self.dec.append(f"{at}, o = read_array(data, o, {code!r}, {size}, {dims}, {row})")
            return
        encode_one: Callable[..., bytes]
        decode_one: Callable[[bytes, int], tuple[Any, int]]
        if field.type == "string":
            encode_one, decode_one = _encode_string, _decode_string
        else:
            inner = self.registry.codec(self.registry.cls(field.type))

            def encode_nested(value: Any, name: str = field.name) -> bytes:
                if type(value) is not inner.cls:
                    _wrong_type(name, inner.cls, value)
                return inner.encode(value)[8:]  # nested structs go without their fingerprint

            encode_one, decode_one = encode_nested, inner.decode
        one, other = self.const("E", encode_one), self.const("D", decode_one)
        self.parts.append(f"join_elements({at}, {dims}, {one})")
        self.dec.append(f"{at}, o = read_elements(data, o, {dims}, {other})")

    def compile(self, cls: type, fields: Sequence[Field]) -> StructCodec:
        fingerprint = packed_fingerprint(cls)
        self.env.update(FP=fingerprint, C=cls)
        self.dec.append("m0 = new(C)")
        self.fields(fields, "m0")
        self.flush()
        encode = _OnePack(self).encode(fields) or [
            *self.enc,
            f"return b''.join((FP, {', '.join(self.parts)}))",
        ]
        decode = [*self.dec, "if o > len(data): no_room('a string', ())", "return m0, o"]
        source = _function("encode(m0)", encode) + "\n" + _function("decode(data, o)", decode)
        exec(compile(source, f"<lcm_struct {cls.__name__}>", "exec"), self.env)
        return StructCodec(cls, fingerprint, self.env["encode"], self.env["decode"], source)


class _OnePack:
    """Writes an ``encode`` that packs the whole message in one ``Struct`` call, for a struct
    whose fields (nested ones inlined) are numbers, strings and numeric arrays of at most two
    dimensions: each string's length, and each array's size taken from its fields, become part
    of a key, and a ``Struct`` is made (and kept) for each key met. A string is its length, its
    bytes and a pad byte for the NUL. Anything else (arrays of strings, structs, booleans or
    bytes sized by a field; more dimensions) keeps the run-by-run ``encode`` of ``_Writer``."""

    def __init__(self, writer: _Writer) -> None:
        self.writer = writer
        self.pre: list[str] = []  # statements before the pack
        self.fmt = ">8s"  # the fingerprint first; "{i}" stands for the key's i-th size
        self.args = ["FP"]
        self.key: list[str] = []

    def encode(self, fields: Sequence[Field]) -> list[str] | None:
        if not self.fields(fields, "m0"):
            return None
        if not self.key:  # every size fixed: one Struct
            packer = self.writer.const("S", struct.Struct(self.fmt))
            return [*self.pre, f"return {packer}.pack({', '.join(self.args)})"]
        cache: dict[tuple[int, ...], struct.Struct] = {}
        cache_name = self.writer.const("K", cache)
        template, limit = self.fmt, _SIZED_STRUCTS

        def sized(key: tuple[int, ...]) -> struct.Struct:
            if len(cache) >= limit:
                cache.clear()
            # Made before it is kept: sizes struct refuses (a negative one) are never kept.
            made = struct.Struct(template.format(*key))
            cache[key] = made
            return made

        make = self.writer.const("sized", sized)
        packer = self.writer.local("S")
        return [
            *self.pre,
            f"k = ({', '.join(self.key)},)",
            f"{packer} = {cache_name}.get(k) or {make}(k)",
            f"return {packer}.pack({', '.join(self.args)})",
        ]

    def size(self, expression: str) -> str:
        """``{i}`` in the format for a size known at encode time."""
        self.key.append(expression)
        return "{" + str(len(self.key) - 1) + "}"

    def fields(self, fields: Sequence[Field], var: str) -> bool:
        for field in fields:
            at = f"{var}.{field.name}"
            if field.fixed:
                code, dims = _CODES[field.type], tuple(int(d) for d in field.dims)
                self.fmt += f"{math.prod(dims)}{code}" if dims else code
                self.args.append(_fixed_values(at, dims) if dims else at)
            elif field.type == "string" and not field.dims:
                raw = self.writer.local("s")
                self.pre.append(f"{raw} = {at}.encode('utf-8')")
                self.fmt += "I" + self.size(f"len({raw})") + "sx"
                self.args += [f"len({raw}) + 1", raw]
            elif field.type in _CODES and field.type not in _ROWS and len(field.dims) <= 2:
                self.numbers(field, at, var)
            elif field.type in self.writer.registry.structs and not field.dims:
                nested, _, check = self.writer.checked_nested(field, at)
                self.pre += check
                if not self.fields(self.writer.registry.structs[field.type], nested):
                    return False
            else:
                return False
        return True

    def numbers(self, field: Field, at: str, var: str) -> None:
        """A numeric array with a size from a field: its values join the one pack."""
        code = _CODES[field.type]
        sizes = _size_expressions(field, var)
        names = [self.writer.local("n") for _ in sizes]
        self.pre.append(f"{', '.join(names)} = {', '.join(sizes)}")
        if len(names) == 1:
            self.fmt += self.size(names[0]) + code
            self.args.append(f"*{at}[:{names[0]}]")
            return
        values = self.writer.local("f")
        self.pre.append(f"{values} = matrix_values({', '.join(names)}, {at})")
        self.fmt += self.size(f"{names[0]} * {names[1]}") + code
        self.args.append(f"*{values}")


def _function(signature: str, body: list[str]) -> str:
    return f"def {signature}:\n" + "".join(f"    {line}\n" for line in body)


class Registry:
    """The codecs of one LCM package's structs, each written on first use and kept."""

    def __init__(self, structs: Mapping[str, Sequence[Field]], classes: ModuleType) -> None:
        self.structs = structs
        self._classes = classes  # lcm-gen's package of that LCM package: a class per struct
        self._codecs: dict[type, StructCodec] = {}
        self._writing: set[type] = set()
        # Zenoh delivers on several threads: one writes a codec, the others wait for it.
        self._lock = threading.RLock()

    def cls(self, name: str) -> type:
        cls = getattr(self._classes, name, None)
        if name not in self.structs or not isinstance(cls, type):
            raise ValueError(f"unknown LCM type {name!r}")
        return cls

    def codec(self, cls: type) -> StructCodec:
        codec = self._codecs.get(cls)
        if codec is not None:
            return codec
        name = cls.__name__
        if name not in self.structs or getattr(self._classes, name, None) is not cls:
            raise TypeError(f"not a type of the .lcm sources: {cls!r}")
        with self._lock:
            codec = self._codecs.get(cls)
            if codec is not None:
                return codec
            if cls in self._writing:  # only this thread's own nesting can be under way
                raise ValueError(f"{name} contains itself: recursive types are not supported")
            self._writing.add(cls)
            try:
                codec = self._codecs[cls] = _Writer(self).compile(cls, self.structs[name])
            finally:
                self._writing.discard(cls)
        return codec


# ------------------------------------------------------------------------- pidrone's types


def _read_sources() -> dict[str, tuple[Field, ...]]:
    from importlib import resources

    structs: dict[str, tuple[Field, ...]] = {}
    folder = resources.files("pidrone.interfaces.lcm")
    for source in sorted(folder.iterdir(), key=lambda p: p.name):
        if source.name.endswith(".lcm"):
            package, found = parse(source.read_text(encoding="utf-8"))
            if package != "pidrone":
                raise ValueError(f"{source.name}: package {package!r}, expected 'pidrone'")
            structs.update(found)
    return structs


@functools.cache
def registry() -> Registry:
    """pidrone's types, read from the ``.lcm`` files on first use (every ``pidrone`` command
    imports the codec; most never encode a message). Codecs are written on first use too: the
    generated fingerprint code walks ``pidrone.interfaces...`` attributes, which do not exist
    yet while this package is still being imported."""
    return Registry(_read_sources(), lcmtypes)


def encode(msg: Any) -> bytes:
    """``msg.encode()``, byte for byte: the fingerprint, then the fields."""
    return registry().codec(type(msg)).encode(msg)


def decode_from(data: bytes, cls: type, offset: int = 8) -> tuple[Any, int]:
    """(message, end offset) of a ``cls`` whose fields start at ``offset``.

    The caller checks the fingerprint before ``offset`` and whatever follows the end. A payload
    too short for the fields raises ``struct.error`` or ``ValueError``."""
    return registry().codec(cls).decode(data, offset)


def decoder(cls: type) -> Callable[[bytes, int], tuple[Any, int]]:
    """``decode_from`` for one type, its codec looked up once (a subscription binds it)."""
    return registry().codec(cls).decode
