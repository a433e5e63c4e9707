"""A loop over one time-ordered queue: every callback, the IMU's too, only pushes its message
onto a heap keyed by header time, and start_loop() takes them in that order each tick: an IMU
predicts to its time and then becomes u, a sensor predicts and updates. Until the first range
the camera pose is kept as a small dataclass. The clock is in integer microseconds."""

import heapq
import itertools
import math
import threading
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import camera_pose_t, flow_t, frames, imu_t, range_t, state_t

VAR_IR = 5e-4  # measured on my drone's IR over a minute at rest
STD_FLOW = 0.05  # the simulator's --flow-std
STD_POSE = 0.03  # --pose-std, and --pose-yaw-std is the same


@dataclass
class Pose:
    x: float
    y: float
    yaw: float


class UKFStateEstimator7D:
    def __init__(self, node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz
        self.queue = []  # (utime, tie-break, kind, msg)
        self.queue_lock = threading.Lock()
        self.counter = itertools.count()  # equal stamps stay in arrival order
        self.running = False
        self.now_us = None  # header time of the estimate
        self.u = np.zeros(3)
        self.pose_guess = None
        self.R = {
            "range": np.array([[VAR_IR]]),
            "flow": np.diag([STD_FLOW**2] * 2),
            "pose": np.diag([STD_POSE**2] * 3),
        }
        self.ukf = UnscentedKalmanFilter(
            dim_x=7,
            dim_z=1,
            dt=1.0 / loop_hz,
            hx=self.measurement_function_ir,
            fx=self.state_transition_function,
            points=MerweScaledSigmaPoints(7, alpha=0.1, beta=2.0, kappa=-4.0),
        )
        self.ukf.P = np.diag([1.0, 1.0, 1.0, 0.1, 0.1, 0.1, (math.pi / 2) ** 2])
        self.pub = node.publisher(node.keys.state("ukf7d_student"), state_t)
        node.subscribe(node.keys.range, range_t, self.ir_data_callback)
        node.subscribe(node.keys.imu, imu_t, self.imu_data_callback)
        node.subscribe(node.keys.flow, flow_t, self.optical_flow_data_callback)
        node.subscribe(node.keys.camera_pose, camera_pose_t, self.camera_pose_data_callback)

    # --- model ---
    def state_transition_function(self, x, dt, u):
        a = frames.level_to_world(x[6], u)
        nxt = np.array(x, dtype=float)
        nxt[0:3] = x[0:3] + dt * x[3:6] + 0.5 * dt * dt * a
        nxt[3:6] = x[3:6] + dt * a
        return nxt

    def measurement_function_ir(self, x):
        return np.array([x[2]])

    def measurement_function_optical_flow(self, x):
        return frames.world_to_level(x[6], [x[3], x[4]])

    def measurement_function_camera_pose(self, x):
        return np.array([x[0], x[1], x[6]])

    def residual_camera_pose(self, a, b):
        res = np.array(a, dtype=float) - np.array(b, dtype=float)
        res[2] = frames.wrap_angle(res[2])
        return res

    def Q(self, dt):
        q = np.zeros((7, 7))
        for i, var in enumerate([0.1, 0.1, 0.05]):
            q[i, i] = var * dt**4 / 4
            q[i, i + 3] = q[i + 3, i] = var * dt**3 / 2
            q[i + 3, i + 3] = var * dt**2
        q[6, 6] = 0.03 * dt
        return q

    # --- callbacks: queue only ---
    def push(self, kind, msg):
        with self.queue_lock:
            heapq.heappush(self.queue, (msg.header.utime, next(self.counter), kind, msg))

    def ir_data_callback(self, data):
        self.push("range", data)

    def imu_data_callback(self, data):
        self.push("imu", data)

    def optical_flow_data_callback(self, data):
        if data.quality > 0:  # quality 0: no velocity in it
            self.push("flow", data)

    def camera_pose_data_callback(self, data):
        if data.valid:  # an invalid match is all zeros
            self.push("pose", data)

    # --- filter ---
    def start(self, msg):
        self.now_us = msg.header.utime
        self.ukf.x = np.zeros(7)
        self.ukf.x[2] = msg.range
        self.ukf.P[2, 2] = self.R["range"][0, 0]
        if self.pose_guess is not None:
            p = self.pose_guess
            self.ukf.x[0], self.ukf.x[1], self.ukf.x[6] = p.x, p.y, p.yaw
            for i, k in ((0, 0), (1, 1), (6, 2)):
                self.ukf.P[i, i] = self.R["pose"][k, k]
        self.running = True

    def predict_to(self, utime):
        dt = max(utime - self.now_us, 0) / 1e6  # an old message: dt = 0, the clock stays
        self.now_us = max(self.now_us, utime)
        self.ukf.Q = self.Q(dt)
        self.ukf.predict(dt=dt, u=self.u)

    def handle(self, kind, msg):
        if not self.running:
            if kind == "pose":
                self.pose_guess = Pose(msg.x, msg.y, msg.yaw)
            elif kind == "imu":
                self.u = frames.level_acceleration(msg)
            elif kind == "range":
                self.start(msg)
                self.publish_current_state()
            return
        self.predict_to(msg.header.utime)
        if kind == "imu":
            self.u = frames.level_acceleration(msg)
        elif kind == "range":
            self.ukf.update(
                np.array([msg.range]), R=self.R["range"], hx=self.measurement_function_ir
            )
        elif kind == "flow":
            self.ukf.update(
                np.array([msg.vx, msg.vy]),
                R=self.R["flow"],
                hx=self.measurement_function_optical_flow,
            )
        else:
            self.ukf.residual_z = self.residual_camera_pose
            try:
                self.ukf.update(
                    np.array([msg.x, msg.y, msg.yaw]),
                    R=self.R["pose"],
                    hx=self.measurement_function_camera_pose,
                )
            finally:
                self.ukf.residual_z = np.subtract
        self.publish_current_state()

    def publish_current_state(self):
        msg = state_t()
        msg.header.utime = self.now_us
        msg.estimator = "ukf7d_student"
        msg.n = 7
        msg.mean = [float(v) for v in self.ukf.x]
        msg.covariance = [[float(v) for v in row] for row in self.ukf.P]
        self.pub.publish(msg)

    def start_loop(self):
        rate = self.node.rate(self.loop_hz)
        while self.node.ok():
            with self.queue_lock:
                batch = [heapq.heappop(self.queue) for _ in range(len(self.queue))]
            for _, _, kind, msg in batch:
                self.handle(kind, msg)
            rate.sleep()
