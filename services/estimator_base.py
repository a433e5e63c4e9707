"""What every altitude estimator service shares: input checks, header-time bookkeeping, locking
and publishing a ``state_t`` that is never NaN.

An estimator subclass only says what to do with a valid range or IMU reading at a given header
time; this base decides what counts as valid and logs one clear line for everything it refuses:

* non-finite readings (NaN, inf), ranges outside the sensor's [min_range, max_range] or beyond
  any downward range sensor (``MAX_RANGE_M``), and accelerations beyond an IMU's full scale
  (``MAX_ACCEL``): such a value is a broken sensor or a hostile peer, and one of them would
  overflow the filter's sigma points;
* a repeat of the previous message of the same sensor (same header time and sequence number);
* header time going backwards: by a little (reordering) the step is clamped to dt = 0; by more
  than ``RESTART_BACKWARDS_S`` the sensor clock was restarted and the filter starts over;
* a silence longer than ``MAX_GAP_S`` on every input: the filter starts over at the next range.
"""

from __future__ import annotations

import math
import threading
from abc import ABC, abstractmethod

import numpy as np

from pidrone.interfaces import Node, imu_t, range_t, state_t

RESTART_BACKWARDS_S = 1.0
MAX_GAP_S = 2.0
MAX_RANGE_M = 100.0  # beyond the longest-range lidar a drone carries
MAX_ACCEL = 16 * 9.80665  # m/s²: the largest full scale of common MEMS accelerometers (±16 g)


def make_state(utime: int, seq: int, estimator: str, mean: np.ndarray, cov: np.ndarray) -> state_t:
    """A ``state_t`` of an n-D estimate; ``cov`` must be (n, n)."""
    msg = state_t()
    msg.header.utime = int(utime)
    msg.header.seq = int(seq) & 0x7FFFFFFF
    msg.header.frame_id = "world_z_up"
    msg.estimator = estimator
    msg.n = len(mean)
    msg.mean = np.asarray(mean, dtype=float).ravel().tolist()
    msg.covariance = np.asarray(cov, dtype=float).reshape(msg.n, msg.n).tolist()
    return msg


def state_is_finite(msg: state_t) -> bool:
    """No NaN or inf anywhere in the mean or the covariance."""
    return all(map(math.isfinite, msg.mean)) and all(
        math.isfinite(v) for row in msg.covariance for v in row
    )


class AltitudeEstimator(ABC):
    """The filter itself, free of any transport: times are header times in microseconds."""

    @property
    @abstractmethod
    def initialized(self) -> bool: ...

    @abstractmethod
    def reset(self) -> None: ...

    @abstractmethod
    def on_range(self, utime: int, z: float) -> bool:
        """Fold in a range reading (m). Return True when there is a new estimate to publish."""

    @abstractmethod
    def on_imu(self, utime: int, accel_z: float) -> bool:
        """Fold in a vertical acceleration (m/s², gravity removed). True to publish."""

    @abstractmethod
    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """(mean, covariance) now; they may be the filter's own arrays: never modify them."""

    @property
    @abstractmethod
    def last_utime(self) -> int | None:
        """Header time of the current estimate, None before initialisation."""


class _SensorTrack:
    """Last header seen on one sensor, to spot repeats."""

    def __init__(self) -> None:
        self.utime: int | None = None
        self.seq: int | None = None

    def is_repeat(self, utime: int, seq: int) -> bool:
        repeat = utime == self.utime and seq == self.seq
        self.utime, self.seq = utime, seq
        return repeat


class EstimatorService:
    """Runs an ``AltitudeEstimator`` over a Node: range and IMU in, ``state_t`` out."""

    def __init__(
        self,
        node: Node,
        estimator_name: str,
        estimator: AltitudeEstimator,
        use_imu: bool = True,
    ) -> None:
        self.node = node
        self.name = estimator_name
        self.filter = estimator
        self.log = node.log
        self._lock = threading.Lock()
        self._seq = 0
        self._ranges = _SensorTrack()
        self._imus = _SensorTrack()
        self.published = 0
        self.pub = node.publisher(node.keys.state(estimator_name), state_t)
        node.subscribe(node.keys.range, range_t, self._on_range_msg)
        if use_imu:
            node.subscribe(node.keys.imu, imu_t, self._on_imu_msg)

    def run(self) -> None:
        """Driven by callbacks: serve them until the node is told to stop."""
        self.node.spin()

    # -- message handlers (Zenoh threads) ----------------------------------------------------
    def _on_range_msg(self, msg: range_t) -> None:
        key = self.node.keys.range
        if not math.isfinite(msg.range):  # header times are LCM int64: always finite
            self.node.warn.warning(
                f"nan:{key}", f"ignored a non-finite range on {key!r}: {msg.range}"
            )
            return
        if not msg.min_range <= msg.range <= min(msg.max_range, MAX_RANGE_M):
            self.node.warn.warning(
                f"oor:{key}",
                f"ignored an out-of-range reading on {key!r}: {msg.range:.3f} m outside "
                f"[{msg.min_range:.3f}, {msg.max_range:.3f}]",
            )
            return
        self._handle("range", key, msg.header.utime, msg.header.seq, float(msg.range))

    def _on_imu_msg(self, msg: imu_t) -> None:
        key = self.node.keys.imu
        accel_z = msg.linear_acceleration[2]
        if not math.isfinite(accel_z):
            self.node.warn.warning(f"nan:{key}", f"ignored a non-finite acceleration on {key!r}")
            return
        if abs(accel_z) > MAX_ACCEL:
            self.node.warn.warning(
                f"sat:{key}",
                f"ignored a saturated acceleration on {key!r}: {accel_z:.4g} m/s² beyond ±16 g",
            )
            return
        self._handle("imu", key, msg.header.utime, msg.header.seq, float(accel_z))

    def _handle(self, sensor: str, key: str, utime: int, seq: int, value: float) -> None:
        track = self._ranges if sensor == "range" else self._imus
        with self._lock:
            if track.is_repeat(utime, seq):
                self.node.warn.warning(
                    f"dup:{key}", f"dropped a repeated message on {key!r} (seq {seq})"
                )
                return
            utime = self._check_time(key, utime)
            try:
                publish = (self.filter.on_range if sensor == "range" else self.filter.on_imu)(
                    utime, value
                )
            except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
                self.log.error(
                    "%s filter failed (%s): starting over at the next range", self.name, exc
                )
                self.filter.reset()
                return
            if publish:
                self._publish()

    def _check_time(self, key: str, utime: int) -> int:
        """Return the header time to use, restarting the filter on clock jumps."""
        last = self.filter.last_utime
        if last is None:
            return utime
        dt = (utime - last) / 1e6
        if dt < -RESTART_BACKWARDS_S:
            self.log.warning(
                "header time on %r jumped back %.3f s (sensor clock restarted?): starting over",
                key,
                -dt,
            )
            self.filter.reset()
        elif dt < 0:
            self.node.warn.warning(
                f"back:{key}",
                f"header time on {key!r} went back {-dt * 1e3:.1f} ms: dt clamped to 0",
            )
            return last
        elif dt > MAX_GAP_S:
            self.log.warning("no input for %.2f s before %r: starting over", dt, key)
            self.filter.reset()
        return utime

    def _publish(self) -> None:
        utime = self.filter.last_utime
        if utime is None:
            return
        msg = make_state(utime, self._seq, self.name, *self.filter.estimate())
        if not state_is_finite(msg):
            self.log.error(
                "%s produced a non-finite estimate: not published; starting over", self.name
            )
            self.filter.reset()
            return
        self.pub.publish(msg)
        self._seq += 1
        self.published += 1
