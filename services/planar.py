"""The simulator's flight in the plane: x, y and yaw of the planar profiles, and the attitude a
multirotor takes to fly them (``course_docs/ukf7d.md`` shows them).

    square        a 1 m square flown nose first: 2 s at rest at the origin, then each side in
                  3 s (minimum jerk, from rest to rest) and a 90° left turn in 1.5 s at its end
                  corner; a lap every 18 s, counter-clockwise through (0,0) (1,0) (1,1) (0,1)
    figure-eight  x = 1 m · sin(ωτ), y = 0.5 m · sin(2ωτ), a loop every 16 s, the nose along +x
                  throughout; τ eases in over the first 3 s, so it starts from rest
    yaw-spin      on the spot at the origin, turning left at 45°/s, reached in 2 s (eased in)
    drift         a drone with no position hold: x, y and yaw wander by seeded sums of slow
                  sinusoids (periods of 15 to 40 s, a few centimetres a second), from the origin

The altitude of every planar profile is the hover's (0.4 m and its seeded drift: the
simulator's ``Trajectory``). Every move is smooth, so a value, its rate and its second
derivative are exact at any time (``Axis``), as the 2-D profiles' are. Yaw is unwrapped here
(it grows without bound in ``yaw-spin``); what the sensors and the truth publish is wrapped.

**Attitude.** A multirotor's thrust is along its body z axis, so to accelerate by ``a`` (world
frame, gravity removed) it tilts that axis along ``(a_x, a_y, g + a_z)``. With its yaw ψ and
the horizontal acceleration in the level frame, ``(a_f, a_l) = R_z(ψ)ᵀ (a_x, a_y)``::

    pitch = atan2(a_f, g + a_z)        roll = atan2(-a_l, √(a_f² + (g + a_z)²))

(Z-Y-X angles, ``pidrone.interfaces.frames``): 0.64 m/s², the square's largest, is a tilt of
3.7°.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from pidrone.interfaces.frames import world_to_level

GRAVITY = 9.80665  # m/s²
Axis = tuple[float, float, float]  # a value, its rate and its second derivative
REST: Axis = (0.0, 0.0, 0.0)

SQUARE_SIDE_M = 1.0
SQUARE_START_S = 2.0
SQUARE_LEG_S = 3.0
SQUARE_TURN_S = 1.5
SQUARE_CORNERS = ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0))
EIGHT_X_M, EIGHT_Y_M, EIGHT_PERIOD_S, EIGHT_EASE_S = 1.0, 0.5, 16.0, 3.0
SPIN_RATE = math.pi / 4  # rad/s
SPIN_EASE_S = 2.0


class PlanarMotion(NamedTuple):
    """Where the drone is in the plane at one time: x and y (m, world), yaw (rad, unwrapped)."""

    x: Axis
    y: Axis
    yaw: Axis


PlanarProfile = Callable[[float], PlanarMotion]
AT_REST = PlanarMotion(REST, REST, REST)


def min_jerk(t: float, t0: float, duration: float, z0: float, z1: float) -> Axis:
    """Minimum-jerk move from z0 to z1 over [t0, t0 + duration], at rest at both ends."""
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


def eased_time(t: float, ease: float) -> Axis:
    """A clock τ(t) whose rate goes from 0 to 1 over [0, ease] by minimum jerk, then stays 1:
    (τ, dτ/dt, d²τ/dt²). A periodic motion of τ starts from rest and runs at its own pace
    after ``ease`` seconds."""
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    if t >= ease:
        return t - ease / 2, 1.0, 0.0
    u = t / ease
    rate = 10 * u**3 - 15 * u**4 + 6 * u**5
    return ease * (2.5 * u**4 - 3 * u**5 + u**6), rate, (30 * u**2 - 60 * u**3 + 30 * u**4) / ease


def _on_eased_clock(f: Axis, clock: Axis) -> Axis:
    """(f, df/dτ, d²f/dτ²) at τ(t), turned into derivatives in t by the chain rule."""
    value, d1, d2 = f
    _, rate, accel = clock
    return value, d1 * rate, d2 * rate * rate + d1 * accel


def _sine(amplitude: float, omega: float, tau: float) -> Axis:
    """amplitude · sin(ω τ) with its first two derivatives in τ."""
    s, c = math.sin(omega * tau), math.cos(omega * tau)
    return amplitude * s, amplitude * omega * c, -amplitude * omega * omega * s


def square(t: float) -> PlanarMotion:
    if t < SQUARE_START_S:
        return AT_REST
    legs, into = divmod(t - SQUARE_START_S, SQUARE_LEG_S + SQUARE_TURN_S)
    leg = int(legs)
    (x0, y0), (x1, y1) = SQUARE_CORNERS[leg % 4], SQUARE_CORNERS[(leg + 1) % 4]
    heading = leg * math.pi / 2  # along the side being flown: unwrapped, a turn a side
    x0, y0, x1, y1 = (SQUARE_SIDE_M * v for v in (x0, y0, x1, y1))
    if into < SQUARE_LEG_S:
        x, y = min_jerk(into, 0.0, SQUARE_LEG_S, x0, x1), min_jerk(into, 0.0, SQUARE_LEG_S, y0, y1)
        return PlanarMotion(x, y, (heading, 0.0, 0.0))
    turn = min_jerk(into, SQUARE_LEG_S, SQUARE_TURN_S, heading, heading + math.pi / 2)
    return PlanarMotion((x1, 0.0, 0.0), (y1, 0.0, 0.0), turn)


def figure_eight(t: float) -> PlanarMotion:
    clock = eased_time(t, EIGHT_EASE_S)
    omega = 2 * math.pi / EIGHT_PERIOD_S
    x = _on_eased_clock(_sine(EIGHT_X_M, omega, clock[0]), clock)
    y = _on_eased_clock(_sine(EIGHT_Y_M, 2 * omega, clock[0]), clock)
    return PlanarMotion(x, y, REST)


def yaw_spin(t: float) -> PlanarMotion:
    tau, rate, accel = eased_time(t, SPIN_EASE_S)
    return PlanarMotion(REST, REST, (SPIN_RATE * tau, SPIN_RATE * rate, SPIN_RATE * accel))


class Drift:
    """The ``drift`` profile: x, y and yaw each a seeded sum of slow sinusoids, 0 at t = 0."""

    TERMS = 3

    def __init__(self, rng: np.random.Generator) -> None:
        n = self.TERMS
        self._amp = rng.uniform(0.05, 0.15, (2, n))  # m, for x and y
        self._omega = 2 * math.pi / rng.uniform(15.0, 40.0, (2, n))
        self._phase = rng.uniform(0, 2 * math.pi, (2, n))
        self._yaw_amp = rng.uniform(0.1, 0.2)  # rad
        self._yaw_omega = 2 * math.pi / rng.uniform(30.0, 60.0)

    def __call__(self, t: float) -> PlanarMotion:
        arg = self._omega * t + self._phase
        a, w = self._amp, self._omega
        value = np.sum(a * (np.sin(arg) - np.sin(self._phase)), axis=1)
        rate = np.sum(a * w * np.cos(arg), axis=1)
        accel = -np.sum(a * w * w * np.sin(arg), axis=1)
        x = (float(value[0]), float(rate[0]), float(accel[0]))
        y = (float(value[1]), float(rate[1]), float(accel[1]))
        return PlanarMotion(x, y, _sine(self._yaw_amp, self._yaw_omega, t))


PLANAR_PROFILES = ("square", "figure-eight", "yaw-spin", "drift")


def planar_profile(name: str, rng: np.random.Generator) -> PlanarProfile:
    """The motion in the plane of profile ``name``; a profile of height only stays at rest at
    the origin, heading along +x. ``rng`` seeds ``drift`` (and is drawn from by it only)."""
    if name == "square":
        return square
    if name == "figure-eight":
        return figure_eight
    if name == "yaw-spin":
        return yaw_spin
    if name == "drift":
        return Drift(rng)
    return lambda t: AT_REST


def tilt(yaw: float, accel: tuple[float, float, float]) -> tuple[float, float]:
    """(roll, pitch) in radians of a multirotor heading ``yaw`` that accelerates by ``accel``
    (m/s², world frame, gravity removed): its thrust axis along ``accel + g ẑ``."""
    forward, left, _ = world_to_level(yaw, accel)
    up = GRAVITY + accel[2]
    return math.atan2(-left, math.hypot(forward, up)), math.atan2(forward, up)


def body_rates(
    angles: tuple[float, float, float], angle_rates: tuple[float, float, float]
) -> tuple[float, float, float]:
    """The body-frame angular velocity (rad/s) of Z-Y-X angles (roll φ, pitch θ, yaw ψ) changing
    at (φ̇, θ̇, ψ̇): ω = (φ̇ − ψ̇ sin θ, θ̇ cos φ + ψ̇ sin φ cos θ, −θ̇ sin φ + ψ̇ cos φ cos θ)."""
    roll, pitch, _ = angles
    droll, dpitch, dyaw = angle_rates
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    return (
        droll - dyaw * sp,
        dpitch * cr + dyaw * sr * cp,
        -dpitch * sr + dyaw * cr * cp,
    )
