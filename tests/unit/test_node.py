"""The Node API on the replay backend: the two typed subscriptions and their handles, publishing,
bad payloads, sleeping and shutting down in virtual time."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import pytest

from pidrone.interfaces import Keys, ReplayNode, decode, encode, imu_t, range_t, state_t
from pidrone.interfaces.node import Node, Rate, RawCallback, Subscription

KEYS = Keys("unit")
OTHER = Keys("other")


def range_event(utime: int, value: float = 0.5, keys: Keys = KEYS) -> tuple[int, str, bytes]:
    msg = range_t()
    msg.header.utime = utime
    msg.range, msg.max_range = value, 3.0
    return utime, keys.range, encode(msg)


def state_msg(utime: int, z: float) -> state_t:
    msg = state_t()
    msg.header.utime, msg.header.seq, msg.header.frame_id = utime, 7, "world_z_up"
    msg.estimator, msg.n = "unit", 2
    msg.mean, msg.covariance = [z, -0.25], [[0.01, 0.0], [0.0, 0.04]]
    return msg


class WallNode(Node):
    """The smallest live backend: wall clock, publications kept in a list, no transport. It
    shows what ``Node`` itself does, without a Zenoh session."""

    def __init__(self) -> None:
        super().__init__("wall", "unit")
        self.sent: list[tuple[str, bytes]] = []

    def now(self) -> float:
        return time.time()

    def rate(self, hz: float) -> Rate:
        raise NotImplementedError  # not needed here

    def _subscribe_raw(self, key: str, deliver: RawCallback) -> Callable[[], None]:
        return lambda: None

    def _put(self, key: str, payload: bytes) -> None:
        self.sent.append((key, payload))


# -- subscribe vs subscribe_keyed -------------------------------------------------------------
def test_subscribe_calls_back_with_the_message_alone() -> None:
    node = ReplayNode([range_event(10, 1.5)])
    got: list[range_t] = []

    def one_argument(msg: range_t) -> None:  # a second argument would be a TypeError here
        got.append(msg)

    node.subscribe(KEYS.range, range_t, one_argument)
    node.spin()
    assert [m.range for m in got] == [1.5] and isinstance(got[0], range_t)
    assert node.stats.failed[KEYS.range] == 0 and node.stats.received[KEYS.range] == 1


def test_subscribe_keyed_calls_back_with_the_concrete_key_and_the_message() -> None:
    node = ReplayNode([range_event(10, 1.0), range_event(20, 2.0, OTHER)])
    got: list[tuple[str, float]] = []

    def two_arguments(key: str, msg: range_t) -> None:
        got.append((key, msg.range))

    node.subscribe_keyed(Keys("*").range, range_t, two_arguments)
    node.spin()
    assert got == [(KEYS.range, 1.0), (OTHER.range, 2.0)]
    assert sum(node.stats.failed.values()) == 0


def test_a_callback_of_the_wrong_arity_is_a_logged_failure(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """The arity is the method's, not a flag's: a keyed callback given to ``subscribe`` fails
    on each message, is counted and logged, and the node goes on."""
    node = ReplayNode([range_event(10), range_event(20)])
    keyed_only: list[str] = []

    def keyed_callback(key: str, msg: range_t) -> None:
        keyed_only.append(key)

    wrong: Any = keyed_callback  # the mistake under test, past the type checker
    node.subscribe(KEYS.range, range_t, wrong)
    node.spin()
    assert keyed_only == []
    assert node.stats.failed[KEYS.range] == 2
    assert "TypeError" in caplog.text


def test_both_return_a_handle_whose_close_stops_delivery() -> None:
    events = [range_event(u) for u in (10, 20, 30, 40)]
    node = ReplayNode(events)
    plain: list[int] = []
    keyed: list[int] = []
    sub = node.subscribe(KEYS.range, range_t, lambda m: plain.append(m.header.utime))
    keyed_sub = node.subscribe_keyed(KEYS.range, range_t, lambda k, m: keyed.append(m.header.utime))
    assert isinstance(sub, Subscription) and isinstance(keyed_sub, Subscription)
    assert sub.key == KEYS.range and not sub.closed
    node.run_until(20)
    sub.close()
    node.run_until(30)
    keyed_sub.undeclare()  # zenoh's word for the same thing
    node.spin()
    assert plain == [10, 20]
    assert keyed == [10, 20, 30]
    assert sub.closed and keyed_sub.closed
    sub.close()  # a second close does nothing


def test_closing_one_subscription_leaves_the_others_on_the_key() -> None:
    node = ReplayNode([range_event(10), range_event(20)])
    first: list[int] = []
    second: list[int] = []
    sub = node.subscribe(KEYS.range, range_t, lambda m: first.append(m.header.utime))
    node.subscribe(KEYS.range, range_t, lambda m: second.append(m.header.utime))
    sub.close()
    node.spin()
    assert first == [] and second == [10, 20]


def test_raw_subscriptions_get_the_bytes_and_a_handle() -> None:
    event = range_event(10)
    node = ReplayNode([event, range_event(20)])
    got: list[tuple[str, bytes]] = []
    sub = node.subscribe_raw(KEYS.range, lambda k, p: got.append((k, p)))
    node.run_until(10)
    sub.close()
    node.spin()
    assert got == [(KEYS.range, event[2])]


# -- publishing --------------------------------------------------------------------------------
def test_publish_then_decode_gives_the_same_message() -> None:
    node = ReplayNode([], drone="unit")
    pub = node.publisher(KEYS.state("unit"), state_t)
    heard: list[state_t] = []
    node.subscribe(KEYS.state(), state_t, heard.append)
    pub.publish(state_msg(1_234, 0.75))
    node.spin()
    (out,) = node.outputs_on(KEYS.state("unit"))
    back = decode(out.payload, state_t, out.key)
    assert (back.header.utime, back.header.seq, back.header.frame_id) == (1_234, 7, "world_z_up")
    assert back.estimator == "unit" and back.n == 2
    assert list(back.mean) == [0.75, -0.25]
    assert [list(row) for row in back.covariance] == [[0.01, 0.0], [0.0, 0.04]]
    assert [list(m.mean) for m in heard] == [[0.75, -0.25]]  # the local subscriber got it too
    assert node.stats.published[KEYS.state("unit")] == 1


def test_a_publisher_refuses_other_types() -> None:
    node = ReplayNode([], drone="unit")
    pub = node.publisher(KEYS.state("unit"), state_t)
    wrong_type: Any = range_t()  # the mistake under test, past the type checker
    with pytest.raises(TypeError, match="sends state_t, got range_t"):
        pub.publish(wrong_type)
    with pytest.raises(TypeError, match="not a pidrone message type"):
        node.publisher(KEYS.state("unit"), dict)
    assert node.outputs == [] and not node.stats.published


def test_every_publication_goes_through_the_backend_hook() -> None:
    """``Publisher.publish``, ``hand_over`` and ``publish_raw`` all end in ``_put`` on a
    backend that does not defer encoding: it sees every one, encoded at once."""
    node = WallNode()
    msg = state_msg(5, 0.1)
    pub = node.publisher(KEYS.state("unit"), state_t)
    pub.publish(msg)
    node.publish_raw(KEYS.range, b"raw bytes")
    pub.hand_over(state_msg(6, 0.2))
    assert node.sent == [
        (KEYS.state("unit"), encode(msg)),
        (KEYS.range, b"raw bytes"),
        (KEYS.state("unit"), encode(state_msg(6, 0.2))),
    ]
    assert node.stats.published == {KEYS.state("unit"): 2, KEYS.range: 1}
    with pytest.raises(TypeError, match="sends state_t, got range_t"):
        pub.hand_over(range_t())  # type: ignore[arg-type]  # the mistake under test


# -- bad payloads ------------------------------------------------------------------------------
def test_a_malformed_payload_is_rejected_with_a_log_line_and_the_node_goes_on(
    caplog: pytest.LogCaptureFixture,
) -> None:
    events = [
        range_event(10, 1.0),
        (20, KEYS.range, b"\x00garbage"),
        (25, KEYS.range, encode(imu_t())),  # a well-formed message of the wrong type
        range_event(30, 3.0),
    ]
    node = ReplayNode(events)
    got: list[float] = []
    rejected: list[str] = []
    node.subscribe(KEYS.range, range_t, lambda m: got.append(m.range), on_reject=rejected.append)
    node.run_until(25)
    assert node.ok() and got == [1.0]
    node.spin()
    assert got == [1.0, 3.0]
    assert rejected == [KEYS.range, KEYS.range]
    assert node.stats.rejected[KEYS.range] == 2 and node.stats.received[KEYS.range] == 2
    assert node.stats.failed[KEYS.range] == 0
    warnings = [r for r in caplog.records if r.levelname == "WARNING"]
    assert warnings and KEYS.range in warnings[0].getMessage()


def test_keyed_subscriptions_report_rejects_under_the_concrete_key() -> None:
    node = ReplayNode([(10, OTHER.range, b"junk"), range_event(20)])
    got: list[str] = []
    rejected: list[str] = []
    node.subscribe_keyed(
        Keys("*").range, range_t, lambda k, m: got.append(k), on_reject=rejected.append
    )
    node.spin()
    assert got == [KEYS.range] and rejected == [OTHER.range]


def test_a_raising_keyed_callback_is_isolated(caplog: pytest.LogCaptureFixture) -> None:
    node = ReplayNode([range_event(10), range_event(20)])
    calls: list[int] = []

    def flaky(key: str, msg: range_t) -> None:
        calls.append(msg.header.utime)
        if msg.header.utime == 10:
            raise KeyError("bad state")

    node.subscribe_keyed(KEYS.range, range_t, flaky)
    node.spin()
    assert calls == [10, 20] and node.stats.failed[KEYS.range] == 1
    assert "KeyError" in caplog.text and "test_node.py" in caplog.text


# -- time --------------------------------------------------------------------------------------
def test_sleep_advances_virtual_time_and_delivers_what_is_due() -> None:
    node = ReplayNode([range_event(u) for u in (0, 30_000, 70_000, 150_000)])
    got: list[int] = []
    node.subscribe(KEYS.range, range_t, lambda m: got.append(m.header.utime))
    start = time.monotonic()
    assert node.sleep(0.05) is False
    assert node.now_utime() == 50_000 and got == [0, 30_000]
    assert node.sleep(0.05) is False
    assert node.now_utime() == 100_000 and got == [0, 30_000, 70_000]
    assert node.sleep(1000.0) is True  # past the last event: the replay is over
    assert got == [0, 30_000, 70_000, 150_000] and not node.ok()
    assert time.monotonic() - start < 1.0, "virtual seconds cost no wall-clock time"


def test_sleep_never_moves_the_clock_back() -> None:
    node = ReplayNode([range_event(0), range_event(100_000)])
    node.run_until(40_000)
    node.sleep(-1.0)
    assert node.now_utime() == 40_000


def test_a_loop_on_sleep_ends_with_the_replay() -> None:
    node = ReplayNode([range_event(u) for u in range(0, 100_000, 10_000)])
    got: list[int] = []
    node.subscribe(KEYS.range, range_t, lambda m: got.append(m.header.utime))
    ticks = 0
    while not node.sleep(0.025):
        ticks += 1
        assert ticks < 100, "sleep must report the end of the replay"
    assert len(got) == 10 and ticks == 3  # woken at 25, 50 and 75 ms; at 100 ms it is over


def test_a_rate_ticks_in_virtual_time() -> None:
    node = ReplayNode([range_event(0), range_event(1_000_000)])
    rate = node.rate(4.0)
    stamps = []
    start = time.monotonic()
    while node.ok():
        rate.sleep()
        stamps.append(node.now_utime())
    assert stamps[:4] == [250_000, 500_000, 750_000, 1_000_000]
    assert time.monotonic() - start < 1.0
    with pytest.raises(ValueError, match="rate must be positive"):
        node.rate(0.0)


def test_throttle_counts_time_on_the_virtual_clock() -> None:
    node = ReplayNode([range_event(u) for u in range(0, 100_000, 10_000)])
    node.throttle(KEYS.range, 20.0)  # one every 50 ms
    got: list[int] = []
    node.subscribe_keyed(KEYS.range, range_t, lambda k, m: got.append(m.header.utime))
    node.spin()
    assert got == [0, 50_000]
    with pytest.raises(ValueError):
        node.throttle(KEYS.range, -1.0)


# -- shutdown ----------------------------------------------------------------------------------
def test_shutdown_from_a_callback_stops_delivery() -> None:
    node = ReplayNode([range_event(u) for u in (10, 20, 30)])
    got: list[int] = []

    def stop_after_first(msg: range_t) -> None:
        got.append(msg.header.utime)
        node.shutdown()

    node.subscribe(KEYS.range, range_t, stop_after_first)
    node.spin()
    assert got == [10] and not node.ok() and node.pending == 2
    assert node.sleep(1.0) is True and got == [10]


def test_a_node_closes_as_a_context_manager() -> None:
    with ReplayNode([range_event(10)]) as node:
        assert node.ok()
    assert not node.ok()


def test_on_a_wall_clock_sleep_wakes_early_on_shutdown() -> None:
    node = WallNode()
    start = time.monotonic()
    assert node.sleep(0.02) is False
    assert time.monotonic() - start >= 0.015
    timer = threading.Timer(0.05, node.shutdown)
    timer.start()
    try:
        start = time.monotonic()
        assert node.sleep(30.0) is True
        assert time.monotonic() - start < 5.0
    finally:
        timer.cancel()
    assert node.sleep(30.0) is True  # once stopped, at once
