"""Turn LCM messages into bytes and back, refusing anything that is not the expected type.

LCM's generated ``decode`` only checks the 8-byte fingerprint and raises a bare
``ValueError("Decode error")``; a truncated payload surfaces as ``struct.error`` and trailing
garbage is silently ignored. This codec turns all of those into one typed ``DecodeError``
that names the key, the expected type and what was wrong, so a service can log one clear line
and carry on. The bytes themselves are packed and unpacked by ``lcm_struct``: the same wire
format as the generated classes, with a few ``struct`` calls a message instead of one a field.
"""

from __future__ import annotations

import functools
import struct
from typing import Any, TypeVar

from pidrone.interfaces import lcm_struct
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
)
_MESSAGE_TYPE_SET = frozenset(MESSAGE_TYPES)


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
    return lcm_struct.packed_fingerprint(msg_type)


def identify(payload: bytes) -> type | None:
    """Return the pidrone message type whose fingerprint opens ``payload``, or None."""
    return _by_fingerprint().get(bytes(payload[:8]))


def encode(msg: Any) -> bytes:
    """Encode an LCM message; raises ``TypeError`` for anything that is not one of ours."""
    if type(msg) not in _MESSAGE_TYPE_SET:
        raise TypeError(f"not a pidrone LCM message: {type(msg).__name__}")
    return lcm_struct.encode(msg)  # the same bytes as msg.encode(), in a few struct calls


def decode(payload: bytes, msg_type: type[M], key: str = "?") -> M:
    """Decode ``payload`` as ``msg_type``.

    Raises ``DecodeError`` (naming ``key``) for an empty, oversized, foreign, truncated or
    over-long payload, or a state_t whose dimension is out of range.
    """
    data = bytes(payload)
    if not data:
        raise DecodeError(key, msg_type, "got an empty payload")
    if len(data) > MAX_PAYLOAD_BYTES:
        raise DecodeError(key, msg_type, f"got {len(data)} bytes (limit {MAX_PAYLOAD_BYTES})")
    if len(data) < 8:
        raise DecodeError(key, msg_type, f"got {len(data)} bytes, shorter than a fingerprint")
    if data[:8] != fingerprint(msg_type):
        other = identify(data)
        what = f"got a payload of type {other.__name__}" if other else "got an unknown fingerprint"
        raise DecodeError(key, msg_type, f"{what} ({data[:8].hex()})")
    if msg_type is lcmtypes.state_t:
        _check_state_dim(data, key)
    try:
        msg, end = lcm_struct.decode_from(data, msg_type)
    except (struct.error, UnicodeDecodeError, ValueError, MemoryError, OverflowError) as exc:
        raise DecodeError(key, msg_type, f"payload is truncated or corrupt ({exc})") from None
    extra = len(data) - end
    if extra:
        raise DecodeError(key, msg_type, f"{extra} trailing bytes after the message")
    return msg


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
