"""``pidrone topic list`` and ``pidrone hz``, against a simulator in another process."""

from __future__ import annotations

import json
import re
from collections.abc import Callable

import pytest

from pidrone.interfaces import Keys
from tests.support.bus import Bus
from tests.support.processes import Processes

pytestmark = pytest.mark.zenoh

HZ_LINE = re.compile(
    r"^(?P<key>\S+)  average rate: (?P<rate>[\d.]+) Hz  min: (?P<min>[\d.]+) s  "
    r"max: (?P<max>[\d.]+) s  std dev: (?P<std>[\d.]+) s  window: (?P<window>\d+)$"
)


def test_topic_list_gives_each_key_its_type_rate_and_the_services_alive(
    procs: Processes, keys: Keys, drone: str
) -> None:
    """With a simulator publishing, ``topic list --json`` names its three keys with their LCM
    types and rates near the simulator's (~57 Hz range, ~26 Hz IMU), and the simulator among
    the services alive on the drone; its own liveliness token is not listed."""
    sim = procs.service("simulator")
    sim.wait_running()
    listing = procs.cli("topic", "list", "--seconds", "2", "--json", name="topic-list")
    listing.finish(timeout=20.0)
    document = json.loads(listing.stdout())
    found = {row["key"]: row for row in document["keys"]}
    assert {keys.range, keys.imu, keys.truth} <= set(found), found
    assert found[keys.range]["type"] == "range_t" and found[keys.imu]["type"] == "imu_t"
    assert found[keys.truth]["type"] == "ground_truth_t"
    assert 35.0 < found[keys.range]["hz"] < 80.0 and 15.0 < found[keys.imu]["hz"] < 40.0
    assert found[keys.range]["messages"] > 20
    assert document["alive"] == {drone: ["simulator"]}, document["alive"]
    sim.stop()


def test_hz_reports_a_relative_key_every_second_then_stops_at_count(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys
) -> None:
    """``hz sensor/range --count 3`` (the drone from $PIDRONE_DRONE) prints three reports of
    ``pidrone/<drone>/sensor/range``: a rate near the simulator's, min <= max, a growing
    window; then exits 0 by itself."""
    sim = procs.service("simulator")
    sim.wait_running()
    bus = open_bus()
    bus.collect(keys.everything).wait_for(keys.range)  # the simulator is publishing
    hz = procs.cli("hz", "sensor/range", "--count", "3", name="hz")
    hz.finish(timeout=20.0)
    reports = [HZ_LINE.match(line) for line in hz.stdout().splitlines()]
    assert len(reports) == 3 and all(reports), hz.stdout()
    windows = []
    for report in reports:
        assert report is not None and report["key"] == keys.range
        assert 35.0 < float(report["rate"]) < 80.0, report.string
        assert float(report["min"]) <= float(report["max"]) and float(report["std"]) >= 0.0
        windows.append(int(report["window"]))
    assert windows == sorted(windows) and windows[0] > 10, windows
    sim.stop()
