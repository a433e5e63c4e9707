"""Python lists where the stencil has arrays, the handout's simplified kinematics (u·dt on the
velocity only), R as a plain float."""

from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import imu_t, range_t, state_t


class UKFStateEstimator2D:
    def __init__(self, node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz
        self.ready_to_filter = False
        self.in_callback = False
        self.when = None
        self.accel = [0.0]
        self.initialize_ukf()
        self.pub = node.publisher(node.keys.state("ukf2d_student"), state_t)
        node.subscribe(node.keys.range, range_t, self.ir_data_callback)
        node.subscribe(node.keys.imu, imu_t, self.imu_data_callback)

    def initialize_ukf(self):
        pts = MerweScaledSigmaPoints(n=2, alpha=0.1, beta=2.0, kappa=1.0)
        self.ukf = UnscentedKalmanFilter(
            dim_x=2,
            dim_z=1,
            dt=0.033,
            hx=self.measurement_function,
            fx=self.state_transition_function,
            points=pts,
        )
        self.initialize_ukf_matrices()

    def initialize_ukf_matrices(self):
        self.ukf.Q = [[1e-9, 0.0], [0.0, 2e-5]]
        self.ukf.P = [[1.0, 0.0], [0.0, 0.1]]
        self.ukf.R = 5e-4

    def state_transition_function(self, x, dt, u):
        return [x[0] + x[1] * dt, x[1] + u[0] * dt]

    def measurement_function(self, x):
        return [x[0]]

    def initialize_input_time(self, msg):
        self.when = msg.header.utime * 1e-6

    def step_time(self, msg):
        now = msg.header.utime * 1e-6
        if now < self.when:
            return 0.0
        dt, self.when = now - self.when, now
        return dt

    def ir_data_callback(self, data):
        if self.in_callback:
            return
        self.in_callback = True
        if not self.ready_to_filter:
            self.initialize_input_time(data)
            self.ukf.x = [data.range, 0.0]
            self.ukf.P[0][0] = self.ukf.R
            self.ready_to_filter = True
        else:
            self.ukf.predict(dt=self.step_time(data), u=self.accel)
            self.ukf.update([data.range])
        self.publish_current_state()
        self.in_callback = False

    def imu_data_callback(self, data):
        if self.in_callback:
            return
        self.in_callback = True
        if self.ready_to_filter:
            self.ukf.predict(dt=self.step_time(data), u=self.accel)
            self.publish_current_state()
        self.accel = [data.linear_acceleration[2]]
        self.in_callback = False

    def publish_current_state(self):
        m = state_t()
        m.header.utime = int(round(self.when * 1e6))
        m.estimator = "ukf2d_student"
        m.n = 2
        m.mean = [float(self.ukf.x[0]), float(self.ukf.x[1])]
        p = self.ukf.P
        m.covariance = [[float(p[0][0]), float(p[0][1])], [float(p[1][0]), float(p[1][1])]]
        self.pub.publish(m)

    def start_loop(self):
        rate = self.node.rate(self.loop_hz)
        while self.node.ok():
            rate.sleep()
