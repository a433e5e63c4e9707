"""The handout's final form (Tune and Test): the callbacks only store the newest inputs, and
start_loop() predicts to each new reading's header time and fuses it once."""

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import Node, imu_t, range_t, state_t


class UKFStateEstimator2D:
    def __init__(self, node: Node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz
        self.ready_to_filter = False
        self.in_callback = False
        self.estimate_time = None  # header time (s) the estimate refers to
        self.accel = np.zeros(1)
        self.pending_range = None  # (header time s, range m) not fused yet
        self.initialize_ukf()
        self.pub = node.publisher(node.keys.state("ukf2d_student"), state_t)
        node.subscribe(node.keys.range, range_t, self.ir_data_callback)
        node.subscribe(node.keys.imu, imu_t, self.imu_data_callback)

    def initialize_ukf(self):
        points = MerweScaledSigmaPoints(n=2, alpha=0.1, beta=2.0, kappa=1.0)
        self.ukf = UnscentedKalmanFilter(
            dim_x=2,
            dim_z=1,
            dt=1.0 / self.loop_hz,
            hx=self.measurement_function,
            fx=self.state_transition_function,
            points=points,
        )
        self.initialize_ukf_matrices()

    def initialize_ukf_matrices(self):
        self.sigma_a2 = 0.05
        self.ukf.Q = self.noise_for(1.0 / self.loop_hz)
        self.ukf.P = np.diag([1.0, 0.1])
        self.ukf.R = np.array([[5e-4]])

    def noise_for(self, dt):
        g = np.array([[0.5 * dt * dt], [dt]])
        return self.sigma_a2 * (g @ g.T)

    def state_transition_function(self, x, dt, u):
        return np.array([x[0] + x[1] * dt + 0.5 * u[0] * dt * dt, x[1] + u[0] * dt])

    def measurement_function(self, x):
        return np.array([x[0]])

    def initialize_input_time(self, msg):
        self.estimate_time = msg.header.utime * 1e-6

    def update_input_time(self, msg):
        pass  # the loop keeps the clock

    def ir_data_callback(self, data):
        if not self.ready_to_filter:
            self.initialize_input_time(data)
            self.ukf.x = np.array([data.range, 0.0])
            self.ukf.P[0, 0] = self.ukf.R[0, 0]
            self.ready_to_filter = True
            self.publish_current_state()
            return
        self.pending_range = (data.header.utime * 1e-6, data.range)

    def imu_data_callback(self, data):
        self.accel = np.array([data.linear_acceleration[2]])

    def publish_current_state(self):
        msg = state_t()
        msg.header.utime = int(round(self.estimate_time * 1e6))
        msg.estimator = "ukf2d_student"
        msg.n = 2
        msg.mean = [float(v) for v in self.ukf.x]
        msg.covariance = [[float(v) for v in row] for row in self.ukf.P]
        self.pub.publish(msg)

    def start_loop(self):
        rate = self.node.rate(self.loop_hz)
        while self.node.ok():
            reading, self.pending_range = self.pending_range, None
            if self.ready_to_filter and reading is not None:
                stamp, value = reading
                dt = stamp - self.estimate_time
                if dt >= 0.0:
                    self.ukf.Q = self.noise_for(dt)
                    self.ukf.predict(dt=dt, u=self.accel)
                    self.ukf.update(np.array([value]))
                    self.estimate_time = stamp
                    self.publish_current_state()
            rate.sleep()
