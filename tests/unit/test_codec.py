"""The codec refuses anything that is not a valid message of the expected type."""

from __future__ import annotations

import contextlib
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from pidrone.interfaces import DecodeError, codec, decode, encode, imu_t, range_t, state_t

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
