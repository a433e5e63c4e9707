"""The sensor loop of ``ir_driver``: read an I2C source at a fixed rate and publish each
reading, surviving the sensor coming and going (one rate-limited log line, retries with
back-off, the device's liveliness token held while it answers).
"""

from __future__ import annotations

from pidrone.interfaces import Node
from pidrone.services.ir_driver.publisher import RangePublisher
from pidrone.services.ir_driver.sources import LINK_ERRORS, I2CSource

BACKOFF_FIRST_S = 0.1
BACKOFF_MAX_S = 2.0


def sleep_on_node_clock(node: Node, seconds: float) -> None:
    """Sleep on the node's clock: wall time when live, virtual time in a replay (where it also
    delivers whatever falls due meanwhile). Returns early when the node shuts down."""
    if seconds > 0:
        node.rate(1.0 / seconds).sleep()


class SensorLoop:
    """Reads a source at a fixed rate and publishes; survives the sensor coming and going."""

    def __init__(
        self, node: Node, source: I2CSource, publisher: RangePublisher, rate_hz: float
    ) -> None:
        self.node = node
        self.source = source
        self.publisher = publisher
        self.rate_hz = rate_hz
        self.online = False
        self._backoff_s = BACKOFF_FIRST_S
        self._retry_at = node.now()
        self._rate = node.rate(rate_hz)

    def run(self) -> None:
        self.node.log.info(
            "%s; publishing %s at %g Hz, %s",
            self.source.label,
            self.node.keys.range,
            self.rate_hz,
            self.publisher.describe(),
        )
        try:
            while self.node.ok():
                self.step()
        finally:
            self._go_offline()
        self.node.log.info("published %d readings", self.publisher.published)

    def step(self) -> None:
        """Publish one reading, or make one attempt to bring the sensor (back) up."""
        if not self.online:
            self._try_connect()
            return
        self._rate.sleep()
        if not self.node.ok():
            return
        try:
            reading = self.source.read()
        except LINK_ERRORS as exc:
            self.node.warn.warning(
                f"lost:{self.source.device}",
                f"{self.source.device} stopped answering: {self.source.explain(exc)}; "
                "retrying with back-off",
            )
            self._go_offline()
            self._schedule_retry()
            return
        self.publisher.publish(reading, self.node.now_utime())

    def _try_connect(self) -> None:
        sleep_on_node_clock(self.node, self._retry_at - self.node.now())
        if not self.node.ok():
            return
        try:
            self.source.open()
        except LINK_ERRORS as exc:
            self.node.warn.warning(
                f"offline:{self.source.device}:{type(exc).__name__}",
                f"{self.source.device} offline: {self.source.explain(exc)}; "
                f"retrying, at most every {BACKOFF_MAX_S:g} s",
            )
            self._schedule_retry()
            return
        self.online = True
        self._backoff_s = BACKOFF_FIRST_S
        self.node.device_online(self.source.device, True)
        self.node.log.info("%s answers: initialised and ranging", self.source.device)
        self._rate = self.node.rate(self.rate_hz)  # a fresh tick, not a burst to catch up

    def _schedule_retry(self) -> None:
        self._retry_at = self.node.now() + self._backoff_s
        self._backoff_s = min(2 * self._backoff_s, BACKOFF_MAX_S)

    def _go_offline(self) -> None:
        self.source.close()
        if self.online:
            self.online = False
            self.node.device_online(self.source.device, False)
