"""The drone simulator: vertical motion, a noisy range sensor and an IMU, with ground truth.

Truth is analytic: a named motion profile plus a seeded sum of small sinusoids (the drift of a
hovering drone), so z, ż and z̈ are exact at every sensor time and the floor clamps it at z = 0.
Sensors sample it on their own jittered clocks (range ~57 Hz, IMU ~26 Hz, as the original
simulator):

    range  = clip(z + N(0, ir_var), min_range, max_range)      (absent during IR dropouts)
    a_z    = z̈ + N(0, imu_std²)                                  (gravity already removed)

Every sensor message is preceded by a ``ground_truth_t`` at the same header time.
The same generator feeds the live service (paced by the wall clock) and ``pidrone simulate``
(written straight to a log, deterministic for a seed).
"""

from __future__ import annotations

import argparse
import heapq
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Self

import numpy as np

from pidrone.interfaces import Keys, Node, Publisher, ground_truth_t, imu_t, range_t

Kinematics = tuple[float, float, float]  # z (m), ż (m/s), z̈ (m/s²)
STATIONARY_Z = 0.3  # propped up on the bench, as for the handout's IR variance measurement
PROFILES = ("hover", "up-down", "step", "takeoff-land", "ir-dropout", "stationary")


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

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ValueError(f"unknown profile {self.profile!r}; choose from {', '.join(PROFILES)}")
        if self.duration is not None and not self.duration > 0:
            raise ValueError(f"duration must be positive, got {self.duration}")
        if not self.ir_var >= 0 or not self.imu_std >= 0:
            raise ValueError("noise levels must be non-negative")
        if not (0 <= self.jitter < 1 and self.ir_hz > 0 and self.imu_hz > 0):
            raise ValueError("rates must be positive and jitter in [0, 1)")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        """The flags of ``add_arguments``; jitter, range band and dropouts keep their defaults."""
        return cls(
            profile=args.profile,
            duration=args.duration,
            seed=args.seed,
            ir_var=args.ir_var,
            imu_std=args.imu_std,
            ir_hz=args.ir_hz,
            imu_hz=args.imu_hz,
            imu=args.imu,
        )

    def dropout_windows(self) -> tuple[tuple[float, float], ...]:
        if self.dropouts or self.profile != "ir-dropout":
            return self.dropouts
        # ir-dropout: 2 s without range every 10 s, from t = 6 s.
        horizon = self.duration if self.duration is not None else 3600.0
        return tuple((t, t + 2.0) for t in np.arange(6.0, horizon, 10.0))


# -- motion profiles -------------------------------------------------------------------------
def _min_jerk(t: float, t0: float, duration: float, z0: float, z1: float) -> Kinematics:
    """Minimum-jerk move from z0 to z1 over [t0, t0 + duration]."""
    if t <= t0:
        return z0, 0.0, 0.0
    if t >= t0 + duration:
        return z1, 0.0, 0.0
    tau = (t - t0) / duration
    h = z1 - z0
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration
    dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / duration**2
    return z0 + h * s, h * ds, h * dds


def _hover(t: float) -> Kinematics:
    return 0.4, 0.0, 0.0


def _stationary(t: float) -> Kinematics:
    return STATIONARY_Z, 0.0, 0.0


def _up_down(t: float) -> Kinematics:
    w = 2 * math.pi / 6.0
    return 0.4 + 0.2 * math.sin(w * t), 0.2 * w * math.cos(w * t), -0.2 * w * w * math.sin(w * t)


def _step(t: float) -> Kinematics:
    period = 5.0
    k = math.floor(t / period)
    low, high = 0.3, 0.6
    z0, z1 = (low, high) if k % 2 else (high, low)
    if k == 0:
        return low, 0.0, 0.0
    return _min_jerk(t, k * period, 0.8, z0, z1)


def _takeoff_land(duration: float | None) -> Callable[[float], Kinematics]:
    total = duration if duration is not None else 30.0
    hold = max(0.5, total - 8.0)

    def profile(t: float) -> Kinematics:
        t = t % (hold + 8.0)
        if t < 2.0 + 2.5:
            return _min_jerk(t, 2.0, 2.5, 0.0, 0.5)
        return _min_jerk(t, 4.5 + hold, 2.5, 0.5, 0.0)

    return profile


class Trajectory:
    """Truth: the profile plus seeded drift while airborne, clamped at the floor."""

    def __init__(self, config: SimConfig, rng: np.random.Generator) -> None:
        base: dict[str, Callable[[float], Kinematics]] = {
            "hover": _hover,
            "up-down": _up_down,
            "step": _step,
            "takeoff-land": _takeoff_land(config.duration),
            "ir-dropout": _up_down,
            "stationary": _stationary,
        }
        self._base = base[config.profile]
        n = 4
        self._amp = rng.uniform(0.003, 0.008, n)
        self._omega = 2 * math.pi * rng.uniform(0.2, 1.5, n)
        self._phase = rng.uniform(0, 2 * math.pi, n)
        self._drifts = config.profile != "stationary"

    def __call__(self, t: float) -> Kinematics:
        z, zd, zdd = self._base(t)
        if self._drifts and z > 0.05:  # drift only in flight, clear of the floor
            arg = self._omega * t + self._phase
            z += float(np.sum(self._amp * np.sin(arg)))
            zd += float(np.sum(self._amp * self._omega * np.cos(arg)))
            zdd -= float(np.sum(self._amp * self._omega**2 * np.sin(arg)))
        if z <= 0.0:
            return 0.0, 0.0, 0.0
        return z, zd, zdd


# -- the event stream ------------------------------------------------------------------------
def _sample_times(hz: float, jitter: float, rng: np.random.Generator) -> Iterator[float]:
    period = 1.0 / hz
    t = rng.uniform(0, period)
    while True:
        yield t
        t += period * (1.0 + rng.uniform(-jitter, jitter))


def generate(
    config: SimConfig, keys: Keys, start_utime: int = 0
) -> Iterator[tuple[int, str, object]]:
    """Yield ``(utime, key, message)`` in time order: truth, then the sensor reading, per sample."""
    root = np.random.default_rng(config.seed)
    motion_rng, ir_clock, imu_clock, ir_noise, imu_noise = root.spawn(5)
    truth_of = Trajectory(config, motion_rng)
    dropouts = config.dropout_windows()
    streams = heapq.merge(
        ((t, "range") for t in _sample_times(config.ir_hz, config.jitter, ir_clock)),
        ((t, "imu") for t in _sample_times(config.imu_hz, config.jitter, imu_clock)),
    )
    seq = {"truth": 0, "range": 0, "imu": 0}
    ir_std = math.sqrt(config.ir_var)
    for t, sensor in streams:
        if config.duration is not None and t > config.duration:
            return
        if sensor == "imu" and not config.imu:
            continue  # its own noise stream: the range readings stay those of the same seed
        if sensor == "range" and any(a <= t < b for a, b in dropouts):
            ir_noise.normal()  # keep the noise stream aligned with the sample clock
            continue
        utime = start_utime + round(t * 1e6)
        z, zd, zdd = truth_of(t)
        truth = ground_truth_t()
        _stamp(truth, utime, seq, "truth", "world_z_up")
        truth.z, truth.z_dot, truth.z_ddot = z, zd, zdd
        yield utime, keys.truth, truth
        msg: range_t | imu_t
        if sensor == "range":
            msg = range_t()
            _stamp(msg, utime, seq, "range", "range_sensor")
            reading = z + ir_std * ir_noise.normal()
            msg.range = min(max(reading, config.min_range), config.max_range)
            msg.min_range, msg.max_range = config.min_range, config.max_range
            yield utime, keys.range, msg
        else:
            msg = imu_t()
            _stamp(msg, utime, seq, "imu", "body_z_up")
            msg.orientation = [1.0, 0.0, 0.0, 0.0]
            msg.angular_velocity = [0.0, 0.0, 0.0]
            msg.linear_acceleration = [0.0, 0.0, zdd + config.imu_std * imu_noise.normal()]
            yield utime, keys.imu, msg


def _stamp(
    msg: range_t | imu_t | ground_truth_t, utime: int, seq: dict[str, int], stream: str, frame: str
) -> None:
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
        self.publishers: dict[str, Publisher[Any]] = {
            node.keys.truth: node.publisher(node.keys.truth, ground_truth_t),
            node.keys.range: node.publisher(node.keys.range, range_t),
            node.keys.imu: node.publisher(node.keys.imu, imu_t),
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
    parser.add_argument("--profile", choices=PROFILES, default="up-down", help="motion profile")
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


config_from_args = SimConfig.from_args  # what `pidrone up` checks before it starts anything


def build(node: Node, config: SimConfig) -> SimulatorService:
    return SimulatorService(node, config)
