"""The reference 7-D UKF: a linear Kalman filter where its model is linear, the yaw on the
circle, bad input refused, n = 7 states from the service, and honest σ on planar flights."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pidrone.interfaces import (
    Keys,
    ReplayNode,
    camera_pose_t,
    decode,
    encode,
    flow_t,
    imu_t,
    range_t,
    state_t,
)
from pidrone.interfaces.eventlog import EventLogWriter
from pidrone.interfaces.frames import level_to_world, quaternion_from_euler, wrap_angle
from pidrone.interfaces.states import STATE_7D, X_DOT, Y_DOT, YAW, Z_DOT, X, Y, Z
from pidrone.services import analytics7d, simulator, ukf7d, ukf7d_model
from pidrone.services.tools import cli
from pidrone.services.tools.scenario import EstimatorConfigs, replay_events, simulated_events
from pidrone.services.ukf7d import ImuReading, RangeReading, Ukf7d, Ukf7dConfig

from .conftest import DRONE

KEYS = Keys(DRONE)
HEADING = 2.5  # rad: a heading far from the axes, so that a wrong turn of u shows


# -- a straight flight at a known heading, against a linear Kalman filter ---------------------
def straight_flight(seed: int = 0, duration: float = 6.0) -> list[tuple[int, str, Any]]:
    """(utime, sensor, reading) in time order: a flight along HEADING that speeds up, coasts
    and slows down, bobbing gently in z; four sensors on clocks of their own, noisy."""
    rng = np.random.default_rng(seed)

    def forward(t: float) -> tuple[float, float, float]:  # distance, speed, acceleration
        a = 0.4 if t < 2 else (0.0 if t < 4 else -0.4)
        if t < 2:
            return 0.2 * t * t, 0.4 * t, a
        if t < 4:
            return 0.8 + 0.8 * (t - 2), 0.8, a
        u = t - 4
        return 2.4 + 0.8 * u - 0.2 * u * u, 0.8 - 0.4 * u, a

    out: list[tuple[int, str, Any]] = []
    for sensor, period, start in (
        ("pose", 0.125, 0.003),
        ("range", 0.0175, 0.010),
        ("imu", 0.038, 0.005),
        ("flow", 0.033, 0.011),
    ):
        for t in np.arange(start, duration, period):
            s, v, a = forward(float(t))
            z, z_ddot = 0.4 + 0.05 * math.sin(t), -0.05 * math.sin(t)
            reading: Any
            if sensor == "imu":
                noise = 0.15 * rng.normal(size=3)
                reading = ImuReading(np.array([a, 0.0, z_ddot]) + noise, 1.0)
            elif sensor == "range":
                reading = RangeReading(z + 0.022 * rng.normal(), vertical=True)
            elif sensor == "flow":
                reading = (v + 0.05 * rng.normal(), 0.05 * rng.normal())
            else:  # the heading exactly: it is known
                x, y = level_to_world(HEADING, [s, 0.0]) + 0.03 * rng.normal(size=2)
                reading = (float(x), float(y), HEADING)
            out.append((round(t * 1e6), sensor, reading))
    return sorted(out, key=lambda item: item[0])


class LinearKalman6D:
    """The 7-D model with its yaw known and held: a plain Kalman filter of [x, y, z, ẋ, ẏ, ż],
    the level acceleration turned by the known yaw, started as Ukf7d starts."""

    def __init__(self, config: Ukf7dConfig, yaw: float) -> None:
        self.c, self.yaw = config, yaw
        self.x: np.ndarray | None = None
        self.P = np.eye(6)
        self.t = 0
        self.u = np.zeros(3)
        self.pose: tuple[float, float] | None = None  # the last before the first range

    def predict(self, utime: int) -> None:
        assert self.x is not None
        dt = max(0.0, (utime - self.t) / 1e6)
        F = np.eye(6)
        F[:3, 3:] = np.eye(3) * dt
        a = level_to_world(self.yaw, self.u)
        self.x = F @ self.x + np.concatenate([0.5 * a * dt * dt, a * dt])
        Q = np.zeros((6, 6))
        for axis, q in enumerate((self.c.accel_var_xy, self.c.accel_var_xy, self.c.accel_var)):
            g = np.zeros(6)
            g[axis], g[axis + 3] = 0.5 * dt * dt, dt
            Q += q * np.outer(g, g)
        self.P = F @ self.P @ F.T + Q
        self.t = utime

    def update(self, z: np.ndarray, H: np.ndarray, R: np.ndarray) -> None:
        assert self.x is not None
        S = H @ self.P @ H.T + R
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x = self.x + K @ (z - H @ self.x)
        self.P = (np.eye(6) - K @ H) @ self.P

    def feed(self, utime: int, sensor: str, reading: Any) -> bool:
        """Fold in one reading as Ukf7d would; True when there is an estimate to compare."""
        c = self.c
        if self.x is None:  # as Ukf7d: the IMU held, the pose kept, started at the first range
            if sensor == "imu":
                self.u = reading.accel
            elif sensor == "pose":
                self.pose = reading[:2]
            elif sensor == "range" and self.pose is not None:
                self.x = np.array([*self.pose, reading.range, 0.0, 0.0, 0.0])
                variances = [c.pose_var, c.pose_var, c.ir_var] + [ukf7d.INITIAL_VELOCITY_VAR] * 3
                self.P, self.t = np.diag(variances), utime
                return True
            return False
        self.predict(utime)
        if sensor == "imu":
            self.u = reading.accel
            return True
        H = np.zeros((2, 6))
        if sensor == "range":
            self.update(np.array([reading.range]), np.eye(6)[[Z]], np.array([[c.ir_var]]))
        elif sensor == "flow":
            cos, sin = math.cos(self.yaw), math.sin(self.yaw)
            H[:, X_DOT : Y_DOT + 1] = [[cos, sin], [-sin, cos]]  # R_z(ψ)ᵀ
            self.update(np.array(reading), H, np.eye(2) * c.flow_var)
        else:  # the pose's x and y: its yaw is known
            H[:, X : Y + 1] = np.eye(2)
            self.update(np.array(reading[:2]), H, np.eye(2) * c.pose_var)
        return True


def feed(f: Ukf7d, utime: int, sensor: str, reading: Any) -> bool:
    fold_in = {"imu": f.on_imu, "range": f.on_range, "flow": f.on_flow, "pose": f.on_pose}
    return bool(fold_in[sensor](utime, reading))


def test_with_the_yaw_known_and_held_the_ukf_is_a_linear_kalman_filter() -> None:
    """The yaw measured exactly (R_ψ and P_ψψ of 1e-12, q_ψ = 0) holds ψ at HEADING: the
    transition and the flow's h are then linear, and the UKF's mean and covariance are the
    linear filter's to rounding, at every one of ~730 inputs of four sensors."""
    config = Ukf7dConfig(yaw_var=0.0, pose_yaw_var=1e-12)
    f, kf = Ukf7d(config), LinearKalman6D(config, HEADING)
    compared = 0
    for utime, sensor, reading in straight_flight():
        published = feed(f, utime, sensor, reading)
        assert kf.feed(utime, sensor, reading) == published
        if not published:
            continue
        mean, cov = f.estimate()
        assert kf.x is not None
        np.testing.assert_allclose(mean[:YAW], kf.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(cov[:YAW, :YAW], kf.P, rtol=0, atol=1e-11)
        assert abs(mean[YAW] - HEADING) < 1e-9
        compared += 1
    assert compared > 700
    assert kf.x is not None and np.hypot(*kf.x[X_DOT : Y_DOT + 1]) < 0.1, "it came to rest"


def test_the_heading_is_what_turns_the_acceleration() -> None:
    """The same flight believed to head 90° further left drifts off: the yaw does enter."""
    config = Ukf7dConfig(yaw_var=0.0, pose_yaw_var=1e-12)
    f, kf = Ukf7d(config), LinearKalman6D(config, HEADING + math.pi / 2)
    for utime, sensor, reading in straight_flight():
        feed(f, utime, sensor, reading)
        kf.feed(utime, sensor, reading)
    assert kf.x is not None
    assert np.max(np.abs(f.estimate()[0][:YAW] - kf.x)) > 0.05


# -- the yaw on the circle --------------------------------------------------------------------
def started_at(yaw: float, config: Ukf7dConfig | None = None) -> Ukf7d:
    f = Ukf7d(config)
    f.on_pose(0, (0.0, 0.0, yaw))
    f.on_range(1_000, RangeReading(0.4, vertical=True))
    return f


def test_a_yaw_measured_across_the_wrap_moves_the_estimate_the_short_way() -> None:
    """Turning left through ±π, each pose 0.02 rad on: the estimate follows by small steps,
    stays in [-π, π), and its σ stays that of a well-measured yaw (an innovation taken as
    -2π + 0.02 would throw it to the other side and blow P up)."""
    f = started_at(3.08)
    yaws = [wrap_angle(3.08 + 0.02 * k) for k in range(1, 10)]
    assert min(yaws) < 0 < max(yaws), "the readings do cross the wrap"
    previous = 3.08
    for k, yaw in enumerate(yaws, start=1):
        f.on_pose(1_000 + k * 10_000, (0.0, 0.0, yaw))
        mean, cov = f.estimate()
        assert -math.pi <= mean[YAW] < math.pi
        assert abs(wrap_angle(mean[YAW] - previous)) < 0.03
        assert abs(wrap_angle(mean[YAW] - yaw)) < 0.04  # a lag behind the turn, not 2π
        assert cov[YAW, YAW] < 2 * Ukf7dConfig().pose_yaw_var
        previous = float(mean[YAW])


def test_the_hooks_take_angles_on_the_circle() -> None:
    """The unscented mean of sigma points straddling ±π is near π, not 0; residuals wrap."""
    sigmas = np.zeros((3, 7))
    sigmas[:, YAW] = [math.pi - 0.01, -math.pi + 0.03, math.pi - 0.05]
    weights = np.array([-1.0, 1.5, 0.5])  # one negative, as Merwe's central weight is
    # taken on the line, the same points and weights would make -2π + 0.03, that is 0.03
    assert ukf7d_model.state_mean(sigmas, weights)[YAW] == pytest.approx(-math.pi + 0.03)
    assert ukf7d_model.state_residual(sigmas[1], sigmas[0])[YAW] == pytest.approx(0.04)
    across = ukf7d_model.pose_residual(np.array([0, 0, -3.1]), np.array([0, 0, 3.1]))
    assert across[2] == pytest.approx(2 * math.pi - 6.2)
    wrapped = ukf7d_model.state_add(sigmas[0], np.eye(7)[YAW] * 0.02)
    assert wrapped[YAW] == pytest.approx(-math.pi + 0.01)


def test_a_slant_range_is_the_height_over_the_tilt() -> None:
    """A range of frame range_sensor is z / (cos φ cos θ) of the newest IMU's attitude; a
    range_vertical one is the height itself."""
    tilted = ImuReading(np.zeros(3), math.cos(0.3) * math.cos(0.2))
    for vertical, expected in ((True, 0.5), (False, 0.5 * tilted.tilt_cos)):
        f = Ukf7d()
        f.on_imu(0, tilted)
        f.on_range(1_000, RangeReading(0.5, vertical))
        assert f.estimate()[0][Z] == pytest.approx(expected)
        for k in range(200):  # the same reading again and again: z settles at what h says
            f.on_range(2_000 + k * 20_000, RangeReading(0.5, vertical))
        assert f.estimate()[0][Z] == pytest.approx(expected, abs=1e-3)


# -- the service: bad input and header times --------------------------------------------------
def imu(utime: int, seq: int, accel: float = 0.0, q: list[float] | None = None) -> tuple:
    msg = imu_t()
    msg.header.utime, msg.header.seq = utime, seq
    msg.orientation = list(quaternion_from_euler(0.0, 0.0, 0.4)) if q is None else q
    msg.linear_acceleration = [accel, 0.0, 0.0]
    return utime, KEYS.imu, encode(msg)


def rng(utime: int, seq: int, z: float = 0.4) -> tuple:
    msg = range_t()
    msg.header.utime, msg.header.seq, msg.header.frame_id = utime, seq, "range_vertical"
    msg.range, msg.min_range, msg.max_range = z, 0.0, 3.0
    return utime, KEYS.range, encode(msg)


def flow(utime: int, seq: int, vx: float = 0.0, quality: int = 200) -> tuple:
    msg = flow_t()
    msg.header.utime, msg.header.seq = utime, seq
    msg.vx, msg.vy, msg.quality = vx, 0.0, quality
    return utime, KEYS.flow, encode(msg)


def pose(utime: int, seq: int, x: float = 0.0, valid: bool = True) -> tuple:
    msg = camera_pose_t()
    msg.header.utime, msg.header.seq = utime, seq
    msg.x, msg.y, msg.yaw, msg.valid = x, 0.0, 0.4, valid
    return utime, KEYS.camera_pose, encode(msg)


def steady(start: int, count: int) -> list[tuple]:
    """Every 20 ms from ``start``: a pose, a range, an IMU reading and a flow, 5 ms apart."""
    out = []
    for i in range(count):
        t, seq = start + i * 20_000, start // 20_000 + i
        out += [pose(t, seq), rng(t + 5_000, seq), imu(t + 10_000, seq), flow(t + 15_000, seq)]
    return out


def run(events: list[tuple]) -> ReplayNode:
    node = ReplayNode(events, drone=DRONE)
    ukf7d.build(node, Ukf7dConfig())
    node.spin()
    return node


def states(node: ReplayNode) -> list[state_t]:
    return [decode(o.payload, state_t) for o in node.outputs_on(KEYS.state("ukf7d"))]


def assert_sound(msgs: list[state_t]) -> None:
    for s in msgs:
        assert s.n == 7 and len(s.mean) == 7 and all(map(math.isfinite, s.mean))
        cov = np.asarray(s.covariance)
        assert cov.shape == (7, 7) and np.all(np.isfinite(cov))
        np.testing.assert_allclose(cov, cov.T, atol=1e-15)
        assert np.min(np.linalg.eigvalsh(cov)) > 0


def test_non_finite_and_implausible_readings_never_reach_the_filter(
    caplog: pytest.LogCaptureFixture,
) -> None:
    nan, inf = math.nan, math.inf
    bad = [
        flow(210_000, 900, vx=nan),
        pose(211_000, 900, x=inf),
        imu(212_000, 900, accel=nan),
        rng(213_000, 900, z=nan),
        imu(214_000, 901, q=[0.0, 0.0, 0.0, 0.0]),  # no rotation
        imu(215_000, 902, q=[nan, 0.0, 0.0, 1.0]),
        flow(216_000, 901, vx=1e6),
        pose(217_000, 901, x=1e9),
        imu(218_000, 903, accel=1e300),
    ]
    skipped = [flow(219_000, 902, vx=5.0, quality=0), pose(219_500, 902, x=5.0, valid=False)]
    node = run([*steady(0, 10), *bad, *skipped, *steady(220_000, 10)])
    published = states(node)
    assert_sound(published)
    for phrase in (
        "non-finite flow",
        "non-finite camera pose",
        "non-finite acceleration",
        "non-finite range",
        "not a rotation",  # (and a NaN quaternion, under the same rate-limited line)
        "beyond 50 m/s",
        "of the map's origin",
        "saturated acceleration",
    ):
        assert phrase in caplog.text
    assert "filter failed" not in caplog.text and "non-finite estimate" not in caplog.text
    assert len(published) == 4 * 20 - 1  # every valid reading once started (at the first range)
    assert all(abs(s.mean[X]) < 0.05 for s in published), "a flow of quality 0 or an invalid pose"


def test_header_times_going_back_are_clamped_or_start_the_filter_over(
    caplog: pytest.LogCaptureFixture,
) -> None:
    stale = flow(150_000, 777)  # stamped 40 ms before the estimate it is heard after
    events = [*steady(0, 10), (195_000, stale[1], stale[2]), *steady(200_000, 5)]
    node = run(events)
    assert "went back 45.0 ms: dt clamped to 0" in caplog.text
    utimes = [s.header.utime for s in states(node)]
    assert utimes == sorted(utimes), "an estimate never moves back in time"

    caplog.clear()
    restarted = [(2_400_000 + u, k, p) for u, k, p in steady(0, 5)]  # the sensor clock from 0
    node = run([*steady(2_000_000, 15), *restarted])
    assert "jumped back 2.295 s" in caplog.text and "starting over" in caplog.text
    assert_sound(states(node))
    again = states(node)[-19:]  # after the start over: from its first range on
    assert again[0].header.utime == 5_000 and again[0].mean[X_DOT] == 0.0
    assert states(node)[-20].header.utime == 2_295_000


def test_the_service_on_a_replay_publishes_7d_states_for_every_input() -> None:
    events = simulated_events(simulator.SimConfig("square", 4.0, seed=3), DRONE)
    node, collector = replay_events(events, ["ukf7d"], EstimatorConfigs())
    published = states(node)
    assert_sound(published)
    assert {s.estimator for s in published} == {"ukf7d"}
    inputs = [
        u
        for u, k, p in events
        if k in (KEYS.imu, KEYS.range)
        or (k == KEYS.flow and decode(p, flow_t).quality > 0)
        or (k == KEYS.camera_pose and decode(p, camera_pose_t).valid)
    ]
    first = next(u for u, k, _ in events if k == KEYS.range)
    assert [s.header.utime for s in published] == [u for u in inputs if u >= first]
    # the altitude analytics read z (mean[2]) of it, as of any 7-D state
    assert collector.summary()["estimators"]["ukf7d"]["rmse"] < 0.02


def test_pidrone_replay_summarises_each_state_and_the_nees(tmp_path: Path) -> None:
    log, out = tmp_path / "square.lcmlog", tmp_path / "summary.json"
    with EventLogWriter(log) as writer:
        for event in simulated_events(simulator.SimConfig("square", 5.0, seed=1), DRONE):
            writer.write(*event)
    assert cli.main(["replay", str(log), "--estimators", "ukf7d", "--summary", str(out)]) == 0
    row = json.loads(out.read_text())["states_7d"]["ukf7d"]
    assert set(row["rmse"]) == set(row["coverage_1sigma"]) == set(STATE_7D)
    assert row["count"] > 500 and row["rmse"]["z"] < 0.02 and row["rmse"]["yaw"] < 0.3
    assert all(0 < share <= 1 for share in row["coverage_1sigma"].values())
    nees = row["nees"]
    assert nees["dof"] == 7 and nees["band_95"] == pytest.approx([1.6899, 16.0128], abs=1e-4)
    assert nees["count"] == row["count"] and nees["mean"] > 0 and 0 < nees["inside_band"] <= 1

    plain = tmp_path / "plain.json"
    assert cli.main(["replay", str(log), "--summary", str(plain)]) == 0
    assert "states_7d" not in json.loads(plain.read_text()), "a 2-D replay's summary as before"
    assert cli.main(["replay", str(log), "--estimators", "ukf7d", "--flow-var", "0"]) == 2


def test_the_scores_of_a_7d_estimate() -> None:
    """Errors against an interpolated truth (the yaw the short way round), coverage per state,
    and the NEES eᵀ P⁻¹ e, on numbers worked by hand."""
    truth = analytics7d.Truth7dTrack()
    truth.add(0, np.array([0, 0, 0.4, 0, 0, 0, 3.1]))
    truth.add(100, np.array([1, 0, 0.4, 0, 0, 0, -3.1]))
    track = analytics7d.Track7d()
    for utime, x, yaw in ((50, 0.6, math.pi), (100, 1.0, -3.0), (200, 0.0, 0.0)):
        msg = state_t()
        msg.header.utime, msg.n = utime, 7
        msg.mean = [x, 0.0, 0.4, 0.0, 0.0, 0.0, yaw]
        msg.covariance = np.diag([0.01] * 6 + [0.04]).tolist()
        track.add(msg)
    row = analytics7d.score_7d(track, truth)
    assert row["count"] == 2  # the third is past the truth's end
    assert row["rmse"]["x"] == pytest.approx(math.sqrt((0.1**2 + 0) / 2))
    assert row["rmse"]["yaw"] == pytest.approx(math.sqrt((0**2 + 0.1**2) / 2), abs=1e-9)
    assert row["coverage_1sigma"]["x"] == 1.0 and row["coverage_1sigma"]["yaw"] == 1.0
    assert row["nees"]["mean"] == pytest.approx((0.1**2 / 0.01 + 0.1**2 / 0.04) / 2)
    assert row["nees"]["inside_band"] == 0.0  # both far below 1.69: σ too large for the errors


# -- consistency on the simulator's planar flights --------------------------------------------
@pytest.mark.parametrize(
    ("profile", "config"),
    # drift holds its heading: a held yaw needs little q_ψ (the default lets it turn as far as
    # the square's corners); a spin needs the gyro
    [
        pytest.param(
            "drift", Ukf7dConfig(yaw_var=ukf7d.GYRO_YAW_VAR), id="drift", marks=pytest.mark.heavy
        ),
        pytest.param("yaw-spin", Ukf7dConfig(yaw_from_gyro=True), id="yaw-spin-gyro"),
    ],
)
def test_sigma_is_honest_on_a_planar_flight(profile: str, config: Ukf7dConfig) -> None:
    """30 s of a flight in the plane: about 68 % of each state's errors inside ±1σ, the NEES
    near its mean of 7 and about 95 % of the steps inside χ²(7)'s 95 % band."""
    events = simulated_events(simulator.SimConfig(profile, 30.0, seed=0), DRONE)
    node, _ = replay_events(events, ["ukf7d"], EstimatorConfigs(ukf7d=config))
    row = analytics7d.replay_summary(events, node.outputs)["states_7d"]["ukf7d"]
    assert row["count"] > 3000
    coverage = row["coverage_1sigma"]
    assert all(0.5 <= share <= 0.9 for share in coverage.values()), coverage
    assert 0.6 <= np.mean(list(coverage.values())) <= 0.78, coverage
    assert 5.0 <= row["nees"]["mean"] <= 9.0 and row["nees"]["inside_band"] >= 0.9, row["nees"]


def test_pidrone_up_refuses_a_ukf7d_noise_before_it_starts_anything(
    caplog: pytest.LogCaptureFixture,
) -> None:
    argv = ["up", "--others", "simulator", "ukf7d", "--set", "ukf7d.flow_var=0", "--drone", DRONE]
    assert cli.main(argv) == 2
    assert "ukf7d: --flow-var must be positive and finite, got 0.0" in caplog.text
    assert "started" not in caplog.text


def test_on_a_flight_in_height_only_its_vertical_channel_is_ukf2d() -> None:
    """Level, with no flow and no pose, z and ż of ukf7d are ukf2d's (the same R, q and
    inputs): the vertical channel is the 2-D model, coupled to nothing else."""
    events = simulated_events(simulator.SimConfig("up-down", 5.0, seed=2), DRONE)
    node, _ = replay_events(events, ["ukf2d", "ukf7d"], EstimatorConfigs())
    two = [decode(o.payload, state_t) for o in node.outputs_on(KEYS.state("ukf2d"))]
    seven = states(node)
    assert len(seven) == len(two) > 400
    for a, b in zip(two, seven, strict=True):
        assert a.header.utime == b.header.utime
        np.testing.assert_allclose(a.mean, [b.mean[Z], b.mean[Z_DOT]], rtol=0, atol=1e-12)
        block = np.asarray(b.covariance)[np.ix_([Z, Z_DOT], [Z, Z_DOT])]
        np.testing.assert_allclose(a.covariance, block, rtol=0, atol=1e-12)
