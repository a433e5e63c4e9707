"""The reference 7-D UKF: the drone's position, velocity and yaw from its IMU, range sensor,
optical flow and camera pose (``course_docs/ukf7d.md``).

State, control and transition (world frame, z up; metres, m/s, radians; seconds from header
times)::

    x = [x, y, z, ẋ, ẏ, ż, ψ]ᵀ            (pidrone.interfaces.states.STATE_7D)
    u = a_L = R_z(yaw)ᵀ a_world             the IMU's acceleration in the level frame, gravity
                                            removed (frames.level_acceleration)
    a_w = R_z(ψ) a_L                        turned into the world frame by the ESTIMATED yaw:
                                            what makes the transition nonlinear
    p⁻ = p + v dt + ½ a_w dt²    v⁻ = v + a_w dt    ψ⁻ = ψ

    Q(dt) = white acceleration q_xy on x and y, q_z on z (each [[dt⁴/4, dt³/2], [dt³/2, dt²]]),
            and a yaw random walk q_ψ · dt

**Yaw.** ψ is held constant in the transition, as the original PiDrone 7-D UKF held it: its
yaw comes from the camera pose alone, and ``q_ψ`` (``--yaw-var``, 0.03 rad²/s) lets it turn
between poses as far as the simulator's turns go. A turn still lags by about its rate times
the time since the last pose (0.1 rad at 45°/s: ``yaw-spin``). ``--yaw-from-gyro`` turns it
by the gyro's yaw rate instead (ψ⁻ = ψ + ψ̇ dt, ψ̇ from ``imu_t.angular_velocity`` and the
attitude; q_ψ 3·10⁻⁴), which the original did not do.

Measurements, each with its own R (the simulator's noise by default)::

    range        h = z / (cos φ cos θ)     R = σ²_IR        slant range (frame range_sensor);
                 h = z                                      one already tilt-compensated
                                                            (frame range_vertical) is the height
    optical flow h = R_z(ψ)ᵀ [ẋ, ẏ]        R = σ²_flow I₂   flow_t's vx, vy (quality 0 skipped);
                 with --flow-latency L, the velocity L seconds ago: − L a_L (the held input)
    camera pose  h = [x, y, ψ]             R = diag(σ²_pose, σ²_pose, σ²_ψ)  (valid false skipped)

with roll φ and pitch θ from the newest IMU orientation. Angles go through FilterPy's hooks:
the state's mean and residual (``x_mean_fn``, ``residual_x``) and the pose's (``z_mean_fn``,
``residual_z``, set for that update only) take the yaw on the circle, so that a yaw near ±π
measured across the wrap moves the estimate by the small angle between them, never by 2π;
``state_add`` wraps the updated yaw into [-π, π).

As ukf2d: asynchronous, the state predicted to each input's header time with the last IMU
acceleration held over the interval (zero-order hold), then the reading fused. The filter starts
at the first range: z from it, velocity 0, and x, y, ψ from the last valid camera pose heard
before (else 0, with a wide variance). With the yaw known and held (its variance 0), the model is
linear and the filter equals a linear Kalman filter (``tests/unit/test_ukf7d.py``).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import NamedTuple, Self

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import Node, camera_pose_t, flow_t, imu_t, range_t
from pidrone.interfaces.frames import (
    euler_from_quaternion,
    level_acceleration,
    wrap_angle,
)
from pidrone.interfaces.keys import ESTIMATOR_7D
from pidrone.interfaces.states import STATE_7D, X_DOT, YAW, X, Y, Z
from pidrone.services import ukf2d
from pidrone.services.estimator_base import MAX_RANGE_M, Estimator, EstimatorService
from pidrone.services.ukf7d_model import (
    flow_measurement,
    pose_mean,
    pose_measurement,
    pose_residual,
    range_measurement,
    state_add,
    state_mean,
    state_residual,
    transition,
    yaw_rate_of,
)

ESTIMATOR_NAME = ESTIMATOR_7D
DIM = len(STATE_7D)
# The vertical channel is ukf2d's model: the same R and q by default (and the same flags).
DEFAULT_IR_VAR = ukf2d.DEFAULT_IR_VAR  # m²
DEFAULT_ACCEL_VAR = ukf2d.DEFAULT_ACCEL_VAR  # (m/s²)², q_z
DEFAULT_ACCEL_VAR_XY = 0.1  # (m/s²)², q_xy: calibrated on the planar profiles (bench/ukf7d.py)
# q_ψ, rad²/s. Held between poses, the yaw must be let turn as far as a turn goes between two
# poses (yaw-spin, square); turned by the gyro, it only drifts.
HELD_YAW_VAR = 0.03
GYRO_YAW_VAR = 3e-4
DEFAULT_FLOW_VAR = 0.05**2  # (m/s)², the simulator's flow noise (--flow-std 0.05)
DEFAULT_POSE_VAR = 0.03**2  # m², the simulator's --pose-std
DEFAULT_POSE_YAW_VAR = 0.03**2  # rad², the simulator's --pose-yaw-std
INITIAL_VELOCITY_VAR = ukf2d.INITIAL_VELOCITY_VAR  # (m/s)²
INITIAL_POSITION_VAR = 1.0  # m², x and y before any camera pose
INITIAL_YAW_VAR = (math.pi / 2) ** 2  # rad², ψ before any camera pose
MIN_TILT_COS = 0.5  # a slant range tilted beyond 60° sees no floor below: not fused
MAX_SPEED = 50.0  # m/s: a flow beyond it is a broken sensor, not a drone over the floor
MAX_YAW_RATE = math.radians(2000)  # rad/s: the largest full scale of common MEMS gyros
FRAME_VERTICAL = "range_vertical"  # ir_driver's tilt-compensated range (its FRAME_VERTICAL)

CLI_DESCRIPTION = """\
The reference 7-D UKF: x, y, z, their velocities and the yaw, from the IMU (sensor/imu, the
control input turned by the estimated yaw), the range (sensor/range), the optical flow
(sensor/flow) and the camera pose (sensor/camera_pose); publishes state_t with n = 7 on
state/ukf7d ([x, y, z, ẋ, ẏ, ż, ψ], row-major covariance). The yaw is held constant between
camera poses, as in the original assignment (course_docs/ukf7d.md); --yaw-from-gyro turns it
by the gyro's rate instead. Each R and q is a flag; the R's defaults are the simulator's noise.

examples:
  pidrone run ukf7d
  pidrone run ukf7d --flow-var 0.004 --yaw-var 0.05
  pidrone up --others simulator ukf7d --profile square
  pidrone replay square.lcmlog --estimators ukf7d --summary square.json
"""


@dataclass(frozen=True)
class Ukf7dConfig:
    """The 7-D filter's noise: one R per measurement and the process noise q of each part."""

    ir_var: float = DEFAULT_IR_VAR  # m², R of the range
    accel_var: float = DEFAULT_ACCEL_VAR  # (m/s²)², q_z
    accel_var_xy: float = DEFAULT_ACCEL_VAR_XY  # (m/s²)², q_xy
    yaw_var: float | None = None  # rad²/s, q_ψ; None: HELD_YAW_VAR, or GYRO_YAW_VAR
    flow_var: float = DEFAULT_FLOW_VAR  # (m/s)², R of each flow axis
    pose_var: float = DEFAULT_POSE_VAR  # m², R of the pose's x and y
    pose_yaw_var: float = DEFAULT_POSE_YAW_VAR  # rad², R of the pose's yaw
    flow_latency: float = 0.0  # s: the age of the motion a flow describes (0: the assignment's h)
    yaw_from_gyro: bool = False  # turn the yaw by the gyro's rate (False: held, as the original)

    def measurement_noise(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """R of the range (1 × 1), of the flow (2 × 2) and of the pose (3 × 3)."""
        return (
            np.array([[self.ir_var]]),
            np.eye(2) * self.flow_var,
            np.diag([self.pose_var, self.pose_var, self.pose_yaw_var]),
        )

    def __post_init__(self) -> None:
        flag = {f.name: "--" + f.name.replace("_", "-") for f in fields(self)}
        for name in ("ir_var", "flow_var", "pose_var", "pose_yaw_var"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):  # an R of 0 makes S singular
                raise ValueError(f"{flag[name]} must be positive and finite, got {value}")
        if not 0.0 <= self.flow_latency <= 1.0:
            raise ValueError(f"--flow-latency must be in [0, 1] s, got {self.flow_latency}")
        for name in ("accel_var", "accel_var_xy", "yaw_var"):
            value = getattr(self, name)
            if value is None and name == "yaw_var":
                continue
            if not (value >= 0 and math.isfinite(value)):
                raise ValueError(f"{flag[name]} must be non-negative, got {value}")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        return cls(**{f.name: getattr(args, f.name) for f in fields(cls)})

    @property
    def q_yaw(self) -> float:
        """q_ψ (rad²/s): ``yaw_var``, or the default of the yaw's model."""
        if self.yaw_var is not None:
            return self.yaw_var
        return GYRO_YAW_VAR if self.yaw_from_gyro else HELD_YAW_VAR


# -- the model's noise -----------------------------------------------------------------------
def process_noise(dt: float, config: Ukf7dConfig) -> np.ndarray:
    """Q(dt), (7, 7): white acceleration on each axis (q_xy, q_xy, q_z), a yaw random walk."""
    dt2 = dt * dt
    block = np.array([[dt2 * dt2 / 4.0, dt2 * dt / 2.0], [dt2 * dt / 2.0, dt2]])
    q = np.zeros((DIM, DIM))
    for axis, var in ((X, config.accel_var_xy), (Y, config.accel_var_xy), (Z, config.accel_var)):
        rows = [axis, axis + X_DOT]  # a position and its velocity
        q[np.ix_(rows, rows)] = var * block
    q[YAW, YAW] = config.q_yaw * dt
    return q


# -- the readings the filter takes (checked by the service's inputs) ------------------------
class ImuReading(NamedTuple):
    accel: np.ndarray  # (3,) m/s², level frame, gravity removed
    tilt_cos: float  # cos(roll)·cos(pitch) of its orientation
    yaw_rate: float = 0.0  # rad/s, dψ/dt from the gyro (with --yaw-from-gyro only)


class RangeReading(NamedTuple):
    range: float  # m
    vertical: bool  # already tilt-compensated (frame range_vertical)


class Ukf7d(Estimator):
    """FilterPy UKF on the model above, initialised at the first range reading."""

    def __init__(self, config: Ukf7dConfig | None = None) -> None:
        self.config = config or Ukf7dConfig()
        c = self.config
        # kappa = 3 - n, as ukf2d's 1 for its n = 2; alpha 0.1, beta 2 (Gaussian) as ukf2d
        points = MerweScaledSigmaPoints(n=DIM, alpha=0.1, beta=2.0, kappa=3.0 - DIM)
        self.ukf = UnscentedKalmanFilter(
            dim_x=DIM,
            dim_z=1,
            dt=0.0,
            hx=range_measurement,
            fx=transition,
            points=points,
            x_mean_fn=state_mean,
            residual_x=state_residual,
            state_add=state_add,
        )
        self.r_range, self.r_flow, self.r_pose = c.measurement_noise()
        self.reset()

    def reset(self) -> None:
        self._utime: int | None = None
        self._pose: tuple[float, float, float] | None = None  # the last before initialisation
        self.u = np.zeros(3)
        self.yaw_rate = 0.0
        self.tilt_cos = 1.0
        self.ukf.x = np.zeros(DIM)
        self.ukf.P = np.eye(DIM)

    @property
    def initialized(self) -> bool:
        return self._utime is not None

    @property
    def last_utime(self) -> int | None:
        return self._utime

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        return self.ukf.x, self.ukf.P  # the filter's own arrays: the caller copies them

    def _predict_to(self, utime: int) -> None:
        assert self._utime is not None
        dt = max(0.0, (utime - self._utime) / 1e6)
        self.ukf.Q = process_noise(dt, self.config)
        self.ukf.predict(dt=dt, u=self.u, yaw_rate=self.yaw_rate)
        self._utime = utime

    def _update(
        self,
        z: np.ndarray,
        r: np.ndarray,
        hx: Callable[..., np.ndarray],
        pose: bool = False,
        **hx_args: float | np.ndarray,
    ) -> None:
        # the pose's yaw is an angle: its mean and residual for this update only
        self.ukf.z_mean = pose_mean if pose else None
        self.ukf.residual_z = pose_residual if pose else np.subtract
        self.ukf.update(z, R=r, hx=hx, **hx_args)
        self.ukf.P = (self.ukf.P + self.ukf.P.T) / 2  # P - K S Kᵀ drifts from symmetry

    def on_imu(self, utime: int, reading: ImuReading) -> bool:
        """Predict to ``utime`` with the acceleration held so far, then hold this one."""
        published = False
        if self.initialized:
            self._predict_to(utime)
            published = True
        self.u, self.tilt_cos, self.yaw_rate = reading.accel, reading.tilt_cos, reading.yaw_rate
        return published

    def on_range(self, utime: int, reading: RangeReading) -> bool:
        """Start the filter at the first range; then predict to ``utime`` and fuse it."""
        tilt_cos = 1.0 if reading.vertical else self.tilt_cos
        if not self.initialized:
            self._initialize(utime, reading.range * tilt_cos)
            return True
        self._predict_to(utime)
        self._update(np.array([reading.range]), self.r_range, range_measurement, tilt_cos=tilt_cos)
        return True

    def on_flow(self, utime: int, velocity: tuple[float, float]) -> bool:
        """Predict to ``utime`` and fuse the level-frame velocity (vx, vy), m/s."""
        if not self.initialized:
            return False
        self._predict_to(utime)
        lag = self.config.flow_latency
        self._update(np.array(velocity), self.r_flow, flow_measurement, lag=lag, accel=self.u)
        return True

    def on_pose(self, utime: int, pose: tuple[float, float, float]) -> bool:
        """Predict to ``utime`` and fuse (x, y, ψ) (m, m, rad); before the start, keep it as
        where to start."""
        if not self.initialized:
            self._pose = pose  # where the filter will start
            return False
        self._predict_to(utime)
        self._update(np.array(pose), self.r_pose, pose_measurement, pose=True)
        return True

    def _initialize(self, utime: int, z: float) -> None:
        c = self.config
        x = np.zeros(DIM)
        x[Z] = z
        variances = [INITIAL_POSITION_VAR, INITIAL_POSITION_VAR, c.ir_var]
        variances += [INITIAL_VELOCITY_VAR] * 3 + [INITIAL_YAW_VAR]
        if self._pose is not None:
            x[X], x[Y], x[YAW] = self._pose
            variances[X] = variances[Y] = c.pose_var
            variances[YAW] = c.pose_yaw_var
        self.ukf.x, self.ukf.P = x, np.diag(variances)
        self._utime = utime


# -- the service: its inputs and their checks -----------------------------------------------
class Ukf7dInputs:
    """What each sensor's message is to the filter, or None (logged) for one to drop."""

    def __init__(self, service: EstimatorService, estimator: Ukf7d) -> None:
        self.service, self.estimator = service, estimator
        self.node = service.node

    def imu(self, msg: imu_t) -> ImuReading | None:
        if not self.service.accelerations_ok(msg.linear_acceleration):
            return None
        try:
            roll, pitch, _ = euler_from_quaternion(msg.orientation)
            accel = level_acceleration(msg)
        except ValueError as exc:
            key = self.node.keys.imu
            self.node.warn.warning(
                f"attitude:{key}", f"{ESTIMATOR_NAME} ignored an IMU on {key!r}: {exc}"
            )
            return None
        tilt_cos = math.cos(roll) * math.cos(pitch)
        if not self.estimator.config.yaw_from_gyro:
            return ImuReading(accel, tilt_cos)
        yaw_rate = yaw_rate_of(roll, pitch, msg.angular_velocity)
        if not abs(yaw_rate) <= MAX_YAW_RATE:  # NaN too
            key = self.node.keys.imu
            self.node.warn.warning(
                f"gyro:{key}",
                f"{ESTIMATOR_NAME} ignored an IMU on {key!r}: a yaw rate of {yaw_rate:.4g} "
                f"rad/s (beyond a gyro's ±{MAX_YAW_RATE:g})",
            )
            return None
        return ImuReading(accel, tilt_cos, yaw_rate)

    def range(self, msg: range_t) -> RangeReading | None:
        if not self.service.range_ok(msg):
            return None
        vertical = msg.header.frame_id == FRAME_VERTICAL
        tilt_cos = self.estimator.tilt_cos  # the newest IMU's (a float: read without the lock)
        if not vertical and tilt_cos < MIN_TILT_COS:
            key = self.node.keys.range
            self.node.warn.warning(
                f"tilt:{key}",
                f"{ESTIMATOR_NAME} ignored a slant range on {key!r}: tilted "
                f"{math.degrees(math.acos(max(-1.0, tilt_cos))):.0f}° (beyond "
                f"{math.degrees(math.acos(MIN_TILT_COS)):.0f}°, no floor below)",
            )
            return None
        return RangeReading(float(msg.range), vertical)

    def flow(self, msg: flow_t) -> tuple[float, float] | None:
        if msg.quality <= 0:  # no flow to be had (too low to see the floor): not a fault
            return None
        key = self.node.keys.flow
        if not (math.isfinite(msg.vx) and math.isfinite(msg.vy)):
            self.node.warn.warning(f"nan:{key}", f"ignored a non-finite flow on {key!r}")
            return None
        if math.hypot(msg.vx, msg.vy) > MAX_SPEED:
            self.node.warn.warning(
                f"oor:{key}",
                f"ignored a flow of {math.hypot(msg.vx, msg.vy):.4g} m/s on {key!r}: beyond "
                f"{MAX_SPEED:g} m/s",
            )
            return None
        return float(msg.vx), float(msg.vy)

    def pose(self, msg: camera_pose_t) -> tuple[float, float, float] | None:
        if not msg.valid:  # a failed match against the map: not a fault
            return None
        key = self.node.keys.camera_pose
        if not all(map(math.isfinite, (msg.x, msg.y, msg.yaw))):
            self.node.warn.warning(f"nan:{key}", f"ignored a non-finite camera pose on {key!r}")
            return None
        if max(abs(msg.x), abs(msg.y)) > MAX_RANGE_M:
            self.node.warn.warning(
                f"oor:{key}",
                f"ignored a camera pose at ({msg.x:.4g}, {msg.y:.4g}) m on {key!r}: beyond "
                f"{MAX_RANGE_M:g} m of the map's origin",
            )
            return None
        return float(msg.x), float(msg.y), wrap_angle(float(msg.yaw))


config_from_args = Ukf7dConfig.from_args  # what `pidrone up` checks before it starts anything


def build(node: Node, config: Ukf7dConfig) -> EstimatorService:
    """The ukf7d service on ``node``: four inputs into one filter, state_t (n = 7) out."""
    estimator = Ukf7d(config)
    service = EstimatorService(node, ESTIMATOR_NAME, estimator)
    inputs = Ukf7dInputs(service, estimator)
    keys = node.keys
    service.add_input(keys.imu, imu_t, inputs.imu, estimator.on_imu)
    service.add_input(keys.range, range_t, inputs.range, estimator.on_range)
    service.add_input(keys.flow, flow_t, inputs.flow, estimator.on_flow)
    service.add_input(keys.camera_pose, camera_pose_t, inputs.pose, estimator.on_pose)
    return service


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``pidrone run ukf7d``'s flags: the range's R and q_z (named as ukf2d's), and the rest."""
    ukf2d.add_vertical_noise_arguments(
        parser, accel_help="process noise q_z of the vertical acceleration, (m/s²)²"
    )
    add_7d_arguments(parser)


def add_7d_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of the 7-D filter alone (``pidrone replay`` shares --ir-var and --accel-var
    with ukf2d: the same sensor, the same vertical model)."""
    group = parser.add_argument_group(
        "the 7-D UKF's noise and model (ukf7d)",
        "--ir-var and --accel-var are its range R and vertical q too (its z is ukf2d's model).",
    )
    for flag, default, metavar, text in (
        (
            "--accel-var-xy",
            DEFAULT_ACCEL_VAR_XY,
            "Q",
            "process noise q_xy of the horizontal acceleration, (m/s²)²",
        ),
        ("--flow-var", DEFAULT_FLOW_VAR, "V", "optical flow variance R of each axis, (m/s)²"),
        ("--pose-var", DEFAULT_POSE_VAR, "M2", "camera pose variance R of x and y, m²"),
        ("--pose-yaw-var", DEFAULT_POSE_YAW_VAR, "RAD2", "camera pose yaw variance R, rad²"),
        (
            "--flow-latency",
            0.0,
            "S",
            "age of the motion a flow describes, taken back along the held acceleration "
            "(0: the assignment's h; the simulator's flows are 0.05 s old)",
        ),
    ):
        group.add_argument(
            flag, type=float, default=default, metavar=metavar, help=f"{text} (default {default:g})"
        )
    group.add_argument(
        "--yaw-var",
        type=float,
        default=None,
        metavar="Q",
        help=f"process noise q_ψ of the yaw's random walk, rad²/s (default {HELD_YAW_VAR:g} with "
        f"the yaw held between poses, {GYRO_YAW_VAR:g} with --yaw-from-gyro)",
    )
    group.add_argument(
        "--yaw-from-gyro",
        action="store_true",
        help="turn the yaw in the prediction by the gyro's yaw rate (imu_t.angular_velocity); "
        "by default it is held between camera poses, as in the original assignment",
    )
