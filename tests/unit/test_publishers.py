"""Two publishers on one key, told apart by the session that stamped each sample or, where
only payloads are at hand, by two ``header.seq`` sequences that run at the same time."""

from __future__ import annotations

from pidrone.interfaces import encode, range_t
from pidrone.services.publishers import Sources

KEY = "pidrone/unit/sensor/range"


def payload(seq: int, frame_id: str = "range_sensor") -> bytes:
    msg = range_t()
    msg.header.seq, msg.header.frame_id = seq, frame_id
    msg.range, msg.max_range = 0.3, 3.0
    return encode(msg)


def test_two_interleaved_sequences_are_two_publishers() -> None:
    sources = Sources()
    t = 0.0
    for k in range(30):  # a 60 Hz and a 30 Hz publisher, their seqs far apart
        sources.add(KEY, payload(500 + k), now=t)
        if k % 2 == 0:
            sources.add(KEY, payload(k // 2, "range_vertical"), now=t + 0.001)
        t += 1 / 60
    publishers = sources.publishers(KEY)
    assert sorted(p.count for p in publishers) == [15, 30]
    assert {f for p in publishers for f in p.frame_ids} == {"range_sensor", "range_vertical"}
    warning = sources.warning(KEY)
    assert warning is not None and "2 publishers at once" in warning
    assert "interleaved header.seq sequences" in warning


def test_one_publisher_losing_messages_or_starting_over_is_one() -> None:
    sources = Sources()
    seqs = [*range(0, 10), *range(15, 30), *range(0, 20)]  # a gap, then a restart
    for i, seq in enumerate(seqs):
        sources.add(KEY, payload(seq), now=i * 0.02)
    sources.add(KEY, b"not a message", now=10.0)
    assert sources.publishers(KEY) == [] and sources.warning(KEY) is None
    assert len(sources.streams(KEY)) == 2  # before and after the restart


def test_sessions_name_the_publishers_whatever_their_seqs() -> None:
    sources = Sources()
    for k in range(10):  # the same seqs from two sessions
        sources.add(KEY, payload(k), source="aaaa", now=k * 0.1)
        sources.add(KEY, payload(k), source="bbbb", now=k * 0.1 + 0.05)
    assert {p.source for p in sources.publishers(KEY)} == {"aaaa", "bbbb"}
    warning = sources.warning(KEY)
    assert warning is not None and "(sessions;" in warning
