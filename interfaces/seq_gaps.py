"""Lost messages, counted per key and publisher from ``header.seq``: what the recorder logs,
``pidrone log info`` and ``pidrone doctor`` show.

Every pidrone message opens with ``header_t {utime, seq, frame_id}`` and each publisher counts
``seq`` up by one a message. A ``GapCounter`` is fed ``(key, seq, publisher)`` for every message
that arrives and keeps, per key, how many arrived, how many are missing, how often a publisher
started over, and the duplicates and late arrivals. The rules, per stream (one key and one
publisher; ``publisher=None`` when the transport does not say who sent it):

* **Wrap.** ``seq`` is an LCM int32. Ours count modulo 2³¹ (``& 0x7FFFFFFF``: 2³¹−1 is followed
  by 0); a publisher that lets it overflow goes from 2³¹−1 to −2³¹. Both are one step when seqs
  are compared modulo 2³¹, which is how every difference here is taken (steps are read in
  (−2³⁰, 2³⁰]).
* **In order, or a gap.** A step of +1 is the next message; a step of +k (k ≤ ``MAX_FORWARD``)
  means k − 1 messages are lost.
* **Duplicate, late.** A step back of at most ``REORDER_WINDOW`` is no loss: the seq was either
  seen already (a *duplicate*, counted and otherwise ignored) or skipped earlier (a *late*
  arrival: it was counted lost when it was skipped, so ``lost`` goes down by one again). The
  counter keeps which of the last ``REORDER_WINDOW`` seqs arrived, so the two are told apart
  exactly. A late seq from before the stream's first message is counted late, never lost.
* **Restart.** A publisher that starts over (the service restarted, a new process on the key)
  counts again from 0. So a step back to 0 (from any seq but the wrap's 2³¹−1), a step back of
  more than ``REORDER_WINDOW``, or a step forward of more than ``MAX_FORWARD`` (2²⁰ messages,
  17 minutes of a 1 kHz IMU: more like another publisher than a loss) is a *restart*: the
  stream starts again from that seq and nothing is counted lost. A restart that lands within
  ``MAX_FORWARD`` ahead of the old seq cannot be told from a loss by the seq alone.
* **Publishers.** A sample that names its publisher (zenoh's ``Sample.source_info``, which holds
  the publishing entity's global id: its session's id and its entity id) is a stream of its
  own, and a new id on a key is a new publisher, never a loss: a restarted service opens a new
  session, so it is a new publisher whatever its seqs do, and two live publishers on one key
  are two streams. Every ``ZenohNode`` publisher attaches ``source_info`` to its puts, and
  ``Node.subscribe_raw_with_source`` hands it on (``pidrone record`` and ``pidrone doctor``
  pass it here). A plain zenoh publisher sets none, and an event log keeps no sender: those
  streams are ``publisher=None``, where a restart is told by the seq rules above, and two
  publishers interleaved on one key read as restarts and losses.

A payload that is no pidrone message, or does not decode as the one its fingerprint names, has
no seq to read: it is counted ``undecoded`` on its key, never as a loss.
"""

from __future__ import annotations

import enum
import logging
import time
from collections.abc import Callable, Hashable, Iterator
from dataclasses import dataclass

from pidrone.interfaces import codec
from pidrone.interfaces.lcmtypes import pidrone as lcmtypes

SEQ_MODULUS = 1 << 31
_HALF = SEQ_MODULUS >> 1
REORDER_WINDOW = 128  # seqs remembered behind the newest: a step back within it is no restart
MAX_FORWARD = 1 << 20  # a step forward beyond it is a new publisher, not a million lost
_WINDOW_MASK = (1 << (REORDER_WINDOW + 1)) - 1  # the newest seq and the REORDER_WINDOW before it
LOSS_LOG_PERIOD_S = 5.0  # LossLog: at most one line per key this often


class Arrival(enum.Enum):
    """What one message was to its stream."""

    FIRST = "first"  # the stream's first message: nothing to compare with
    NEXT = "next"  # seq + 1
    GAP = "gap"  # seq + k: k - 1 lost
    DUPLICATE = "duplicate"  # a seq that arrived already
    LATE = "late"  # a seq skipped before, arriving now (no longer lost)
    RESTART = "restart"  # the publisher started over (see the rules above)


@dataclass
class KeyGaps:
    """One key's counts, over every publisher on it."""

    received: int = 0  # messages whose seq was read, duplicates included
    lost: int = 0  # seqs skipped that never arrived (yet)
    restarts: int = 0
    duplicates: int = 0
    late: int = 0  # arrived after a higher seq (filling a gap, or from before the first)
    undecoded: int = 0  # payloads without a readable header: neither received nor lost
    publishers: int = 0  # streams seen: one per publisher id, or one for publisher None

    @property
    def expected(self) -> int:
        """The messages that should have arrived: every distinct one that did, and the lost."""
        return self.received - self.duplicates + self.lost


class _Stream:
    """One publisher's seqs on one key: the newest, and which of the ones before it arrived."""

    __slots__ = ("last", "seen", "span")

    def __init__(self, seq: int) -> None:
        self.last = seq
        self.seen = 1  # bit i: seq (last - i) arrived
        self.span = 1  # how many seqs of the window are at or after the stream's first


class GapCounter:
    """Received, lost, restarts, duplicates and late arrivals per key (see the module's rules).

    Not thread-safe: a caller that feeds it from several threads holds its own lock."""

    def __init__(self) -> None:
        self._streams: dict[tuple[str, Hashable], _Stream] = {}
        self._keys: dict[str, KeyGaps] = {}

    def __getitem__(self, key: str) -> KeyGaps:
        """``key``'s counts (all zero for a key never fed)."""
        return self._keys.get(key) or KeyGaps()

    def __contains__(self, key: object) -> bool:
        return key in self._keys

    def __iter__(self) -> Iterator[str]:
        return iter(sorted(self._keys))

    def items(self) -> list[tuple[str, KeyGaps]]:
        return [(key, self._keys[key]) for key in sorted(self._keys)]

    @property
    def lost(self) -> int:
        return sum(k.lost for k in self._keys.values())

    def _gaps(self, key: str) -> KeyGaps:
        gaps = self._keys.get(key)
        if gaps is None:
            gaps = self._keys[key] = KeyGaps()
        return gaps

    def add(self, key: str, seq: int, publisher: Hashable = None) -> Arrival:
        """Count one message on ``key`` with header ``seq`` from ``publisher`` (None: unknown)."""
        gaps = self._gaps(key)
        gaps.received += 1
        seq %= SEQ_MODULUS  # an int32 that overflowed to -2**31 is the 2**31 that follows
        stream = self._streams.get((key, publisher))
        if stream is None:
            self._streams[key, publisher] = _Stream(seq)
            gaps.publishers += 1
            return Arrival.FIRST
        step = (seq - stream.last) % SEQ_MODULUS
        if step > _HALF:
            step -= SEQ_MODULUS  # (-2**30, 2**30]
        if 0 < step <= MAX_FORWARD:
            gaps.lost += step - 1
            stream.last = seq
            stream.seen = ((stream.seen << step) | 1) & _WINDOW_MASK
            stream.span = min(stream.span + step, REORDER_WINDOW + 1)
            return Arrival.NEXT if step == 1 else Arrival.GAP
        back = -step
        if step == 0 or (0 < back <= REORDER_WINDOW and seq != 0):
            bit = 1 << back
            if stream.seen & bit:
                gaps.duplicates += 1
                return Arrival.DUPLICATE
            stream.seen |= bit
            gaps.late += 1
            if back < stream.span:  # skipped after the stream began: it was counted lost
                gaps.lost -= 1
            return Arrival.LATE
        gaps.restarts += 1
        self._streams[key, publisher] = _Stream(seq)
        return Arrival.RESTART

    def undecoded(self, key: str) -> None:
        """Count a payload on ``key`` whose header could not be read."""
        self._gaps(key).undecoded += 1

    def add_payload(self, key: str, payload: bytes, publisher: Hashable = None) -> Arrival | None:
        """Read the seq of an encoded pidrone message and count it; a payload that does not
        decode is counted ``undecoded`` (returns None)."""
        seq = read_seq(payload, key)
        if seq is None:
            self.undecoded(key)
            return None
        return self.add(key, seq, publisher)


def read_seq(payload: bytes, key: str = "?") -> int | None:
    """``header.seq`` of a pidrone message, None unless ``payload`` decodes as the type its
    fingerprint names (every pidrone type opens with its header)."""
    msg_type = codec.identify(payload)
    if msg_type is None:
        return None
    msg = codec.try_decoder(msg_type)(payload, key)
    if isinstance(msg, codec.DecodeError):
        return None
    header = msg if msg_type is lcmtypes.header_t else msg.header
    return int(header.seq)


def loss_text(key: str, gaps: KeyGaps) -> str:
    """``lost N of M on KEY``, with the publishers (when more than one was heard), the
    restarts and what did not decode when there were any."""
    text = f"lost {gaps.lost} of {gaps.expected} on {key}"
    extra = []
    if gaps.publishers > 1:
        extra.append(f"{gaps.publishers} publishers")
    if gaps.restarts:
        extra.append(f"{gaps.restarts} publisher restart{'s' if gaps.restarts > 1 else ''}")
    if gaps.late or gaps.duplicates:
        extra.append(f"{gaps.late} late, {gaps.duplicates} duplicate")
    if gaps.undecoded:
        extra.append(f"{gaps.undecoded} that did not decode")
    return f"{text} ({'; '.join(extra)})" if extra else text


class LossLog:
    """Logs ``lost N of M on KEY`` when a key loses messages, at most once per ``period_s``
    seconds of ``clock`` per key (a link that drops one message in ten would otherwise write a
    line for every tenth message); a summary at exit says the final counts."""

    def __init__(
        self,
        log: logging.Logger,
        period_s: float = LOSS_LOG_PERIOD_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._log = log
        self._period_s = period_s
        self._clock = clock
        self._last: dict[str, float] = {}

    def changed(self, key: str, gaps: KeyGaps) -> bool:
        """``key`` lost messages or restarted: log it unless it was logged within the period;
        True when a line was logged."""
        now = self._clock()
        last = self._last.get(key)
        if last is not None and now - last < self._period_s:
            return False
        self._last[key] = now
        self._log.warning("%s", loss_text(key, gaps))
        return True
