"""Column-vector habits: the model's algebra on (n, 1) columns with F, B and H matrices (R_z(psi)
inside B), flattened to 1-D at FilterPy's boundary; lists turned into arrays with
np.array(..., dtype=float) everywhere; every covariance built with np.diag from a tuple; Q
from FilterPy's Q_discrete_white_noise, one axis at a time. Prediction and update in the
callbacks."""

import math
import threading

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import camera_pose_t, flow_t, frames, imu_t, range_t, state_t

N = 7


def col(v):
    return np.array(v, dtype=float).reshape(-1, 1)


def flat(v):
    return np.array(v, dtype=float).flatten()


class UKFStateEstimator7D:
    def __init__(self, node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz
        self.mutex = threading.Lock()
        self.ready_to_filter = False
        self.prev_time = None
        self.u = col([0.0, 0.0, 0.0])  # the last IMU's level acceleration, a column
        self.init_pose = None
        self.initialize_ukf()
        self.pub = node.publisher(node.keys.state("ukf7d_student"), state_t)
        node.subscribe(node.keys.range, range_t, self.ir_data_callback)
        node.subscribe(node.keys.imu, imu_t, self.imu_data_callback)
        node.subscribe(node.keys.flow, flow_t, self.optical_flow_data_callback)
        node.subscribe(node.keys.camera_pose, camera_pose_t, self.camera_pose_data_callback)

    def initialize_ukf(self):
        self.ukf = UnscentedKalmanFilter(
            dim_x=N,
            dim_z=1,
            dt=1.0 / self.loop_hz,
            hx=self.measurement_function_ir,
            fx=self.state_transition_function,
            points=MerweScaledSigmaPoints(N, alpha=0.1, beta=2.0, kappa=3.0 - N),
        )
        self.initialize_ukf_matrices()

    def initialize_ukf_matrices(self):
        self.ukf.P = np.diag((1.0, 1.0, 1.0, 0.1, 0.1, 0.1, (math.pi / 2) ** 2))
        self.ukf.Q = self.get_Q(1.0 / self.loop_hz)
        self.R_range = np.diag((5e-4,))
        self.R_flow = np.diag((0.05**2, 0.05**2))
        self.R_cam = np.diag((0.03**2, 0.03**2, 0.03**2))

    def get_Q(self, dt):
        Q = np.zeros((N, N))
        for axis, var in ((0, 0.1), (1, 0.1), (2, 0.05)):
            pair = [axis, axis + 3]  # position and its velocity
            Q[np.ix_(pair, pair)] = Q_discrete_white_noise(dim=2, dt=dt, var=var)
        Q[6, 6] = 0.03 * dt  # random walk on the heading
        return Q

    def state_transition_function(self, x, dt, u):
        x = col(x)
        F = np.eye(N)
        F[0, 3] = F[1, 4] = F[2, 5] = dt
        c, s = math.cos(x[6, 0]), math.sin(x[6, 0])
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        B = np.zeros((N, 3))
        B[0:3, :] = 0.5 * dt**2 * Rz
        B[3:6, :] = dt * Rz
        return flat(F @ x + B @ col(u))

    def measurement_function_ir(self, x):
        H = np.array([[0, 0, 1, 0, 0, 0, 0]], dtype=float)
        return flat(H @ col(x))

    def measurement_function_optical_flow(self, x):
        x = col(x)
        c, s = math.cos(x[6, 0]), math.sin(x[6, 0])
        H = np.array([[0, 0, 0, c, s, 0, 0], [0, 0, 0, -s, c, 0, 0]], dtype=float)
        return flat(H @ x)

    def measurement_function_camera_pose(self, x):
        H = np.zeros((3, N))
        H[0, 0] = H[1, 1] = H[2, 6] = 1.0
        return flat(H @ col(x))

    def residual_camera_pose(self, a, b):
        r = flat(a) - flat(b)
        r[2] = frames.wrap_angle(r[2])
        return r

    def initialize_input_time(self, msg):
        self.prev_time = msg.header.utime / 1e6

    def update_input_time(self, msg):
        t = msg.header.utime / 1e6
        self.dt = t - self.prev_time
        if self.dt < 0.0:
            self.dt = 0.0
        else:
            self.prev_time = t
        self.ukf.Q = self.get_Q(self.dt)

    def predict(self, msg):
        self.update_input_time(msg)
        self.ukf.predict(dt=self.dt, u=flat(self.u))

    def ir_data_callback(self, data):
        with self.mutex:
            if self.ready_to_filter:
                self.predict(data)
                self.ukf.update(flat([data.range]), R=self.R_range, hx=self.measurement_function_ir)
            else:
                self.initialize_input_time(data)
                x0 = col([0.0] * N)
                x0[2, 0] = data.range
                self.ukf.P[2, 2] = self.R_range[0, 0]
                if self.init_pose is not None:
                    x0[[0, 1, 6], 0] = self.init_pose
                    self.ukf.P[[0, 1, 6], [0, 1, 6]] = np.diag(self.R_cam)
                self.ukf.x = flat(x0)
                self.ready_to_filter = True
            self.publish_current_state()

    def imu_data_callback(self, data):
        with self.mutex:
            if self.ready_to_filter:
                self.predict(data)
                self.publish_current_state()
            self.u = col(frames.level_acceleration(data))

    def optical_flow_data_callback(self, data):
        if data.quality == 0:
            return
        with self.mutex:
            if self.ready_to_filter:
                self.predict(data)
                z = col([data.vx, data.vy])
                self.ukf.update(flat(z), R=self.R_flow, hx=self.measurement_function_optical_flow)
                self.publish_current_state()

    def camera_pose_data_callback(self, data):
        if not data.valid:
            return
        with self.mutex:
            if not self.ready_to_filter:
                self.init_pose = [data.x, data.y, data.yaw]
                return
            self.predict(data)
            z = col([data.x, data.y, data.yaw])
            self.ukf.residual_z = self.residual_camera_pose
            try:
                self.ukf.update(flat(z), R=self.R_cam, hx=self.measurement_function_camera_pose)
            finally:
                self.ukf.residual_z = np.subtract
            self.publish_current_state()

    def publish_current_state(self):
        msg = state_t()
        msg.header.utime = round(self.prev_time * 1e6)
        msg.estimator = "ukf7d_student"
        msg.n = N
        msg.mean = flat(self.ukf.x).tolist()
        msg.covariance = np.array(self.ukf.P, dtype=float).reshape(N, N).tolist()
        self.pub.publish(msg)

    def start_loop(self):
        rate = self.node.rate(self.loop_hz)
        while self.node.ok():
            rate.sleep()
