"""A node that takes the rendezvous over reaches the peers left behind with its first message.

The first pidrone process holds the rendezvous port; when it stops, the peers that joined
through it keep their links to each other and reconnect to the port on their own back-off
(up to 4 s), and the next process to start listens there. That process knows nobody when it
opens, so it used to publish at once, before any peer had reconnected: its first messages
reached nobody. ``ZenohNode`` now also waits for the nodes its rendezvous' register names
(``MeshRegister``), which names every live loopback node of this user on that rendezvous.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from pidrone.interfaces import codec, state_t
from pidrone.interfaces.transport_options import TransportOptions
from pidrone.interfaces.zenoh_node import MeshRegister, ZenohNode
from tests.support.waiting import wait_until

pytestmark = pytest.mark.zenoh

MESSAGES = 5
GAP_S = 0.5  # between the holder's end and its successor's start: the peers are retrying


@pytest.fixture
def nodes() -> Iterator[list[ZenohNode]]:
    opened: list[ZenohNode] = []
    yield opened
    for node in reversed(opened):
        node.close()


def seqs_heard(node: ZenohNode, key: str) -> tuple[list[int], threading.Lock]:
    heard: list[int] = []
    lock = threading.Lock()

    def add(got: str, payload: bytes) -> None:
        with lock:
            heard.append(codec.decode(payload, state_t, got).header.seq)

    node.subscribe_raw(key, add)
    return heard, lock


def test_a_node_that_takes_the_rendezvous_over_reaches_the_peers_left_behind(
    nodes: list[ZenohNode], endpoint: str, drone: str
) -> None:
    transport = TransportOptions(rendezvous=endpoint)
    holder = ZenohNode("holder", drone=drone, transport=transport)
    listeners = [ZenohNode(f"listener{i}", drone=drone, transport=transport) for i in range(2)]
    nodes.extend(listeners)
    key = f"pidrone/{drone}/state/takeover"
    heard = [seqs_heard(listener, key) for listener in listeners]
    holder.close()  # the listeners lose their link to the rendezvous port
    time.sleep(GAP_S)

    successor = ZenohNode("successor", drone=drone, transport=transport)
    nodes.append(successor)
    publisher = successor.publisher(key, state_t)
    for seq in range(MESSAGES):
        msg = state_t()
        msg.header.seq = seq
        publisher.publish(msg)

    def got() -> list[list[int]]:
        result = []
        for seqs, lock in heard:
            with lock:
                result.append(list(seqs))
        return result

    wait_until(lambda: all(len(s) == MESSAGES for s in got()), timeout=10.0)
    assert got() == [list(range(MESSAGES))] * len(listeners)


def test_the_register_names_live_nodes_only(tmp_path: Path) -> None:
    """A node's entry goes when it closes; one whose process is gone (killed, no close) or
    whose pid now belongs to another process is ignored and cleared, whatever its rendezvous;
    a node of another rendezvous is not named."""
    register = MeshRegister(tmp_path, "tcp/127.0.0.1:7447")
    register.add("aaaa")
    register.add("bbbb")
    MeshRegister(tmp_path, "tcp/127.0.0.1:7448").add("cccc")
    assert register.live() == {"aaaa", "bbbb"}
    register.remove("aaaa")
    assert register.live() == {"bbbb"}

    # A process that is gone: a pid no process has (above the kernel's pid limit).
    (tmp_path / "tcp_127.0.0.1_7447@dead").write_text(f"{1 << 23} 1\n")
    # A pid reused: this process, with another start time.
    (tmp_path / "tcp_127.0.0.1_7448@reused").write_text(f"{os.getpid()} 1\n")
    (tmp_path / "tcp_127.0.0.1_7447@garbled").write_text("not a pid\n")
    assert register.live() == {"bbbb"}
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == ["tcp_127.0.0.1_7447@bbbb", "tcp_127.0.0.1_7448@cccc"]
