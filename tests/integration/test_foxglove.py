"""``pidrone foxglove`` on a live bus, read by a real WebSocket client (``websockets``): the
live keys as channels with their JSON Schemas, messages that match them, a silent key taken
off, and a client that never reads, which must not slow the bus."""

from __future__ import annotations

import json
import math
import socket
import time
from collections.abc import Callable

import jsonschema
import pytest

from pidrone.interfaces import Keys
from pidrone.interfaces.keys import message_type_for
from pidrone.interfaces.lcm_json import json_schema
from tests.support.bus import Bus
from tests.support.foxglove import LAYOUT, as_drone, layout_series
from tests.support.foxglove import foxglove_client as client
from tests.support.ports import free_port
from tests.support.processes import Proc, Processes

pytestmark = pytest.mark.zenoh


def start_foxglove(procs: Processes, *flags: str) -> tuple[Proc, int]:
    port = free_port()
    proc = procs.cli("foxglove", "--port", str(port), "--drone", procs.drone, *flags, name="fox")
    proc.wait_running()
    return proc, port


def check_payload(channel: dict, payload: dict) -> None:
    """The payload is valid against the channel's own schema (non-finite floats would be null,
    which no payload here has)."""
    jsonschema.validate(payload, json.loads(channel["schema"]))


def test_up_foxglove_serves_every_live_key_with_its_schema(procs: Processes, keys: Keys) -> None:
    """``pidrone up --others simulator --foxglove``: the server says who it is, advertises
    every key the course's layout plots (as this drone's) with the JSON Schema of its LCM type,
    and a subscription gets message-data frames whose JSON matches it with plausible values.
    Ctrl-C stops the set, the server with it, with no error logged."""
    port = free_port()
    up = procs.cli("up", "--others", "simulator", "--foxglove", "--foxglove-port", str(port),
                   name="up")  # fmt: skip
    up.wait_for_stderr("Foxglove WebSocket server on", timeout=30.0)
    wanted = {as_drone(s.topic, procs.drone) for s in layout_series(json.loads(LAYOUT.read_text()))}
    with client(port) as fox:
        assert fox.wait_for(lambda: fox.server_info is not None, 10.0)
        assert fox.server_info is not None and fox.server_info["name"] == f"pidrone {procs.drone}"
        assert fox.wait_for(lambda: wanted <= fox.topics(), 30.0), (wanted, fox.topics())
        for channel in fox.channels.values():
            msg_type = message_type_for(channel["topic"])
            assert msg_type is not None and channel["topic"].startswith(keys.prefix), channel
            assert (channel["encoding"], channel["schemaEncoding"]) == ("json", "jsonschema")
            assert channel["schemaName"] == f"pidrone.{msg_type.__name__}"
            assert json.loads(channel["schema"]) == json_schema(msg_type)
        topics = [keys.range, keys.truth, keys.state("ukf2d"), keys.analysis("ukf2d")]
        channels = {t: fox.channel(t) for t in topics}
        ids = fox.subscribe_flowing([c["id"] for c in channels.values() if c is not None])
        sub = {t: ids[c["id"]] for t, c in channels.items() if c is not None}
        assert fox.wait_for(lambda: all(len(fox.on(s)) >= 5 for s in sub.values()), 15.0)
        now_ns = time.time_ns()
        for topic, subscription in sub.items():
            for message in fox.on(subscription):
                check_payload(fox.channels[fox.subscriptions[subscription]], message.payload)
                assert abs(message.timestamp_ns - now_ns) < 60e9, (topic, message)
        reading = fox.on(sub[keys.range])[-1].payload
        assert reading["min_range"] <= reading["range"] <= reading["max_range"]
        estimate = fox.on(sub[keys.state("ukf2d")])[-1].payload
        assert estimate["n"] == 2 and 0.0 <= estimate["mean"][0] < 3.0
        assert 0.0 < estimate["sigma"][0] < 0.5
        assert estimate["sigma"][0] == pytest.approx(math.sqrt(estimate["covariance"][0]))
        analysis = fox.on(sub[keys.analysis("ukf2d")])[-1].payload
        assert analysis["estimator"] == "ukf2d" and abs(analysis["error"]) < 0.3
        assert 0.0 < analysis["stddev"] < 0.5
        truth = fox.on(sub[keys.truth])[-1].payload
        assert abs(truth["z"] - estimate["mean"][0]) < 0.3
    up.stop(timeout=30.0)
    assert "foxglove stopped" in up.stderr()


def test_bad_payloads_and_silent_keys_and_a_taken_port(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys
) -> None:
    """A payload that does not decode as its key's type is logged (rate-limited) and not sent,
    and the rest goes on. The simulator stopped, its keys (and ukf2d's, with no input left)
    go silent: after ``--silence 1`` their channels are unadvertised to a connected client. A
    port in use is refused in one line, exit code 2."""
    simulator = procs.service("simulator")
    simulator.wait_running()
    procs.service("ukf2d").wait_running()
    fox_proc, port = start_foxglove(procs, "--silence", "1")
    sensors = {keys.range, keys.imu, keys.truth}
    bogus = keys.state("bogus")
    bus = open_bus()
    with client(port) as fox:
        assert fox.wait_for(lambda: sensors | {keys.state("ukf2d")} <= fox.topics(), 20.0)
        bus.put(bogus, b"not an LCM message")
        assert fox.wait_for(lambda: bogus in fox.topics(), 10.0), fox.topics()
        # A subscription sent the moment a new channel's advertisement arrived was once refused
        # by foxglove-sdk in a loaded run ("attempted to subscribe to unknown channel", an
        # ERROR line): the SDK's own race, not this server's; the test gives it a moment.
        time.sleep(0.5)
        sub = fox.subscribe([fox.channel_id(bogus), fox.channel_id(keys.range)])
        rejected = f"rejected payload on {bogus!r}"

        def refused() -> bool:  # the subscription reaches the server a moment later
            bus.put(bogus, b"not an LCM message")
            return rejected in fox_proc.stderr()

        assert fox.wait_for(refused, 10.0), fox_proc.stderr()
        fresh = len(fox.on(sub[fox.channel_id(keys.range)]))
        assert fox.wait_for(lambda: len(fox.on(sub[fox.channel_id(keys.range)])) > fresh + 5)
        assert not fox.on(sub[fox.channel_id(bogus)])
        ids = {fox.channel_id(t) for t in sensors}
        simulator.stop()
        assert fox.wait_for(lambda: ids <= set(fox.unadvertised), 15.0), fox.unadvertised
        assert fox.wait_for(lambda: keys.state("ukf2d") not in fox.topics(), 15.0)
    fox_proc.wait_for_stderr(f"removed {keys.range}: silent for 1 s")
    assert fox_proc.stderr().count(rejected) == 1, "one line for a flood of them"
    taken = procs.cli("foxglove", "--port", str(port), name="taken")
    assert taken.wait_exit(30.0) == 2, taken.describe()
    errors = [line for line in taken.stderr().splitlines() if "ERROR" in line]
    assert len(errors) == 1 and "cannot serve Foxglove" in errors[0], taken.stderr()
    assert "Traceback" not in taken.stderr()
    fox_proc.stop()


def test_a_client_that_never_reads_does_not_slow_the_bus(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys
) -> None:
    """A client subscribes to every channel and never reads: its connection stalls, the
    server's queue for it fills (the SDK says so) and drops its oldest; meanwhile ukf2d's
    estimates reach a Zenoh subscriber at their rate of before (a loose ratio), another client
    still gets fresh messages, and Ctrl-C stops the server with the stalled client connected.
    The IMU at 500 Hz fills the stalled connection in seconds."""
    procs.service("simulator", "--imu-hz", "500").wait_running()
    procs.service("ukf2d").wait_running()
    fox_proc, port = start_foxglove(procs)
    bus = open_bus()
    estimates = bus.collect(keys.state("ukf2d"))
    estimates.wait_for(keys.state("ukf2d"), count=50)

    def count(since: float, until: float) -> int:
        return len(estimates.on(keys.state("ukf2d"), since)) - len(
            estimates.on(keys.state("ukf2d"), until)
        )

    window = 1.5
    start = time.monotonic()
    time.sleep(window)
    before = count(start, start + window)
    # a small receive buffer and a one-frame queue: the client stops taking bytes at once
    with client(port, receive_buffer=4096, max_queue=1) as slow:
        assert slow.wait_for(lambda: keys.imu in slow.topics(), 15.0)
        slow.subscribe(list(slow.channels))
        fox_proc.wait_for_stderr("outbox for client", timeout=60.0)
        start = time.monotonic()
        time.sleep(window)
        during = count(start, start + window)
        with client(port) as other:
            assert other.wait_for(lambda: keys.state("ukf2d") in other.topics(), 10.0)
            (sid,) = other.subscribe_flowing([other.channel_id(keys.state("ukf2d"))]).values()
            assert other.wait_for(lambda: len(other.on(sid)) >= 10, 10.0)
        assert before >= 20, f"{before} estimates in {window:g} s before the slow client"
        assert during >= 0.5 * before, f"{during} estimates while it sat, {before} before"
        fox_proc.stop()
    with socket.socket() as probe:
        assert probe.connect_ex(("127.0.0.1", port)) != 0, "the server still listens"
