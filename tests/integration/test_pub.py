"""``pidrone pub KEY TYPE FIELD=VALUE ...``, like ``rostopic pub``: the messages it publishes,
as a subscriber on the bus decodes them, and the words it refuses in one line."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from pidrone.interfaces import Keys, imu_t, range_t, state_t
from pidrone.services.tools.pub import FieldError, build_message, message_type
from tests.support.bus import Bus
from tests.support.processes import Processes

pytestmark = pytest.mark.zenoh


def test_pub_sends_n_stamped_messages_at_a_rate(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys
) -> None:
    holder = procs.service("ema")  # holds the rendezvous that the bus and pub join
    holder.wait_running()
    bus = open_bus()
    ranges = bus.collect(keys.range)
    imus = bus.collect(keys.imu)
    pub = procs.cli(
        "pub", "sensor/range", "range_t", "range=0.4", "--rate", "10", "-n", "5", name="pub"
    )
    pub.finish(timeout=30.0)
    got = ranges.decoded(keys.range, range_t)
    assert [m.range for m in got] == [0.4] * 5
    assert [m.header.seq for m in got] == [0, 1, 2, 3, 4]
    utimes = [m.header.utime for m in got]
    assert utimes == sorted(utimes) and len(set(utimes)) == 5
    assert all((m.min_range, m.max_range) == (0.0, 3.0) for m in got)  # valid readings
    assert "published 5 range_t on " + keys.range in pub.stderr()

    once = procs.cli(
        "pub", keys.imu, "imu_t", "linear_acceleration.2=0.5", "header.frame_id=bench", name="once"
    )
    once.finish(timeout=30.0)
    (imu,) = imus.decoded(keys.imu, imu_t)
    assert list(imu.linear_acceleration) == [0.0, 0.0, 0.5] and imu.header.frame_id == "bench"
    holder.stop()


@pytest.mark.parametrize(
    ("words", "said"),
    [
        (["sensor/range", "imu_t"], "carries range_t, not imu_t"),
        (["sensor/range", "range_t", "rang=1"], "range_t has no field 'rang'"),
        (["sensor/range", "range_t", "range=high"], "range is a number, not 'high'"),
        (["sensor/range", "pose_t"], "no message type 'pose_t'"),
        (["sensor/imu", "imu_t", "orientation=[1,0,0]"], "orientation holds 4 values, not 3"),
        (["sensor/range", "range_t", "--rate", "0"], "--rate must be a positive number"),
    ],
)
def test_pub_refuses_what_does_not_fit_in_one_line(
    procs: Processes, words: list[str], said: str
) -> None:
    pub = procs.cli("pub", *words, name="pub")
    assert pub.wait_exit(30.0) == 2, pub.describe()
    assert said in pub.stderr(), pub.stderr()
    assert "Traceback" not in pub.stderr()


def test_a_state_follows_its_mean_and_nested_fields_are_reached() -> None:
    msg, given = build_message(
        message_type("state_t"),
        ["estimator=mine", "mean=[0.3,0.1]", "header.seq=7", "covariance=[[1,0],[0,2]]"],
    )
    assert isinstance(msg, state_t) and msg.n == 2 and msg.mean == [0.3, 0.1]
    assert msg.covariance == [[1.0, 0.0], [0.0, 2.0]] and given == {"seq"}
    bare, _ = build_message(message_type("state_t"), ["mean=[1,2,3]"])
    assert bare.n == 3 and bare.covariance == [[0.0] * 3] * 3
    with pytest.raises(FieldError, match="n is 2 but mean holds 3"):
        build_message(message_type("state_t"), ["n=2", "mean=[1,2,3]"])
    with pytest.raises(FieldError, match="not FIELD=VALUE"):
        build_message(message_type("range_t"), ["0.4"])
    with pytest.raises(FieldError, match="must be finite"):
        build_message(message_type("range_t"), ["range=nan"])
