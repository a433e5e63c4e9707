"""``pidrone doctor``: which pidrone services are alive, and which keys carry data at what rate.

Run it when a sensor seems silent: it lists the liveliness tokens of every drone it can reach
(``pidrone/*/alive/*`` for services, ``pidrone/*/device/*`` for the devices that answer their
driver), listens to ``pidrone/**`` for ``--seconds``, and prints each key's
message rate, the time since its last message and the messages lost while it listened (from
``header.seq`` per key and publisher, by the rules of ``pidrone.interfaces.seq_gaps``: a
publisher that starts over is no loss). A drone with live services but no range or IMU data
is named, with what to check next, and so is a key that lost messages.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections import defaultdict

from rich.console import Console
from rich.table import Table

from pidrone.interfaces.keys import ANY, ROOT, Keys, parse
from pidrone.interfaces.seq_gaps import GapCounter, loss_text
from pidrone.interfaces.transport_options import options_from_args
from pidrone.interfaces.zenoh_node import ZenohNode
from pidrone.services.imu_bridge import FC_DEVICE
from pidrone.services.ir_driver.sources import AnalogSource, Vl53l0xSource
from pidrone.services.publishers import Sources
from pidrone.services.runner import SERVICES, setup_logging

NAME = "doctor"  # a doctor's own token (pidrone/<drone>/alive/doctor) is no service to list
EVERY_KEY = f"{ROOT}/**"


def sensor_keys(drone: str) -> tuple[str, str]:
    """The drone's range and IMU keys: what its drivers (or a simulator) publish."""
    keys = Keys(drone)
    return keys.range, keys.imu


class Traffic:
    """Message counts, arrival times and losses (``gaps``) per key."""

    def __init__(self) -> None:
        self.count: dict[str, int] = defaultdict(int)
        self.first: dict[str, float] = {}
        self.last: dict[str, float] = {}
        self.gaps = GapCounter()
        self.sources = Sources()  # two publishers on one key
        self.lock = threading.Lock()

    def add(self, key: str, payload: bytes, publisher: str | None = None) -> None:
        now = time.monotonic()
        with self.lock:
            self.count[key] += 1
            self.first.setdefault(key, now)
            self.last[key] = now
            self.gaps.add_payload(key, payload, publisher)
        self.sources.add(key, payload, publisher, now)

    def rate(self, key: str) -> float:
        span = self.last[key] - self.first[key]
        return (self.count[key] - 1) / span if self.count[key] > 1 and span > 0 else 0.0


# The drivers, and the device whose liveliness each holds while it answers.
DRIVER_DEVICES = {
    "ir_driver": (Vl53l0xSource.device, AnalogSource.device),
    "imu_bridge": (FC_DEVICE,),
}
DEVICE_HINTS = {
    "ir_driver": "is the sensor wired to I2C bus 1 and seen by `i2cdetect -y 1`?",
    "imu_bridge": "is the flight controller powered, and is --mavlink its port and baud rate?",
}


def device_advice(alive: list[str], devices: list[str]) -> list[str]:
    """A line for each driver that runs while no device of its answers."""
    online = {(p.drone, p.name) for p in map(parse, devices) if p is not None}
    advice = []
    for parsed in filter(None, map(parse, alive)):
        wanted = DRIVER_DEVICES.get(parsed.name)
        if wanted and not any((parsed.drone, device) in online for device in wanted):
            advice.append(
                f"{parsed.drone}: {parsed.name} runs but its device does not answer: "
                + DEVICE_HINTS[parsed.name]
            )
    return advice


def drones_with_services(alive: list[str]) -> list[str]:
    """The drones among the liveliness tokens that run a drone's service (``pidrone run``'s:
    a simulator, an estimator, a driver): the tools and the router of a base station
    (``pidrone router`` holds ``pidrone/<host>/alive/router``) declare tokens too, and a
    base station has no sensors to miss."""
    return sorted({p.drone for p in map(parse, alive) if p is not None and p.name in SERVICES})


def report(alive: list[str], traffic: Traffic, seconds: float) -> tuple[Table, list[str]]:
    """The table of keys, and advice for drones whose sensors are silent."""
    table = Table(title=f"pidrone keys heard in {seconds:g} s", title_justify="left")
    for column in ("key", "messages", "Hz", "last (s ago)", "lost"):
        table.add_column(column, justify="left" if column == "key" else "right")
    now = time.monotonic()
    for key in sorted(traffic.count):
        table.add_row(
            key,
            str(traffic.count[key]),
            f"{traffic.rate(key):.1f}",
            f"{now - traffic.last[key]:.1f}",
            str(traffic.gaps[key].lost),
        )
    advice = [
        f"{loss_text(key, gaps)} while listening: is the link or the publisher's CPU saturated? "
        f"`pidrone hz {key}`"
        for key, gaps in traffic.gaps.items()
        if gaps.lost
    ]
    advice += [
        warning
        for key in traffic.sources.heard()
        if (parsed := parse(key)) is not None and key in sensor_keys(parsed.drone)
        if (warning := traffic.sources.warning(key)) is not None
    ]
    for drone in drones_with_services(alive):
        for kind, key in zip(("range", "IMU"), sensor_keys(drone), strict=True):
            if key not in traffic.count:
                advice.append(
                    f"{drone}: services are alive but no {kind} data on {key}: is its "
                    "driver (or the simulator) running? `pidrone echo " + key + "`"
                )
    return table, advice


def name_table(title: str, what: str, keys: list[str]) -> Table:
    """A drone | name table of liveliness keys."""
    table = Table(title=title, title_justify="left")
    table.add_column("drone")
    table.add_column(what)
    for parsed in filter(None, map(parse, keys)):
        table.add_row(parsed.drone, parsed.name)
    return table


def doctor_main(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    # Keys are long: when piped (a log, a test), do not fold them at 80 columns.
    console = Console() if sys.stdout.isatty() else Console(width=200)
    traffic = Traffic()
    with ZenohNode(NAME, drone=args.drone, transport=options_from_args(args)) as node:
        node.subscribe_raw_with_source(EVERY_KEY, traffic.add)
        node.wait(args.seconds)
        alive = [k for k in node.alive_services(ANY) if (p := parse(k)) is None or p.name != NAME]
        devices = node.online_devices(ANY)
    console.print(
        name_table("services alive", "service", alive)
        if alive
        else "[yellow]no pidrone service answered[/]"
    )
    if devices:
        console.print(name_table("devices that answer", "device", devices))
    table, advice = report(alive, traffic, args.seconds)
    advice += device_advice(alive, devices)
    console.print(table if traffic.count else f"[yellow]no messages on {EVERY_KEY}[/]")
    for line in advice:
        console.print(f"[yellow]{line}[/]", soft_wrap=True)
    return 0 if alive or traffic.count else 1


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--seconds", type=float, default=3.0, metavar="S", help="how long to listen (default 3)"
    )
