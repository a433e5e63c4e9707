"""Column vectors and np.matrix in the model's algebra (returned to FilterPy as 1-D arrays), an
adaptive Q grown with each prediction's dt, prediction and update in the callbacks."""

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import imu_t, range_t, state_t


class UKFStateEstimator2D:
    def __init__(self, node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz
        self.ready_to_filter = False
        self.in_callback = False
        self.last_time = None
        self.u = np.matrix([[0.0]])
        self.initialize_ukf()
        self.pub = node.publisher(node.keys.state("ukf2d_student"), state_t)
        node.subscribe(node.keys.range, range_t, self.ir_data_callback)
        node.subscribe(node.keys.imu, imu_t, self.imu_data_callback)

    def initialize_ukf(self):
        self.ukf = UnscentedKalmanFilter(
            dim_x=2,
            dim_z=1,
            dt=1.0 / self.loop_hz,
            hx=self.measurement_function,
            fx=self.state_transition_function,
            points=MerweScaledSigmaPoints(n=2, alpha=0.1, beta=2.0, kappa=1.0),
        )
        self.initialize_ukf_matrices()

    def initialize_ukf_matrices(self):
        self.q_scale = 0.05
        self.ukf.Q = self.q_for(1.0 / self.loop_hz)
        self.ukf.R = np.matrix([[5e-4]])
        self.ukf.P = np.diag([1.0, 0.1])

    def q_for(self, dt):
        G = np.matrix([[0.5 * dt**2], [dt]])
        return np.asarray(self.q_scale * G * G.T)

    def state_transition_function(self, x, dt, u):
        F = np.matrix([[1.0, dt], [0.0, 1.0]])
        B = np.matrix([[0.5 * dt**2], [dt]])
        column = F * np.matrix(x).reshape(2, 1) + B * np.matrix(u).reshape(1, 1)
        return np.asarray(column).ravel()

    def measurement_function(self, x):
        H = np.matrix([[1.0, 0.0]])
        return np.asarray(H * np.matrix(x).reshape(2, 1)).ravel()

    def initialize_input_time(self, msg):
        self.last_time = msg.header.utime / 1e6

    def update_input_time(self, msg):
        t = msg.header.utime / 1e6
        self.dt = t - self.last_time if t >= self.last_time else 0.0
        self.last_time = max(self.last_time, t)
        self.ukf.Q = self.q_for(self.dt)

    def ir_data_callback(self, data):
        if self.in_callback:
            return
        self.in_callback = True
        if self.ready_to_filter:
            self.update_input_time(data)
            self.ukf.predict(dt=self.dt, u=np.asarray(self.u).ravel())
            self.ukf.update(np.array([data.range]))
        else:
            self.initialize_input_time(data)
            self.ukf.x = np.asarray(np.matrix([[data.range], [0.0]])).ravel()
            self.ukf.P[0, 0] = self.ukf.R[0, 0]
            self.ready_to_filter = True
        self.publish_current_state()
        self.in_callback = False

    def imu_data_callback(self, data):
        if self.in_callback:
            return
        self.in_callback = True
        if self.ready_to_filter:
            self.update_input_time(data)
            self.ukf.predict(dt=self.dt, u=np.asarray(self.u).ravel())
            self.publish_current_state()
        self.u = np.matrix([[data.linear_acceleration[2]]])
        self.in_callback = False

    def publish_current_state(self):
        msg = state_t()
        msg.header.utime = int(round(self.last_time * 1e6))
        msg.estimator = "ukf2d_student"
        msg.n = 2
        msg.mean = np.asarray(self.ukf.x, dtype=float).ravel().tolist()
        msg.covariance = np.asarray(self.ukf.P, dtype=float).tolist()
        self.pub.publish(msg)

    def start_loop(self):
        rate = self.node.rate(self.loop_hz)
        while self.node.ok():
            rate.sleep()
