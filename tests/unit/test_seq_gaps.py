"""``GapCounter``: losses from ``header.seq`` per key and publisher, and what is no loss
(restarts, duplicates, late arrivals, the int32 wrap); ``LossLog``'s rate limit."""

from __future__ import annotations

import logging

import pytest

from pidrone.interfaces import encode, header_t, imu_t, range_t, state_t
from pidrone.interfaces.seq_gaps import (
    MAX_FORWARD,
    REORDER_WINDOW,
    SEQ_MODULUS,
    Arrival,
    GapCounter,
    LossLog,
    loss_text,
    read_seq,
)

KEY = "pidrone/unit/sensor/imu"
OTHER = "pidrone/unit/sensor/range"


def fed(seqs: list[int], publisher: object = None) -> tuple[GapCounter, list[Arrival]]:
    counter = GapCounter()
    return counter, [counter.add(KEY, seq, publisher) for seq in seqs]


def test_an_unbroken_sequence_loses_nothing() -> None:
    counter, arrivals = fed(list(range(5, 105)))
    assert arrivals[0] is Arrival.FIRST and set(arrivals[1:]) == {Arrival.NEXT}
    gaps = counter[KEY]
    assert (gaps.received, gaps.lost, gaps.restarts, gaps.expected) == (100, 0, 0, 100)
    assert counter[OTHER].received == 0 and OTHER not in counter


def test_a_gap_of_k_loses_k_minus_one_per_key() -> None:
    counter, arrivals = fed([0, 1, 2, 6, 7, 9])
    assert arrivals[3] is Arrival.GAP and arrivals[5] is Arrival.GAP
    assert counter[KEY].lost == 3 + 1
    assert counter[KEY].expected == 10
    counter.add(OTHER, 40)
    counter.add(OTHER, 41)
    assert counter[OTHER].lost == 0 and counter.lost == 4
    assert [key for key, _ in counter.items()] == [KEY, OTHER] == list(counter)


def test_the_first_message_is_no_gap_whatever_its_seq() -> None:
    counter, _ = fed([123_456, 123_457])
    assert counter[KEY].lost == 0


def test_a_late_message_fills_its_gap_and_a_duplicate_is_only_counted() -> None:
    counter, arrivals = fed([0, 1, 3, 2, 4, 4, 2])
    assert arrivals[3] is Arrival.LATE
    assert arrivals[5] is Arrival.DUPLICATE and arrivals[6] is Arrival.DUPLICATE
    gaps = counter[KEY]
    assert (gaps.lost, gaps.late, gaps.duplicates, gaps.restarts) == (0, 1, 2, 0)
    assert (gaps.received, gaps.expected) == (7, 5)


def test_a_late_message_from_before_the_first_is_no_negative_loss() -> None:
    counter, arrivals = fed([10, 11, 8, 12])
    assert arrivals[2] is Arrival.LATE
    assert counter[KEY].lost == 0 and counter[KEY].late == 1


def test_a_step_back_to_zero_is_a_restart_not_a_loss() -> None:
    counter, arrivals = fed([*range(0, 50), *range(0, 10)])
    assert arrivals[50] is Arrival.RESTART
    gaps = counter[KEY]
    assert (gaps.lost, gaps.restarts, gaps.duplicates, gaps.late) == (0, 1, 0, 0)
    # and losses after the restart count from its new seqs
    counter.add(KEY, 12)
    assert counter[KEY].lost == 2


def test_a_step_back_beyond_the_window_is_a_restart() -> None:
    start = 10 * REORDER_WINDOW
    counter, arrivals = fed([start, start + 1, start + 1 - REORDER_WINDOW - 1, 5])
    assert arrivals[2] is Arrival.RESTART
    assert arrivals[3] is Arrival.RESTART  # 5 is far behind the new stream's seq too
    assert counter[KEY].lost == 0 and counter[KEY].restarts == 2
    # a step back just inside the window is a late arrival instead
    inside, arrivals = fed([start, start + 1 + REORDER_WINDOW, start + 1])
    assert arrivals[2] is Arrival.LATE and inside[KEY].restarts == 0
    assert inside[KEY].lost == REORDER_WINDOW - 1


def test_a_huge_step_forward_is_a_new_publisher_not_a_million_lost() -> None:
    counter, arrivals = fed([0, 1, 1 + MAX_FORWARD + 1])
    assert arrivals[2] is Arrival.RESTART and counter[KEY].lost == 0
    near, arrivals = fed([0, MAX_FORWARD])
    assert arrivals[1] is Arrival.GAP and near[KEY].lost == MAX_FORWARD - 1


@pytest.mark.parametrize(
    "after_top",
    [0, -SEQ_MODULUS],  # ours: masked to 31 bits; an int32 that overflows: to -2**31
    ids=["masked", "int32-overflow"],
)
def test_the_int32_wrap_is_one_step(after_top: int) -> None:
    top = SEQ_MODULUS - 1
    seqs = [top - 2, top - 1, top, after_top, after_top + 1, after_top + 3]
    counter, arrivals = fed(seqs)
    assert arrivals[3] is Arrival.NEXT and arrivals[4] is Arrival.NEXT
    assert counter[KEY].lost == 1 and counter[KEY].restarts == 0
    # across the wrap a late one is still late, a gap still a gap
    late, arrivals = fed([top - 1, after_top + 1, top])
    assert arrivals[1] is Arrival.GAP and arrivals[2] is Arrival.LATE
    assert late[KEY].lost == 1 and late[KEY].late == 1


def test_each_publisher_is_a_stream_of_its_own() -> None:
    counter = GapCounter()
    for seq in range(10):
        counter.add(KEY, 100 + seq, publisher="old")
        counter.add(KEY, seq, publisher="new")  # interleaved: neither loses anything
    counter.add(KEY, 12, publisher="new")
    gaps = counter[KEY]
    assert (gaps.lost, gaps.restarts, gaps.publishers, gaps.received) == (2, 0, 2, 21)


def test_read_seq_decodes_the_header_of_every_type() -> None:
    for msg in (header_t(), range_t(), imu_t(), state_t()):
        header = msg if isinstance(msg, header_t) else msg.header
        header.seq = 77
        assert read_seq(encode(msg)) == 77, type(msg).__name__
    payload = encode(imu_t())
    for bad in (b"", b"no fingerprint", payload[:-1], payload + b"\0"):
        assert read_seq(bad) is None


def test_payloads_that_do_not_decode_are_counted_as_such_not_lost() -> None:
    counter = GapCounter()
    msg = imu_t()
    for seq in (0, 1, 2):
        msg.header.seq = seq
        counter.add_payload(KEY, encode(msg))
        counter.add_payload(KEY, encode(msg)[:-3])  # truncated: no seq to read
    gaps = counter[KEY]
    assert (gaps.received, gaps.lost, gaps.undecoded) == (3, 0, 3)
    assert loss_text(KEY, gaps) == f"lost 0 of 3 on {KEY} (3 that did not decode)"


def test_loss_text_says_restarts_and_reorders() -> None:
    counter, _ = fed([0, 1, 5, 3, 3, 0])
    assert loss_text(KEY, counter[KEY]) == (
        f"lost 2 of 7 on {KEY} (1 publisher restart; 1 late, 1 duplicate)"
    )


def test_loss_log_says_a_key_at_most_once_a_period(caplog: pytest.LogCaptureFixture) -> None:
    now = [0.0]
    loss_log = LossLog(logging.getLogger("test.seq_gaps"), period_s=5.0, clock=lambda: now[0])
    counter, _ = fed([0, 2])
    caplog.set_level(logging.WARNING)
    assert loss_log.changed(KEY, counter[KEY])
    counter.add(KEY, 4)
    now[0] = 4.9
    assert not loss_log.changed(KEY, counter[KEY])
    assert loss_log.changed(OTHER, counter[KEY])  # another key has its own period
    now[0] = 5.0
    assert loss_log.changed(KEY, counter[KEY])
    lines = [r.getMessage() for r in caplog.records]
    assert lines == [f"lost 1 of 3 on {KEY}", f"lost 2 of 5 on {OTHER}", f"lost 2 of 5 on {KEY}"]
