"""Message types, codec, key-expressions and the Node runtime shared by every pidrone part.

The names below are imported on first use (PEP 562), so that ``import pidrone.interfaces.keys``
(or ``from pidrone.interfaces import Keys``) does not also load the codec, the LCM types, the
Node runtime and Zenoh: every ``pidrone`` command imports this package, and ``--help`` should
cost little more than Python itself.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pidrone.interfaces.codec import DecodeError as DecodeError
    from pidrone.interfaces.codec import decode as decode
    from pidrone.interfaces.codec import encode as encode
    from pidrone.interfaces.keys import Keys as Keys
    from pidrone.interfaces.keys import default_drone_name as default_drone_name
    from pidrone.interfaces.lcmtypes.pidrone.camera_pose_t import camera_pose_t as camera_pose_t
    from pidrone.interfaces.lcmtypes.pidrone.flow_t import flow_t as flow_t
    from pidrone.interfaces.lcmtypes.pidrone.ground_truth_7d_t import (
        ground_truth_7d_t as ground_truth_7d_t,
    )
    from pidrone.interfaces.lcmtypes.pidrone.ground_truth_t import ground_truth_t as ground_truth_t
    from pidrone.interfaces.lcmtypes.pidrone.header_t import header_t as header_t
    from pidrone.interfaces.lcmtypes.pidrone.imu_t import imu_t as imu_t
    from pidrone.interfaces.lcmtypes.pidrone.innovation_t import innovation_t as innovation_t
    from pidrone.interfaces.lcmtypes.pidrone.range_t import range_t as range_t
    from pidrone.interfaces.lcmtypes.pidrone.state_t import state_t as state_t
    from pidrone.interfaces.lcmtypes.pidrone.ukf_stats_t import ukf_stats_t as ukf_stats_t
    from pidrone.interfaces.node import Node as Node
    from pidrone.interfaces.node import Publisher as Publisher
    from pidrone.interfaces.node import Rate as Rate
    from pidrone.interfaces.replay_node import (
        ReplayNode as ReplayNode,
    )
    from pidrone.interfaces.transport_options import (
        TransportOptions as TransportOptions,
    )

# name -> the module that defines it
_HOMES = {
    "DecodeError": "codec",
    "decode": "codec",
    "encode": "codec",
    "Keys": "keys",
    "default_drone_name": "keys",
    "camera_pose_t": "lcmtypes.pidrone",
    "flow_t": "lcmtypes.pidrone",
    "ground_truth_7d_t": "lcmtypes.pidrone",
    "ground_truth_t": "lcmtypes.pidrone",
    "header_t": "lcmtypes.pidrone",
    "imu_t": "lcmtypes.pidrone",
    "innovation_t": "lcmtypes.pidrone",
    "range_t": "lcmtypes.pidrone",
    "state_t": "lcmtypes.pidrone",
    "ukf_stats_t": "lcmtypes.pidrone",
    "Node": "node",
    "Publisher": "node",
    "Rate": "node",
    "ReplayNode": "replay_node",
    "TransportOptions": "transport_options",
}
__all__ = sorted(_HOMES)


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{home}"), name)
    globals()[name] = value  # once found, an ordinary attribute
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_HOMES})
