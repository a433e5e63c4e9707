"""Frames: imu_t's world-frame acceleration turned back into the body and level frames, exactly,
and the rotations the 7-D UKF's models are written with."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pidrone.interfaces import frames, imu_t

GRAVITY = 9.80665
RNG = np.random.default_rng(11)
ANGLES = [
    (RNG.uniform(-0.6, 0.6), RNG.uniform(-0.6, 0.6), RNG.uniform(-math.pi, math.pi))
    for _ in range(20)
]


def an_imu(q: np.ndarray, a_world: np.ndarray) -> imu_t:
    msg = imu_t()
    msg.orientation = [float(v) for v in q]
    msg.linear_acceleration = [float(v) for v in a_world]
    return msg


def test_the_rotation_of_each_axis_turns_the_right_way() -> None:
    left = frames.rotation_from_quaternion(frames.quaternion_from_euler(0.0, 0.0, math.pi / 2))
    np.testing.assert_allclose(left @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    # pitch > 0 turns the nose down (x toward -z), so the thrust axis leans forward (+x)
    nose_down = frames.rotation_from_quaternion(frames.quaternion_from_euler(0.0, 0.3, 0.0))
    np.testing.assert_allclose(nose_down @ [0.0, 0.0, 1.0], [math.sin(0.3), 0.0, math.cos(0.3)])
    # roll > 0 turns the left side up, so the thrust axis leans right (-y)
    right_down = frames.rotation_from_quaternion(frames.quaternion_from_euler(0.3, 0.0, 0.0))
    np.testing.assert_allclose(right_down @ [0.0, 0.0, 1.0], [0.0, -math.sin(0.3), math.cos(0.3)])


@pytest.mark.parametrize("angles", ANGLES)
def test_euler_angles_and_quaternions_are_each_others_inverse(
    angles: tuple[float, float, float],
) -> None:
    q = frames.quaternion_from_euler(*angles)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    np.testing.assert_allclose(frames.euler_from_quaternion(q), angles, atol=1e-12)
    rotation = frames.rotation_from_quaternion(q)
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    roll, pitch, _ = angles
    # the ir_driver's tilt factor, w² - x² - y² + z², is R[2][2] = cos(roll)·cos(pitch)
    w, x, y, z = q
    assert w * w - x * x - y * y + z * z == pytest.approx(math.cos(roll) * math.cos(pitch))
    assert rotation[2][2] == pytest.approx(math.cos(roll) * math.cos(pitch))


@pytest.mark.parametrize("angles", ANGLES[:8])
def test_the_body_acceleration_is_recovered_exactly_from_imu_t(
    angles: tuple[float, float, float],
) -> None:
    q = frames.quaternion_from_euler(*angles)
    a_body = RNG.normal(0.0, 2.0, 3)
    a_world = frames.rotation_from_quaternion(q) @ a_body  # what imu_t carries
    np.testing.assert_allclose(frames.body_acceleration(an_imu(q, a_world)), a_body, atol=1e-12)
    # a quaternion that is not of unit length is the same rotation
    doubled = an_imu(2.0 * q, a_world)
    np.testing.assert_allclose(frames.body_acceleration(doubled), a_body, atol=1e-12)


def test_the_level_acceleration_takes_out_the_tilt_and_the_body_one_keeps_it() -> None:
    """A drone heading 30° that accelerates 1 m/s² forward leans forward by atan(a/g): in the
    level frame that is (1, 0, 0); in the body frame the tilt leaves a²/g on z, which a model
    that turns body-frame readings by yaw alone would take for a climb."""
    a, yaw = 1.0, math.radians(30)
    pitch = math.atan2(a, GRAVITY)
    q = frames.quaternion_from_euler(0.0, pitch, yaw)
    imu = an_imu(q, np.array([a * math.cos(yaw), a * math.sin(yaw), 0.0]))
    np.testing.assert_allclose(frames.level_acceleration(imu), [a, 0.0, 0.0], atol=1e-12)
    body = frames.body_acceleration(imu)
    np.testing.assert_allclose(body, [a * math.cos(pitch), 0.0, a * math.sin(pitch)], atol=1e-12)
    assert body[2] == pytest.approx(a * a / GRAVITY, rel=0.01)
    # and the level frame turned by the true yaw is the world frame again
    np.testing.assert_allclose(
        frames.level_to_world(yaw, frames.level_acceleration(imu)), imu.linear_acceleration
    )


def test_the_level_acceleration_does_not_depend_on_the_attitude_sources_yaw() -> None:
    """A flight controller whose heading is off by δ turns both its orientation and its
    world-frame acceleration by R_z(δ): the level acceleration is the same."""
    q = frames.quaternion_from_euler(0.1, -0.2, 0.7)
    a_body = np.array([0.4, -0.3, 0.2])
    true = an_imu(q, frames.rotation_from_quaternion(q) @ a_body)
    off = frames.quaternion_from_euler(0.1, -0.2, 0.7 + 1.3)
    drifted = an_imu(off, frames.rotation_from_quaternion(off) @ a_body)
    np.testing.assert_allclose(
        frames.level_acceleration(drifted), frames.level_acceleration(true), atol=1e-12
    )


def test_level_and_world_are_turned_by_yaw_both_ways() -> None:
    np.testing.assert_allclose(
        frames.level_to_world(math.pi / 2, [1.0, 0.0]), [0.0, 1.0], atol=1e-12
    )
    np.testing.assert_allclose(
        frames.world_to_level(math.pi / 2, [0.0, 1.0]), [1.0, 0.0], atol=1e-12
    )
    v = np.array([0.3, -0.7, 0.25])
    back = frames.world_to_level(2.1, frames.level_to_world(2.1, v))
    np.testing.assert_allclose(back, v)
    assert frames.level_to_world(2.1, v)[2] == 0.25, "z is left as it is"


def test_an_orientation_that_is_no_rotation_is_refused() -> None:
    for bad in ([0.0, 0.0, 0.0, 0.0], [math.nan, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0]):
        with pytest.raises(ValueError, match="not a"):
            frames.unit_quaternion(bad)
    with pytest.raises(ValueError, match="not a rotation"):
        frames.body_acceleration(an_imu(np.zeros(4), np.zeros(3)))


@pytest.mark.parametrize(
    ("angle", "wrapped"),
    [(0.0, 0.0), (math.pi, -math.pi), (-math.pi, -math.pi), (3 * math.pi / 2, -math.pi / 2),
     (-7.0, -7.0 + 2 * math.pi), (20 * math.pi + 0.1, 0.1)],
)  # fmt: skip
def test_wrap_angle_lands_in_minus_pi_to_pi(angle: float, wrapped: float) -> None:
    assert frames.wrap_angle(angle) == pytest.approx(wrapped, abs=1e-9)
    assert -math.pi <= frames.wrap_angle(angle) < math.pi
