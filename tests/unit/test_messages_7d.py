"""The 7-D UKF's messages and keys: flow_t, camera_pose_t and ground_truth_7d_t go through the
codec, are named by their keys and their fingerprints, and can be typed on ``pidrone pub``."""

from __future__ import annotations

from pathlib import Path

import pytest

from pidrone.interfaces import (
    Keys,
    camera_pose_t,
    codec,
    decode,
    encode,
    flow_t,
    ground_truth_7d_t,
    ground_truth_t,
    imu_t,
)
from pidrone.interfaces.eventlog import read_events
from pidrone.interfaces.keys import Kind, message_type_for, parse
from pidrone.services.tools.pub import FieldError, build_message, message_type

KEYS = Keys("d1")
WIRE_LOG = Path(__file__).resolve().parents[1] / "fixtures" / "wire.lcmlog"


def a_flow() -> flow_t:
    msg = flow_t()
    msg.header.utime, msg.header.seq, msg.header.frame_id = 2_000_000, 3, "flow_level"
    msg.vx, msg.vy, msg.quality = 0.25, -0.125, 201
    return msg


def a_pose(valid: bool = True) -> camera_pose_t:
    msg = camera_pose_t()
    msg.header.utime, msg.header.seq = 2_100_000, 4
    msg.x, msg.y, msg.yaw, msg.valid = 1.5, -0.5, 3.0, valid
    return msg


def a_truth() -> ground_truth_7d_t:
    msg = ground_truth_7d_t()
    msg.header.utime = 2_200_000
    for i, name in enumerate(ground_truth_7d_t.__slots__[1:]):
        setattr(msg, name, 0.1 * (i + 1))
    return msg


@pytest.mark.parametrize("make", [a_flow, a_pose, lambda: a_pose(False), a_truth])
def test_each_round_trips_through_the_codec_with_every_field(make: object) -> None:
    msg = make()  # type: ignore[operator]
    cls = type(msg)
    back = decode(encode(msg), cls, "pidrone/d1/sensor/x")
    assert type(back) is cls and codec.identify(encode(msg)) is cls
    for name in cls.__slots__[1:]:
        assert getattr(back, name) == getattr(msg, name), name
    assert (back.header.utime, back.header.seq) == (msg.header.utime, msg.header.seq)
    assert encode(back) == encode(msg)


def test_a_payload_of_one_is_refused_as_another() -> None:
    with pytest.raises(codec.DecodeError, match="got a payload of type flow_t"):
        decode(encode(a_flow()), camera_pose_t, KEYS.camera_pose)
    with pytest.raises(codec.DecodeError, match="got a payload of type ground_truth_7d_t"):
        decode(encode(a_truth()), ground_truth_t, KEYS.truth)


def test_their_keys_parse_and_name_their_types() -> None:
    assert KEYS.flow == "pidrone/d1/sensor/flow"
    assert KEYS.camera_pose == "pidrone/d1/sensor/camera_pose"
    assert KEYS.truth_7d == "pidrone/d1/truth/state7d"
    assert parse(KEYS.flow) == ("d1", Kind.FLOW, "")
    assert parse(KEYS.camera_pose) == ("d1", Kind.CAMERA_POSE, "")
    assert parse(KEYS.truth_7d) == ("d1", Kind.TRUTH_7D, "")
    assert message_type_for(KEYS.flow) is flow_t
    assert message_type_for(KEYS.camera_pose) is camera_pose_t
    assert message_type_for(KEYS.truth_7d) is ground_truth_7d_t
    # the 2-D keys are as they were
    assert message_type_for(KEYS.truth) is ground_truth_t
    assert message_type_for(KEYS.imu) is imu_t
    assert Keys("*").flow == "pidrone/*/sensor/flow"


def test_the_2d_types_still_read_a_log_recorded_before_the_7d_ones() -> None:
    """imu_t and ground_truth_t are unchanged: their fingerprints open a recorded log's
    payloads, and none of those is taken for a 7-D type."""
    found = {codec.identify(payload) for _, _, payload in read_events(WIRE_LOG)}
    assert {imu_t, ground_truth_t} <= found
    assert not found & {flow_t, camera_pose_t, ground_truth_7d_t}


def test_pub_types_them_and_reads_true_and_false() -> None:
    msg, _ = build_message(message_type("camera_pose_t"), ["x=0.5", "yaw=-1", "valid=true"])
    assert isinstance(msg, camera_pose_t) and (msg.x, msg.yaw, msg.valid) == (0.5, -1.0, True)
    msg, _ = build_message(message_type("camera_pose_t"), ["valid=false"])
    assert msg.valid is False
    with pytest.raises(FieldError, match="true or false"):
        build_message(message_type("camera_pose_t"), ["valid=maybe"])
    flow, _ = build_message(message_type("flow_t"), ["vx=0.2", "quality=180"])
    assert isinstance(flow, flow_t) and (flow.vx, flow.quality) == (0.2, 180)
