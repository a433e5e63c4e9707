"""The replay backend: virtual time, timestamp order, loop-driven and callback-driven services."""

from __future__ import annotations

import logging
from collections.abc import Callable

import pytest

from pidrone.interfaces import Keys, ReplayNode, decode, encode, range_t, replay_node, state_t
from pidrone.interfaces.node import Subscription

KEYS = Keys("unit")


def range_event(utime: int, value: float = 0.5) -> tuple[int, str, bytes]:
    msg = range_t()
    msg.header.utime = utime
    msg.range, msg.max_range = value, 3.0
    return utime, KEYS.range, encode(msg)


def test_events_arrive_in_timestamp_order_ties_keep_input_order() -> None:
    events = [
        range_event(300, 3.0),
        range_event(100, 1.0),
        range_event(200, 2.0),
        range_event(200, 2.5),
    ]
    node = ReplayNode(events)
    seen: list[tuple[float, float]] = []
    node.subscribe(KEYS.range, range_t, lambda m: seen.append((node.now_utime(), m.range)))
    node.spin()
    assert seen == [(100, 1.0), (200, 2.0), (200, 2.5), (300, 3.0)]
    assert not node.ok()


def test_rate_sleep_advances_the_clock_and_delivers_what_is_due() -> None:
    events = [range_event(u) for u in (0, 10_000, 25_000, 40_000, 95_000)]
    node = ReplayNode(events)
    arrivals: list[int] = []
    node.subscribe(KEYS.range, range_t, lambda m: arrivals.append(m.header.utime))
    rate = node.rate(50.0)  # 20 ms ticks
    ticks: list[tuple[int, int]] = []
    while node.ok():
        rate.sleep()
        ticks.append((node.now_utime(), len(arrivals)))
    # the first event (t = 0) is due at the first tick, with everything up to 20 ms
    assert ticks[:5] == [(20_000, 2), (40_000, 4), (60_000, 4), (80_000, 4), (100_000, 5)]
    assert arrivals == [0, 10_000, 25_000, 40_000, 95_000]


def test_published_messages_reach_local_subscribers_and_outputs() -> None:
    node = ReplayNode([range_event(1_000)])
    pub = node.publisher(KEYS.state("echo"), state_t)

    def republish(msg: range_t) -> None:
        out = state_t()
        out.header.utime = msg.header.utime
        out.n, out.mean, out.covariance = 1, [msg.range], [[0.0]]
        pub.publish(out)

    node.subscribe(KEYS.range, range_t, republish)
    got: list[float] = []
    node.subscribe(KEYS.state(), state_t, lambda m: got.append(m.mean[0]))
    node.spin()
    assert got == [0.5]
    assert [o.key for o in node.outputs] == [KEYS.state("echo")]
    assert node.outputs[0].utime == 1_000


def test_bad_payloads_are_counted_not_delivered() -> None:
    events = [(10, KEYS.range, b"garbage"), range_event(20), (30, KEYS.range, b"")]
    node = ReplayNode(events)
    got: list[int] = []
    node.subscribe(KEYS.range, range_t, lambda m: got.append(m.header.utime))
    node.spin()
    assert got == [20]
    assert node.stats.rejected[KEYS.range] == 2


def test_keyed_subscriptions_name_the_concrete_key_and_rejects_are_reported() -> None:
    other = Keys("other")
    events = [range_event(10), (20, other.range, b"garbage"), (30, other.range, range_event(30)[2])]
    node = ReplayNode(events)
    got: list[tuple[str, int]] = []
    rejected: list[str] = []
    node.subscribe_keyed(
        Keys("*").range,
        range_t,
        lambda key, m: got.append((key, m.header.utime)),
        on_reject=rejected.append,
    )
    node.spin()
    assert got == [(KEYS.range, 10), (other.range, 30)]
    assert rejected == [other.range]
    assert node.stats.rejected[other.range] == 1


def test_a_raising_callback_does_not_stop_delivery(caplog: object) -> None:
    node = ReplayNode([range_event(u) for u in (1, 2, 3)])
    calls: list[int] = []

    def flaky(msg: range_t) -> None:
        calls.append(msg.header.utime)
        if msg.header.utime == 2:
            raise ZeroDivisionError("student bug")

    node.subscribe(KEYS.range, range_t, flaky)
    node.spin()
    assert calls == [1, 2, 3]
    assert node.stats.failed[KEYS.range] == 1
    assert "ZeroDivisionError: student bug" in caplog.text  # type: ignore[attr-defined]
    assert "test_replay_node.py" in caplog.text  # type: ignore[attr-defined]


def test_wildcard_subscriptions_match_zenoh_semantics() -> None:
    node = ReplayNode([range_event(5)])
    got: list[str] = []
    node.subscribe_raw("pidrone/*/sensor/**", lambda k, p: got.append(k))
    node.subscribe_raw("pidrone/other/**", lambda k, p: got.append("wrong"))
    node.spin()
    assert got == [KEYS.range]


def test_throttle_drops_messages_closer_than_the_interval() -> None:
    node = ReplayNode([range_event(u) for u in range(0, 200_000, 10_000)])  # 100 Hz for 0.2 s
    node.throttle(KEYS.range, 25.0)  # at most one every 40 ms
    got: list[int] = []
    node.subscribe(KEYS.range, range_t, lambda m: got.append(m.header.utime))
    node.spin()
    assert got == [0, 40_000, 80_000, 120_000, 160_000]
    assert node.stats.throttled[KEYS.range] == 15


def test_fatal_exceptions_stop_the_node() -> None:
    node = ReplayNode([range_event(u) for u in (1, 2, 3)])
    node.fatal_exceptions = (NotImplementedError,)
    calls: list[int] = []

    def unfinished(msg: range_t) -> None:
        calls.append(msg.header.utime)
        raise NotImplementedError("TODO")

    node.subscribe(KEYS.range, range_t, unfinished)
    node.spin()
    assert calls == [1] and isinstance(node.fatal_error, NotImplementedError)
    assert not node.ok()


# -- decoding ahead, encoding in batches --------------------------------------------------------
def state_of(utime: int, z: float) -> state_t:
    out = state_t()
    out.header.utime = utime
    out.n, out.mean, out.covariance = 1, [z], [[0.0]]
    return out


def test_subscribing_and_cancelling_inside_a_window_takes_effect_at_the_next_event() -> None:
    # far fewer events than a window: all of them are decoded before the first is delivered
    count = replay_node.WINDOW // 4
    node = ReplayNode([range_event(u) for u in range(1, count + 1)])
    first: list[int] = []
    late: list[int] = []
    handles: dict[str, Subscription] = {}

    def on_first(msg: range_t) -> None:
        first.append(msg.header.utime)
        if msg.header.utime == 3:
            handles["late"] = node.subscribe(
                KEYS.range, range_t, lambda m: late.append(m.header.utime)
            )
        if msg.header.utime == 5:
            handles["first"].close()

    handles["first"] = node.subscribe(KEYS.range, range_t, on_first)
    node.spin()
    assert first == [1, 2, 3, 4, 5]
    assert late == list(range(4, count + 1))


def test_each_subscription_gets_its_own_message_as_on_a_live_node() -> None:
    node = ReplayNode([range_event(1, 0.5)])
    seen: list[range_t] = []

    def clobber(msg: range_t) -> None:
        seen.append(msg)
        msg.range = -1.0  # a careless subscriber must not change what the next one reads

    node.subscribe(KEYS.range, range_t, clobber)
    node.subscribe(KEYS.range, range_t, seen.append)
    node.spin()
    assert seen[0] is not seen[1] and seen[1].range == 0.5


def test_a_bad_payload_is_refused_in_its_turn_across_windows() -> None:
    window = replay_node.WINDOW
    events = [range_event(u) for u in range(1, 2 * window + 10)]
    bad = window + 3  # in the second window
    events[bad - 1] = (bad, KEYS.range, b"garbage")
    node = ReplayNode(events)
    order: list[object] = []
    node.subscribe(
        KEYS.range, range_t, lambda m: order.append(m.header.utime), on_reject=order.append
    )
    node.spin()
    assert order[bad - 1] == KEYS.range  # the refusal between utime bad-1 and bad+1
    assert order[: bad - 1] == list(range(1, bad)) and order[bad] == bad + 1
    assert len(order) == len(events)


def test_handed_over_messages_are_outputs_in_order_and_readable_mid_run() -> None:
    window = replay_node.WINDOW
    events = [range_event(u, 0.001 * u) for u in range(1, window + 50)]
    node = ReplayNode(events)
    handed = node.publisher(KEYS.state("handed"), state_t)
    sent = node.publisher(KEYS.state("sent"), state_t)
    mid_run: list[int] = []

    def both(msg: range_t) -> None:
        handed.hand_over(state_of(msg.header.utime, msg.range))
        sent.publish(state_of(msg.header.utime, -msg.range))
        if msg.header.utime == 100:
            mid_run.append(len(node.outputs))  # what is read mid-run is complete so far

    node.subscribe(KEYS.range, range_t, both)
    node.spin()
    assert mid_run == [200]
    outputs = node.outputs
    assert [o.key for o in outputs] == [KEYS.state("handed"), KEYS.state("sent")] * len(events)
    assert [o.utime for o in outputs[::2]] == [u for u, _, _ in events]
    assert [decode(o.payload, state_t).mean[0] for o in outputs[:4]] == [
        0.001,
        -0.001,
        0.002,
        -0.002,
    ]
    assert node.stats.published[KEYS.state("handed")] == len(events)


def test_a_handed_over_message_reaches_local_subscribers_at_once() -> None:
    node = ReplayNode([range_event(1_000)])
    pub = node.publisher(KEYS.state("echo"), state_t)
    node.subscribe(KEYS.range, range_t, lambda m: pub.hand_over(state_of(m.header.utime, 2.0)))
    got: list[tuple[float, int]] = []
    node.subscribe(KEYS.state(), state_t, lambda m: got.append((m.mean[0], node.now_utime())))
    node.spin()
    assert got == [(2.0, 1_000)]
    assert [o.utime for o in node.outputs] == [1_000]


@pytest.mark.parametrize(
    "spoil",
    [
        lambda m: setattr(m.header, "seq", 1 << 40),  # does not fit LCM's int32
        lambda m: setattr(m, "covariance", []),  # fewer rows than n says
        lambda m: setattr(m, "header", range_t()),  # a nested struct of another type
    ],
)
def test_a_handed_over_message_that_does_not_encode_is_logged_and_left_out(
    spoil: Callable[[state_t], None], caplog: pytest.LogCaptureFixture
) -> None:
    node = ReplayNode([range_event(u) for u in (1, 2, 3)])
    pub = node.publisher(KEYS.state("odd"), state_t)

    def hand_over(msg: range_t) -> None:
        out = state_of(msg.header.utime, 1.0)
        if msg.header.utime == 2:
            spoil(out)
        pub.hand_over(out)

    node.subscribe(KEYS.range, range_t, hand_over)
    with caplog.at_level(logging.ERROR):
        node.spin()
    assert [o.utime for o in node.outputs] == [1, 3]
    assert node.stats.failed[KEYS.state("odd")] == 1
    assert "did not encode" in caplog.text and KEYS.state("odd") in caplog.text
