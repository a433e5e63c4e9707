"""Turn LCM messages into bytes and back, refusing anything that is not the expected type.

The bytes are lcm-gen's: ``encode`` is the generated class's own ``encode()``, ``decode`` its
``_decode_one``. Around them: LCM's generated ``decode`` only checks the 8-byte fingerprint and
raises a bare ``ValueError("Decode error")``; a truncated payload surfaces as ``struct.error``
and trailing garbage is silently ignored. This codec turns all of those into one typed
``DecodeError`` that names the key, the expected type and what was wrong, so a service can log
one clear line and carry on.
"""

from __future__ import annotations

import functools
import io
import struct
from collections.abc import Callable
from typing import Any, TypeVar

from pidrone.interfaces.lcmtypes import pidrone as lcmtypes

# Payloads larger than this are refused before decoding: no message here is near it, and a
# hostile `n` in state_t must not make the decoder allocate gigabytes.
MAX_PAYLOAD_BYTES = 1 << 20
# state_t carries an n-dimensional state; the largest planned estimator is 7-D.
MAX_STATE_DIM = 64

MESSAGE_TYPES: tuple[type, ...] = (
    lcmtypes.header_t,
    lcmtypes.range_t,
    lcmtypes.imu_t,
    lcmtypes.ground_truth_t,
    lcmtypes.state_t,
    lcmtypes.ukf_stats_t,
    lcmtypes.innovation_t,
    lcmtypes.flow_t,
    lcmtypes.camera_pose_t,
    lcmtypes.ground_truth_7d_t,
)
_MESSAGE_TYPE_SET = frozenset(MESSAGE_TYPES)
# What lcm-gen's encode raises for a message whose fields do not fit its type: a value out of
# range or of another type, an array shorter than its size, a nested struct of another type
# (lcm-gen asserts it) or none at all.
ENCODE_ERRORS: tuple[type[Exception], ...] = (
    struct.error,
    AssertionError,
    AttributeError,
    IndexError,
    OverflowError,
    TypeError,
    ValueError,
)
# Read after the payload: a field that runs past the end reads it, which ``decode`` tells from a
# payload read to its end (lcm-gen's reads of a string come back short without a word).
_SENTINEL = b"\0"


@functools.cache
def _by_fingerprint() -> dict[bytes, type]:
    # Built on first use: the generated hash code walks `pidrone.interfaces...` attributes,
    # which do not exist yet while this package is still being imported.
    return {fingerprint(t): t for t in MESSAGE_TYPES}


M = TypeVar("M")


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected type."""

    def __init__(self, key: str, expected: type, reason: str) -> None:
        self.key = key
        self.expected = expected
        self.reason = reason
        super().__init__(f"rejected payload on {key!r}: expected {expected.__name__}, {reason}")


def type_name(msg_type: type) -> str:
    return msg_type.__name__


def fingerprint(msg_type: type) -> bytes:
    """The 8 bytes that open every payload of ``msg_type``, as lcm-gen computes them."""
    found: bytes = msg_type._get_packed_fingerprint()  # type: ignore[attr-defined]  # lcm-gen's
    return found


def identify(payload: bytes) -> type | None:
    """Return the pidrone message type whose fingerprint opens ``payload``, or None."""
    return _by_fingerprint().get(bytes(payload[:8]))


def encode(msg: Any) -> bytes:
    """Encode an LCM message; raises ``TypeError`` for anything that is not one of ours."""
    if type(msg) not in _MESSAGE_TYPE_SET:
        raise TypeError(f"not a pidrone LCM message: {type(msg).__name__}")
    data: bytes = msg.encode()
    return data


def encoder(msg_type: type[M]) -> Callable[[M], bytes]:
    """``encode`` for one type (a publisher's): the generated ``encode``; the caller checks
    that what it encodes is a ``msg_type``."""
    if msg_type not in _MESSAGE_TYPE_SET:
        raise TypeError(f"not a pidrone message type: {msg_type!r}")
    made: Callable[[M], bytes] = msg_type.encode  # type: ignore[attr-defined]  # lcm-gen's
    return made


def decode(payload: bytes, msg_type: type[M], key: str = "?") -> M:
    """Decode ``payload`` as ``msg_type``.

    Raises ``DecodeError`` (naming ``key``) for an empty, oversized, foreign, truncated or
    over-long payload, or a state_t whose dimension is out of range.
    """
    return decoder(msg_type)(payload, key)


def decoder(msg_type: type[M]) -> Callable[[bytes, str], M]:
    """``decode`` for one type, its checks bound once: a subscription's per-message path
    (``decoder(range_t)(payload, key)``)."""
    made: Callable[[bytes, str], M] | None = _DECODERS.get(msg_type)
    if made is None:  # two threads may both make one: they are the same function
        made = _DECODERS[msg_type] = _make_decoder(msg_type)
    return made


def try_decoder(msg_type: type[M]) -> Callable[[bytes, str], M | DecodeError]:
    """``decoder(msg_type)`` that returns the ``DecodeError`` instead of raising it: a replay
    decodes the payloads ahead of their delivery, and a refusal is delivered in its turn."""
    made: Callable[[bytes, str], Any] | None = _TRY_DECODERS.get(msg_type)
    if made is None:
        decode = decoder(msg_type)

        def attempt(payload: bytes, key: str = "?") -> Any:
            try:
                return decode(payload, key)
            except DecodeError as exc:
                return exc

        made = _TRY_DECODERS[msg_type] = attempt
    return made


_DECODERS: dict[type, Callable[[bytes, str], Any]] = {}
_TRY_DECODERS: dict[type, Callable[[bytes, str], Any]] = {}


def _make_decoder(msg_type: type) -> Callable[[bytes, str], Any]:
    if msg_type not in _MESSAGE_TYPE_SET:
        raise TypeError(f"not a pidrone message type: {msg_type!r}")
    expected = fingerprint(msg_type)
    read = msg_type._decode_one  # type: ignore[attr-defined]  # lcm-gen's
    check_dim = msg_type is lcmtypes.state_t

    def decode_one(payload: bytes, key: str = "?") -> Any:
        data = bytes(payload)  # the same object when it already is bytes
        if data[:8] != expected or len(data) > MAX_PAYLOAD_BYTES:
            _refuse_header(data, msg_type, key)
        if check_dim:
            _check_state_dim(data, key)
        buf = io.BytesIO(data + _SENTINEL)
        buf.seek(8)
        try:
            msg = read(buf)
        except (struct.error, UnicodeDecodeError, ValueError, MemoryError, OverflowError) as exc:
            raise DecodeError(key, msg_type, f"payload is truncated or corrupt ({exc})") from None
        end = buf.tell()
        if end > len(data):
            reason = "payload is truncated or corrupt (a field runs past its end)"
            raise DecodeError(key, msg_type, reason)
        if end != len(data):
            raise DecodeError(key, msg_type, f"{len(data) - end} trailing bytes after the message")
        return msg

    return decode_one


def _refuse_header(data: bytes, msg_type: type, key: str) -> None:
    """Raise the ``DecodeError`` of a payload whose first 8 bytes or size are wrong."""
    if not data:
        raise DecodeError(key, msg_type, "got an empty payload")
    if len(data) > MAX_PAYLOAD_BYTES:
        raise DecodeError(key, msg_type, f"got {len(data)} bytes (limit {MAX_PAYLOAD_BYTES})")
    if len(data) < 8:
        raise DecodeError(key, msg_type, f"got {len(data)} bytes, shorter than a fingerprint")
    other = identify(data)
    what = f"got a payload of type {other.__name__}" if other else "got an unknown fingerprint"
    raise DecodeError(key, msg_type, f"{what} ({data[:8].hex()})")


def _check_state_dim(data: bytes, key: str) -> None:
    """Read state_t's `n` before decoding so a hostile dimension never reaches the decoder."""
    # fingerprint(8) + header(utime 8, seq 4, frame_id len 4 + bytes) + estimator(4 + bytes) + n
    try:
        offset = 8 + 12
        (frame_len,) = struct.unpack_from(">I", data, offset)
        offset += 4 + frame_len
        (name_len,) = struct.unpack_from(">I", data, offset)
        offset += 4 + name_len
        (n,) = struct.unpack_from(">i", data, offset)
    except struct.error:
        raise DecodeError(key, lcmtypes.state_t, "payload is truncated") from None
    if not 0 <= n <= MAX_STATE_DIM:
        raise DecodeError(
            key, lcmtypes.state_t, f"state dimension n={n} out of [0, {MAX_STATE_DIM}]"
        )
