"""The recorder over real Zenoh sessions counts losses per publisher: two services on one key
and a restarted one are three publishers, and none of their messages reads as lost."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from pidrone.interfaces import state_t
from pidrone.interfaces.eventlog import read_events
from pidrone.interfaces.transport_options import TransportOptions
from pidrone.interfaces.zenoh_node import ZenohNode
from pidrone.services.recorder import Recorder
from tests.support.waiting import wait_until

pytestmark = pytest.mark.zenoh


def publish(node: ZenohNode, key: str, seqs: range) -> None:
    publisher = node.publisher(key, state_t)
    for seq in seqs:
        msg = state_t()
        msg.header.seq = seq
        publisher.publish(msg)


def test_two_publishers_on_a_key_and_a_restarted_one_lose_nothing(
    endpoint: str, drone: str, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # the pidrone logger's own level too: a command run in this process before may have
    # raised it (``pidrone grade prepare`` keeps its output to errors)
    caplog.set_level(logging.INFO, logger="pidrone")
    transport = TransportOptions(rendezvous=endpoint)
    key = f"pidrone/{drone}/state/ukf2d"
    with ZenohNode("recorder", drone=drone, transport=transport) as node:
        recorder = Recorder(node, [f"pidrone/{drone}/**"], tmp_path / "two.lcmlog")
        with (
            ZenohNode("ukf2d", drone=drone, transport=transport) as one,
            ZenohNode("ukf2d-again", drone=drone, transport=transport) as other,
        ):
            for start in range(0, 40, 10):  # interleaved: 0-9 from one, 0-9 from the other, ...
                publish(one, key, range(start, start + 10))
                publish(other, key, range(start, start + 10))
            assert wait_until(lambda: node.stats.received[key] == 80, timeout=20.0)
        with ZenohNode("ukf2d", drone=drone, transport=transport) as restarted:
            publish(restarted, key, range(5, 25))  # begins past 0: by seq alone, 4 lost
            assert wait_until(lambda: node.stats.received[key] == 100, timeout=20.0)
        recorder.close()
    gaps = recorder.gaps[key]
    assert (gaps.lost, gaps.restarts, gaps.publishers, gaps.received) == (0, 0, 3, 100), gaps
    assert recorder.summary() == [f"lost 0 of 100 on {key} (3 publishers)"]
    assert len(read_events(tmp_path / "two.lcmlog")) == 100
    assert "none lost on the way (by header.seq)" in caplog.text
