"""The reference 2D UKF: altitude and vertical velocity from IMU acceleration and a range sensor.

State and model (z up, metres, seconds from header times)::

    x = [z, ż]ᵀ                       u = a_z  (IMU vertical acceleration, gravity removed)
    x⁻ = F x + B u                    F = [[1, dt], [0, 1]],   B = [½dt², dt]ᵀ
    z_meas = H x                      H = [1, 0],              R = σ²_IR
    Q(dt) = q · [[dt⁴/4, dt³/2], [dt³/2, dt²]]     (white acceleration noise of variance q)

The model is linear, so the unscented transform is exact and this filter equals a linear Kalman
filter with the same Q and R (a test holds it to that). Predictions run on every input, with the
last IMU acceleration held over the interval since the previous input (a zero-order hold: the
acceleration that acted during that interval is the one measured at its start); a range reading
is predicted to and then fused. Q scales with dt so that a prediction over dt = 0 changes nothing
and the uncertainty grows with time, not with message count.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Self

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import Node
from pidrone.services.estimator_base import AltitudeEstimator, EstimatorService
from pidrone.services.innovations import Innovation

ESTIMATOR_NAME = "ukf2d"
DEFAULT_IR_VAR = 5e-4  # m², the simulator's default range noise
DEFAULT_ACCEL_VAR = 0.05  # (m/s²)², process noise q: calibrated for 68 % coverage on the simulator
INITIAL_VELOCITY_VAR = 0.1  # (m/s)², the drone may be moving when the filter starts
IR_THROTTLED_HZ = 25.0  # --ir-throttled: range readings fused per second at most
IMU_THROTTLED_HZ = 15.0  # --imu-throttled: IMU readings used per second at most


@dataclass(frozen=True)
class Ukf2dConfig:
    """How the ukf2d service is set up: the filter's noise levels and the handout's throttles."""

    ir_var: float = DEFAULT_IR_VAR  # m², R
    accel_var: float = DEFAULT_ACCEL_VAR  # (m/s²)², q
    ir_throttled: bool = False
    imu_throttled: bool = False
    innovations: bool = True  # each update's innovation on innovation/ukf2d

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        return cls(
            ir_var=args.ir_var,
            accel_var=args.accel_var,
            ir_throttled=args.ir_throttled,
            imu_throttled=args.imu_throttled,
            innovations=args.innovations,
        )


def transition(x: np.ndarray, dt: float, u: np.ndarray) -> np.ndarray:
    """Constant-acceleration kinematics over ``dt`` seconds.

    Parameters
    ----------
    x : (2,) array, [z (m), ż (m/s)]
    dt : seconds since the previous estimate (header time)
    u : (1,) array, vertical acceleration (m/s², z up, gravity removed)

    Returns
    -------
    (2,) array, the predicted state.

    Examples
    --------
    >>> transition(np.array([1.0, 0.5]), 2.0, np.array([0.25])).tolist()
    [2.5, 1.0]
    """
    a = float(u[0])
    return np.array([x[0] + x[1] * dt + 0.5 * a * dt * dt, x[1] + a * dt])


def measurement(x: np.ndarray) -> np.ndarray:
    """The range sensor sees the altitude: h(x) = H x with H = [1, 0]; returns shape (1,)."""
    return np.array([x[0]])


def process_noise(dt: float, accel_var: float) -> np.ndarray:
    """Discrete white-acceleration noise Q(dt) for the [z, ż] state, (2, 2)."""
    dt2 = dt * dt
    return accel_var * np.array([[dt2 * dt2 / 4.0, dt2 * dt / 2.0], [dt2 * dt / 2.0, dt2]])


class Ukf2d(AltitudeEstimator):
    """FilterPy UKF on the model above, initialised from the first range reading."""

    def __init__(
        self,
        ir_var: float = DEFAULT_IR_VAR,
        accel_var: float = DEFAULT_ACCEL_VAR,
        innovations: bool = True,
    ) -> None:
        if not ir_var > 0:
            raise ValueError(f"IR variance must be positive, got {ir_var}")
        if not accel_var >= 0:
            raise ValueError(f"acceleration variance must be non-negative, got {accel_var}")
        self.ir_var = ir_var
        self.accel_var = accel_var
        self.innovations = innovations
        points = MerweScaledSigmaPoints(n=2, alpha=0.1, beta=2.0, kappa=1.0)
        self.ukf = UnscentedKalmanFilter(
            dim_x=2, dim_z=1, dt=0.0, hx=measurement, fx=transition, points=points
        )
        self.ukf.R = np.array([[ir_var]])
        self.reset()

    def reset(self) -> None:
        self._utime: int | None = None
        self._innovation: Innovation | None = None
        self.u = np.zeros(1)
        self.ukf.x = np.zeros(2)
        self.ukf.P = np.diag([self.ir_var, INITIAL_VELOCITY_VAR])

    @property
    def initialized(self) -> bool:
        return self._utime is not None

    @property
    def last_utime(self) -> int | None:
        return self._utime

    def _predict_to(self, utime: int) -> None:
        assert self._utime is not None
        dt = max(0.0, (utime - self._utime) / 1e6)
        self.ukf.Q = process_noise(dt, self.accel_var)
        self.ukf.predict(dt=dt, u=self.u)
        self._utime = utime

    def on_imu(self, utime: int, accel_z: float) -> bool:
        if not self.initialized:
            self.u = np.array([accel_z])  # remembered for the first interval
            return False
        self._predict_to(utime)
        self.u = np.array([accel_z])
        return True

    def on_range(self, utime: int, z: float) -> bool:
        if not self.initialized:
            self.ukf.x = np.array([z, 0.0])
            self.ukf.P = np.diag([self.ir_var, INITIAL_VELOCITY_VAR])
            self._utime = utime
            return True
        self._predict_to(utime)
        if not self.innovations:
            self.ukf.update(np.array([z]))
            return True
        prior_mean, prior_covariance = self.ukf.x.copy(), self.ukf.P.copy()
        self.ukf.update(np.array([z]))
        self._innovation = Innovation(
            utime, prior_mean, prior_covariance, self.ukf.y.copy(), self.ukf.S.copy()
        )
        return True

    def take_innovation(self) -> Innovation | None:
        update, self._innovation = self._innovation, None
        return update

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        return self.ukf.x, self.ukf.P  # the filter's own arrays: the caller copies them


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_throttle_arguments(parser)
    add_vertical_noise_arguments(parser)
    parser.add_argument(
        "--innovations",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="publish each update's innovation and its variance on innovation/ukf2d, for "
        "judging the filter without truth (pidrone checkoff, the dashboard's NIS view; "
        "default on, off in pidrone replay)",
    )


def add_vertical_noise_arguments(
    parser: argparse.ArgumentParser, accel_help: str = "process noise q, (m/s²)²"
) -> None:
    """--ir-var (the range's R) and --accel-var (the vertical q): ukf2d's, and ukf7d's for the
    same sensor and the same vertical model."""
    parser.add_argument(
        "--ir-var",
        "--ir_var",
        type=float,
        default=DEFAULT_IR_VAR,
        metavar="M2",
        help=f"range sensor variance R in m² (default {DEFAULT_IR_VAR})",
    )
    parser.add_argument(
        "--accel-var",
        type=float,
        default=DEFAULT_ACCEL_VAR,
        metavar="Q",
        help=f"{accel_help} (default {DEFAULT_ACCEL_VAR})",
    )


def add_throttle_arguments(parser: argparse.ArgumentParser) -> None:
    """The handout's --ir_throttled / --imu_throttled (dashed spellings too)."""
    parser.add_argument(
        "--ir-throttled",
        "--ir_throttled",
        action="store_true",
        help=f"fuse at most {IR_THROTTLED_HZ:g} range readings a second",
    )
    parser.add_argument(
        "--imu-throttled",
        "--imu_throttled",
        action="store_true",
        help=f"use at most {IMU_THROTTLED_HZ:g} IMU readings a second",
    )


def build(node: Node, config: Ukf2dConfig) -> EstimatorService:
    """The ukf2d service on ``node``."""
    apply_throttles(node, config.ir_throttled, config.imu_throttled)
    estimator = Ukf2d(config.ir_var, config.accel_var, innovations=config.innovations)
    return EstimatorService(node, ESTIMATOR_NAME, estimator)


def apply_throttles(node: Node, ir_throttled: bool, imu_throttled: bool) -> None:
    """The handout's --ir_throttled / --imu_throttled: fewer readings into the filter."""
    if ir_throttled:
        node.throttle(node.keys.range, IR_THROTTLED_HZ)
    if imu_throttled:
        node.throttle(node.keys.imu, IMU_THROTTLED_HZ)
