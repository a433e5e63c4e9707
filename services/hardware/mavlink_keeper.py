"""The flight controller's link kept open for a service (``imu_bridge``, ``fc_feed``): opened,
reopened with back-off (0.5 s doubling to 5 s) when it fails or the FC's heartbeats stop, our own
heartbeat sent every second, and the device's liveliness token held while the FC answers.

What the link is for is the service's: a ``LinkClient`` is told when a link opens, when the FC
first answers on it, of each message that comes while it answers, and after each read.
"""

from __future__ import annotations

import argparse
import time
from typing import Any, Protocol

from pidrone.interfaces import Node
from pidrone.services.hardware.mavlink_link import FlightControllerLink, LinkError, LinkSpec

FC_DEVICE = "flight_controller"  # the device token: pidrone/<drone>/device/flight_controller
OWN_HEARTBEAT_S = 1.0
BACKOFF_MIN_S, BACKOFF_MAX_S = 0.5, 5.0
DEFAULT_HEARTBEAT_TIMEOUT_S = 3.0


def add_heartbeat_timeout(parser: argparse.ArgumentParser) -> None:
    """The ``--heartbeat-timeout`` flag of every service on the link (``heartbeat_timeout``)."""
    parser.add_argument(
        "--heartbeat-timeout",
        type=float,
        default=DEFAULT_HEARTBEAT_TIMEOUT_S,
        metavar="S",
        help="reconnect after S seconds without a heartbeat (default 3)",
    )


class LinkConfig(Protocol):
    """The settings of a service's configuration the link needs."""

    @property
    def link(self) -> LinkSpec: ...

    @property
    def dialect(self) -> str: ...

    @property
    def source_system(self) -> int: ...

    @property
    def heartbeat_timeout(self) -> float: ...


class LinkClient(Protocol):
    """What a service does with the link ``LinkKeeper`` holds."""

    def on_open(self, link: FlightControllerLink) -> None:
        """A link opened, no heartbeat yet: start over what belongs to one link."""

    def on_online(self, link: FlightControllerLink, heartbeat: Any) -> None:
        """The FC's first heartbeat on this link (``link.target`` is who sent it)."""

    def on_message(self, link: FlightControllerLink, msg: Any, local_us: int, mono_us: int) -> None:
        """A message other than a vehicle's heartbeat, while the FC answers; ``local_us`` and
        ``mono_us`` are the node's and the monotonic clock when it was read (µs)."""

    def on_tick(self, link: FlightControllerLink) -> None:
        """After each read while the FC answers (at least once per ``poll_s``)."""


class LinkKeeper:
    """Runs a ``LinkClient`` on the flight controller's link until the node stops."""

    def __init__(
        self, node: Node, config: LinkConfig, client: LinkClient, device: str, poll_s: float
    ) -> None:
        self.node = node
        self.config = config
        self.client = client
        self.device = device
        self.poll_s = poll_s  # longest wait for bytes: keeps timers and Ctrl-C responsive
        self.connections = 0  # times a heartbeat brought the FC online

    def run(self) -> None:
        url = self.config.link.url
        delay = BACKOFF_MIN_S
        while self.node.ok():
            link = FlightControllerLink(
                self.config.link, self.config.dialect, self.config.source_system
            )
            try:
                link.open()
            except LinkError as exc:
                self.node.warn.warning(
                    "open", f"cannot open the flight controller link {url}: {exc} (retrying)"
                )
            else:
                connections = self.connections
                why = self._serve_and_close(link)
                if self.connections > connections:  # it was answering: try again soon
                    delay = BACKOFF_MIN_S
                if not self.node.ok():
                    break
                self.node.log.warning(
                    "lost the flight controller on %s: %s; reconnecting in %.1f s", url, why, delay
                )
            self.node.wait(delay)
            delay = min(2 * delay, BACKOFF_MAX_S)

    def _serve_and_close(self, link: FlightControllerLink) -> str:
        try:
            return self._serve(link)
        except LinkError as exc:
            return str(exc)
        finally:
            link.close()
            self.node.device_online(self.device, False)

    def _serve(self, link: FlightControllerLink) -> str:
        """Read one open link until the node stops ("") or the FC is lost (the reason)."""
        timeout, url = self.config.heartbeat_timeout, self.config.link.url
        self.client.on_open(link)
        opened = time.monotonic()
        last_heartbeat: float | None = None
        next_own_heartbeat = 0.0
        while self.node.ok():
            now = time.monotonic()
            if now >= next_own_heartbeat:
                link.send_heartbeat()
                next_own_heartbeat = now + OWN_HEARTBEAT_S
            if last_heartbeat is None:
                if now - opened > timeout:
                    self.node.warn.warning(
                        "no-heartbeat",
                        f"no heartbeat from the flight controller on {url} after "
                        f"{now - opened:.0f} s: is it powered, MAVLink enabled on that port, "
                        "the URL (and baud) right?",
                    )
            elif now - last_heartbeat > timeout:
                return f"no heartbeat for {timeout:g} s"
            messages = link.poll(self.poll_s)
            local_us, mono_us = self.node.now_utime(), time.monotonic_ns() // 1000
            for msg in messages:
                if link.is_vehicle_heartbeat(msg):
                    if last_heartbeat is None:
                        self._came_online(link, msg)
                    last_heartbeat = time.monotonic()
                elif last_heartbeat is not None:
                    self.client.on_message(link, msg, local_us, mono_us)
            if last_heartbeat is not None:
                self.client.on_tick(link)
        return ""

    def _came_online(self, link: FlightControllerLink, heartbeat: Any) -> None:
        self.connections += 1
        self.node.device_online(self.device, True)
        system, component = link.target or (0, 0)
        self.node.log.info(
            "flight controller (system %d, component %d) answers on %s",
            system,
            component,
            self.config.link.url,
        )
        self.client.on_online(link, heartbeat)
