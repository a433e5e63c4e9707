"""u bound into the transition function with functools.partial and handed to predict() as fx,
not passed as FilterPy's u= keyword; the camera pose kept as a dict until the first range; range
readings outside [min_range, max_range] skipped as no return. Prediction and update in the
callbacks."""

import functools
import math
import threading

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import camera_pose_t, flow_t, frames, imu_t, range_t, state_t


class UKFStateEstimator7D:
    def __init__(self, node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz
        self.lock = threading.Lock()
        self.ready_to_filter = False
        self.last_t = None
        self.acc = np.zeros(3)
        self.pose = {}  # the last valid camera pose before the filter starts
        self.initialize_ukf()
        self.state_pub = node.publisher(node.keys.state("ukf7d_student"), state_t)
        node.subscribe(node.keys.range, range_t, self.ir_data_callback)
        node.subscribe(node.keys.imu, imu_t, self.imu_data_callback)
        node.subscribe(node.keys.flow, flow_t, self.optical_flow_data_callback)
        node.subscribe(node.keys.camera_pose, camera_pose_t, self.camera_pose_data_callback)

    def initialize_ukf(self):
        self.ukf = UnscentedKalmanFilter(
            dim_x=7,
            dim_z=1,
            dt=1.0 / self.loop_hz,
            hx=self.measurement_function_ir,
            fx=self.state_transition_function,
            points=MerweScaledSigmaPoints(7, alpha=0.1, beta=2.0, kappa=-4.0),
        )
        self.initialize_ukf_matrices()

    def initialize_ukf_matrices(self):
        self.ukf.P = np.diag([1.0, 1.0, 1.0, 0.1, 0.1, 0.1, (math.pi / 2) ** 2])
        self.ukf.Q = self.q_matrix(1.0 / self.loop_hz)
        self.r_ir = np.array([[5e-4]])
        self.r_flow = np.eye(2) * 0.05**2
        self.r_pose = np.eye(3) * 0.03**2

    def q_matrix(self, dt):
        q = np.zeros((7, 7))
        for i, var in ((0, 0.1), (1, 0.1), (2, 0.05)):
            q[i, i] = var * dt**4 / 4
            q[i, i + 3] = q[i + 3, i] = var * dt**3 / 2
            q[i + 3, i + 3] = var * dt**2
        q[6, 6] = 0.03 * dt
        return q

    def state_transition_function(self, x, dt, u):
        a = frames.level_to_world(x[6], u)
        out = np.array(x, dtype=float)
        out[:3] += x[3:6] * dt + 0.5 * a * dt**2
        out[3:6] += a * dt
        return out

    def measurement_function_ir(self, x):
        return np.array([x[2]])

    def measurement_function_optical_flow(self, x):
        return frames.world_to_level(x[6], x[3:5])

    def measurement_function_camera_pose(self, x):
        return np.array([x[0], x[1], x[6]])

    def residual_camera_pose(self, a, b):
        d = np.subtract(a, b)
        d[2] = frames.wrap_angle(d[2])
        return d

    def predict_to(self, msg):
        t = msg.header.utime * 1e-6
        dt = max(0.0, t - self.last_t)  # late: no going back
        self.last_t = max(t, self.last_t)
        self.ukf.Q = self.q_matrix(dt)
        # fix u for this step: the IMU reading that held since the last estimate
        fx = functools.partial(self.state_transition_function, u=self.acc.copy())
        self.ukf.predict(dt=dt, fx=fx)

    def ir_data_callback(self, data):
        if not data.min_range <= data.range <= data.max_range:
            return  # no return
        with self.lock:
            if self.ready_to_filter:
                self.predict_to(data)
                self.ukf.update(
                    np.array([data.range]), R=self.r_ir, hx=self.measurement_function_ir
                )
            else:
                self.last_t = data.header.utime * 1e-6
                self.ukf.x = np.zeros(7)
                self.ukf.x[2] = data.range
                self.ukf.P[2, 2] = self.r_ir[0, 0]
                if self.pose:
                    self.ukf.x[0] = self.pose["x"]
                    self.ukf.x[1] = self.pose["y"]
                    self.ukf.x[6] = self.pose["yaw"]
                    self.ukf.P[0, 0], self.ukf.P[1, 1] = self.r_pose[0, 0], self.r_pose[1, 1]
                    self.ukf.P[6, 6] = self.r_pose[2, 2]
                self.ready_to_filter = True
            self.publish_current_state()

    def imu_data_callback(self, data):
        with self.lock:
            if self.ready_to_filter:
                self.predict_to(data)
                self.publish_current_state()
            self.acc = frames.level_acceleration(data)

    def optical_flow_data_callback(self, data):
        if data.quality == 0:
            return
        with self.lock:
            if self.ready_to_filter:
                self.predict_to(data)
                self.ukf.update(
                    np.array([data.vx, data.vy]),
                    R=self.r_flow,
                    hx=self.measurement_function_optical_flow,
                )
                self.publish_current_state()

    def camera_pose_data_callback(self, data):
        if not data.valid:
            return
        with self.lock:
            if not self.ready_to_filter:
                self.pose = {"x": data.x, "y": data.y, "yaw": data.yaw}
                return
            self.predict_to(data)
            self.ukf.residual_z = self.residual_camera_pose
            try:
                self.ukf.update(
                    np.array([data.x, data.y, data.yaw]),
                    R=self.r_pose,
                    hx=self.measurement_function_camera_pose,
                )
            finally:
                self.ukf.residual_z = np.subtract
            self.publish_current_state()

    def publish_current_state(self):
        msg = state_t()
        msg.header.utime = round(self.last_t * 1e6)
        msg.estimator = "ukf7d_student"
        msg.n = 7
        msg.mean = [float(v) for v in self.ukf.x]
        msg.covariance = [[float(v) for v in row] for row in self.ukf.P]
        self.state_pub.publish(msg)

    def start_loop(self):
        rate = self.node.rate(self.loop_hz)
        while self.node.ok():
            rate.sleep()
