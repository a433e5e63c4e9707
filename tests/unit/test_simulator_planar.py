"""The simulator in the plane: the planar profiles fly their shapes, the IMU, the flow and the
camera pose measure that flight as course_docs/ukf7d.md says, a seed gives the same bytes, and
the 2-D profiles' logs are byte for byte those of the simulator before the 7-D sensors came."""

from __future__ import annotations

import hashlib
import logging
import math
import struct
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from pidrone.interfaces import (
    Keys,
    ReplayNode,
    camera_pose_t,
    flow_t,
    ground_truth_7d_t,
    ground_truth_t,
    imu_t,
    range_t,
)
from pidrone.interfaces.eventlog import Event
from pidrone.interfaces.frames import (
    euler_from_quaternion,
    level_acceleration,
    quaternion_from_euler,
    rotation_from_quaternion,
    world_to_level,
    wrap_angle,
)
from pidrone.services import planar, simulator
from pidrone.services.simulator import SimConfig, generate
from pidrone.services.tools import cli
from pidrone.services.tools.scenario import replay_events, simulated_events

from .conftest import DRONE, estimator_configs

KEYS = Keys(DRONE)

# sha256 of (utime, payload length, key, payload) of every event of `simulated_events` for
# each 2-D profile, 12 s, as the simulator of commit 2f1dd8f wrote them (before the 7-D
# sensors): the grader's canned flights and many tests stand on these bytes.
EARLIER_2D = {
    ("hover", 0, True): "92c0678a2e4767fdb58c3b3080e5e045d7807eb860616979a32c899981261c51",
    ("hover", 7, True): "77f4f0d2b5da31d6107ada973bde1932afee266a15354a2ab3b42b95a25a9ee4",
    ("up-down", 0, True): "5072c3b156364a3583f26d849a7b10360be11ed2f76c5c2fd4afa01bf8b14ba8",
    ("up-down", 7, True): "791059db12e84d99c2e10294f2c2154a95e7f4b327111ea7d355334fbcc5bdd8",
    ("up-down", 3, False): "6376bb29c73c74857c38f1e2c3650de9ae42cd21004b6c3571851792e83a0e61",
    ("step", 0, True): "a00fbeddcf217470ef2587387a35f8cee53a6a179a7e1b965e2e2b67e1faa3d5",
    ("step", 7, True): "dad486b5beb6bed5ddec164b20b79c7162ac08e2844d5db5a0bc5b599ed72bcf",
    ("takeoff-land", 0, True): "5b6f7334bf8c71c77bc997b2493470d442b9b755628d0470536990ca82fc089c",
    ("takeoff-land", 7, True): "ce3596e7e833762b86e68c4f5577bb34b1d1680982b7db18a8847a7f05be31ce",
    ("ir-dropout", 0, True): "a6ca12e09260304bbcc5b6815b344158086a8daf8cf92ac892749d9711ccb6cd",
    ("ir-dropout", 7, True): "9082a5e164ed427e8b0d4562139f85d0c43e8873530dab292fb2174d70c212e0",
    ("stationary", 0, True): "f34a810a161cd91e1a277f1da3108e068d918f4142d334fbd9dcffee930ff59a",
    ("stationary", 7, True): "3f4cf980bfa48daf4a954a09c57c05af36d0ee703a0473b846dd61529f3f055e",
}
KEYS_2D = {f"pidrone/unit/{k}" for k in ("sensor/range", "sensor/imu", "truth/state")}


def digest(events: list[Event]) -> str:
    h = hashlib.sha256()
    for utime, key, payload in events:
        h.update(struct.pack(">qI", utime, len(payload)) + key.encode() + b"\0" + payload)
    return h.hexdigest()


def flight(profile: str, duration: float = 30.0, seed: int = 0, **options: object) -> dict:
    """The messages of a simulated flight by key, in order."""
    by_key: dict[str, list] = defaultdict(list)
    config = SimConfig(profile=profile, duration=duration, seed=seed, **options)  # type: ignore[arg-type]
    for _, key, msg in generate(config, KEYS):
        by_key[key].append(msg)
    return by_key


def truth_at(events: dict) -> dict[int, ground_truth_7d_t]:
    return {m.header.utime: m for m in events[KEYS.truth_7d]}


@pytest.fixture(scope="module")
def square() -> dict:
    return flight("square", 40.0)


# -- the 2-D flights, unchanged --------------------------------------------------------------
@pytest.mark.parametrize(("profile", "seed", "imu"), list(EARLIER_2D), ids=str)
def test_a_2d_profiles_log_is_the_earlier_simulators_byte_for_byte(
    profile: str, seed: int, imu: bool
) -> None:
    config = SimConfig(profile=profile, duration=12.0, seed=seed, imu=imu)
    assert not config.seven_d, "a profile in height only has the 2-D sensors by default"
    assert digest(simulated_events(config, DRONE)) == EARLIER_2D[(profile, seed, imu)]


@pytest.mark.parametrize("profile", ["up-down", "ir-dropout"])
def test_the_7d_sensors_on_a_2d_profile_leave_its_2d_streams_as_they_were(profile: str) -> None:
    config = SimConfig(profile=profile, duration=12.0, seed=7, sensors="7d")
    events = simulated_events(config, DRONE)
    assert digest([e for e in events if e[1] in KEYS_2D]) == EARLIER_2D[(profile, 7, True)]
    assert {KEYS.flow, KEYS.camera_pose, KEYS.truth_7d} <= {key for _, key, _ in events}


def test_the_7d_sensors_come_with_the_planar_profiles_or_when_asked() -> None:
    assert [SimConfig(p).seven_d for p in planar.PLANAR_PROFILES] == [True] * 4
    assert not SimConfig("square", sensors="2d").seven_d
    assert SimConfig("hover", sensors="7d").seven_d and not SimConfig("hover").seven_d
    keys = {k for _, k, _ in generate(SimConfig("square", 3.0, sensors="2d"), KEYS)}
    assert keys == {KEYS.range, KEYS.imu, KEYS.truth}


# -- determinism -----------------------------------------------------------------------------
def test_same_seed_same_bytes_other_seed_other_flight(tmp_path: Path) -> None:
    logs = []
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        out = tmp_path / f"{name}.lcmlog"
        argv = ["simulate", "--profile", "drift", "--duration", "6", "--seed", str(seed)]
        assert cli.main([*argv, "--out", str(out), "--drone", DRONE]) == 0
        logs.append(out.read_bytes())
    assert logs[0] == logs[1]
    assert logs[0] != logs[2]


def test_a_bad_7d_flag_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "x.lcmlog"
    assert (
        cli.main(["simulate", "--profile", "square", "--pose-invalid", "0.99", "--out", str(out)])
        == 2
    )
    said = capsys.readouterr().err
    assert "dropout shares" in said and len(said.strip().splitlines()) == 1
    assert not out.exists()
    with pytest.raises(ValueError, match="unknown sensors"):
        SimConfig(sensors="3d")
    with pytest.raises(ValueError, match="flow_hz"):
        SimConfig(flow_hz=0.0)


# -- the shapes ------------------------------------------------------------------------------
def test_the_square_passes_its_four_corners_nose_first(square: dict) -> None:
    truth = square[KEYS.truth_7d]
    xy = np.array([(m.x, m.y) for m in truth])
    assert xy.min() > -0.01 and xy.max() < 1.01, "inside the 1 m square"
    for corner in planar.SQUARE_CORNERS:
        assert np.min(np.hypot(*(xy - corner).T)) < 0.01, corner
    moving = [m for m in truth if math.hypot(m.x_dot, m.y_dot) > 0.05]
    for m in moving:  # flown nose first: the velocity is along the heading
        heading = math.atan2(m.y_dot, m.x_dot)
        assert abs(wrap_angle(heading - m.yaw)) < 1e-6
    yaws = {round(math.degrees(m.yaw)) for m in truth if abs(m.yaw_rate) < 1e-9}
    assert yaws == {0, 90, -180, -90}, "wrapped to [-180°, 180°)"


def test_figure_eight_spans_its_loops_from_rest() -> None:
    events = flight("figure-eight", 20.0)
    truth = events[KEYS.truth_7d]
    assert math.hypot(truth[0].x_dot, truth[0].y_dot) < 0.01, "starts from rest"
    xs, ys = [m.x for m in truth], [m.y for m in truth]
    assert max(xs) == pytest.approx(1.0, abs=0.01) and min(xs) == pytest.approx(-1.0, abs=0.01)
    assert max(ys) == pytest.approx(0.5, abs=0.01) and min(ys) == pytest.approx(-0.5, abs=0.01)
    assert all(m.yaw == 0.0 for m in truth)


def test_yaw_spin_turns_at_its_rate_on_the_spot() -> None:
    events = flight("yaw-spin", 20.0)
    spun = [m for m in events[KEYS.truth_7d] if m.header.utime > 3e6]
    assert all(m.yaw_rate == pytest.approx(planar.SPIN_RATE) for m in spun)
    assert all(math.hypot(m.x, m.y) == 0.0 for m in spun)
    assert min(m.yaw for m in spun) < -3.0 and max(m.yaw for m in spun) > 3.0, "wrapped"
    gyro_z = [m.angular_velocity[2] for m in events[KEYS.imu] if m.header.utime > 3e6]
    assert np.allclose(gyro_z, planar.SPIN_RATE)
    # the yaw advances by the rate: unwrapped over 10 s it turns 10 · π/4
    times = np.array([m.header.utime for m in spun]) / 1e6
    unwrapped = np.unwrap([m.yaw for m in spun])
    slope = np.polyfit(times, unwrapped, 1)[0]
    assert slope == pytest.approx(planar.SPIN_RATE, rel=1e-6)


def test_drift_wanders_slowly_from_the_origin() -> None:
    slow = {"ir_hz": 1.0, "imu_hz": 1.0, "pose_hz": 1.0, "flow_hz": 10.0}  # truth at 10 Hz
    events = flight("drift", 60.0, seed=2, **slow)
    truth = events[KEYS.truth_7d]
    assert math.hypot(truth[0].x, truth[0].y) < 0.01
    speeds = [math.hypot(m.x_dot, m.y_dot) for m in truth]
    accels = [math.hypot(m.x_ddot, m.y_ddot) for m in truth]
    assert max(speeds) < 0.25 and max(accels) < 0.1, "slow"
    assert max(math.hypot(m.x, m.y) for m in truth) > 0.1, "but it does move"
    assert max(abs(m.yaw) for m in truth) > 0.02
    other = flight("drift", 60.0, seed=3, **slow)[KEYS.truth_7d]
    assert other[-1].x != truth[-1].x, "the seed draws the wander"


# -- the sensors -----------------------------------------------------------------------------
def test_the_imu_measures_the_truths_acceleration_with_its_attitude(square: dict) -> None:
    truth = truth_at(square)
    residuals, level_residuals = [], []
    for imu in square[KEYS.imu]:
        true = truth[imu.header.utime]
        accel = np.array([true.x_ddot, true.y_ddot, true.z_ddot])
        residuals.append(np.asarray(imu.linear_acceleration) - accel)
        # the orientation is the true attitude, and that attitude leans into the acceleration
        roll, pitch, yaw = euler_from_quaternion(imu.orientation)
        assert (roll, pitch) == pytest.approx((true.roll, true.pitch), abs=1e-9)
        assert wrap_angle(yaw - true.yaw) == pytest.approx(0.0, abs=1e-9)
        thrust = rotation_from_quaternion(imu.orientation)[:, 2]
        lean = accel + np.array([0.0, 0.0, planar.GRAVITY])
        np.testing.assert_allclose(thrust, lean / np.linalg.norm(lean), atol=1e-9)
        level = world_to_level(true.yaw, accel)
        level_residuals.append(level_acceleration(imu) - level)
    residuals_array = np.array(residuals)
    assert np.std(residuals_array, axis=0) == pytest.approx([0.15] * 3, rel=0.15)
    assert np.abs(np.mean(residuals_array, axis=0)).max() < 0.03
    assert np.std(level_residuals, axis=0) == pytest.approx([0.15] * 3, rel=0.15)
    tilts = [max(abs(m.roll), abs(m.pitch)) for m in square[KEYS.truth_7d]]
    assert 0.05 < max(tilts) < 0.1, "a few degrees at the square's corners"


def test_the_range_of_a_planar_flight_is_the_tilt_compensated_height(square: dict) -> None:
    truth = truth_at(square)
    ranges: list[range_t] = square[KEYS.range]
    assert {r.header.frame_id for r in ranges} == {"range_vertical"}
    residuals = [r.range - truth[r.header.utime].z for r in ranges]
    assert np.var(residuals) == pytest.approx(SimConfig.ir_var, rel=0.15)


def test_the_flow_is_the_level_velocity_of_its_latency_earlier(square: dict) -> None:
    latency = SimConfig.flow_latency
    flows: list[flow_t] = square[KEYS.flow]
    residuals = []
    for msg in flows:
        seen = planar.square(msg.header.utime / 1e6 - latency)
        expected = world_to_level(seen.yaw[0], [seen.x[1], seen.y[1]])
        residuals.append((msg.vx - expected[0], msg.vy - expected[1]))
        assert 150 <= msg.quality <= 255
    assert np.std(residuals, axis=0) == pytest.approx([0.05, 0.05], rel=0.15)
    assert np.abs(np.mean(residuals, axis=0)).max() < 0.01
    # nose first: the velocity is all forward, none sideways
    assert max(abs(m.vy) for m in flows) < 0.25 < max(m.vx for m in flows)
    rate = (len(flows) - 1) / ((flows[-1].header.utime - flows[0].header.utime) / 1e6)
    assert rate == pytest.approx(30.0, rel=0.05)


def test_no_flow_and_no_pose_below_the_cameras_height() -> None:
    events = flight("takeoff-land", 20.0, sensors="7d")
    truth = truth_at(events)
    on_floor_flows = [m for m in events[KEYS.flow] if truth[m.header.utime].z == 0.0]
    assert on_floor_flows and all((m.quality, m.vx, m.vy) == (0, 0.0, 0.0) for m in on_floor_flows)
    flying = [m for m in events[KEYS.flow] if truth[m.header.utime].z > 0.2]
    assert flying and all(m.quality >= 150 for m in flying)
    on_floor = [m for m in events[KEYS.camera_pose] if truth[m.header.utime].z == 0.0]
    assert on_floor and not any(m.valid for m in on_floor)


def test_the_camera_pose_drops_out_at_its_rates() -> None:
    # the other sensors slowed down: a long flight of camera frames in a fraction of a second
    slow = {"ir_hz": 1.0, "imu_hz": 1.0, "flow_hz": 1.0}
    config = SimConfig("drift", 400.0, seed=5, pose_invalid=0.2, pose_missing=0.1, **slow)
    poses: list[camera_pose_t] = []
    truth: dict[int, ground_truth_7d_t] = {}
    for _, key, msg in generate(config, KEYS):
        if key == KEYS.camera_pose:
            poses.append(msg)
        elif key == KEYS.truth_7d:
            truth[msg.header.utime] = msg
    frames = 400.0 * config.pose_hz
    assert len(poses) == pytest.approx(frames * 0.9, rel=0.05), "10 % of the frames missing"
    invalid = [p for p in poses if not p.valid]
    assert len(invalid) / len(poses) == pytest.approx(0.2 / 0.9, abs=0.03)
    assert all((p.x, p.y, p.yaw) == (0.0, 0.0, 0.0) for p in invalid)
    valid = [p for p in poses if p.valid]
    errors = np.array(
        [
            (p.x - truth[p.header.utime].x, p.y - truth[p.header.utime].y,
             wrap_angle(p.yaw - truth[p.header.utime].yaw))
            for p in valid
        ]
    )  # fmt: skip
    assert np.std(errors, axis=0) == pytest.approx([0.03, 0.03, 0.03], rel=0.1)
    assert all(-math.pi <= p.yaw < math.pi for p in valid)


def test_every_reading_follows_its_7d_truth() -> None:
    events = list(generate(SimConfig("square", 5.0), KEYS))
    previous = None
    for _, key, msg in events:
        if key not in (KEYS.truth, KEYS.truth_7d):
            assert previous is not None and previous[0] == KEYS.truth_7d, key
            assert previous[1].header.utime == msg.header.utime
        previous = key, msg
    truth_2d = [m for _, k, m in events if k == KEYS.truth]
    assert all(isinstance(m, ground_truth_t) for m in truth_2d)
    imu_count = sum(isinstance(m, imu_t) for _, _, m in events)
    assert len(truth_2d) == imu_count + sum(k == KEYS.range for _, k, _ in events)


# -- replay ----------------------------------------------------------------------------------
def test_a_replay_of_a_planar_flight_carries_the_new_keys_and_the_2d_filters_say_nothing(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO, logger="pidrone")
    events = simulated_events(SimConfig("figure-eight", 15.0, seed=1), DRONE)
    node, collector = replay_events(events, ["ukf2d", "ema"], estimator_configs())
    assert not node.stats.rejected
    complaints = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert complaints == []
    rates = collector.summary()["rates_hz"]
    for key in (KEYS.flow, KEYS.camera_pose, KEYS.truth_7d):
        assert rates[key] > 5.0, key
    scored = collector.summary()["estimators"]["ukf2d"]
    assert scored["rmse"] < 0.02 and scored["count"] > 1000


def test_the_gyro_is_the_rate_of_the_attitude() -> None:
    """The IMU's angular velocity is the body-frame rate of its orientation: Rᵀ Ṙ = [ω]ₓ, with
    Ṙ by central differences, through a side of the square (tilting) and a turn (yawing)."""
    config = SimConfig("square")
    rng = np.random.default_rng(1)
    truth = simulator.Flight(
        simulator.Trajectory(config, rng), planar.planar_profile("square", rng)
    )

    def rotation(t: float) -> np.ndarray:
        state = truth(t)
        return rotation_from_quaternion(quaternion_from_euler(state.roll, state.pitch, state.yaw))

    h = 1e-4
    for t in (2.4, 3.1, 4.6, 5.4, 5.9, 6.3):  # a side from 2 s to 5 s, then a turn to 6.5 s
        spin = rotation(t).T @ (rotation(t + h) - rotation(t - h)) / (2 * h)
        omega = (spin[2, 1], spin[0, 2], spin[1, 0])
        np.testing.assert_allclose(truth(t).body_rates, omega, atol=2e-3)
        assert max(map(abs, omega)) > 0.01, "it does turn"


def test_a_replay_node_delivers_the_7d_sensors_in_time_order_to_their_subscribers() -> None:
    """What a 7-D filter replayed in virtual time will see: every flow and camera pose of the
    log, decoded as its type, in header-time order, the IMU's among them."""
    events = simulated_events(SimConfig("yaw-spin", 4.0, seed=2), DRONE)
    node = ReplayNode(events)
    seen: list[tuple[str, int]] = []
    for key, msg_type in (
        (KEYS.flow, flow_t),
        (KEYS.camera_pose, camera_pose_t),
        (KEYS.imu, imu_t),
    ):
        node.subscribe(key, msg_type, lambda m, k=key: seen.append((k, m.header.utime)))
    node.spin()
    expected = [(k, u) for u, k, _ in events if k in (KEYS.flow, KEYS.camera_pose, KEYS.imu)]
    assert seen == expected and not node.stats.rejected
    assert {k for k, _ in seen} == {KEYS.flow, KEYS.camera_pose, KEYS.imu}
