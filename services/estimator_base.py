"""What every estimator service shares: input checks, header-time bookkeeping, locking and
publishing a ``state_t`` that is never NaN.

An altitude estimator (``AltitudeEstimator``) only says what to do with a valid range or IMU
reading at a given header time; this base decides what counts as valid and logs one clear line
for everything it refuses (an estimator of more sensors, such as the 7-D UKF, is an
``Estimator`` whose service names each input with ``EstimatorService.add_input``: its readings
get the same header-time rules below, its own checks say what else is refused):

* non-finite readings (NaN, inf), ranges outside the sensor's [min_range, max_range] or more
  than ``MAX_RANGE_M`` either way (beyond any downward range sensor; below zero only a
  barometric altitude relative to its first sample goes, which ``pidrone log import`` makes),
  and accelerations beyond an IMU's full scale
  (``MAX_ACCEL``): such a value is a broken sensor or a hostile peer, and one of them would
  overflow the filter's sigma points;
* a repeat of the previous message of the same sensor (same header time and sequence number);
* header time going backwards: by a little (reordering) the step is clamped to dt = 0; by more
  than ``RESTART_BACKWARDS_S`` the sensor clock was restarted and the filter starts over;
* a silence longer than ``MAX_GAP_S`` on every input: the filter starts over at the next range;
* a reading stamped far from the sensor clock, judged against the node's clock (below).

**Clock sanity.** Before the rules on header time above, a reading's header time is compared
with the node's clock (``node.now()``: the wall clock live, the log's time in a replay) through
their difference, ``offset = stamp - now``. The offset of honest readings stays put whatever the
two clocks read: it moves by the delivery latency (milliseconds; seconds in a stalled process)
and the sensor clock's drift (ppm). A reading whose offset is more than ``MAX_CLOCK_STEP_S``
from the last accepted reading's is refused with one rate-limited line and the filter goes on
as if it had never come: one reading stamped 31 years ahead would otherwise make the filter
start over twice (the gap forward, then the jump back with the next honest reading). When
``CLOCK_CHANGE_READINGS`` readings in a row (of either sensor: the filter has one clock) are
refused and agree with each other within the bound, the sensor clock did change (a flight
controller rebooted after hours, an NTP step on one side of the link): the new clock is taken,
with one line, and the rules above apply to it (it starts the filter over). The first reading
sets the offset: a wrong first stamp is taken, and the honest ones after it are taken over after
``CLOCK_CHANGE_READINGS`` of them, with one start over.

Why not bound ``|stamp - now|`` itself: header times are the sensor's clock, which need not be
the node's. A drone without network time, a flight controller's boot clock mapped by
``imu_bridge``, a test's own clock, and every replay of a recording (its events' times are the
recorder's arrival times on the wall clock, the headers the sensor's, possibly since 1970 or
since boot) would be refused whole. The offset's steps are the same live and in replay, so a
replay refuses exactly what the live run refused, and a simulated scenario (log time = header
time, offset 0) or an honest recording never has a reading refused. Why 60 s: far beyond any
latency of a service that is still running (a stall that long has lost the readings anyway),
and small enough that a stamp a minute or more off is stopped before it costs a start over;
smaller jumps (a sensor clock restarted after 30 s) are left to the rules above.
"""

from __future__ import annotations

import math
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol, TypeVar

import numpy as np
import numpy.typing as npt

from pidrone.interfaces import Node, header_t, imu_t, range_t, state_t
from pidrone.services.innovations import Innovation, InnovationPublisher

RESTART_BACKWARDS_S = 1.0
MAX_GAP_S = 2.0
_MAX_GAP_US = round(MAX_GAP_S * 1e6)
MAX_CLOCK_STEP_S = 60.0  # a stamp this far from where the sensor clock is: refused
_MAX_CLOCK_STEP_US = round(MAX_CLOCK_STEP_S * 1e6)
CLOCK_CHANGE_READINGS = 5  # refused readings in a row that agree: the sensor clock changed
MAX_RANGE_M = 100.0  # beyond the longest-range lidar a drone carries
MAX_ACCEL = 16 * 9.80665  # m/s²: the largest full scale of common MEMS accelerometers (±16 g)


class Stamped(Protocol):
    """A message with a header (every sensor's)."""

    header: header_t


M = TypeVar("M", bound=Stamped)  # a sensor's message type
V = TypeVar("V")  # what a reading of it is to the filter


def _duration_text(seconds: float) -> str:
    """``12.5 s``, or the days or years too when it is that long."""
    if seconds >= 365.25 * 86400:
        return f"{seconds:.0f} s ({seconds / (365.25 * 86400):.1f} years)"
    if seconds >= 86400:
        return f"{seconds:.0f} s ({seconds / 86400:.1f} days)"
    return f"{seconds:.1f} s"


def make_state(
    utime: int, seq: int, estimator: str, mean: npt.ArrayLike, cov: npt.ArrayLike
) -> state_t:
    """A ``state_t`` of an n-D estimate; ``cov`` must hold n × n values."""
    msg = blank_state(estimator)
    fill_state(msg, utime, seq, np.asarray(mean, dtype=float), np.asarray(cov, dtype=float))
    return msg


def blank_state(estimator: str) -> state_t:
    """A ``state_t`` of ``estimator`` in the world frame, for ``fill_state`` to fill (its
    header time, sequence number and estimate are lcm-gen's defaults until then)."""
    msg = state_t()
    msg.header.frame_id = "world_z_up"
    msg.estimator = estimator
    return msg


def fill_state(msg: state_t, utime: int, seq: int, mean: np.ndarray, cov: np.ndarray) -> None:
    """Set the header time, sequence number and estimate of ``msg`` (the rest stays); ``mean``
    and ``cov`` are float arrays, ``cov`` of n × n values."""
    header: header_t = msg.header
    header.utime = int(utime)
    header.seq = int(seq) & 0x7FFFFFFF
    msg.n = n = len(mean)
    msg.mean = mean.ravel().tolist()
    msg.covariance = cov.reshape(n, n).tolist()


def state_is_finite(msg: state_t) -> bool:
    """No NaN or inf anywhere in the mean or the covariance."""
    return values_are_finite(msg.mean, msg.covariance)


def values_are_finite(mean: Sequence[float], covariance: Sequence[Sequence[float]]) -> bool:
    """No NaN or inf in ``mean`` nor in the rows of ``covariance``.

    A sum of finite values is finite unless it overflows, so one sum (in C) clears the usual
    case; only a sum that is not finite looks at every value."""
    if math.isfinite(sum(map(sum, covariance), sum(mean))):
        return True
    return all(map(math.isfinite, mean)) and all(
        math.isfinite(v) for row in covariance for v in row
    )


class Estimator(ABC):
    """The filter itself, free of any transport: times are header times in microseconds.

    One that says what each update folded in (``innovations`` true) hands it over once from
    :meth:`take_innovation` after the update; its service publishes it."""

    innovations: bool = False

    def take_innovation(self) -> Innovation | None:
        """The last update's innovation, once (None when there was none since)."""
        return None

    @property
    @abstractmethod
    def initialized(self) -> bool: ...

    @abstractmethod
    def reset(self) -> None: ...

    @abstractmethod
    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """(mean, covariance) now; they may be the filter's own arrays: never modify them."""

    @property
    @abstractmethod
    def last_utime(self) -> int | None:
        """Header time of the current estimate, None before initialisation."""


class AltitudeEstimator(Estimator):
    """An estimator of range and vertical acceleration: its service feeds it both itself."""

    @abstractmethod
    def on_range(self, utime: int, z: float) -> bool:
        """Fold in a range reading (m). Return True when there is a new estimate to publish."""

    @abstractmethod
    def on_imu(self, utime: int, accel_z: float) -> bool:
        """Fold in a vertical acceleration (m/s², gravity removed). True to publish."""


@dataclass(slots=True)
class _SensorTrack:
    """Last header seen on one sensor, to spot repeats (``EstimatorService._handle``)."""

    utime: int | None = None
    seq: int | None = None


class EstimatorService:
    """Runs an ``Estimator`` over a Node: its readings in, ``state_t`` out.

    An ``AltitudeEstimator`` is fed the range (and, with ``use_imu``, the IMU's vertical
    acceleration) by the service itself; any other ``Estimator`` gets what its builder names
    with :meth:`add_input`."""

    def __init__(
        self,
        node: Node,
        estimator_name: str,
        estimator: Estimator,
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
        self._range_key, self._imu_key = node.keys.range, node.keys.imu
        self._node_utime = node.now_utime
        # Clock sanity (module docstring): stamp - node clock of the last accepted reading, and
        # of the refused readings in a row that agree with each other.
        self._clock_offset: int | None = None
        self._stray_offset = 0
        self._strays = 0
        self.published = 0
        self.pub = node.publisher(node.keys.state(estimator_name), state_t)
        self.innovations = (
            InnovationPublisher(node, estimator_name) if estimator.innovations else None
        )
        if isinstance(estimator, AltitudeEstimator):
            self._fold_range, self._fold_imu = estimator.on_range, estimator.on_imu
            node.subscribe(node.keys.range, range_t, self._on_range_msg)
            if use_imu:
                node.subscribe(node.keys.imu, imu_t, self._on_imu_msg)

    def add_input(
        self,
        key: str,
        msg_type: type[M],
        read: Callable[[M], V | None],
        fold_in: Callable[[int, V], bool],
    ) -> None:
        """Feed the filter ``fold_in(header time, read(msg))`` for each ``msg_type`` on ``key``,
        under the header-time rules of the module docstring (repeats, steps back, gaps, clock
        sanity) as the range and IMU of an altitude estimator are. ``read`` is the reading's
        own check: it returns what the filter takes, or None for a reading to drop (after
        logging why, rate-limited: ``node.warn``); ``msg_type`` must have a ``header``."""
        track = _SensorTrack()

        def on_msg(msg: M) -> None:
            value = read(msg)
            if value is not None:
                self._handle(track, fold_in, key, msg.header, value)

        self.node.subscribe(key, msg_type, on_msg)

    def run(self) -> None:
        """Driven by callbacks: serve them until the node is told to stop."""
        self.node.spin()

    # -- message handlers (Zenoh threads) ----------------------------------------------------
    def _on_range_msg(self, msg: range_t) -> None:
        if self.range_ok(msg):
            value = float(msg.range)
            self._handle(self._ranges, self._fold_range, self._range_key, msg.header, value)

    def _on_imu_msg(self, msg: imu_t) -> None:
        accel_z = msg.linear_acceleration[2]
        if self.accelerations_ok((accel_z,)):
            value = float(accel_z)
            self._handle(self._imus, self._fold_imu, self._imu_key, msg.header, value)

    # -- the checks of a reading (an input of add_input may use them too) ----------------------
    def range_ok(self, msg: range_t) -> bool:
        """Whether ``msg`` is a range to fold in: finite, inside its own band and within
        ``MAX_RANGE_M``; a refused one is logged (rate-limited)."""
        key = self._range_key
        if not math.isfinite(msg.range):  # header times are LCM int64: always finite
            self.node.warn.warning(
                f"nan:{key}", f"ignored a non-finite range on {key!r}: {msg.range}"
            )
            return False
        if not max(msg.min_range, -MAX_RANGE_M) <= msg.range <= min(msg.max_range, MAX_RANGE_M):
            self.node.warn.warning(
                f"oor:{key}",
                f"ignored an out-of-range reading on {key!r}: {msg.range:.3f} m outside "
                f"[{msg.min_range:.3f}, {msg.max_range:.3f}]",
            )
            return False
        return True

    def accelerations_ok(self, values: Sequence[float]) -> bool:
        """Whether the IMU's accelerations ``values`` (m/s²) are finite and within ±16 g
        (``MAX_ACCEL``); refused ones are logged (rate-limited)."""
        key = self._imu_key
        if not all(map(math.isfinite, values)):
            self.node.warn.warning(f"nan:{key}", f"ignored a non-finite acceleration on {key!r}")
            return False
        worst = max(values, key=abs)
        if abs(worst) > MAX_ACCEL:
            self.node.warn.warning(
                f"sat:{key}",
                f"ignored a saturated acceleration on {key!r}: {worst:.4g} m/s² beyond ±16 g",
            )
            return False
        return True

    def _handle(
        self,
        track: _SensorTrack,
        fold_in: Callable[[int, V], bool],
        key: str,
        header: header_t,
        value: V,
    ) -> None:
        utime, seq = header.utime, header.seq
        with self._lock:
            repeat = utime == track.utime and seq == track.seq
            track.utime, track.seq = utime, seq
            if repeat:
                self.node.warn.warning(
                    f"dup:{key}", f"dropped a repeated message on {key!r} (seq {seq})"
                )
                return
            offset = utime - self._node_utime()
            known = self._clock_offset
            if known is None or -_MAX_CLOCK_STEP_US <= offset - known <= _MAX_CLOCK_STEP_US:
                self._clock_offset, self._strays = offset, 0
            elif not self._clock_changed(key, offset, offset - known):
                return
            last = self.filter.last_utime
            if last is not None and not 0 <= utime - last <= _MAX_GAP_US:
                utime = self._check_time(key, utime)
            try:
                publish = fold_in(utime, value)
            except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
                self.log.error(
                    "%s filter failed (%s): starting over at the next range", self.name, exc
                )
                self.filter.reset()
                return
            if publish:
                self._publish()
            update = self.filter.take_innovation()
            if update is not None and self.innovations is not None:
                self.innovations.publish(update)

    def _clock_changed(self, key: str, offset: int, step_us: int) -> bool:
        """A reading stamped ``step_us`` from where the sensor clock is (``_handle`` calls it
        when that is beyond ``MAX_CLOCK_STEP_S``): refuse it (False), or, when it is the last
        of ``CLOCK_CHANGE_READINGS`` in a row that agree, take its clock as the sensor's and
        return True."""
        if self._strays and abs(offset - self._stray_offset) <= _MAX_CLOCK_STEP_US:
            self._strays += 1
        else:
            self._stray_offset, self._strays = offset, 1
        where = f"{_duration_text(abs(step_us) / 1e6)} {'ahead of' if step_us > 0 else 'behind'}"
        if self._strays >= CLOCK_CHANGE_READINGS:
            self.log.warning(
                "%s: header times on %r have been %s the sensor clock for %d readings in a "
                "row: taking it as the sensor's new clock",
                self.name,
                key,
                where,
                self._strays,
            )
            self._clock_offset, self._strays = offset, 0
            return True
        self.node.warn.warning(
            f"clock:{self.name}:{key}",  # one line per estimator, when a replay runs several
            f"{self.name} refused a reading on {key!r} stamped {where} the sensor clock "
            f"(judged against this node's clock; the limit is {MAX_CLOCK_STEP_S:g} s): the "
            "filter goes on without it",
        )
        return False

    def _check_time(self, key: str, utime: int) -> int:
        """Return the header time to use, restarting the filter on clock jumps (``_handle``
        calls it only for a step back or a gap)."""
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
        msg = blank_state(self.name)  # a new one each time: handed over, encoded when the node will
        fill_state(msg, utime, self._seq, *self.filter.estimate())
        if not values_are_finite(msg.mean, msg.covariance):
            self.log.error(
                "%s produced a non-finite estimate: not published; starting over", self.name
            )
            self.filter.reset()
            return
        self.pub.hand_over(msg)
        self._seq += 1
        self.published += 1
