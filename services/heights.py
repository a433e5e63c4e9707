"""The simulator's motion in height: the named profiles of the 2-D flights, and the truth's
height (a profile plus a seeded drift while airborne, clamped at the floor). The planar
profiles fly at the hover's height; their motion in the plane is in :mod:`.planar`."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from pidrone.services.planar import PLANAR_PROFILES, min_jerk

if TYPE_CHECKING:
    from pidrone.services.simulator import SimConfig

Kinematics = tuple[float, float, float]  # z (m), ż (m/s), z̈ (m/s²)
STATIONARY_Z = 0.3  # propped up on the bench, as for the handout's IR variance measurement
PROFILES_2D = ("hover", "up-down", "step", "takeoff-land", "ir-dropout", "stationary")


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
    return min_jerk(t, k * period, 0.8, z0, z1)


def _takeoff_land(duration: float | None) -> Callable[[float], Kinematics]:
    total = duration if duration is not None else 30.0
    hold = max(0.5, total - 8.0)

    def profile(t: float) -> Kinematics:
        t = t % (hold + 8.0)
        if t < 2.0 + 2.5:
            return min_jerk(t, 2.0, 2.5, 0.0, 0.5)
        return min_jerk(t, 4.5 + hold, 2.5, 0.5, 0.0)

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
            # the planar flights keep the hover's height
            **dict.fromkeys(PLANAR_PROFILES, _hover),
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
