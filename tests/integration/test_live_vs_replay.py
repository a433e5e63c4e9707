"""The live ukf2d and a replay of the same inputs compute the same estimates.

The replay feeds recorded sensor events through ``ReplayNode`` and ``ukf2d.build``, the code the
live service runs; the estimates must agree within 1e-9 wherever the filter saw the same inputs
in the same order.

The order is the catch. The recorder takes both sensor keys on one subscription, so it logs
them in the order the simulator published them (one link, one callback thread). ukf2d has one
subscription per key, and zenoh-python runs each subscription's callbacks on a thread of its
own, so a range and an IMU reading published close together can reach the filter in either
order; the later-stamped one first, then the other one fused with dt clamped to 0. A replay in
log order then takes a different path from that point on. The live filter's order is
recoverable from its outputs, though: it publishes one estimate per processed reading, in
order (``header.seq``), stamped with the header time of that reading, or with the previous
estimate's time when the reading was late (dt clamped). So each estimate with a new time names
its reading, and each repeated time stands for one late reading, one the log holds but no
estimate is stamped with. When several readings could be the late one, each is tried in turn
and kept only if the replay up to the next late reading (or the end) reproduces the live
estimates. The test replays that order and requires every live estimate back within 1e-9;
when the live filter happened to see the readings in log order, it also replays the log as
recorded and requires the same.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from pidrone.interfaces import Keys, ReplayNode, codec, imu_t, range_t, state_t
from pidrone.interfaces.eventlog import Event, read_events
from pidrone.services import ukf2d
from tests.support.bus import Bus
from tests.support.processes import Processes

pytestmark = pytest.mark.zenoh

ESTIMATES = 180  # live estimates to record (about 2 s)
TOLERANCE = 1e-9
MAX_CANDIDATES = 6  # readings tried, latest first, for each late one


def ukf_config() -> ukf2d.Ukf2dConfig:
    parser = argparse.ArgumentParser()
    ukf2d.add_arguments(parser)
    return ukf2d.Ukf2dConfig.from_args(parser.parse_args([]))  # the flags' defaults, as live


def header_utime(event: Event, keys: Keys) -> int:
    msg_type = range_t if event[1] == keys.range else imu_t
    return int(codec.decode(event[2], msg_type, event[1]).header.utime)


def replay(inputs: list[Event], keys: Keys, as_logged: bool = False) -> list[state_t]:
    """ukf2d's estimates over ``inputs``: at their logged times (``as_logged``), or in list
    order at virtual times 1, 2, ... µs (the filter takes dt from header times only)."""
    if not as_logged:
        inputs = [(i + 1, key, payload) for i, (_, key, payload) in enumerate(inputs)]
    node = ReplayNode(inputs)
    assert node.drone == keys.drone
    ukf2d.build(node, ukf_config())
    node.spin()
    return [codec.decode(o.payload, state_t, o.key) for o in node.outputs_on(keys.state("ukf2d"))]


def same(a: state_t, b: state_t) -> bool:
    return (
        a.header.utime == b.header.utime
        and np.allclose(a.mean, b.mean, rtol=0.0, atol=TOLERANCE)
        and np.allclose(a.covariance, b.covariance, rtol=0.0, atol=TOLERANCE)
    )


def agrees(replayed: list[state_t], live: list[state_t]) -> bool:
    """The replay published exactly the live estimates, one for one."""
    return len(replayed) == len(live) and all(map(same, replayed, live))


def processing_order(live: list[state_t], sensors: list[Event], keys: Keys) -> list[Event]:
    """The readings in the order the live filter processed them, recovered from its estimates
    (see the module docstring); verified by replaying them."""
    by_time = {header_utime(e, keys): e for e in sensors}
    assert len(by_time) == len(sensors), "two readings share a header time"
    first = sensors.index(by_time[live[0].header.utime])
    # Before its first range the filter only remembers the latest IMU reading and publishes
    # nothing: try the last few logged before that range, and none.
    before = [e for e in reversed(sensors[:first]) if e[1] == keys.imu][:MAX_CANDIDATES]
    for pre in [*([e] for e in before), []]:
        used = {header_utime(e, keys) for e in pre}
        found = _search(live, by_time, list(pre), used, 0, keys)
        if found is not None:
            return found
    pytest.fail("no order of the logged readings reproduces the live estimates")


def _search(
    live: list[state_t],
    by_time: dict[int, Event],
    order: list[Event],
    used: set[int],
    k: int,
    keys: Keys,
) -> list[Event] | None:
    """Extend ``order`` (the readings behind ``live[:k]``) to all of ``live``, or None."""
    while k < len(live) and (k == 0 or live[k].header.utime != live[k - 1].header.utime):
        utime = live[k].header.utime  # a new time: the reading stamped with it
        if utime in used:
            return None
        order, used, k = [*order, by_time[utime]], used | {utime}, k + 1
    if not agrees(replay(order, keys), live[:k]):
        return None
    if k == len(live):
        return order
    # A repeated time: one reading that came late, not yet placed and stamped earlier.
    late = sorted((u for u in by_time if u not in used and u < live[k].header.utime), reverse=True)
    for utime in late[:MAX_CANDIDATES]:
        found = _search(live, by_time, [*order, by_time[utime]], used | {utime}, k + 1, keys)
        if found is not None:
            return found
    return None


def test_replay_reproduces_live_estimates(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys, drone: str, tmp_path: Path
) -> None:
    """Record a live simulator + ukf2d run (sensors and ukf2d's estimates), replay the recorded
    readings through ReplayNode + ukf2d.build in the order the live filter processed them: every
    live estimate is reproduced within 1e-9, matched by header time. When the live filter saw
    the readings in log order, the plain replay of the log reproduces them too."""
    log_path = tmp_path / "live.lcmlog"
    recorder = procs.cli(
        "record", keys.state("ukf2d"), f"pidrone/{drone}/sensor/*",
        # Truth too, though unused: the simulator starts once every key it publishes on has
        # a subscriber.
        keys.truth,
        "--out", str(log_path),
        name="record",
    )  # fmt: skip
    ukf = procs.service("ukf2d")
    sim = procs.service("simulator", "--seed", "11")
    recorder.wait_running()
    bus = open_bus()
    seen = bus.collect(keys.state("ukf2d"))
    seen.wait_for(keys.state("ukf2d"), count=ESTIMATES, timeout=30.0)
    recorder.stop()
    sim.stop()
    ukf.stop()

    events = read_events(log_path)
    sensors = [e for e in events if e[1] in (keys.range, keys.imu)]
    live = sorted(
        (codec.decode(p, state_t, k) for _, k, p in events if k == keys.state("ukf2d")),
        key=lambda s: s.header.seq,
    )
    assert len(live) >= ESTIMATES - 20 and len(sensors) >= ESTIMATES - 20, (len(live), len(sensors))
    assert [s.header.seq for s in live] == list(range(live[0].header.seq, live[-1].header.seq + 1))
    # The recorder stopped while ukf2d ran on: compare the estimates of the recorded readings.
    recorded_times = {header_utime(e, keys) for e in sensors}
    cut = next((i for i, s in enumerate(live) if s.header.utime not in recorded_times), len(live))
    live = live[:cut]
    assert len(live) >= ESTIMATES - 40

    order = processing_order(live, sensors, keys)
    replayed = replay(order, keys)
    assert agrees(replayed, live)
    # Matched by header time (a repeated time: in order of occurrence).
    by_time: dict[int, list[tuple[state_t, state_t]]] = {}
    for s, r in zip(live, replayed, strict=True):
        by_time.setdefault(s.header.utime, []).append((s, r))
    assert len(by_time) > ESTIMATES / 2
    assert all(same(s, r) for pairs in by_time.values() for s, r in pairs)

    # When the filter processed every reading in log order, none late, the plain replay of the
    # log (at its logged times, from where the live filter started) matches as well.
    pre, processed = order[: len(order) - len(live)], order[len(order) - len(live) :]
    start = sensors.index(processed[0])
    if processed == sensors[start : start + len(processed)]:
        plain = replay([*pre, *sensors[start:]], keys, as_logged=True)
        assert agrees(plain[: len(live)], live)
