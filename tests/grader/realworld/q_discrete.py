"""Q from FilterPy's Q_discrete_white_noise for each prediction's dt, the clock in a
attribute of its own name, prediction and update in the callbacks."""

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import JulierSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import imu_t, range_t, state_t


class UKFStateEstimator2D:
    def __init__(self, node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz
        self.ready_to_filter = False
        self.in_callback = False
        self.t_prev = 0.0
        self.u_prev = np.array([0.0])
        self.initialize_ukf()
        self.out = node.publisher(node.keys.state("ukf2d_student"), state_t)
        node.subscribe(node.keys.range, range_t, self.ir_data_callback)
        node.subscribe(node.keys.imu, imu_t, self.imu_data_callback)

    def initialize_ukf(self):
        self.ukf = UnscentedKalmanFilter(
            dim_x=2,
            dim_z=1,
            dt=0.03,
            fx=self.state_transition_function,
            hx=self.measurement_function,
            points=JulierSigmaPoints(2, kappa=1.0),
        )
        self.initialize_ukf_matrices()

    def initialize_ukf_matrices(self):
        self.ukf.Q = Q_discrete_white_noise(dim=2, dt=0.03, var=0.05)
        self.ukf.R *= 5e-4
        self.ukf.P *= 0.5

    def state_transition_function(self, x, dt, u):
        F = np.array([[1.0, dt], [0.0, 1.0]])
        return F @ x + np.array([0.5 * dt * dt, dt]) * u[0]

    def measurement_function(self, x):
        return x[[0]]

    def initialize_input_time(self, msg):
        self.t_prev = msg.header.utime / 1e6

    def update_input_time(self, msg):
        t = msg.header.utime / 1e6
        self.dt = max(0.0, t - self.t_prev)
        self.t_prev = max(t, self.t_prev)

    def predict(self, msg):
        self.update_input_time(msg)
        self.ukf.Q = Q_discrete_white_noise(dim=2, dt=self.dt, var=0.05)
        self.ukf.predict(dt=self.dt, u=self.u_prev)

    def ir_data_callback(self, msg):
        if self.in_callback:
            return
        self.in_callback = True
        if self.ready_to_filter:
            self.predict(msg)
            self.ukf.update(np.array([msg.range]))
        else:
            self.initialize_input_time(msg)
            self.ukf.x = np.array([msg.range, 0.0])
            self.ukf.P[0, 0] = self.ukf.R[0, 0]
            self.ready_to_filter = True
        self.publish_current_state()
        self.in_callback = False

    def imu_data_callback(self, msg):
        if self.in_callback:
            return
        self.in_callback = True
        if self.ready_to_filter:
            self.predict(msg)
            self.publish_current_state()
        self.u_prev = np.array([msg.linear_acceleration[2]])
        self.in_callback = False

    def publish_current_state(self):
        msg = state_t()
        msg.header.utime = round(self.t_prev * 1e6)
        msg.estimator = "ukf2d_student"
        msg.n = 2
        msg.mean = list(map(float, self.ukf.x))
        msg.covariance = [list(map(float, r)) for r in self.ukf.P]
        self.out.publish(msg)

    def start_loop(self):
        r = self.node.rate(self.loop_hz)
        while self.node.ok():
            r.sleep()
