"""The bus commands: ``pidrone record``, ``pidrone play`` and ``pidrone echo``."""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from pidrone.interfaces import Keys, codec, range_t, state_t
from pidrone.interfaces.eventlog import EventLogWriter, read_events
from pidrone.interfaces.keys import message_type_for
from tests.support.bus import Bus
from tests.support.processes import Processes, bad_log_lines

from .checks import assert_sane_state

pytestmark = pytest.mark.zenoh

RECORD_S = 2.0


def test_record_echo_then_play_into_ukf2d(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys, tmp_path: Path
) -> None:
    """A recording of a live simulator holds decodable sensor and truth events (one truth per
    reading, at its time); ``echo --field range -n 5`` prints five ranges and exits 0; playing
    the recording with ``--speed 0`` into a fresh ukf2d yields its estimates of those readings."""
    log_path = tmp_path / "flight.lcmlog"
    sim = procs.service("simulator")
    sim.wait_running()  # the simulator holds the rendezvous: the short-lived commands join it
    echo = procs.cli("echo", keys.range, "--field", "range", "-n", "5", name="echo")
    bus = open_bus()
    bus.collect(keys.everything)  # the simulator starts once all its keys have a subscriber
    echo.finish(timeout=20.0)  # the simulator is publishing: record a stretch of it
    recorder = procs.cli(
        "record", keys.everything, "--out", str(log_path), "--duration", str(RECORD_S),
        name="record",
    )  # fmt: skip
    recorder.finish(timeout=RECORD_S + 15.0)
    sim.stop()

    lines = echo.stdout().splitlines()
    assert len(lines) == 5, echo.stdout()
    assert all(0.0 <= float(line) <= 3.0 for line in lines), lines

    events = read_events(log_path)
    assert {key for _, key, _ in events} == {keys.range, keys.imu, keys.truth}
    by_key: dict[str, list] = {keys.range: [], keys.imu: [], keys.truth: []}
    for utime, key, payload in events:
        msg_type = message_type_for(key)
        assert msg_type is not None, key
        msg = codec.decode(payload, msg_type, key)
        assert abs(utime - msg.header.utime) < 2_000_000  # arrival time, close to sensor time
        by_key[key].append(msg)
    ranges, imus, truth = by_key[keys.range], by_key[keys.imu], by_key[keys.truth]
    # ~57 Hz range, ~26 Hz IMU, a truth sample at each reading's time; minus start-up.
    assert len(ranges) > 25 * RECORD_S and len(imus) > 10 * RECORD_S, (len(ranges), len(imus))
    truth_times = {m.header.utime for m in truth}
    readings = ranges + imus
    assert sum(m.header.utime in truth_times for m in readings) >= len(readings) - 2

    ukf = procs.service("ukf2d")
    ukf.wait_running()
    estimates = bus.collect(keys.state("ukf2d"))
    bus.wait_alive(keys, {"ukf2d"})
    player = procs.cli("play", str(log_path), "--speed", "0", name="play")
    player.finish(timeout=15.0)
    assert f"played {len(events)} of {len(events)} events" in player.stderr()

    # One estimate per processed reading, stamped with its header time: every range, and the
    # IMU readings after the first range. Played at full speed the two keys reach the filter
    # out of order (each subscription has its own callback thread), so how many IMU readings
    # come first, and how close the estimates stay to the readings, vary from run to run.
    sensor_times = {m.header.utime for m in readings}
    estimates.wait_for(keys.state("ukf2d"), count=len(ranges), timeout=10.0)
    time.sleep(0.3)
    msgs = estimates.decoded(keys.state("ukf2d"), state_t)
    assert len(ranges) <= len(msgs) <= len(readings), (len(msgs), len(ranges), len(readings))
    for msg in msgs:
        assert_sane_state(msg, 2)
    assert {m.header.utime for m in msgs} <= sensor_times
    assert max(m.header.utime for m in msgs) >= max(m.header.utime for m in ranges)
    ukf.stop()


def test_echo_prints_requested_field_only(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys
) -> None:
    """``echo KEY --field range -n 5`` on messages the test publishes prints exactly those five
    values, one per line, and exits 0 by itself."""
    echo = procs.cli("echo", keys.range, "--field", "range", "-n", "5", name="echo")
    echo.wait_running()
    bus = open_bus()
    bus.wait_subscribed(keys.range)
    values = [0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75]
    for i, value in enumerate(values):
        msg = range_t()
        msg.header.utime = 1_000_000 + i
        msg.header.seq = i
        msg.range, msg.min_range, msg.max_range = value, 0.0, 3.0
        bus.put(keys.range, codec.encode(msg))
    echo.finish(timeout=10.0)
    assert [float(line) for line in echo.stdout().splitlines()] == values[:5]


def range_payload(value: float, utime: int) -> bytes:
    msg = range_t()
    msg.header.utime = utime
    msg.range, msg.min_range, msg.max_range = value, 0.0, 3.0
    return codec.encode(msg)


def test_play_gives_a_flight_another_drones_name_over_and_over(
    procs: Processes, drone: str, tmp_path: Path
) -> None:
    """A log recorded as drone ``flight`` played with ``--drone <the test's drone> --loop
    --keys sensor/range`` reaches ``echo 'sensor/*'`` (this drone's keys) as its ranges, in
    order, pass after pass, and nothing of its other keys; the player stops on SIGINT."""
    log_path = tmp_path / "flight.lcmlog"
    with EventLogWriter(log_path) as log:
        log.write(1_000_000, "pidrone/flight/sensor/range", range_payload(0.4, 1_000_000))
        log.write(1_010_000, "pidrone/flight/sensor/other", range_payload(9.9, 1_010_000))
        log.write(1_020_000, "pidrone/flight/sensor/range", range_payload(0.5, 1_020_000))
    echo = procs.cli("echo", "sensor/*", "--field", "range", "-n", "5", name="echo")
    echo.wait_running()
    player = procs.cli(
        "play", str(log_path), "--drone", drone, "--loop", "--keys", "sensor/range",
        "--speed", "10", name="play",
    )  # fmt: skip
    echo.finish(timeout=15.0)
    assert [float(line) for line in echo.stdout().splitlines()] == [0.4, 0.5, 0.4, 0.5, 0.4]
    player.stop()
    passes = re.search(r"played \d+ events, (\d+) whole passes", player.stderr())
    assert passes and int(passes[1]) >= 2, player.stderr()


def test_play_refuses_to_merge_two_drones_into_one(procs: Processes, tmp_path: Path) -> None:
    log_path = tmp_path / "two.lcmlog"
    with EventLogWriter(log_path) as log:
        log.write(1_000_000, "pidrone/a/sensor/range", range_payload(0.4, 1_000_000))
        log.write(1_000_000, "pidrone/b/sensor/range", range_payload(0.4, 1_000_000))
    player = procs.cli("play", str(log_path), "--drone", "pi7", name="play")
    assert player.wait_exit(15.0) == 2
    errors = bad_log_lines(player.stderr())
    assert len(errors) == 1, player.stderr()
    assert "drones a, b: --drone pi7 would merge them; choose one with --keys" in errors[0]


def test_echo_of_a_silent_key_names_the_drones_it_can_see(procs: Processes, drone: str) -> None:
    """``echo sensor/range --drone nobody`` hears nothing: after 3 s it says so, once, and
    names the drone whose simulator is alive and how to pick it."""
    sim = procs.service("simulator")
    sim.wait_running()
    echo = procs.cli("echo", "sensor/range", "--drone", "nobody", name="echo")
    notice = "nothing has arrived on pidrone/nobody/sensor/range in 3 s; "
    echo.wait_for_stderr(notice, timeout=15.0)
    echo.stop()
    line = next(line for line in echo.stderr().splitlines() if notice in line)
    assert line.endswith(f"drones alive: {drone} (simulator); pick one with --drone {drone}")
    assert echo.stderr().count(notice) == 1 and echo.stdout() == ""
    sim.stop()
