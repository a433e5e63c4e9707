"""Frames and rotations: what ``imu_t``'s orientation and acceleration mean, and the body-frame
and level accelerations the 7-D UKF takes from them (``course_docs/ukf7d.md``).

Conventions (ROS REP-103, as ``imu_t`` says): the world frame has z up; the body frame x forward,
y left, z up. ``orientation`` q = (w, x, y, z) is the unit quaternion that turns a body vector
into the world frame, ``v_world = R(q) v_body``; its Euler angles are Z-Y-X,
``R = R_z(yaw) R_y(pitch) R_x(roll)``. The *level* frame is the body frame with roll and pitch
taken out: x forward and y left in the horizontal plane, z up, ``R_level = R_z(yaw)``.

``imu_t.linear_acceleration`` is in the world frame, gravity removed. ``R(q)`` is a rotation, so
its inverse is its transpose and the other frames' accelerations come back exactly::

    a_body  = R(q)ᵀ a_world          body_acceleration(imu)
    a_level = R_z(yaw(q))ᵀ a_world   level_acceleration(imu)

These live here, beside the message types, because they say what a field of ``imu_t`` means:
a student's filter and the grader's sandboxed child may import ``pidrone.interfaces`` and
nothing else of ours.

>>> import numpy as np
>>> q = quaternion_from_euler(0.0, 0.0, np.pi / 2)  # turned 90° left
>>> np.round(rotation_from_quaternion(q) @ [1.0, 0.0, 0.0], 12).tolist()  # forward is world +y
[0.0, 1.0, 0.0]
>>> round(wrap_angle(3 * np.pi / 2), 6)
-1.570796
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from pidrone.interfaces.lcmtypes.pidrone.imu_t import imu_t

# A quaternion shorter than this is no rotation (a zeroed message, a broken attitude source).
MIN_QUATERNION_NORM = 1e-3


def unit_quaternion(q: Sequence[float] | np.ndarray) -> np.ndarray:
    """``q`` (w, x, y, z) scaled to unit length; ``ValueError`` when it is no rotation (not
    four finite numbers, or shorter than ``MIN_QUATERNION_NORM``)."""
    values = np.asarray(q, dtype=float)
    if values.shape != (4,) or not np.all(np.isfinite(values)):
        raise ValueError(f"not a quaternion (w, x, y, z): {list(np.ravel(values))}")
    norm = float(np.linalg.norm(values))
    if norm < MIN_QUATERNION_NORM:
        raise ValueError(f"not a rotation: the quaternion {values.tolist()} has norm {norm:.2g}")
    return values / norm


def rotation_from_quaternion(q: Sequence[float] | np.ndarray) -> np.ndarray:
    """The 3×3 rotation matrix R of a unit quaternion (w, x, y, z): ``v_world = R @ v_body``."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The unit quaternion (w, x, y, z) of ``R_z(yaw) R_y(pitch) R_x(roll)`` (radians)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def euler_from_quaternion(q: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in radians of a quaternion (w, x, y, z), Z-Y-X; yaw in [-π, π]."""
    w, x, y, z = unit_quaternion(q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def yaw_of(q: Sequence[float] | np.ndarray) -> float:
    """The heading of a quaternion (w, x, y, z): the yaw of its Z-Y-X angles, radians."""
    return euler_from_quaternion(q)[2]


def level_to_world(yaw: float, v: npt.ArrayLike) -> np.ndarray:
    """``R_z(yaw) v``: a level-frame vector (2 or 3 entries; z, if any, unchanged) in the
    world frame. The 7-D UKF's prediction turns its control input with this by its ψ."""
    out = np.array(v, dtype=float)
    c, s = math.cos(yaw), math.sin(yaw)
    out[0], out[1] = c * out[0] - s * out[1], s * out[0] + c * out[1]
    return out


def world_to_level(yaw: float, v: npt.ArrayLike) -> np.ndarray:
    """``R_z(yaw)ᵀ v``: a world-frame vector (2 or 3 entries) in the level frame of a drone
    heading ``yaw``; the flow's measurement function is this of (ẋ, ẏ)."""
    return level_to_world(-yaw, v)


def body_acceleration(msg: imu_t) -> np.ndarray:
    """``R(q)ᵀ a_world``: the IMU's acceleration (m/s², gravity removed) in the body frame,
    exactly as the accelerometer measured it (less gravity); ``ValueError`` for an
    orientation that is no rotation."""
    rotation = rotation_from_quaternion(unit_quaternion(msg.orientation))
    return rotation.T @ np.asarray(msg.linear_acceleration, dtype=float)


def level_acceleration(msg: imu_t) -> np.ndarray:
    """``R_z(yaw(q))ᵀ a_world``: the IMU's acceleration (m/s², gravity removed) in the level
    frame, the 7-D UKF's control input; ``ValueError`` for an orientation that is no rotation.

    It does not depend on the yaw the attitude source believes: a flight controller whose yaw
    is off by δ turns both q and a_world by R_z(δ), and the two cancel here.
    """
    yaw = yaw_of(msg.orientation)
    return world_to_level(yaw, np.asarray(msg.linear_acceleration, dtype=float))


def wrap_angle(angle: float) -> float:
    """``angle`` (radians) in [-π, π): what an innovation or error of yaw is taken as."""
    return (angle + math.pi) % (2 * math.pi) - math.pi
