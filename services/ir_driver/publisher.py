"""From a range reading to the ``range_t`` that ``ir_driver`` publishes on
pidrone/<drone>/sensor/range: the sensor's valid band and the out-of-band value for "no valid
return", tilt compensation from the IMU's orientation, and the optional noise. Every backend's
readings (:mod:`pidrone.services.ir_driver.sources`, :mod:`pidrone.services.ir_driver.replay`)
go out here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pidrone.interfaces import Node, imu_t, range_t
from pidrone.services.hardware import vl53l0x

# What the original PiDrone ToF node (pidrone_pkg, scripts/tof_node.py) did with readings that
# have no return: nothing special. It published every reading as distance_mm / 1000 with
# min_range 0.05 and max_range 1.2 m, so "no target" went out as the chip's 8190 mm code, i.e.
# 8.19 m (its docstring quotes 8.0 for the library it used), leaving it to consumers to drop
# values outside [min_range, max_range], as ROS's Range message asks. Its --variance noise was
# added to every reading, out-of-range ones included. This driver keeps that convention (an
# out-of-band value, 8.19 m for every backend) but adds noise and tilt compensation to valid
# readings only, so nothing can turn "no return" into a plausible height.
NO_RETURN_M = vl53l0x.OUT_OF_RANGE_MM / 1000
FRAME_SENSOR = "range_sensor"  # the slant range along the sensor's axis
FRAME_VERTICAL = "range_vertical"  # tilt-compensated: height above the floor
ORIENTATION_MAX_AGE_S = 0.2


@dataclass(frozen=True)
class RangeReading:
    """One reading as a source produced it: metres, with the sensor's valid band."""

    range_m: float
    min_range: float
    max_range: float
    vertical: bool = False  # already tilt-compensated (a replayed "range_vertical" reading)

    @property
    def in_band(self) -> bool:
        return math.isfinite(self.range_m) and self.min_range <= self.range_m <= self.max_range

    def out_of_band_value(self) -> float:
        """What to publish for "no valid return": 8.19 m, or above the band if that is wider."""
        return NO_RETURN_M if self.max_range < NO_RETURN_M else self.max_range + 1.0


# -- tilt compensation and publishing --------------------------------------------------------
class TiltCompensation:
    """The latest attitude from the IMU, as the factor cos(roll)·cos(pitch).

    ``imu_t.orientation`` is a unit quaternion (w, x, y, z), body to world. The sensor looks
    along the body's -z axis, so the height is the range times the world-z component of the
    body z axis, R[2][2] = w² - x² - y² + z² = cos(roll)·cos(pitch). Freshness is judged by when
    the IMU message arrived on this node's clock, so an IMU stamped on another clock (the
    flight controller's) still works.
    """

    def __init__(self, node: Node, max_age_s: float = ORIENTATION_MAX_AGE_S) -> None:
        self.node = node
        self.max_age_s = max_age_s
        # (factor, arrival time): one tuple, replaced whole, so the reader never sees a mix.
        self._latest: tuple[float, float] | None = None
        node.subscribe(node.keys.imu, imu_t, self._on_imu)

    def _on_imu(self, msg: imu_t) -> None:
        w, x, y, z = msg.orientation
        norm2 = w * w + x * x + y * y + z * z
        if not (math.isfinite(norm2) and norm2 > 1e-6):
            self.node.warn.warning(
                "tilt:orientation",
                f"ignored an IMU orientation that is not a rotation: {list(msg.orientation)}",
            )
            return
        self._latest = ((w * w - x * x - y * y + z * z) / norm2, self.node.now())

    def factor(self, now: float) -> float | None:
        """cos(roll)·cos(pitch) if an orientation at most ``max_age_s`` old is known."""
        latest = self._latest
        if latest is None or now - latest[1] > self.max_age_s:
            return None
        return latest[0]


class RangePublisher:
    """Turns readings into ``range_t``: header, tilt compensation, noise; never NaN or inf."""

    def __init__(
        self,
        node: Node,
        tilt: TiltCompensation | None = None,
        variance_m2: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.node = node
        self.tilt = tilt
        self.variance_m2 = variance_m2
        self._noise_std = math.sqrt(variance_m2)
        self._rng = rng if rng is not None else np.random.default_rng()
        self._pub = node.publisher(node.keys.range, range_t)
        self.published = 0

    def describe(self) -> str:
        tilt = "tilt compensation auto" if self.tilt is not None else "tilt compensation off"
        # --variance is noise this driver adds, not the sensor's own variance (which
        # ir_sample_variance_calculation.py measures and the filter's R is set from)
        noise = (
            f"adding Gaussian noise of variance {self.variance_m2:g} m² (--variance)"
            if self.variance_m2 > 0
            else "no noise added (--variance 0)"
        )
        return f"{tilt}, {noise}"

    def message(self, reading: RangeReading, utime: int) -> range_t:
        msg = range_t()
        msg.header.utime = int(utime)
        msg.header.seq = self.published & 0x7FFFFFFF
        msg.min_range, msg.max_range = reading.min_range, reading.max_range
        value, frame = reading.range_m, FRAME_SENSOR
        if reading.in_band:
            valid = True
            if reading.vertical:
                frame = FRAME_VERTICAL
            elif self.tilt is not None and (factor := self.tilt.factor(utime / 1e6)) is not None:
                if factor > 0.0:
                    value, frame = value * factor, FRAME_VERTICAL
                else:  # the sensor faces away from the floor: what it sees is no height
                    value, valid = reading.out_of_band_value(), False
            if valid and self._noise_std:
                value += self._noise_std * float(self._rng.standard_normal())
        if not math.isfinite(value):
            value, frame = reading.out_of_band_value(), FRAME_SENSOR
        msg.range, msg.header.frame_id = value, frame
        return msg

    def publish(self, reading: RangeReading, utime: int) -> range_t:
        msg = self.message(reading, utime)
        self._pub.publish(msg)
        self.published += 1
        return msg
