"""The codec writes lcm-gen's bytes (those of a recorded log) and refuses anything that is not a
valid message of the expected type."""

from __future__ import annotations

import contextlib
import math
import re
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pidrone.interfaces import (
    DecodeError,
    camera_pose_t,
    codec,
    decode,
    encode,
    flow_t,
    ground_truth_7d_t,
    header_t,
    imu_t,
    innovation_t,
    range_t,
    state_t,
)
from pidrone.interfaces.eventlog import read_events
from pidrone.interfaces.lcmtypes import pidrone as lcmtypes
from pidrone.services.estimator_base import make_state

KEY = "pidrone/unit/sensor/range"


def a_range() -> range_t:
    msg = range_t()
    msg.header.utime = 1_234_567
    msg.header.seq = 7
    msg.header.frame_id = "range_sensor"
    msg.range, msg.min_range, msg.max_range = 0.42, 0.0, 3.0
    return msg


def a_state(n: int = 2) -> state_t:
    msg = state_t()
    msg.estimator = "ukf2d"
    msg.n = n
    msg.mean = [0.1 * i for i in range(n)]
    msg.covariance = [[float(i == j) for j in range(n)] for i in range(n)]
    return msg


def test_round_trip_keeps_every_field() -> None:
    back = decode(encode(a_range()), range_t, KEY)
    assert (back.header.utime, back.header.seq, back.header.frame_id) == (
        1_234_567,
        7,
        "range_sensor",
    )
    assert (back.range, back.min_range, back.max_range) == (0.42, 0.0, 3.0)
    state = decode(encode(a_state(3)), state_t, KEY)
    assert state.n == 3 and list(state.mean) == [0.0, 0.1, 0.2]


def test_empty_payload_names_the_key() -> None:
    with pytest.raises(DecodeError, match=r"pidrone/unit/sensor/range.*empty"):
        decode(b"", range_t, KEY)


def test_every_truncation_is_refused() -> None:
    payload = encode(a_range())
    for cut in range(len(payload)):
        with pytest.raises(DecodeError):
            decode(payload[:cut], range_t, KEY)


def test_trailing_bytes_are_refused() -> None:
    with pytest.raises(DecodeError, match="3 trailing bytes"):
        decode(encode(a_range()) + b"xyz", range_t, KEY)


def test_foreign_type_is_named() -> None:
    with pytest.raises(DecodeError, match="expected range_t, got a payload of type imu_t"):
        decode(encode(imu_t()), range_t, KEY)


def test_unknown_fingerprint() -> None:
    with pytest.raises(DecodeError, match="unknown fingerprint"):
        decode(b"\x01" * 40, range_t, KEY)


def test_hostile_state_dimension_is_refused_before_decoding() -> None:
    payload = bytearray(encode(a_state(2)))
    # fingerprint, utime, seq, frame_id "" (len 1 + NUL), estimator "ukf2d" (len 6 + bytes)
    offset = 8 + 8 + 4 + 4 + 1 + 4 + 6
    assert struct.unpack_from(">i", payload, offset) == (2,)
    struct.pack_into(">i", payload, offset, 2_000_000_000)
    with pytest.raises(DecodeError, match="state dimension"):
        decode(bytes(payload), state_t, KEY)


def test_oversized_payload_is_refused() -> None:
    with pytest.raises(DecodeError, match="limit"):
        decode(b"\0" * (codec.MAX_PAYLOAD_BYTES + 1), range_t, KEY)


def test_encode_refuses_foreign_objects() -> None:
    with pytest.raises(TypeError):
        encode(object())


def test_identify_by_fingerprint() -> None:
    assert codec.identify(encode(imu_t())) is imu_t
    assert codec.identify(b"nonsense") is None


@given(st.binary(max_size=200))
def test_random_bytes_only_ever_raise_decode_error(data: bytes) -> None:
    for msg_type in codec.MESSAGE_TYPES:
        with contextlib.suppress(DecodeError):
            decode(data, msg_type, KEY)


@given(st.binary(min_size=1, max_size=64), st.integers(min_value=0, max_value=120))
def test_corrupted_valid_payloads_never_crash(noise: bytes, at: int) -> None:
    payload = bytearray(encode(a_state(2)))
    at = min(at, len(payload) - 1)
    payload[at : at + len(noise)] = noise
    try:
        msg = decode(bytes(payload), state_t, KEY)
    except DecodeError:
        return
    assert 0 <= msg.n <= codec.MAX_STATE_DIM


# -- the wire format: the bytes of a recorded log ----------------------------------------------
# tests/fixtures/wire.lcmlog: a simulated flight (range, IMU, truth) and the estimates and
# analyses of ukf2d, ema and analytics replayed over it, as the codec of 0683782 wrote them (its
# own struct packer, not lcm-gen's encode): what any recording or peer on the wire holds.
WIRE_LOG = Path(__file__).resolve().parents[1] / "fixtures" / "wire.lcmlog"


def test_a_recorded_log_decodes_and_encodes_to_its_own_bytes() -> None:
    events = read_events(WIRE_LOG)
    kinds: set[type] = set()
    for _, key, payload in events:
        msg_type = codec.identify(payload)
        assert msg_type is not None, key
        kinds.add(msg_type)
        assert encode(decode(payload, msg_type, key)) == payload, key
    # innovation_t and the 7-D UKF's types are younger than the recording (lcm-gen's encode is
    # their only codec)
    younger = {innovation_t, flow_t, camera_pose_t, ground_truth_7d_t}
    assert kinds == set(codec.MESSAGE_TYPES) - {header_t, *younger}


def test_states_made_by_the_estimators_encode_to_the_recorded_bytes() -> None:
    """A state_t built as the estimators build it (lists from numpy) gives the bytes recorded."""
    for _, key, payload in read_events(WIRE_LOG):
        if codec.identify(payload) is state_t:
            got = decode(payload, state_t, key)
            made = make_state(
                got.header.utime, got.header.seq, got.estimator, got.mean, got.covariance
            )
            assert encode(made) == payload, key


# -- every message type, drawn from lcm-gen's own description of its class ---------------------
_INT_BITS = {"int8_t": 8, "int16_t": 16, "int32_t": 32, "int64_t": 64}
_EXTREME_DOUBLES = [math.nan, math.inf, -math.inf, -0.0, 5e-324, -1.7976931348623157e308]
MAX_DIM = 4


def scalars(type_name: str) -> st.SearchStrategy[Any]:
    if type_name in _INT_BITS:
        low, high = -(1 << (_INT_BITS[type_name] - 1)), (1 << (_INT_BITS[type_name] - 1)) - 1
        return st.sampled_from([low, high, 0, -1]) | st.integers(low, high)
    if type_name == "double":
        return st.sampled_from(_EXTREME_DOUBLES) | st.floats(allow_nan=True, allow_infinity=True)
    if type_name == "string":
        return st.text(max_size=12) | st.sampled_from(["", "é", "日本語", "🚁", "a\0b"])
    if type_name == "boolean":
        return st.booleans()
    return messages(getattr(lcmtypes, type_name.rsplit(".", 1)[-1]))


@st.composite
def messages(draw: st.DrawFn, cls: type) -> Any:
    """A message of ``cls`` with random fields (``__slots__``, ``__typenames__`` and
    ``__dimensions__``), its arrays sized from 0 to MAX_DIM."""
    msg = cls()
    sizes = {d for dims in cls.__dimensions__ if dims for d in dims if isinstance(d, str)}
    for name, type_name, dims in zip(
        cls.__slots__, cls.__typenames__, cls.__dimensions__, strict=True
    ):
        if name in sizes:
            value = draw(st.integers(0, MAX_DIM))
        elif dims:
            value = draw(
                arrays(type_name, [d if isinstance(d, int) else getattr(msg, d) for d in dims])
            )
        else:
            value = draw(scalars(type_name))
        setattr(msg, name, value)
    return msg


def arrays(type_name: str, sizes: list[int]) -> st.SearchStrategy[list[Any]]:
    inner = scalars(type_name) if len(sizes) == 1 else arrays(type_name, sizes[1:])
    return st.lists(inner, min_size=sizes[0], max_size=sizes[0])


def plain(value: Any) -> Any:
    """A comparable picture of a decoded value: its types, and floats by their bits (NaN too)."""
    if hasattr(value, "__slots__"):
        return type(value), {name: plain(getattr(value, name)) for name in value.__slots__}
    if isinstance(value, list | tuple):
        return type(value), [plain(v) for v in value]
    if isinstance(value, float):
        return float, struct.pack(">d", value)
    return type(value), value


@pytest.mark.parametrize("cls", codec.MESSAGE_TYPES, ids=lambda c: c.__name__)
@settings(deadline=None)  # nested messages drawn field by field: slow on a loaded machine
@given(data=st.data())
def test_every_message_round_trips_as_lcm_gen_decodes_it(cls: type, data: st.DataObject) -> None:
    payload = encode(data.draw(messages(cls)))
    decoded = decode(payload, cls, KEY)
    assert type(decoded) is cls
    assert plain(decoded) == plain(cls.decode(payload))
    # A decoded message (tuples where the sender had lists) encodes to the same bytes.
    assert encode(decoded) == payload


@pytest.mark.parametrize(
    "spoil",
    [
        lambda m: setattr(m, "mean", [0.1]),  # shorter than n
        lambda m: setattr(m, "covariance", [[1.0, 0.5]]),  # a row short
        lambda m: setattr(m, "covariance", [[1.0], [0.5, 2.0]]),  # a short row
        lambda m: setattr(m, "n", -1),
        lambda m: setattr(m.header, "seq", 2**31),  # out of int32
        lambda m: setattr(m.header, "utime", 1.5),  # not an integer
        lambda m: setattr(m.header, "frame_id", b"bytes"),  # not a str
        lambda m: setattr(m, "header", imu_t()),  # a nested struct of another type
    ],
)
def test_a_message_lcm_gen_cannot_encode_raises(spoil: Callable[[Any], None]) -> None:
    msg = a_state()
    spoil(msg)
    with pytest.raises(codec.ENCODE_ERRORS):
        encode(msg)


# -- malformed payloads: one DecodeError, and the reason -----------------------------------------
def test_the_reasons_name_what_is_wrong() -> None:
    good = encode(a_range())
    cases = [
        (good[:30], "payload is truncated or corrupt ("),
        (good[:-1], "payload is truncated or corrupt ("),
        (good + b"\0", "1 trailing bytes after the message"),
        (b"\0" * 7, "shorter than a fingerprint"),
    ]
    for payload, reason in cases:
        with pytest.raises(DecodeError, match=re.escape(reason)):
            decode(payload, range_t, KEY)


def test_a_header_whose_frame_id_runs_past_the_end_is_truncated() -> None:
    """lcm-gen reads a string that runs past the payload short, without a word: a top-level
    header_t, whose last field is its frame_id, would decode."""
    msg = header_t()
    msg.frame_id = "frame"
    payload = encode(msg)
    for cut in range(8, len(payload)):
        with pytest.raises(DecodeError, match="payload is truncated or corrupt"):
            decode(payload[:cut], header_t, KEY)


def test_decoded_messages_are_lcm_gen_instances() -> None:
    msg = decode(encode(a_state()), state_t, KEY)
    assert type(msg) is state_t and type(msg.header) is header_t
    assert msg.mean == (0.0, 0.1) and msg.covariance == [(1.0, 0.0), (0.0, 1.0)]
