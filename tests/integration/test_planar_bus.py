"""The 7-D UKF's keys on the live bus: the simulator flying a planar profile publishes the flow,
the camera pose and the 7-D truth, and ``pidrone echo``, ``record`` and ``play`` carry them as
they carry the 2-D keys, with nothing special for them."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from pathlib import Path

import pytest

from pidrone.interfaces import Keys, camera_pose_t, codec, flow_t, ground_truth_7d_t
from pidrone.interfaces.eventlog import read_events
from pidrone.interfaces.keys import message_type_for
from tests.support.bus import Bus
from tests.support.processes import Processes

pytestmark = pytest.mark.zenoh

RECORD_S = 2.0


def test_a_planar_flight_goes_through_echo_record_and_play(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys, tmp_path: Path
) -> None:
    """``run simulator --profile square``: ``echo sensor/flow --field vx -n 3`` prints three
    velocities; a recording of 2 s holds the six keys, each payload of its key's type, the flow
    at ~30 Hz and the pose at ~8 Hz; ``play --speed 0`` puts every recorded 7-D payload back on
    the bus."""
    log_path = tmp_path / "square.lcmlog"
    sim = procs.service("simulator", "--profile", "square")
    sim.wait_running()
    echo = procs.cli("echo", keys.flow, "--field", "vx", "-n", "3", name="echo")
    bus = open_bus()
    bus.collect(keys.everything)  # the simulator starts once all its keys have a subscriber
    echo.finish(timeout=20.0)
    recorder = procs.cli(
        "record", keys.everything, "--out", str(log_path), "--duration", str(RECORD_S),
        name="record",
    )  # fmt: skip
    recorder.finish(timeout=RECORD_S + 15.0)
    sim.stop()
    sim.assert_clean_log()

    lines = echo.stdout().splitlines()
    assert len(lines) == 3 and all(abs(float(v)) < 1.0 for v in lines), echo.stdout()

    events = read_events(log_path)
    counts = Counter(key for _, key, _ in events)
    new_keys = (keys.flow, keys.camera_pose, keys.truth_7d)
    assert set(counts) == {keys.range, keys.imu, keys.truth, *new_keys}
    for _, key, payload in events:
        msg_type = message_type_for(key)
        assert msg_type is not None and codec.identify(payload) is msg_type, key
    assert counts[keys.flow] > 20 * RECORD_S and counts[keys.camera_pose] > 4 * RECORD_S, counts
    poses = [codec.decode(p, camera_pose_t) for _, k, p in events if k == keys.camera_pose]
    assert any(p.valid for p in poses)

    played = bus.collect(keys.everything)
    bus.wait_subscribed(keys.flow)
    player = procs.cli("play", str(log_path), "--speed", "0", name="play")
    player.finish(timeout=15.0)
    assert f"played {len(events)} of {len(events)} events" in player.stderr()
    for key, msg_type in zip(new_keys, (flow_t, camera_pose_t, ground_truth_7d_t), strict=True):
        played.wait_for(key, count=counts[key], timeout=10.0)
        recorded = [p for _, k, p in events if k == key]
        assert [r.payload for r in played.on(key)] == recorded, key
        assert len(played.decoded(key, msg_type)) == counts[key]
