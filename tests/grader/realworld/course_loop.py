"""The original course's loop form with its names (last_measurement_vector,
last_state_transition_time, update_input_time from a message), R of shape (1,), fixed per-step
Q scaled with the step, and a flag so that each reading is fused once."""

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import imu_t, range_t, state_t


class UKFStateEstimator2D(object):
    def __init__(self, node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz
        self.ready_to_filter = False
        self.in_callback = False
        self.last_state_transition_time = None
        self.dt = None
        self.last_control_input = np.array([0.0])
        self.last_measurement_vector = None
        self.last_range_msg = None
        self.got_new_range = False
        self.initialize_ukf()
        self.state_pub = node.publisher(node.keys.state("ukf2d_student"), state_t)
        node.subscribe(node.keys.imu, imu_t, self.imu_data_callback)
        node.subscribe(node.keys.range, range_t, self.ir_data_callback)

    def initialize_ukf(self):
        sigma_points = MerweScaledSigmaPoints(n=2, alpha=0.1, beta=2.0, kappa=1.0)
        self.ukf = UnscentedKalmanFilter(
            dim_x=2,
            dim_z=1,
            dt=1.0,
            hx=self.measurement_function,
            fx=self.state_transition_function,
            points=sigma_points,
        )
        self.initialize_ukf_matrices()

    def initialize_ukf_matrices(self):
        self.ukf.P = np.diag([0.1, 0.2])
        self.q_per_second = np.diag([1e-7, 1.7e-3])
        self.ukf.Q = self.q_per_second / 57.0
        self.ukf.R = np.array([5.0e-04])

    def update_input_time(self, msg):
        new_time = msg.header.utime * 1e-6
        self.dt = new_time - self.last_state_transition_time
        self.last_state_transition_time = new_time

    def initialize_input_time(self, msg):
        self.last_state_transition_time = msg.header.utime * 1e-6

    def imu_data_callback(self, data):
        if self.in_callback:
            return
        self.in_callback = True
        self.last_control_input = np.array([data.linear_acceleration[2]])
        self.in_callback = False

    def ir_data_callback(self, data):
        if self.in_callback:
            return
        self.in_callback = True
        if self.ready_to_filter:
            self.last_measurement_vector = np.array([data.range])
            self.last_range_msg = data
            self.got_new_range = True
        else:
            self.initialize_input_time(data)
            self.ukf.x[0] = data.range
            self.ukf.x[1] = 0.0
            self.ukf.P[0, 0] = self.ukf.R[0]
            self.ready_to_filter = True
            self.publish_current_state()
        self.in_callback = False

    def publish_current_state(self):
        state_msg = state_t()
        state_msg.header.utime = int(round(self.last_state_transition_time * 1e6))
        state_msg.estimator = "ukf2d_student"
        state_msg.n = 2
        state_msg.mean = [float(self.ukf.x[0]), float(self.ukf.x[1])]
        state_msg.covariance = self.ukf.P.tolist()
        self.state_pub.publish(state_msg)

    def state_transition_function(self, x, dt, u):
        F = np.array([[1, dt], [0, 1]])
        B = np.array([[0.5 * dt**2], [dt]])
        return np.dot(F, x) + np.dot(B, u)

    def measurement_function(self, x):
        H = np.array([[1.0, 0]])
        return np.dot(H, x)

    def start_loop(self):
        rate = self.node.rate(self.loop_hz)
        while self.node.ok():
            if self.ready_to_filter and self.got_new_range:
                self.got_new_range = False
                stamp = self.last_range_msg.header.utime * 1e-6
                if stamp >= self.last_state_transition_time:
                    self.update_input_time(self.last_range_msg)
                    self.ukf.Q = self.q_per_second * self.dt
                    self.ukf.predict(dt=self.dt, u=self.last_control_input)
                    self.ukf.update(self.last_measurement_vector)
                    self.publish_current_state()
            rate.sleep()
