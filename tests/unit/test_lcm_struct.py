"""lcm_struct writes and reads exactly what lcm-gen's classes do, and the codec on top of it
refuses exactly the payloads it refused before, for the same reasons.

Messages are drawn from lcm-gen's own description of each class (``__slots__``,
``__typenames__``, ``__dimensions__``), not from lcm_struct's parser, so the two are checked
against each other rather than against themselves.
"""

from __future__ import annotations

import io
import math
import re
import struct
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from types import ModuleType
from typing import Any
from unittest import mock

import pytest
from hypothesis import given
from hypothesis import strategies as st

from pidrone.interfaces import DecodeError, codec, header_t, lcm_struct, lcmgen, state_t
from pidrone.interfaces.lcmtypes import pidrone as lcmtypes

KEY = "pidrone/unit/lcm_struct"
TYPES = codec.MESSAGE_TYPES  # header_t among them
# What lcm-gen raises for a message it cannot encode; lcm_struct raises one of these too.
ENCODE_ERRORS = (struct.error, AttributeError, IndexError, TypeError, ValueError)
MAX_DIM = 4

# ------------------------------------------------------------------------ drawing messages

_INT_BITS = {"int8_t": 8, "int16_t": 16, "int32_t": 32, "int64_t": 64}
_EXTREME_DOUBLES = [math.nan, math.inf, -math.inf, -0.0, 5e-324, -1.7976931348623157e308]


def integers(bits: int) -> st.SearchStrategy[int]:
    low, high = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    return st.sampled_from([low, high, 0, -1]) | st.integers(low, high)


def scalars(type_name: str, resolve: Callable[[str], type]) -> st.SearchStrategy[Any]:
    if type_name in _INT_BITS:
        return integers(_INT_BITS[type_name])
    if type_name == "double":
        return st.sampled_from(_EXTREME_DOUBLES) | st.floats(allow_nan=True, allow_infinity=True)
    if type_name == "float":
        return st.floats(width=32, allow_nan=True, allow_infinity=True)
    if type_name == "boolean":
        return st.booleans()
    if type_name == "byte":
        return st.integers(0, 255)
    if type_name == "string":
        return st.text(max_size=12) | st.sampled_from(["", "é", "日本語", "🚁", "a\0b"])
    return messages(resolve(type_name), resolve)


def arrays(type_name: str, sizes: list[int], resolve: Callable[[str], type]) -> Any:
    if len(sizes) == 1 and type_name == "byte":
        return st.binary(min_size=sizes[0], max_size=sizes[0])
    inner = (
        scalars(type_name, resolve) if len(sizes) == 1 else arrays(type_name, sizes[1:], resolve)
    )
    return st.lists(inner, min_size=sizes[0], max_size=sizes[0])


@st.composite
def messages(draw: st.DrawFn, cls: type, resolve: Callable[[str], type]) -> Any:
    """A message of ``cls`` with random fields, its array sizes from 0 to MAX_DIM."""
    msg = cls()
    sizes = {d for dims in cls.__dimensions__ if dims for d in dims if isinstance(d, str)}
    for name, type_name, dims in zip(
        cls.__slots__, cls.__typenames__, cls.__dimensions__, strict=True
    ):
        if name in sizes:
            value = draw(st.integers(0, MAX_DIM))
        elif dims:
            shape = [d if isinstance(d, int) else getattr(msg, d) for d in dims]
            value = draw(arrays(type_name, shape, resolve))
        else:
            value = draw(scalars(type_name, resolve))
        setattr(msg, name, value)
    return msg


def pidrone_type(type_name: str) -> type:
    return getattr(lcmtypes, type_name.rsplit(".", 1)[-1])


def plain(value: Any) -> Any:
    """A comparable picture of a decoded value: its types, and floats by their bits (NaN too)."""
    if hasattr(value, "__slots__"):
        return type(value), {name: plain(getattr(value, name)) for name in value.__slots__}
    if isinstance(value, list | tuple):
        return type(value), [plain(v) for v in value]
    if isinstance(value, float):
        return float, struct.pack(">d", value)
    return type(value), value


# ------------------------------------------------------- the codec as it was, for reference


def lcm_gen_decode_from(data: bytes, cls: type, offset: int = 8) -> tuple[Any, int]:
    """What codec.decode did before lcm_struct: lcm-gen's ``_decode_one`` on a BytesIO."""
    buf = io.BytesIO(data)
    buf.seek(offset)
    return cls._decode_one(buf), buf.tell()


def outcome(payload: bytes, cls: type) -> tuple[str, Any]:
    try:
        return "decoded", plain(codec.decode(payload, cls, KEY))
    except DecodeError as exc:
        # The detail in brackets is struct's or the decoder's own wording of the same fault.
        return "refused", re.sub(r"^(payload is truncated or corrupt) \(.*\)$", r"\1", exc.reason)


def outcome_before(payload: bytes, cls: type) -> tuple[str, Any]:
    def lcm_gen_decoder(cls: type) -> Callable[[bytes, int], tuple[Any, int]]:
        return lambda data, offset: lcm_gen_decode_from(data, cls, offset)

    codec._DECODERS.clear()  # each type's decoder binds lcm_struct's when it is made
    try:
        with mock.patch.object(lcm_struct, "decoder", lcm_gen_decoder):
            return outcome(payload, cls)
    finally:
        codec._DECODERS.clear()


def frame_id_overruns(payload: bytes) -> bool:
    """A header_t payload whose frame_id length points past its end."""
    (length,) = struct.unpack_from(">I", payload, 8 + 12)
    return 8 + 16 + length > len(payload)


def assert_same_outcome(payload: bytes, cls: type) -> None:
    now, before = outcome(payload, cls), outcome_before(payload, cls)
    if before[0] == "decoded" and now[0] == "refused" and cls is header_t:
        # The one payload lcm-gen's short read let through: a top-level header_t whose
        # frame_id runs past the end. It is truncated, and now said so.
        assert frame_id_overruns(payload)
        assert now[1] == "payload is truncated or corrupt"
        return
    assert now == before, payload.hex()


def sample(cls: type) -> Any:
    msg = cls()
    header = msg if cls is header_t else msg.header
    header.utime, header.seq, header.frame_id = 1_234_567, 7, "frame"
    if hasattr(msg, "estimator"):
        msg.estimator = "ukf2d"
    if cls is state_t:
        msg.n, msg.mean, msg.covariance = 2, [0.1, 0.2], [[1.0, 0.5], [0.5, 2.0]]
    return msg


# --------------------------------------------------------------- the bytes and the values


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
@given(data=st.data())
def test_encodes_byte_for_byte_as_lcm_gen(cls: type, data: st.DataObject) -> None:
    msg = data.draw(messages(cls, pidrone_type))
    expected = msg.encode()
    assert lcm_struct.encode(msg) == expected
    if cls in codec.MESSAGE_TYPES:
        assert codec.encode(msg) == expected


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
@given(data=st.data())
def test_decodes_the_values_lcm_gen_decodes(cls: type, data: st.DataObject) -> None:
    msg = data.draw(messages(cls, pidrone_type))
    for payload in {msg.encode(), lcm_struct.encode(msg)}:
        expected = plain(cls.decode(payload))
        decoded, end = lcm_struct.decode_from(payload, cls)
        assert end == len(payload)
        assert plain(decoded) == expected
        assert plain(codec.decode(payload, cls, KEY)) == expected
        # A decoded message (tuples where the sender had lists) encodes to the same bytes.
        assert lcm_struct.encode(decoded) == payload


def test_decoded_messages_are_lcm_gen_instances() -> None:
    msg = codec.decode(codec.encode(sample(state_t)), state_t, KEY)
    assert type(msg) is state_t and type(msg.header) is header_t
    assert (msg.header.utime, msg.header.frame_id, msg.n) == (1_234_567, "frame", 2)
    assert msg.mean == (0.1, 0.2) and msg.covariance == [(1.0, 0.5), (0.5, 2.0)]


def test_the_layouts_come_from_the_lcm_sources() -> None:
    sources = {p.stem for p in lcmgen.LCM_SOURCES_DIR.glob("*.lcm")}
    assert set(lcm_struct.registry().structs) == sources
    for cls in TYPES:
        assert [f.name for f in lcm_struct.registry().structs[cls.__name__]] == cls.__slots__
        assert lcm_struct.registry().codec(cls).fingerprint == cls._get_packed_fingerprint()


@pytest.mark.parametrize(
    "spoil",
    [
        lambda m: setattr(m, "orientation", [1.0, 0.0, 0.0]),  # one short
        lambda m: setattr(m.header, "seq", 2**31),  # out of int32
        lambda m: setattr(m.header, "utime", 1.5),  # not an integer
        lambda m: setattr(m.header, "frame_id", b"bytes"),  # not a str
    ],
)
def test_what_lcm_gen_cannot_encode_is_refused_too(spoil: Callable[[Any], None]) -> None:
    msg = sample(lcmtypes.imu_t)
    spoil(msg)
    with pytest.raises(ENCODE_ERRORS):
        msg.encode()
    with pytest.raises(ENCODE_ERRORS):
        lcm_struct.encode(msg)


@pytest.mark.parametrize(
    "spoil",
    [
        lambda m: setattr(m, "mean", [0.1]),  # shorter than n
        lambda m: setattr(m, "covariance", [[1.0, 0.5]]),  # a row short
        lambda m: setattr(m, "covariance", [[1.0], [0.5, 2.0]]),  # a short row
        lambda m: setattr(m, "n", -1),
    ],
)
def test_a_state_that_does_not_match_its_n_is_refused(spoil: Callable[[Any], None]) -> None:
    msg = sample(state_t)
    spoil(msg)
    with pytest.raises(ENCODE_ERRORS):
        msg.encode()
    with pytest.raises(ENCODE_ERRORS):
        lcm_struct.encode(msg)


def test_threads_asking_for_a_new_codec_at_once_all_get_it() -> None:
    registry = lcm_struct.Registry(lcm_struct.registry().structs, lcmtypes)
    payload = codec.encode(sample(lcmtypes.imu_t))
    start = threading.Barrier(8)
    decoded: list[Any] = []

    def decode() -> None:
        start.wait()
        decoded.append(plain(registry.codec(lcmtypes.imu_t).decode(payload, 8)[0]))

    threads = [threading.Thread(target=decode) for _ in range(8)]
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads often, so one is caught mid-way through writing
    try:
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(10)
    finally:
        sys.setswitchinterval(interval)
    assert decoded == [plain(lcmtypes.imu_t.decode(payload))] * 8


def test_a_nested_struct_of_another_type_is_refused() -> None:
    msg = sample(lcmtypes.range_t)
    msg.header = lcmtypes.ground_truth_t()
    with pytest.raises(TypeError, match="header must be a header_t"):
        lcm_struct.encode(msg)


# ----------------------------------------------- malformed payloads: the same reasons as before


def malformed(cls: type) -> Iterator[bytes]:
    """Every kind of bad payload the codec tests use, for one type."""
    good = codec.encode(sample(cls))
    yield b""
    yield b"\0" * (codec.MAX_PAYLOAD_BYTES + 1)
    yield b"\x01" * 40  # unknown fingerprint
    yield good[:5]  # shorter than a fingerprint
    yield from (good[:cut] for cut in range(len(good)))
    yield good + b"xyz"
    yield good + b"\0"
    yield from (codec.encode(sample(other)) for other in TYPES)
    for frame_len in (0, 2, 1000, 2**32 - 1):  # header frame_id length: empty, short, huge
        yield good[:20] + struct.pack(">I", frame_len) + good[24:]
    # Invalid UTF-8 in frame_id: lcm-gen replaced it, so does lcm_struct.
    yield good[:20] + struct.pack(">I", 6) + b"\xff\xfe\xc3(\x80\0" + good[30:]


def state_payloads() -> Iterator[bytes]:
    """state_t with a hostile n, or sized arrays that do not match it."""
    good = bytearray(codec.encode(sample(state_t)))
    at = 8 + 8 + 4 + 4 + 6 + 4 + 6  # fingerprint, utime, seq, "frame", "ukf2d" -> n
    assert struct.unpack_from(">i", good, at) == (2,)
    for n in (-1, -(2**31), 0, 1, 3, 64, 65, 2_000_000_000):
        payload = bytearray(good)
        struct.pack_into(">i", payload, at, n)
        yield bytes(payload)
    yield bytes(good[: at + 4 + 8 * 3])  # mean, and part of the covariance


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
def test_malformed_payloads_get_the_reasons_they_got_before(cls: type) -> None:
    for payload in malformed(cls):
        for as_type in TYPES:
            assert_same_outcome(payload, as_type)


def test_hostile_state_dimensions_get_the_reasons_they_got_before() -> None:
    for payload in state_payloads():
        assert_same_outcome(payload, state_t)


def test_the_reasons_are_the_codec_tests_reasons() -> None:
    good = codec.encode(sample(lcmtypes.range_t))
    cases = [
        (b"", "got an empty payload"),
        (good + b"xyz", "3 trailing bytes after the message"),
        (codec.encode(lcmtypes.imu_t()), "got a payload of type imu_t"),
        (b"\x01" * 40, "got an unknown fingerprint"),
        (b"\0" * (codec.MAX_PAYLOAD_BYTES + 1), "limit"),
        (good[:6], "shorter than a fingerprint"),
        (good[:30], "payload is truncated or corrupt ("),
    ]
    for payload, reason in cases:
        with pytest.raises(DecodeError, match=re.escape(reason)):
            codec.decode(payload, lcmtypes.range_t, KEY)
    hostile = list(state_payloads())[-2]  # n = 2_000_000_000
    with pytest.raises(DecodeError, match="state dimension n=2000000000 out of"):
        codec.decode(hostile, state_t, KEY)


def test_a_header_whose_frame_id_runs_past_the_end_is_truncated() -> None:
    payload = codec.encode(sample(header_t))
    short = payload[:-2]
    assert outcome_before(short, header_t)[0] == "decoded"  # lcm-gen's short read hid it
    with pytest.raises(DecodeError, match="payload is truncated or corrupt"):
        codec.decode(short, header_t, KEY)


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
@given(data=st.data())
def test_corrupted_payloads_get_the_outcome_they_got_before(cls: type, data: st.DataObject) -> None:
    payload = bytearray(data.draw(messages(cls, pidrone_type)).encode())
    how = data.draw(st.sampled_from(["truncate", "extend", "overwrite"]))
    at = data.draw(st.integers(0, len(payload)))
    noise = data.draw(st.binary(min_size=1, max_size=16))
    if how == "truncate":
        del payload[at:]
    elif how == "extend":
        payload[at:at] = noise
    else:
        payload[at : at + len(noise)] = noise
    assert_same_outcome(bytes(payload), cls)


@given(st.binary(max_size=120), st.sampled_from(TYPES))
def test_random_bodies_get_the_outcome_they_got_before(body: bytes, cls: type) -> None:
    assert_same_outcome(cls._get_packed_fingerprint() + body, cls)


# ------------------------------------------ every feature the parser takes, against lcm-gen

SINK_SOURCE = """
package lcmstruct_sink;

/* A struct of every field kind lcm_struct reads:
   block comments too. */
struct inner_t { int16_t a; float b[2]; string label; }

struct sink_t
{
    int8_t  i8;  int16_t i16;  int32_t i32;  int64_t i64;   // line comment
    float   f;   double  d;    boolean flag; byte    by;
    string  s;
    boolean flags[3];
    byte    raw[4];
    int16_t m;
    int8_t  k;
    byte    blob[m];
    boolean vflags[m];
    string  names[m];
    lcmstruct_sink.inner_t one;
    inner_t many[2];
    inner_t vmany[k];
    double  grid[2][3];
    int16_t vgrid[m][2];
    float   wgrid[2][m];
    int32_t cube[2][m][k];
    string  sgrid[2][k];
    double  tail;
}
"""


@pytest.fixture(scope="module")
def sink(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ModuleType]:
    """The sink types as lcm-gen writes them, imported from a scratch folder."""
    root = tmp_path_factory.mktemp("sink")
    source = root / "sink_t.lcm"
    source.write_text(SINK_SOURCE)
    subprocess.run(
        [lcmgen.find_lcm_gen(), "--python", "--ppath", str(root), str(source)], check=True
    )
    sys.path.insert(0, str(root))
    try:
        import lcmstruct_sink

        yield lcmstruct_sink
    finally:
        sys.path.remove(str(root))
        for name in [n for n in sys.modules if n.startswith("lcmstruct_sink")]:
            del sys.modules[name]


@pytest.fixture(scope="module")
def sink_registry(sink: ModuleType) -> lcm_struct.Registry:
    package, structs = lcm_struct.parse(SINK_SOURCE)
    assert package == "lcmstruct_sink" and list(structs) == ["inner_t", "sink_t"]
    return lcm_struct.Registry(structs, sink)


def test_every_field_kind_matches_lcm_gen(
    sink: ModuleType, sink_registry: lcm_struct.Registry
) -> None:
    def resolve(type_name: str) -> type:
        return getattr(sink, type_name.rsplit(".", 1)[-1])

    codec_ = sink_registry.codec(sink.sink_t)

    @given(messages(sink.sink_t, resolve))
    def check(msg: Any) -> None:
        payload = msg.encode()
        assert codec_.encode(msg) == payload
        decoded, end = codec_.decode(payload, 8)
        assert end == len(payload)
        assert plain(decoded) == plain(sink.sink_t.decode(payload))
        assert codec_.encode(decoded) == payload
        for cut in range(8, len(payload), max(1, len(payload) // 16)):
            with pytest.raises((struct.error, ValueError)):
                codec_.decode(payload[:cut], 8)

    check()


@pytest.mark.parametrize(
    ("source", "complaint"),
    [
        ("struct a_t { int32_t x; }", "must start with `package"),
        ("package p; const int32_t X = 1;", "unsupported LCM syntax"),
        ("package p; enum e_t { A, B }", "unsupported LCM syntax"),
        ("package p; struct a_t { int32_t x = 1; }", "unsupported field"),
        ("package p; struct a_t { double v[n]; int32_t n; }", "no earlier integer field"),
        ("package p; struct a_t { double n; double v[n]; }", "no earlier integer field"),
        ("package p; struct a_t { int32_t n[2]; double v[n]; }", "no earlier integer field"),
    ],
)
def test_the_parser_refuses_what_it_does_not_read(source: str, complaint: str) -> None:
    with pytest.raises(ValueError, match=re.escape(complaint)):
        lcm_struct.parse(source)


def test_unknown_types_are_refused() -> None:
    with pytest.raises(TypeError, match=r"not a type of the .lcm sources"):
        lcm_struct.encode(object())

    class odd_t:  # named as lcm-gen names it
        _get_packed_fingerprint = staticmethod(lambda: bytes(8))

    classes = ModuleType("odd")
    classes.odd_t = odd_t  # type: ignore[attr-defined]
    _, structs = lcm_struct.parse("package odd; struct odd_t { other_t x; }")
    with pytest.raises(ValueError, match="unknown LCM type 'other_t'"):
        lcm_struct.Registry(structs, classes).codec(odd_t)


def test_one_pack_encoders_stay_right_past_their_struct_cache() -> None:
    """state_t is packed in one call, with a Struct for each set of sizes it meets; more sizes
    than the cache keeps (it starts again) still give lcm-gen's bytes."""
    made = lcm_struct.registry().codec(state_t)
    assert "sized" in made.source and "join" not in made.source.split("def decode")[0]
    for n in range(0, 2 * lcm_struct._SIZED_STRUCTS + 3):
        msg = sample(state_t)
        msg.n = n
        msg.mean = [0.5 * i for i in range(n)]
        msg.covariance = [[float(i * n + j) for j in range(n)] for i in range(n)]
        msg.estimator = "e" * (n % 5)
        assert made.encode(msg) == msg.encode()
