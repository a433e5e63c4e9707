"""Message types, codec, key-expressions and the Node runtime shared by every pidrone part."""

from pidrone.interfaces.codec import DecodeError, decode, encode
from pidrone.interfaces.keys import Keys, default_drone_name
from pidrone.interfaces.lcmtypes.pidrone import (
    ground_truth_t,
    header_t,
    imu_t,
    range_t,
    state_t,
    ukf_stats_t,
)
from pidrone.interfaces.node import Node, Publisher, Rate
from pidrone.interfaces.replay_node import ReplayNode
from pidrone.interfaces.transport import TransportOptions

__all__ = [
    "DecodeError",
    "Keys",
    "Node",
    "Publisher",
    "Rate",
    "ReplayNode",
    "TransportOptions",
    "decode",
    "default_drone_name",
    "encode",
    "ground_truth_t",
    "header_t",
    "imu_t",
    "range_t",
    "state_t",
    "ukf_stats_t",
]
