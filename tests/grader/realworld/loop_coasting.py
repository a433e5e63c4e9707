"""A loop-form filter that also coasts: each tick it predicts to the newest input's header time
(the new reading's, and then updates with it, else the newest IMU message's), holding the last
acceleration; the callbacks keep the inputs under the handout's in_callback flag."""

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import imu_t, range_t, state_t


class UKFStateEstimator2D:
    def __init__(self, node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz
        self.ready_to_filter = False
        self.in_callback = False
        self.t_est = None
        self.last_control_input = np.array([0.0])
        self.last_imu_time = None
        self.last_measurement_vector = None
        self.measurement_time = None
        self.initialize_ukf()
        self.state_pub = node.publisher(node.keys.state("ukf2d_student"), state_t)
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
        self.ukf.Q = np.zeros((2, 2))
        self.ukf.P = np.diag([1.0, 0.1])
        self.ukf.R = np.array([[5e-4]])

    def state_transition_function(self, x, dt, u):
        return np.array([x[0] + dt * x[1] + 0.5 * dt * dt * u[0], x[1] + dt * u[0]])

    def measurement_function(self, x):
        return np.array([x[0]])

    def initialize_input_time(self, msg):
        self.t_est = msg.header.utime / 1e6

    def predict_to(self, t):
        dt = t - self.t_est
        if dt <= 0.0:
            return False
        self.ukf.Q = 0.05 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        self.ukf.predict(dt=dt, u=self.last_control_input)
        self.t_est = t
        return True

    def ir_data_callback(self, data):
        if self.in_callback:
            return
        self.in_callback = True
        if not self.ready_to_filter:
            self.initialize_input_time(data)
            self.ukf.x = np.array([data.range, 0.0])
            self.ukf.P[0, 0] = self.ukf.R[0, 0]
            self.ready_to_filter = True
            self.publish_current_state()
        else:
            self.last_measurement_vector = np.array([data.range])
            self.measurement_time = data.header.utime / 1e6
        self.in_callback = False

    def imu_data_callback(self, data):
        if self.in_callback:
            return
        self.in_callback = True
        self.imu_sample = (data.header.utime / 1e6, data.linear_acceleration[2])
        self.in_callback = False

    def publish_current_state(self):
        msg = state_t()
        msg.header.utime = round(self.t_est * 1e6)
        msg.estimator = "ukf2d_student"
        msg.n = 2
        msg.mean = [float(v) for v in self.ukf.x]
        msg.covariance = [[float(v) for v in row] for row in self.ukf.P]
        self.state_pub.publish(msg)

    def start_loop(self):
        rate = self.node.rate(self.loop_hz)
        self.imu_sample = None
        while self.node.ok():
            rate.sleep()
            if not self.ready_to_filter:
                continue
            changed = False
            sample, self.imu_sample = self.imu_sample, None
            z, self.last_measurement_vector = self.last_measurement_vector, None
            if z is not None:
                if self.predict_to(self.measurement_time):
                    self.ukf.update(z)
                    changed = True
            elif sample is not None:
                changed = self.predict_to(sample[0])
            if sample is not None:
                self.last_control_input = np.array([sample[1]])
            if changed:
                self.publish_current_state()
