"""Sensor readings a test publishes itself, stamped on its own sensor clock and paced in real
time."""

from __future__ import annotations

import random
import time
from collections.abc import Callable

from pidrone.interfaces import Keys, encode, imu_t, range_t
from tests.support.bus import Bus

STEP_US = 20_000  # the test's sensor clock: one IMU and one range reading every 20 ms
ALTITUDE_M = 0.5


class Feed:
    """Publishes readings stamped on the test's own sensor clock, paced in real time."""

    def __init__(self, bus: Bus, keys: Keys, rng: random.Random) -> None:
        self.bus = bus
        self.keys = keys
        self.rng = rng
        self.utime = time.time_ns() // 1000
        self.seq = {"range": 0, "imu": 0}
        self.published: list[tuple[str, bytes]] = []  # (key, payload) of every put, in order

    def range_msg(self, utime: int, value: float | None = None) -> range_t:
        msg = range_t()
        msg.header.utime = utime
        msg.header.seq = self._next("range")
        msg.header.frame_id = "range_sensor"
        msg.range = ALTITUDE_M + self.rng.gauss(0.0, 0.01) if value is None else value
        msg.min_range, msg.max_range = 0.0, 3.0
        return msg

    def imu_msg(self, utime: int, accel_z: float | None = None) -> imu_t:
        msg = imu_t()
        msg.header.utime = utime
        msg.header.seq = self._next("imu")
        msg.header.frame_id = "body_z_up"
        msg.orientation = [1.0, 0.0, 0.0, 0.0]
        msg.angular_velocity = [0.0, 0.0, 0.0]
        accel = self.rng.gauss(0.0, 0.05) if accel_z is None else accel_z
        msg.linear_acceleration = [0.0, 0.0, accel]
        return msg

    def _next(self, stream: str) -> int:
        self.seq[stream] += 1
        return self.seq[stream]

    def put(self, msg: range_t | imu_t) -> None:
        key = self.keys.range if isinstance(msg, range_t) else self.keys.imu
        payload = encode(msg)
        self.bus.put(key, payload)
        self.published.append((key, payload))

    def steps(self, count: int, with_range: bool = True) -> None:
        """``count`` steps of good readings (IMU only when ``with_range`` is False)."""
        for _ in range(count):
            self.utime += STEP_US
            self.put(self.imu_msg(self.utime))
            if with_range:
                self.put(self.range_msg(self.utime + STEP_US // 4))
            time.sleep(STEP_US / 1e6)

    def until(self, condition: Callable[[], bool], timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, "no estimates: services not reached"
            self.steps(5)
