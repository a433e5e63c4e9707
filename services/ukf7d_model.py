"""The 7-D UKF's model as functions of numpy arrays: the kinematics, each sensor's measurement
function, and FilterPy's hooks that keep the yaw on the circle. ``services.ukf7d`` builds its
filter from them (with its process noise, which depends on its configuration); the tests call
them directly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pidrone.interfaces.frames import level_to_world, world_to_level, wrap_angle
from pidrone.interfaces.states import X_DOT, Y_DOT, YAW, Z_DOT, X, Y, Z


# -- the model --------------------------------------------------------------------------------
def transition(x: np.ndarray, dt: float, u: np.ndarray, yaw_rate: float = 0.0) -> np.ndarray:
    """Constant-acceleration kinematics over ``dt`` seconds, the level acceleration ``u``
    (m/s², (3,)) turned into the world frame by the state's own yaw; the yaw is held, or turns
    at ``yaw_rate`` (rad/s, ``--yaw-from-gyro``).

    Examples
    --------
    >>> x = np.array([0.0, 0.0, 0.4, 1.0, 0.0, 0.0, np.pi / 2])
    >>> np.round(transition(x, 2.0, np.array([0.5, 0.0, 0.0])), 6).tolist()
    [2.0, 1.0, 0.4, 1.0, 1.0, 0.0, 1.570796]
    """
    a = level_to_world(float(x[YAW]), u)
    out = x.copy()
    out[X : Z + 1] += x[X_DOT : Z_DOT + 1] * dt + 0.5 * a * dt * dt
    out[X_DOT : Z_DOT + 1] += a * dt
    out[YAW] += yaw_rate * dt
    return out


def range_measurement(x: np.ndarray, tilt_cos: float = 1.0) -> np.ndarray:
    """The range sensor's reading: the height over cos(roll)·cos(pitch) (1 for a range already
    tilt-compensated); (1,)."""
    return np.array([x[Z] / tilt_cos])


_NO_ACCEL = np.zeros(3)


def flow_measurement(x: np.ndarray, lag: float = 0.0, accel: np.ndarray = _NO_ACCEL) -> np.ndarray:
    """The optical flow's reading: the velocity in the level frame, R_z(ψ)ᵀ [ẋ, ẏ]; (2,).

    With a camera ``lag`` (s, ``--flow-latency``), the velocity of that long ago, taken back
    along the held level acceleration ``accel`` (3,): R_z(ψ)ᵀ [ẋ, ẏ] − lag · a_L[:2]."""
    velocity = world_to_level(float(x[YAW]), x[X_DOT : Y_DOT + 1])
    return velocity - lag * accel[:2] if lag else velocity


def pose_measurement(x: np.ndarray) -> np.ndarray:
    """The camera pose's reading: [x, y, ψ]; (3,)."""
    return np.array([x[X], x[Y], x[YAW]])


# -- angles on the circle: FilterPy's hooks -------------------------------------------------
def _circular_mean(angles: np.ndarray, weights: np.ndarray) -> float:
    """The weighted mean of angles near each other, taken around the first (the sigma point at
    the mean) so that the unscented weights, some negative, keep their exact linear meaning."""
    ref = float(angles[0])
    offsets = np.array([wrap_angle(float(a) - ref) for a in angles])
    return wrap_angle(ref + float(weights @ offsets))


def _mean_with_angle(sigmas: np.ndarray, weights: np.ndarray, angle: int) -> np.ndarray:
    """The weighted mean of sigma points, entry ``angle`` on the circle."""
    mean = weights @ sigmas
    mean[angle] = _circular_mean(sigmas[:, angle], weights)
    return mean


def _wrapped(values: np.ndarray, angle: int) -> np.ndarray:
    """``values`` with entry ``angle`` wrapped to [-π, π)."""
    values[angle] = wrap_angle(float(values[angle]))
    return values


def state_mean(sigmas: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``x_mean_fn``: the weighted mean of sigma points, the yaw on the circle."""
    return _mean_with_angle(sigmas, weights, YAW)


def state_residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``residual_x``: a − b with the yaw difference wrapped to [-π, π)."""
    return _wrapped(a - b, YAW)


def state_add(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """``state_add``: x + dx with the yaw wrapped to [-π, π)."""
    return _wrapped(x + dx, YAW)


POSE_YAW = 2  # where the yaw is in the pose measurement [x, y, ψ]


def pose_mean(sigmas: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``z_mean_fn`` of the pose update: the yaw on the circle."""
    return _mean_with_angle(sigmas, weights, POSE_YAW)


def pose_residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``residual_z`` of the pose update: the yaw innovation wrapped to [-π, π)."""
    return _wrapped(a - b, POSE_YAW)


def yaw_rate_of(roll: float, pitch: float, body_rates: Sequence[float]) -> float:
    """dψ/dt (rad/s) of Z-Y-X angles whose body-frame angular velocity is ``body_rates``
    (imu_t.angular_velocity): (ω_y sin φ + ω_z cos φ) / cos θ.

    >>> round(yaw_rate_of(0.0, 0.0, [0.1, 0.2, 0.5]), 12)
    0.5
    """
    _, wy, wz = body_rates
    return (wy * math.sin(roll) + wz * math.cos(roll)) / math.cos(pitch)
