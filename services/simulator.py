"""The drone simulator: vertical motion (and, for the 7-D UKF, motion in the plane), a noisy
range sensor and an IMU (and the downward camera's flow and pose), with ground truth.

Truth is analytic: a named motion profile plus a seeded sum of small sinusoids (the drift of a
hovering drone), so z, ż and z̈ are exact at every sensor time and the floor clamps it at z = 0.
Sensors sample it on their own jittered clocks (range ~57 Hz, IMU ~26 Hz, as the original
simulator):

    range  = clip(z + N(0, ir_var), min_range, max_range)      (absent during IR dropouts)
    a_z    = z̈ + N(0, imu_std²)                                  (gravity already removed)

Every range and IMU message is preceded by a ``ground_truth_t`` at the same header time.
The same generator feeds the live service (paced by the wall clock) and ``pidrone simulate``
(written straight to a log, deterministic for a seed).

**In the plane** (``course_docs/ukf7d.md``). The planar profiles (``planar.PLANAR_PROFILES``:
square, figure-eight, yaw-spin, drift) fly x, y and yaw at the hover's height, tilted as the
acceleration needs (``planar.tilt``). Their IMU carries the true attitude as its orientation,
the body rates, and a_world + N(0, imu_std² I); their range is the height, as the drone's
ir_driver publishes it once tilt-compensated (frame ``range_vertical``). With the 7-D sensors
(``--sensors 7d``; ``auto``, the default, is 7d for a planar profile and 2d otherwise) come

    flow         (v_x, v_y) = R_z(ψ)ᵀ (ẋ, ẏ) of ``flow_latency`` s before its stamp
                 + N(0, flow_std² I), ~30 Hz, quality 0 (and no velocity) below 0.1 m
    camera pose  (x + N(0, pose_std²), y + N(0, pose_std²), wrap(ψ + N(0, pose_yaw_std²))),
                 ~8 Hz; a frame is missing with probability pose_missing, and published
                 valid = false (x = y = yaw = 0) with probability pose_invalid (and below 0.1 m)
    7-D truth    a ``ground_truth_7d_t`` on truth/state7d before every sensor message

Each of these streams draws from random generators spawned after the 2-D ones, and a 2-D
profile's range, IMU and truth are made as they always were: a 2-D profile's log is the same
bytes for a seed with or without the 7-D sensors, and as before they came
(``tests/unit/test_simulator_planar.py`` holds it to digests of the earlier simulator's logs).
"""

from __future__ import annotations

import argparse
import heapq
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Self

import numpy as np

from pidrone.interfaces import (
    Keys,
    Node,
    Publisher,
    camera_pose_t,
    flow_t,
    ground_truth_7d_t,
    ground_truth_t,
    imu_t,
    range_t,
)
from pidrone.interfaces.frames import quaternion_from_euler, world_to_level, wrap_angle
from pidrone.services.heights import PROFILES_2D, Kinematics, Trajectory
from pidrone.services.planar import (
    PLANAR_PROFILES,
    PlanarProfile,
    body_rates,
    planar_profile,
    tilt,
)

PROFILES = (*PROFILES_2D, *PLANAR_PROFILES)
SENSORS = ("auto", "2d", "7d")
CAMERA_MIN_Z = 0.1  # m: below it the camera sees the floor too close for flow or a map match
RATE_STEP_S = 1e-3  # the step of the central differences that give the tilt's rates


@dataclass(frozen=True)
class SimConfig:
    profile: str = "up-down"
    duration: float | None = 30.0  # seconds; None runs forever (live)
    seed: int = 0
    ir_var: float = 5e-4  # m²
    imu_std: float = 0.15  # m/s²
    ir_hz: float = 57.0
    imu_hz: float = 26.0
    jitter: float = 0.15  # each period varies uniformly by ± this fraction
    min_range: float = 0.0
    max_range: float = 3.0
    dropouts: tuple[tuple[float, float], ...] = field(default=())
    imu: bool = True  # False: no IMU at all (the handout's "stop the IMU service")
    # The 7-D UKF's sensors (course_docs/ukf7d.md): "auto" is 7d for a planar profile.
    sensors: str = "auto"
    flow_hz: float = 30.0
    flow_std: float = 0.05  # m/s, on each of v_x, v_y
    flow_latency: float = 0.05  # s between the motion a flow describes and its stamp
    pose_hz: float = 8.0
    pose_std: float = 0.03  # m, on each of x, y
    pose_yaw_std: float = 0.03  # rad
    pose_invalid: float = 0.1  # share of camera frames published with valid = false
    pose_missing: float = 0.05  # share of camera frames not published at all

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ValueError(f"unknown profile {self.profile!r}; choose from {', '.join(PROFILES)}")
        if self.duration is not None and not self.duration > 0:
            raise ValueError(f"duration must be positive, got {self.duration}")
        noises = {
            "ir_var": self.ir_var,
            "imu_std": self.imu_std,
            "flow_std": self.flow_std,
            "pose_std": self.pose_std,
            "pose_yaw_std": self.pose_yaw_std,
        }
        if bad := {k: v for k, v in noises.items() if not v >= 0}:
            raise ValueError(f"noise levels must be non-negative, got {bad}")
        rates = {
            "ir_hz": self.ir_hz,
            "imu_hz": self.imu_hz,
            "flow_hz": self.flow_hz,
            "pose_hz": self.pose_hz,
        }
        if bad := {k: v for k, v in rates.items() if not v > 0}:
            raise ValueError(f"rates must be positive, got {bad}")
        if not 0 <= self.jitter < 1:
            raise ValueError(f"jitter must be in [0, 1), got {self.jitter}")
        if self.sensors not in SENSORS:
            raise ValueError(f"unknown sensors {self.sensors!r}; choose from {', '.join(SENSORS)}")
        if not 0 <= self.flow_latency <= 1.0:
            raise ValueError(f"flow latency must be in [0, 1] s, got {self.flow_latency}")
        shares = (self.pose_invalid, self.pose_missing)
        if not (all(0 <= v <= 1 for v in shares) and sum(shares) <= 1):
            raise ValueError("camera pose dropout shares must be in [0, 1] and add up to 1 at most")

    @property
    def planar(self) -> bool:
        """A flight in the plane (x, y, yaw move), not in height only."""
        return self.profile in PLANAR_PROFILES

    @property
    def seven_d(self) -> bool:
        """Whether the flow, the camera pose and the 7-D truth are published."""
        return self.sensors == "7d" or (self.sensors == "auto" and self.planar)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        """The flags of ``add_arguments``; jitter, range band and IR dropouts keep their
        defaults."""
        return cls(
            profile=args.profile,
            duration=args.duration,
            seed=args.seed,
            ir_var=args.ir_var,
            imu_std=args.imu_std,
            ir_hz=args.ir_hz,
            imu_hz=args.imu_hz,
            imu=args.imu,
            sensors=args.sensors,
            flow_hz=args.flow_hz,
            flow_std=args.flow_std,
            flow_latency=args.flow_latency,
            pose_hz=args.pose_hz,
            pose_std=args.pose_std,
            pose_yaw_std=args.pose_yaw_std,
            pose_invalid=args.pose_invalid,
            pose_missing=args.pose_missing,
        )

    def dropout_windows(self) -> tuple[tuple[float, float], ...]:
        if self.dropouts or self.profile != "ir-dropout":
            return self.dropouts
        # ir-dropout: 2 s without range every 10 s, from t = 6 s.
        horizon = self.duration if self.duration is not None else 3600.0
        return tuple((t, t + 2.0) for t in np.arange(6.0, horizon, 10.0))


# -- the event stream ------------------------------------------------------------------------
def _sample_times(hz: float, jitter: float, rng: np.random.Generator) -> Iterator[float]:
    period = 1.0 / hz
    t = rng.uniform(0, period)
    while True:
        yield t
        t += period * (1.0 + rng.uniform(-jitter, jitter))


class FlightState(NamedTuple):
    """The whole true state at one time: world frame, z up; m, m/s, m/s², rad, rad/s."""

    x: Kinematics
    y: Kinematics
    z: Kinematics
    yaw: float  # unwrapped
    yaw_rate: float
    roll: float
    pitch: float
    body_rates: tuple[float, float, float]  # angular velocity in the body frame


class Flight:
    """Truth in three dimensions: ``Trajectory``'s height, the plane's motion of
    ``planar.planar_profile``, the tilt the acceleration takes (``planar.tilt``), and the body
    rates of that attitude (the tilt's rates by central differences of ``RATE_STEP_S``)."""

    def __init__(self, height: Trajectory, plane: PlanarProfile) -> None:
        self.height = height
        self.plane = plane

    def _tilt(self, t: float) -> tuple[float, float]:
        plane = self.plane(t)
        return tilt(plane.yaw[0], (plane.x[2], plane.y[2], self.height(t)[2]))

    def __call__(self, t: float) -> FlightState:
        z, plane = self.height(t), self.plane(t)
        yaw, yaw_rate, _ = plane.yaw
        roll, pitch = tilt(yaw, (plane.x[2], plane.y[2], z[2]))
        before, after = max(0.0, t - RATE_STEP_S), t + RATE_STEP_S
        (roll0, pitch0), (roll1, pitch1) = self._tilt(before), self._tilt(after)
        span = after - before
        rates = ((roll1 - roll0) / span, (pitch1 - pitch0) / span, yaw_rate)
        return FlightState(
            plane.x, plane.y, z, yaw, yaw_rate, roll, pitch, body_rates((roll, pitch, yaw), rates)
        )


Event = tuple[int, str, object]  # (utime, key, message)


def generate(config: SimConfig, keys: Keys, start_utime: int = 0) -> Iterator[Event]:
    """Yield ``(utime, key, message)`` in time order: truth, then the sensor reading, per sample
    (``ground_truth_t`` before a range or IMU reading, then, with the 7-D sensors, a
    ``ground_truth_7d_t`` before every reading)."""
    root = np.random.default_rng(config.seed)
    motion_rng, ir_clock, imu_clock, ir_noise, imu_noise = root.spawn(5)
    # Spawned after the 2-D streams, so that they never change what a 2-D flight draws.
    plane_rng, imu_xy_noise, flow_clock, flow_noise, pose_clock, pose_noise = root.spawn(6)
    truth_of = Trajectory(config, motion_rng)
    flight = Flight(truth_of, planar_profile(config.profile, plane_rng))
    dropouts = config.dropout_windows()
    clocks = [
        ((t, "range") for t in _sample_times(config.ir_hz, config.jitter, ir_clock)),
        ((t, "imu") for t in _sample_times(config.imu_hz, config.jitter, imu_clock)),
    ]
    if config.seven_d:
        clocks += [
            ((t, "flow") for t in _sample_times(config.flow_hz, config.jitter, flow_clock)),
            ((t, "pose") for t in _sample_times(config.pose_hz, config.jitter, pose_clock)),
        ]
    seq = dict.fromkeys(("truth", "range", "imu", "truth7d", "flow", "pose"), 0)
    ir_std = math.sqrt(config.ir_var)
    for t, sensor in heapq.merge(*clocks):
        if config.duration is not None and t > config.duration:
            return
        if sensor == "imu" and not config.imu:
            continue  # its own noise stream: the range readings stay those of the same seed
        if sensor == "range" and any(a <= t < b for a, b in dropouts):
            ir_noise.normal()  # keep the noise stream aligned with the sample clock
            continue
        utime = start_utime + round(t * 1e6)
        if sensor == "flow":
            yield from _flow_events(config, keys, flight, t, utime, seq, flow_noise)
            continue
        if sensor == "pose":
            yield from _pose_events(config, keys, flight(t), utime, seq, pose_noise)
            continue
        state = flight(t) if config.planar or config.seven_d else None
        z, zd, zdd = truth_of(t) if state is None else state.z
        truth = ground_truth_t()
        _stamp(truth, utime, seq, "truth", "world_z_up")
        truth.z, truth.z_dot, truth.z_ddot = z, zd, zdd
        yield utime, keys.truth, truth
        if config.seven_d and state is not None:
            yield utime, keys.truth_7d, _truth_7d(state, utime, seq)
        msg: range_t | imu_t
        if sensor == "range":
            msg = range_t()
            # a planar flight tilts: its range is the height, as the drone's ir_driver
            # publishes it once tilt-compensated; a flight in height only never tilts
            _stamp(msg, utime, seq, "range", "range_vertical" if config.planar else "range_sensor")
            reading = z + ir_std * ir_noise.normal()
            msg.range = min(max(reading, config.min_range), config.max_range)
            msg.min_range, msg.max_range = config.min_range, config.max_range
            yield utime, keys.range, msg
        else:
            msg = imu_t()
            _stamp(msg, utime, seq, "imu", "body_z_up")
            noise_z = config.imu_std * imu_noise.normal()
            if config.planar and state is not None:
                msg.orientation = quaternion_from_euler(state.roll, state.pitch, state.yaw).tolist()
                msg.angular_velocity = list(state.body_rates)
                noise_x, noise_y = config.imu_std * imu_xy_noise.normal(size=2)
                msg.linear_acceleration = [
                    state.x[2] + noise_x,
                    state.y[2] + noise_y,
                    zdd + noise_z,
                ]
            else:
                msg.orientation = [1.0, 0.0, 0.0, 0.0]
                msg.angular_velocity = [0.0, 0.0, 0.0]
                msg.linear_acceleration = [0.0, 0.0, zdd + noise_z]
            yield utime, keys.imu, msg


def _truth_7d(state: FlightState, utime: int, seq: dict[str, int]) -> ground_truth_7d_t:
    msg = ground_truth_7d_t()
    _stamp(msg, utime, seq, "truth7d", "world_z_up")
    (msg.x, msg.x_dot, msg.x_ddot), (msg.y, msg.y_dot, msg.y_ddot) = state.x, state.y
    msg.z, msg.z_dot, msg.z_ddot = state.z
    msg.yaw, msg.yaw_rate = wrap_angle(state.yaw), state.yaw_rate
    msg.roll, msg.pitch = state.roll, state.pitch
    return msg


def _flow_events(
    config: SimConfig,
    keys: Keys,
    flight: Flight,
    t: float,
    utime: int,
    seq: dict[str, int],
    rng: np.random.Generator,
) -> Iterator[Event]:
    """The 7-D truth at ``t`` and the flow published then: the level-frame velocity of
    ``flow_latency`` earlier, noisy; quality 0 and no velocity when the camera is too low."""
    now = flight(t)
    yield utime, keys.truth_7d, _truth_7d(now, utime, seq)
    seen = flight(max(0.0, t - config.flow_latency))
    noise = config.flow_std * rng.normal(size=2)  # drawn every time: the stream stays aligned
    quality = int(rng.integers(150, 256))
    msg = flow_t()
    _stamp(msg, utime, seq, "flow", "flow_level")
    if seen.z[0] >= CAMERA_MIN_Z:
        vx, vy = world_to_level(seen.yaw, [seen.x[1], seen.y[1]])
        msg.vx, msg.vy, msg.quality = float(vx + noise[0]), float(vy + noise[1]), quality
    yield utime, keys.flow, msg


def _pose_events(
    config: SimConfig,
    keys: Keys,
    now: FlightState,
    utime: int,
    seq: dict[str, int],
    rng: np.random.Generator,
) -> Iterator[Event]:
    """The 7-D truth and the camera's pose, noisy, invalid or missing by the config's shares."""
    draw = rng.uniform()
    noise = rng.normal(size=3)  # drawn every time: the stream stays aligned
    if draw < config.pose_missing:
        return  # a frame lost: no message at all
    yield utime, keys.truth_7d, _truth_7d(now, utime, seq)
    msg = camera_pose_t()
    _stamp(msg, utime, seq, "pose", "world_z_up")
    msg.valid = draw >= config.pose_missing + config.pose_invalid and now.z[0] >= CAMERA_MIN_Z
    if msg.valid:
        msg.x = now.x[0] + config.pose_std * float(noise[0])
        msg.y = now.y[0] + config.pose_std * float(noise[1])
        msg.yaw = wrap_angle(now.yaw + config.pose_yaw_std * float(noise[2]))
    yield utime, keys.camera_pose, msg


Stamped = range_t | imu_t | ground_truth_t | ground_truth_7d_t | flow_t | camera_pose_t


def _stamp(msg: Stamped, utime: int, seq: dict[str, int], stream: str, frame: str) -> None:
    msg.header.utime = utime
    msg.header.seq = seq[stream]
    msg.header.frame_id = frame
    seq[stream] += 1


# -- the live service ------------------------------------------------------------------------
class SimulatorService:
    """Publishes the simulated stream in real time on a Node's keys."""

    def __init__(self, node: Node, config: SimConfig) -> None:
        self.node = node
        self.config = config
        keys = node.keys
        streams: list[tuple[str, type]] = [
            (keys.truth, ground_truth_t),
            (keys.range, range_t),
            (keys.imu, imu_t),
        ]
        if config.seven_d:
            streams += [
                (keys.truth_7d, ground_truth_7d_t),
                (keys.flow, flow_t),
                (keys.camera_pose, camera_pose_t),
            ]
        self.publishers: dict[str, Publisher[Any]] = {
            key: node.publisher(key, msg_type) for key, msg_type in streams
        }
        self.published = 0

    def run(self) -> None:
        self.node.wait_for_subscribers(list(self.publishers))
        start = self.node.now()
        start_utime = round(start * 1e6)
        for utime, key, msg in generate(self.config, self.node.keys, start_utime):
            delay = start + (utime - start_utime) / 1e6 - self.node.now()
            if delay > 0 and self.node.wait(delay):
                break
            if not self.node.ok():
                break
            self.publishers[key].publish(msg)
            self.published += 1
        self.node.log.info("simulator stopped after %d messages", self.published)


def add_arguments(parser: argparse.ArgumentParser, duration_default: float | None = None) -> None:
    parser.add_argument(
        "--profile",
        choices=PROFILES,
        default="up-down",
        help="motion profile: in height only (" + ", ".join(PROFILES_2D) + "), or in the plane "
        "for the 7-D UKF (" + ", ".join(PLANAR_PROFILES) + "; course_docs/ukf7d.md)",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=duration_default,
        metavar="S",
        help="seconds of simulated flight"
        + (
            " (default: run until stopped)"
            if duration_default is None
            else f" (default {duration_default:g})"
        ),
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed (same seed, same flight)")
    parser.add_argument(
        "--ir-var",
        "--ir_var",
        type=float,
        default=SimConfig.ir_var,
        metavar="M2",
        help=f"range noise variance in m² (default {SimConfig.ir_var})",
    )
    parser.add_argument(
        "--imu-std",
        type=float,
        default=SimConfig.imu_std,
        metavar="MS2",
        help=f"IMU acceleration noise σ in m/s² (default {SimConfig.imu_std})",
    )
    parser.add_argument(
        "--ir-hz",
        type=float,
        default=SimConfig.ir_hz,
        metavar="HZ",
        help=f"mean range sensor rate (default {SimConfig.ir_hz:g}, the original simulator's)",
    )
    parser.add_argument(
        "--imu-hz",
        type=float,
        default=SimConfig.imu_hz,
        metavar="HZ",
        help=f"mean IMU rate (default {SimConfig.imu_hz:g}; a flight controller streams up to "
        "1000)",
    )
    parser.add_argument(
        "--no-imu",
        dest="imu",
        action="store_false",
        help="publish no IMU (the handout's 'stop the IMU service': the UKF without a control "
        "input); the range readings stay the same for a seed",
    )
    _add_7d_arguments(parser)


def _add_7d_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group(
        "the 7-D UKF's sensors",
        "The downward camera's optical flow (sensor/flow, flow_t) and its pose against\n"
        "the map (sensor/camera_pose, camera_pose_t), with the 7-D truth (truth/state7d);\n"
        "each noise is the R its update should use (course_docs/ukf7d.md).",
    )
    group.add_argument(
        "--sensors",
        choices=SENSORS,
        default=SimConfig.sensors,
        help="auto (the default): the 7-D sensors with a planar profile only; 7d: with any "
        "profile (a profile in height only keeps its 2-D streams byte for byte); 2d: never",
    )
    for flag, default, metavar, text in (
        ("--flow-hz", SimConfig.flow_hz, "HZ", "mean optical flow rate"),
        ("--flow-std", SimConfig.flow_std, "MS", "flow velocity noise σ in m/s, each axis"),
        ("--flow-latency", SimConfig.flow_latency, "S", "age of the motion a flow describes"),
        ("--pose-hz", SimConfig.pose_hz, "HZ", "mean camera pose rate"),
        ("--pose-std", SimConfig.pose_std, "M", "camera pose noise σ in m on x and y"),
        ("--pose-yaw-std", SimConfig.pose_yaw_std, "RAD", "camera pose yaw noise σ in rad"),
        ("--pose-invalid", SimConfig.pose_invalid, "P", "share of poses sent with valid=false"),
        ("--pose-missing", SimConfig.pose_missing, "P", "share of camera frames with no pose"),
    ):
        group.add_argument(
            flag, type=float, default=default, metavar=metavar, help=f"{text} (default {default:g})"
        )


config_from_args = SimConfig.from_args  # what `pidrone up` checks before it starts anything


def build(node: Node, config: SimConfig) -> SimulatorService:
    return SimulatorService(node, config)
