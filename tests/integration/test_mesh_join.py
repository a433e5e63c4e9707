"""A node that joins a running set of peers reaches all of them with its first message, and
every message names its publisher.

A peer learns of the others by gossip and links to each of them shortly after it opened; Zenoh
peers do not forward for each other, so a put made before those links are up reaches only the
rendezvous holder. ``ZenohNode`` waits until every pidrone node it hears of has answered it
(``_join_mesh``): a service restarted beside a recorder must not lose its first estimates to it.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator

import pytest
import zenoh

from pidrone.interfaces import codec, state_t
from pidrone.interfaces.seq_gaps import GapCounter
from pidrone.interfaces.transport_options import TransportOptions
from pidrone.interfaces.zenoh_node import ZenohNode
from tests.support.waiting import wait_until

pytestmark = pytest.mark.zenoh

LISTENERS = 3
JOINS = 8
MESSAGES = 5


class Heard:
    """What one listener got: (key, seq, publisher) in arrival order."""

    def __init__(self) -> None:
        self.items: list[tuple[str, int, str | None]] = []
        self.lock = threading.Lock()

    def add(self, key: str, payload: bytes, publisher: str | None) -> None:
        msg = codec.decode(payload, state_t, key)
        with self.lock:
            self.items.append((key, msg.header.seq, publisher))

    def on(self, key: str) -> list[tuple[str, int, str | None]]:
        with self.lock:
            return [item for item in self.items if item[0] == key]


@pytest.fixture
def nodes(endpoint: str, drone: str) -> Iterator[list[ZenohNode]]:
    opened: list[ZenohNode] = []
    yield opened
    for node in reversed(opened):
        node.close()


def test_a_joining_node_reaches_every_peer_with_its_first_message(
    nodes: list[ZenohNode], endpoint: str, drone: str
) -> None:
    transport = TransportOptions(rendezvous=endpoint)
    nodes.append(ZenohNode("holder", drone=drone, transport=transport))
    heard = []
    for i in range(LISTENERS):
        listener = ZenohNode(f"listener{i}", drone=drone, transport=transport)
        nodes.append(listener)
        heard.append(Heard())
        listener.subscribe_raw_with_source(f"pidrone/{drone}/**", heard[-1].add)

    sources: list[set[str | None]] = [set() for _ in heard]
    for join in range(JOINS):
        key = f"pidrone/{drone}/state/join{join}"
        with ZenohNode(f"joiner{join}", drone=drone, transport=transport) as joiner:
            publisher = joiner.publisher(key, state_t)
            for seq in range(MESSAGES):
                msg = state_t()
                msg.header.seq = seq
                publisher.publish(msg)
            last_seen = wait_until(
                lambda key=key: all(len(h.on(key)) == MESSAGES for h in heard), timeout=20.0
            )
        got = [[seq for _, seq, _ in h.on(key)] for h in heard]
        assert last_seen, f"join {join}: the listeners got seqs {got}"
        assert got == [list(range(MESSAGES))] * LISTENERS, f"join {join}: {got}"
        for i, h in enumerate(heard):
            publishers = {publisher for _, _, publisher in h.on(key)}
            assert len(publishers) == 1 and None not in publishers, publishers
            sources[i] |= publishers

    # Each joiner was a publisher of its own, and every listener heard the same ids.
    assert all(len(s) == JOINS for s in sources), sources
    assert all(s == sources[0] for s in sources)


def test_a_restarted_publisher_is_a_new_publisher_not_a_loss(
    nodes: list[ZenohNode], endpoint: str, drone: str
) -> None:
    """Two sessions one after the other on one key, the second starting its seqs at 3 (a step
    back, which by seq alone reads as a restart) and a third beside the second: each is a
    publisher of its own, nothing is lost and nothing is a restart."""
    transport = TransportOptions(rendezvous=endpoint)
    listener = ZenohNode("listener", drone=drone, transport=transport)
    nodes.append(listener)
    gaps = GapCounter()
    lock = threading.Lock()

    def count(key: str, payload: bytes, publisher: str | None) -> None:
        with lock:
            gaps.add_payload(key, payload, publisher)

    listener.subscribe_raw_with_source(f"pidrone/{drone}/**", count)
    key = f"pidrone/{drone}/state/ukf2d"

    def publish(node: ZenohNode, seqs: range) -> None:
        publisher = node.publisher(key, state_t)
        for seq in seqs:
            msg = state_t()
            msg.header.seq = seq
            publisher.publish(msg)

    def received() -> int:
        with lock:
            return gaps[key].received

    with ZenohNode("first", drone=drone, transport=transport) as first:
        publish(first, range(10))
        assert wait_until(lambda: received() == 10, timeout=20.0), gaps[key]
    with (
        ZenohNode("second", drone=drone, transport=transport) as second,
        ZenohNode("third", drone=drone, transport=transport) as third,
    ):
        publish(second, range(3, 8))
        publish(third, range(100, 105))
        assert wait_until(lambda: received() == 20, timeout=20.0), gaps[key]
    counts = gaps[key]
    assert (counts.lost, counts.restarts, counts.publishers) == (0, 0, 3), counts


def test_streams_are_reliable_and_never_block_a_service_but_the_player_waits(
    nodes: list[ZenohNode], endpoint: str, drone: str
) -> None:
    node = ZenohNode("qos", drone=drone, transport=TransportOptions(rendezvous=endpoint))
    nodes.append(node)
    node.publisher(f"pidrone/{drone}/state/ukf2d", state_t)
    node.publish_raw(f"pidrone/{drone}/sensor/range", b"")  # the player's path
    service = node._publishers[f"pidrone/{drone}/state/ukf2d"]
    player = node._publishers[f"pidrone/{drone}/sensor/range"]
    assert service.congestion_control == zenoh.CongestionControl.DROP
    assert player.congestion_control == zenoh.CongestionControl.BLOCK
    for publisher in (service, player):
        assert publisher.reliability == zenoh.Reliability.RELIABLE
        assert publisher.priority == zenoh.Priority.DATA
