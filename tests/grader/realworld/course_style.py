"""Written the way the original ROS course's reference is: its attribute names
(last_state_transition_time, dt, last_control_input, a ukf_predict helper), R as a 1-D array
of shape (1,), a fixed Q, prediction and update in the callbacks."""

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import imu_t, range_t, state_t


class UKFStateEstimator2D(object):
    def __init__(self, node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz
        self.ready_to_filter = False
        self.printed_filter_start_notice = False
        self.got_ir = False
        self.in_callback = False
        self.initialize_ukf()
        # The last time that we received an input and formed a prediction
        self.last_state_transition_time = None
        self.dt = None
        self.last_control_input = np.array([0.0])
        self.state_pub = node.publisher(node.keys.state("ukf2d_student"), state_t)
        node.subscribe(node.keys.imu, imu_t, self.imu_data_callback)
        node.subscribe(node.keys.range, range_t, self.ir_data_callback)

    def initialize_ukf(self):
        self.state_vector_dim = 2
        self.measurement_vector_dim = 1
        sigma_points = MerweScaledSigmaPoints(
            n=self.state_vector_dim, alpha=0.1, beta=2.0, kappa=(3.0 - self.state_vector_dim)
        )
        self.ukf = UnscentedKalmanFilter(
            dim_x=self.state_vector_dim,
            dim_z=self.measurement_vector_dim,
            dt=1.0,
            hx=self.measurement_function,
            fx=self.state_transition_function,
            points=sigma_points,
        )
        self.initialize_ukf_matrices()

    def initialize_ukf_matrices(self):
        self.ukf.P = np.diag([0.1, 0.2])
        self.ukf.Q = np.diag([1e-9, 1e-5])
        self.ukf.R = np.array([5.0e-04])

    def update_input_time(self, msg):
        new_time = msg.header.utime * 1e-6
        self.dt = new_time - self.last_state_transition_time
        if self.dt < 0:
            self.dt = 0.0
        else:
            self.last_state_transition_time = new_time

    def initialize_input_time(self, msg):
        self.last_state_transition_time = msg.header.utime * 1e-6

    def ukf_predict(self):
        self.ukf.predict(dt=self.dt, u=self.last_control_input)

    def print_notice_if_first(self):
        if not self.printed_filter_start_notice:
            self.node.log.info("Starting filter")
            self.printed_filter_start_notice = True

    def imu_data_callback(self, data):
        if self.in_callback:
            return
        self.in_callback = True
        if self.ready_to_filter:
            self.print_notice_if_first()
            self.update_input_time(data)
            self.ukf_predict()
            self.publish_current_state()
        self.last_control_input = np.array([data.linear_acceleration[2]])
        self.in_callback = False

    def ir_data_callback(self, data):
        if self.in_callback:
            return
        self.in_callback = True
        if self.ready_to_filter:
            self.print_notice_if_first()
            self.update_input_time(data)
            self.ukf_predict()
            measurement_z = np.array([data.range])
            self.ukf.update(measurement_z)
            self.publish_current_state()
        else:
            self.initialize_input_time(data)
            self.ukf.x[0] = data.range
            self.ukf.x[1] = 0.0
            self.ukf.P[0, 0] = self.ukf.R[0]
            self.got_ir = True
            self.check_if_ready_to_filter()
            self.publish_current_state()
        self.in_callback = False

    def check_if_ready_to_filter(self):
        self.ready_to_filter = self.got_ir

    def publish_current_state(self):
        state_msg = state_t()
        state_msg.header.utime = int(self.last_state_transition_time * 1e6)
        state_msg.header.frame_id = "global"
        state_msg.estimator = "ukf2d_student"
        state_msg.n = 2
        state_msg.mean = [float(self.ukf.x[0]), float(self.ukf.x[1])]
        state_msg.covariance = [
            [float(self.ukf.P[0, 0]), float(self.ukf.P[0, 1])],
            [float(self.ukf.P[1, 0]), float(self.ukf.P[1, 1])],
        ]
        self.state_pub.publish(state_msg)

    def state_transition_function(self, x, dt, u):
        F = np.array([[1, dt], [0, 1]])
        B = np.array([[0.5 * dt**2], [dt]])
        return np.dot(F, x) + np.dot(B, u)

    def measurement_function(self, x):
        H = np.array([[1.0, 0]])
        hx_output = np.dot(H, x)
        return hx_output

    def start_loop(self):
        rate = self.node.rate(self.loop_hz)
        while self.node.ok():
            rate.sleep()
