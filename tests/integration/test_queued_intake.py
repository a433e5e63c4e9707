"""Queued subscriptions of the Zenoh backend (the dashboard's intake): a plain Zenoh peer
publishes; every message arrives once, in order per key, decoded and counted as a callback
subscription would deliver it; bad payloads and raising callbacks are contained; cancelling and
closing stop the deliveries and the node's drain thread."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator

import pytest
import zenoh

from pidrone.interfaces import Keys, encode, range_t
from pidrone.interfaces.keys import ANY
from pidrone.interfaces.transport_options import TransportOptions
from pidrone.interfaces.zenoh_node import ZenohNode
from tests.support.bus import Bus

MESSAGES = 3000  # per key: far more than one batch of the drain thread


def range_payload(seq: int) -> bytes:
    msg = range_t()
    msg.header.utime, msg.header.seq = 1_000 + seq, seq
    msg.range, msg.max_range = 0.5, 3.0
    return encode(msg)


def wait_until(condition: Callable[[], bool], timeout: float = 15.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.02)
    return condition()


def drainers() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.endswith("-queued-intake")]


@pytest.fixture
def node(endpoint: str, drone: str) -> Iterator[ZenohNode]:
    with ZenohNode("queued", drone, TransportOptions(rendezvous=endpoint)) as zenoh_node:
        yield zenoh_node


@pytest.fixture
def bus(node: ZenohNode, open_bus: Callable[[], Bus]) -> Bus:
    return open_bus()


def test_every_message_arrives_once_in_order_per_key(node: ZenohNode, bus: Bus) -> None:
    keys = [Keys(f"{node.drone}_{i}").range for i in range(2)]
    got: dict[str, list[int]] = {key: [] for key in keys}
    node.subscribe_keyed(
        Keys(ANY).range,
        range_t,
        lambda k, m: got[k].append(m.header.seq),
        queued=True,
    )
    # Blocking congestion control: a burst this size into a drop-when-behind publisher would
    # test Zenoh's queues, not this node's.
    block = zenoh.CongestionControl.BLOCK
    publishers = [bus.session.declare_publisher(key, congestion_control=block) for key in keys]
    for key in keys:
        bus.wait_subscribed(key)
    for seq in range(MESSAGES):
        for publisher in publishers:
            publisher.put(range_payload(seq))
    assert wait_until(lambda: all(len(seqs) >= MESSAGES for seqs in got.values()))
    time.sleep(0.1)  # nothing more comes
    for key in keys:
        assert got[key] == list(range(MESSAGES)), key
        assert node.stats.received[key] == MESSAGES


def test_bad_payloads_and_raising_callbacks_are_contained(node: ZenohNode, bus: Bus) -> None:
    key = node.keys.range
    rejected: list[str] = []
    good: list[int] = []

    def callback(_key: str, msg: range_t) -> None:
        if msg.header.seq % 2:
            raise ValueError("odd")
        good.append(msg.header.seq)

    node.subscribe_keyed(key, range_t, callback, on_reject=rejected.append, queued=True)
    bus.wait_subscribed(key)
    for seq in range(10):
        bus.put(key, range_payload(seq))
        bus.put(key, b"not an lcm message")
    assert wait_until(lambda: len(rejected) == 10 and node.stats.failed[key] == 5)
    assert good == [0, 2, 4, 6, 8]
    assert rejected == [key] * 10


def test_cancelling_stops_deliveries_and_closing_stops_the_thread(
    endpoint: str, drone: str, open_bus: Callable[[], Bus]
) -> None:
    before = set(drainers())
    node = ZenohNode("queued", drone, TransportOptions(rendezvous=endpoint))
    bus = open_bus()
    got: list[int] = []
    kept: list[int] = []
    subscription = node.subscribe_keyed(
        node.keys.range, range_t, lambda _k, m: got.append(m.header.seq), queued=True
    )
    node.subscribe_keyed(
        node.keys.range, range_t, lambda _k, m: kept.append(m.header.seq), queued=True
    )
    bus.wait_subscribed(node.keys.range)
    bus.put(node.keys.range, range_payload(1))
    assert wait_until(lambda: got == [1] and kept == [1])
    subscription.close()
    bus.put(node.keys.range, range_payload(2))
    assert wait_until(lambda: kept == [1, 2])
    assert got == [1]
    ours = set(drainers()) - before
    assert len(ours) == 1
    node.close()
    assert not any(t.is_alive() for t in ours)


def test_a_callback_may_cancel_its_own_subscription(node: ZenohNode, bus: Bus) -> None:
    """The drain thread survives a subscription closed from inside its own callback, and goes
    on delivering the node's other queued subscriptions."""
    got: list[int] = []
    kept: list[int] = []
    subscription = None

    def once(_key: str, msg: range_t) -> None:
        got.append(msg.header.seq)
        assert subscription is not None
        subscription.close()

    subscription = node.subscribe_keyed(node.keys.range, range_t, once, queued=True)
    node.subscribe_keyed(
        node.keys.range, range_t, lambda _k, m: kept.append(m.header.seq), queued=True
    )
    bus.wait_subscribed(node.keys.range)
    for seq in range(5):
        bus.put(node.keys.range, range_payload(seq))
    assert wait_until(lambda: kept == list(range(5)))
    assert got == [0]
    bus.put(node.keys.range, range_payload(5))
    assert wait_until(lambda: kept == list(range(6)))
    assert got == [0]
