"""The ``replay`` backend of ``ir_driver``: the range_t readings of a recorded log, published
again at the pace they were recorded.
"""

from __future__ import annotations

import math
from pathlib import Path

from pidrone.interfaces import Node, codec, range_t
from pidrone.interfaces.eventlog import EventLogError, read_events
from pidrone.interfaces.keys import parse
from pidrone.services.ir_driver.loop import sleep_on_node_clock
from pidrone.services.ir_driver.publisher import FRAME_VERTICAL, RangePublisher, RangeReading


def load_range_log(path: Path, node: Node) -> list[tuple[int, RangeReading]]:
    """The range_t readings of an LCM log (any drone's sensor/range), with their log times."""
    try:
        events = read_events(path)
    except EventLogError as exc:
        raise FileNotFoundError(str(exc)) from None
    readings: list[tuple[int, RangeReading]] = []
    skipped = 0
    for utime, key, payload in events:
        parsed = parse(key)
        if parsed is None or parsed.kind != "sensor/range":
            continue
        try:
            msg = codec.decode(payload, range_t, key)
        except codec.DecodeError:
            skipped += 1
            continue
        band = (msg.min_range, msg.max_range)
        if not all(map(math.isfinite, band)) or msg.min_range > msg.max_range:
            skipped += 1
            continue
        vertical = msg.header.frame_id == FRAME_VERTICAL
        readings.append((utime, RangeReading(msg.range, *band, vertical=vertical)))
    if skipped:
        node.log.warning("%s: skipped %d range payloads that are not valid range_t", path, skipped)
    if not readings:
        raise ValueError(f"{path} holds no range_t messages on pidrone/<drone>/sensor/range")
    return readings


class LogReplay:
    """Publishes the readings of a recorded log again, at the pace they were recorded."""

    def __init__(self, node: Node, path: Path, publisher: RangePublisher) -> None:
        self.node = node
        self.path = path
        self.publisher = publisher
        self.readings = load_range_log(path, node)

    def run(self) -> None:
        first = self.readings[0][0]
        span = (self.readings[-1][0] - first) / 1e6
        self.node.log.info(
            "backend replay: %d readings over %.1f s from %s; publishing %s, %s",
            len(self.readings),
            span,
            self.path,
            self.node.keys.range,
            self.publisher.describe(),
        )
        start = self.node.now()
        for utime, reading in self.readings:
            sleep_on_node_clock(self.node, start + (utime - first) / 1e6 - self.node.now())
            if not self.node.ok():
                break
            self.publisher.publish(reading, self.node.now_utime())
        self.node.log.info(
            "replayed %d of %d readings", self.publisher.published, len(self.readings)
        )
