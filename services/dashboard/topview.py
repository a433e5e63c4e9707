"""The top view of a 7-D estimator: its x, y track seen from above, its ±1σ ellipse and its
yaw, beside the 7-D truth and the camera's valid poses (``course_docs/ukf7d.md``).

Rows, by series (header times in seconds; world frame, z up, metres, radians)::

    "top/state/<estimator>"  [t, x, y, yaw, major, minor, angle]   a state with n = 7
    "top/truth"              [t, x, y, yaw]                        truth/state7d
    "top/camera"             [t, x, y, yaw]                        sensor/camera_pose, valid only

``major`` and ``minor`` are the semi-axes (m) of the ±1σ ellipse of the position, ``angle``
the major axis's direction counter-clockwise from the world x axis, in (-π/2, π/2] (from the
x, y block of the covariance: ``ellipse``). Every yaw is wrapped to [-π, π).

Each key's rows are decimated by header time to ``TOP_HZ`` (``Decimator``): a path of 60 s is
600 points whatever the estimator's rate (a 7-D UKF publishes at each of its ~120 inputs a
second, the truth before each sensor message). The first row of each 1 / ``TOP_HZ`` slot of
header time is kept, so a simulated drone's truth and estimates are kept at the same instants
(the simulator stamps its truth with each reading's time, the filter its state with its
input's) and the page compares them without interpolating. A drone whose states are all 2-D
makes none.
"""

from __future__ import annotations

import math

from pidrone.interfaces import camera_pose_t, ground_truth_7d_t, state_t
from pidrone.interfaces.frames import wrap_angle
from pidrone.interfaces.keys import Kind
from pidrone.interfaces.states import STATE_7D, YAW, X, Y

TOP_HZ = 10.0  # rows a second per series of the top view (by header time)
TOP_KINDS = frozenset({Kind.STATE, Kind.TRUTH_7D, Kind.CAMERA_POSE})  # kinds that may make one
TRUTH, CAMERA = "top/truth", "top/camera"

Row = tuple[float, ...]
# Decimals kept of each value of a row sent to the pages ([t, x, y, yaw, major, minor, angle],
# a pose's the first four): 0.1 mm, 10 µm of a semi-axis and 0.1 mrad are under a pixel of the
# close-up (4000 px/m for a 1 cm ellipse), and a row's JSON is under half of what it is with
# 17 digits a value (the top view's series of 60 s: 51 kB, from 103 kB).
DECIMALS = (4, 4, 4, 5, 5, 4)


def state_series(estimator: str) -> str:
    return f"top/state/{estimator}"


def ellipse(sxx: float, sxy: float, syy: float) -> tuple[float, float, float]:
    """The ±1σ ellipse of a 2-D Gaussian of covariance [[sxx, sxy], [sxy, syy]] (m²):
    its semi-axes (major ≥ minor, m) and the major axis's angle (rad, in (-π/2, π/2]).

    The eigen-decomposition of the symmetric 2 × 2 block in closed form: the eigenvalues
    λ = (sxx + syy)/2 ± √(((sxx − syy)/2)² + sxy²) are the variances along the axes, and the
    major axis makes the angle ½ atan2(2 sxy, sxx − syy) with x. An eigenvalue below 0 (a
    covariance off by rounding) is taken as 0.

    >>> ellipse(4.0, 0.0, 1.0)
    (2.0, 1.0, 0.0)
    >>> major, minor, angle = ellipse(1.0, 0.0, 4.0)
    >>> (major, minor, round(angle, 6))
    (2.0, 1.0, 1.570796)
    """
    mean = 0.5 * (sxx + syy)
    spread = math.hypot(0.5 * (sxx - syy), sxy)
    angle = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    if angle <= -math.pi / 2:  # atan2 gives -π for a minor x axis: the same axis as +π/2
        angle += math.pi
    return math.sqrt(max(mean + spread, 0.0)), math.sqrt(max(mean - spread, 0.0)), angle


def top_row(kind: str, name: str, msg: object) -> tuple[str, Row] | None:
    """The top view's series and row of a message, None for what it does not draw (a state
    that is not 7-D or whose covariance is short, an invalid camera pose)."""
    if kind == Kind.STATE and isinstance(msg, state_t):
        if msg.n != len(STATE_7D) or len(msg.mean) < len(STATE_7D):
            return None
        cov = msg.covariance
        if len(cov) <= Y or len(cov[X]) <= Y or len(cov[Y]) <= Y:
            return None
        mean = msg.mean
        # the block's two off-diagonal entries, averaged: a filter's P is symmetric to rounding
        axes = ellipse(cov[X][X], 0.5 * (cov[X][Y] + cov[Y][X]), cov[Y][Y])
        t = msg.header.utime / 1e6
        return state_series(name), (t, mean[X], mean[Y], wrap_angle(mean[YAW]), *axes)
    if kind == Kind.TRUTH_7D and isinstance(msg, ground_truth_7d_t):
        return TRUTH, (msg.header.utime / 1e6, msg.x, msg.y, wrap_angle(msg.yaw))
    if kind == Kind.CAMERA_POSE and isinstance(msg, camera_pose_t):
        if not msg.valid:
            return None  # its x, y and yaw are 0 and mean nothing
        return CAMERA, (msg.header.utime / 1e6, msg.x, msg.y, wrap_angle(msg.yaw))
    return None


def compact(row: Row) -> Row:
    """``row`` with its values but the time cut to ``DECIMALS``: for a row that is sent (the
    rounding costs more than making the row, 3.4 µs to 2.4 µs here, so it waits for the
    decimation)."""
    t, *values = row
    return (t, *(round(value, digits) for value, digits in zip(values, DECIMALS, strict=False)))


class Decimator:
    """Lets through the first row of each ``1 / TOP_HZ`` s slot of header time (t in s); a
    row whose time goes back more than ``restart_s`` (a log played again) starts it over and
    is let through."""

    __slots__ = ("last", "restart_s", "slot")

    def __init__(self, restart_s: float) -> None:
        self.slot = -math.inf
        self.last = -math.inf
        self.restart_s = restart_s

    def allow(self, t: float) -> bool:
        slot = math.floor(t * TOP_HZ)
        if slot > self.slot or t < self.last - self.restart_s:
            self.slot, self.last = slot, t
            return True
        return False
