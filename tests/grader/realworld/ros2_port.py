"""Shaped like a ROS 2 port: the measurement noise and model live in the port's own attributes
and are passed to update(z, R=..., hx=...); the clock is an integer microsecond stamp."""

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import imu_t, range_t, state_t

RANGE_VARIANCE = 5e-4
ACCEL_NOISE = 0.05


class UKFStateEstimator2D:
    def __init__(self, node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz
        self.ready_to_filter = False
        self.in_callback = False
        self.stamp_us = None
        self.a_z = 0.0
        self.range_cov = np.eye(1) * RANGE_VARIANCE
        self.initialize_ukf()
        self.state_pub = node.publisher(node.keys.state("ukf2d_student"), state_t)
        self.range_sub = node.subscribe(node.keys.range, range_t, self.ir_data_callback)
        self.imu_sub = node.subscribe(node.keys.imu, imu_t, self.imu_data_callback)

    def initialize_ukf(self):
        self.ukf = UnscentedKalmanFilter(
            dim_x=2,
            dim_z=1,
            dt=0.02,
            hx=self.measurement_function,
            fx=self.state_transition_function,
            points=MerweScaledSigmaPoints(2, alpha=0.1, beta=2.0, kappa=1.0),
        )
        self.initialize_ukf_matrices()

    def initialize_ukf_matrices(self):
        self.ukf.P = np.diag([1.0, 0.25])
        self.ukf.Q = np.zeros((2, 2))
        self.ukf.R = self.range_cov

    def range_model(self, state):
        return state[:1]

    def state_transition_function(self, x, dt, u):
        z, v = x
        return np.array([z + v * dt + 0.5 * u[0] * dt**2, v + u[0] * dt])

    def measurement_function(self, x):
        return self.range_model(x)

    def initialize_input_time(self, msg):
        self.stamp_us = msg.header.utime

    def advance(self, stamp_us):
        """Predict to stamp_us, never backwards; False for a message older than the estimate."""
        dt = (stamp_us - self.stamp_us) / 1e6
        if dt < 0:
            return False
        q = ACCEL_NOISE * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        self.ukf.Q = q
        self.ukf.predict(dt=dt, u=np.array([self.a_z]))
        self.stamp_us = stamp_us
        return True

    def ir_data_callback(self, msg):
        if self.in_callback:
            return
        self.in_callback = True
        try:
            if not self.ready_to_filter:
                self.initialize_input_time(msg)
                self.ukf.x = np.array([msg.range, 0.0])
                self.ukf.P[0, 0] = self.range_cov[0, 0]
                self.ready_to_filter = True
            else:
                if self.advance(msg.header.utime):
                    self.ukf.update(np.array([msg.range]), R=self.range_cov, hx=self.range_model)
            self.publish_current_state()
        finally:
            self.in_callback = False

    def imu_data_callback(self, msg):
        if self.in_callback:
            return
        self.in_callback = True
        try:
            if self.ready_to_filter:
                self.advance(msg.header.utime)
                self.publish_current_state()
            self.a_z = float(msg.linear_acceleration[2])
        finally:
            self.in_callback = False

    def publish_current_state(self):
        out = state_t()
        out.header.utime = self.stamp_us
        out.header.frame_id = "odom"
        out.estimator = "ukf2d_student"
        out.n = 2
        out.mean = self.ukf.x.tolist()
        out.covariance = self.ukf.P.tolist()
        self.state_pub.publish(out)

    def start_loop(self):
        rate = self.node.rate(self.loop_hz)
        while self.node.ok():
            rate.sleep()
