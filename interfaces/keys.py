"""The key-expression scheme: the one place where pidrone's Zenoh keys are spelled.

    pidrone/<drone>/sensor/range           range_t         IR / ToF range
    pidrone/<drone>/sensor/imu             imu_t           IMU (control input)
    pidrone/<drone>/sensor/flow            flow_t          the downward camera's optical flow
    pidrone/<drone>/sensor/camera_pose     camera_pose_t   the camera's pose against a map
    pidrone/<drone>/truth/state            ground_truth_t  simulator only: z, ż, z̈
    pidrone/<drone>/truth/state7d          ground_truth_7d_t  simulator only: the 7-D state
    pidrone/<drone>/state/<estimator>      state_t         ukf2d, ukf2d_student, ema, ukf7d,
                                           ukf7d_student (n = 7), ...
    pidrone/<drone>/analysis/<estimator>   ukf_stats_t     error and 1-sigma vs truth
    pidrone/<drone>/innovation/<estimator> innovation_t    each update's innovation and its
                                           variance (NIS without truth)
    pidrone/<drone>/alive/<service>        liveliness token of a running service
    pidrone/<drone>/device/<device>        liveliness token of a device that answers (a sensor
                                           on I2C, the flight controller's heartbeat)

``<drone>`` defaults to the host name, so drones sharing a classroom router never collide
and a dashboard can subscribe ``pidrone/*/state/**``.

How each stream is sent (``pidrone.interfaces.zenoh_node`` says why): every data key above is
published ``RELIABLE`` with congestion control ``DROP``, priority ``DATA``: the link to a local
recorder keeps every message, and a subscriber that stops reading loses what it cannot read
(counted from ``header.seq``) without ever blocking the sensor driver or estimator that
publishes. ``pidrone play`` publishes ``BLOCK``: it waits for its slowest subscriber. Every put
names its publisher in ``source_info``. ``pidrone/@node/<session id>`` (a verbatim chunk, which
``pidrone/**`` never matches) is each node's liveliness token and queryable, by which a node
that joins waits for its links to the others before it publishes.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

import zenoh

from pidrone.interfaces.lcmtypes import pidrone as lcmtypes

ROOT = "pidrone"
ANY = "*"
# The estimator name the student's filter publishes its state under (the stencil's
# ESTIMATOR_NAME): pidrone/<drone>/state/ukf2d_student.
STUDENT_ESTIMATOR = "ukf2d_student"
# The 7-D filters' names (course_docs/ukf7d.md): the reference and the student's.
ESTIMATOR_7D = "ukf7d"
STUDENT_ESTIMATOR_7D = "ukf7d_student"

# Characters Zenoh reserves in key expressions, and the separator.
_UNSAFE = re.compile(r"[^A-Za-z0-9_.\-]")


def sanitize_chunk(name: str) -> str:
    """Make ``name`` a single safe key chunk (no '/', '*', '$', '#', '?', spaces)."""
    cleaned = _UNSAFE.sub("_", name.strip()) or "drone"
    return cleaned


def default_drone_name() -> str:
    """``$PIDRONE_DRONE`` if set, else this host's short name, made key-safe."""
    return sanitize_chunk(os.environ.get("PIDRONE_DRONE") or os.uname().nodename.split(".")[0])


@dataclass(frozen=True, slots=True)
class Keys:
    """All keys of one drone (or of every drone, with ``Keys(ANY)``)."""

    drone: str

    def __post_init__(self) -> None:
        if self.drone != ANY and sanitize_chunk(self.drone) != self.drone:
            raise ValueError(f"drone name {self.drone!r} is not a safe key chunk")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.drone}"

    @property
    def range(self) -> str:
        return f"{self.prefix}/sensor/range"

    @property
    def imu(self) -> str:
        return f"{self.prefix}/sensor/imu"

    @property
    def flow(self) -> str:
        return f"{self.prefix}/sensor/flow"

    @property
    def camera_pose(self) -> str:
        return f"{self.prefix}/sensor/camera_pose"

    @property
    def truth(self) -> str:
        return f"{self.prefix}/truth/state"

    @property
    def truth_7d(self) -> str:
        return f"{self.prefix}/truth/state7d"

    @property
    def everything(self) -> str:
        return f"{self.prefix}/**"

    def state(self, estimator: str = ANY) -> str:
        return f"{self.prefix}/state/{estimator}"

    def analysis(self, estimator: str = ANY) -> str:
        return f"{self.prefix}/analysis/{estimator}"

    def innovation(self, estimator: str = ANY) -> str:
        return f"{self.prefix}/innovation/{estimator}"

    def alive(self, service: str = ANY) -> str:
        return f"{self.prefix}/alive/{service}"

    def device(self, device: str = ANY) -> str:
        return f"{self.prefix}/device/{device}"


def absolute_key(key: str, drone: str) -> str:
    """A key expression as typed on a command line, made absolute.

    One that begins with ``pidrone/`` is kept; any other is relative to ``drone``:
    ``sensor/range`` is ``pidrone/<drone>/sensor/range`` and ``**`` every key of that drone.
    Raises ``ValueError``, in one line, for what Zenoh refuses (``a//b``, ``/a``, ``a**``).
    """
    key = key.strip()
    full = key if key == ROOT or key.startswith(f"{ROOT}/") else f"{Keys(drone).prefix}/{key}"
    try:
        zenoh.KeyExpr(full)
    except zenoh.ZError as exc:
        # zenoh's message ends with the Rust source location: keep what it says, not where
        reason = str(exc).split("`: ", 1)[-1].split(" at /", 1)[0].rstrip(".")
        raise ValueError(f"not a key expression: {key!r} ({reason})") from None
    return full


class Kind(StrEnum):
    """What a key carries: the part of it after the drone, less the estimator or service name
    (a ``Kind`` is its text, so it compares equal to it)."""

    RANGE = "sensor/range"
    IMU = "sensor/imu"
    FLOW = "sensor/flow"
    CAMERA_POSE = "sensor/camera_pose"
    TRUTH = "truth/state"
    TRUTH_7D = "truth/state7d"
    STATE = "state"
    ANALYSIS = "analysis"
    INNOVATION = "innovation"
    ALIVE = "alive"
    DEVICE = "device"


class ParsedKey(NamedTuple):
    drone: str
    kind: str  # a Kind, or "sensor/<name>" for a sensor the scheme has no type for
    name: str  # estimator or service name; "" for sensors and truth


def parse(key: str) -> ParsedKey | None:
    """Split a concrete pidrone key into its parts; None when it is not one of ours."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != ROOT:
        return None
    _, drone, group, leaf = parts
    if group in ("sensor", "truth"):  # a sensor the scheme has no type for is still one
        return ParsedKey(drone, _KINDS.get(f"{group}/{leaf}", f"{group}/{leaf}"), "")
    if group in ("state", "analysis", "innovation", "alive", "device"):
        return ParsedKey(drone, _KINDS[group], leaf)
    return None


_KINDS = {kind.value: kind for kind in Kind}
_TYPE_NAME_BY_KIND: dict[str, str] = {
    Kind.RANGE: "range_t",
    Kind.IMU: "imu_t",
    Kind.FLOW: "flow_t",
    Kind.CAMERA_POSE: "camera_pose_t",
    Kind.TRUTH: "ground_truth_t",
    Kind.TRUTH_7D: "ground_truth_7d_t",
    Kind.STATE: "state_t",
    Kind.ANALYSIS: "ukf_stats_t",
    Kind.INNOVATION: "innovation_t",
}


def message_type_for(key: str) -> type | None:
    """The message type the scheme assigns to a concrete key, or None."""
    parsed = parse(key)
    name = _TYPE_NAME_BY_KIND.get(parsed.kind) if parsed else None
    return getattr(lcmtypes, name) if name else None
