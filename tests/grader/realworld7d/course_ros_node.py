"""Shaped like the original course's ROS node, ported: an initialize_node() that makes the
publisher and the subscribers, got_ir and check_if_ready_to_filter(), print_notice_if_first(),
a ukf_predict() helper, the lock taken with acquire() and released in finally, header stamps
turned to seconds by a helper of its own, R_z built as a 3x3 matrix for np.dot, and the camera
pose message itself kept until the first range."""

import threading

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import camera_pose_t, flow_t, frames, imu_t, range_t, state_t


def stamp_to_sec(header):
    # what header.stamp.to_sec() was under ROS
    return header.utime * 1e-6


def rot_z(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class UKFStateEstimator7D:
    def __init__(self, node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz
        self.ir_throttled = ir_throttled
        self.imu_throttled = imu_throttled
        self.ready_to_filter = False
        self.printed_filter_start_notice = False
        self.got_ir = False
        self.lock = threading.Lock()

        self.initialize_ukf()

        # The last time that we received an input and formed a prediction
        self.last_state_transition_time = None
        self.dt = None
        self.last_control_input = np.array([0.0, 0.0, 0.0])
        # the last valid camera_pose_t heard before the filter starts
        self.last_camera_pose_msg = None

        self.initialize_node()

    def initialize_node(self):
        keys = self.node.keys
        self.state_pub = self.node.publisher(keys.state("ukf7d_student"), state_t)
        self.node.subscribe(keys.imu, imu_t, self.imu_data_callback)
        self.node.subscribe(keys.range, range_t, self.ir_data_callback)
        self.node.subscribe(keys.flow, flow_t, self.optical_flow_data_callback)
        self.node.subscribe(keys.camera_pose, camera_pose_t, self.camera_pose_data_callback)

    def initialize_ukf(self):
        self.state_vector_dim = 7
        self.measurement_vector_dim = 1
        sigma_points = MerweScaledSigmaPoints(
            n=self.state_vector_dim, alpha=0.1, beta=2.0, kappa=(3.0 - self.state_vector_dim)
        )
        self.ukf = UnscentedKalmanFilter(
            dim_x=self.state_vector_dim,
            dim_z=self.measurement_vector_dim,
            dt=1.0,
            hx=self.measurement_function_ir,
            fx=self.state_transition_function,
            points=sigma_points,
        )
        self.initialize_ukf_matrices()

    def initialize_ukf_matrices(self):
        self.ukf.P = np.diag([1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 2.0])
        self.sigma_a_xy_sq = 0.1
        self.sigma_a_z_sq = 0.05
        self.sigma_yaw_sq = 0.03
        self.ukf.Q = self.compute_Q(1.0 / self.loop_hz)
        self.measurement_cov_ir = np.array([[5.0e-04]])
        self.measurement_cov_optical_flow = np.diag([2.5e-03, 2.5e-03])
        self.measurement_cov_camera_pose = np.diag([9.0e-04, 9.0e-04, 9.0e-04])

    def compute_Q(self, dt):
        G = np.zeros((7, 4))  # how each noise (a_x, a_y, a_z, yaw) enters the state
        for axis in range(3):
            G[axis, axis] = 0.5 * dt**2
            G[axis + 3, axis] = dt
        G[6, 3] = np.sqrt(dt)  # a random walk: its std grows with sqrt(dt)
        noise = np.diag(
            [self.sigma_a_xy_sq, self.sigma_a_xy_sq, self.sigma_a_z_sq, self.sigma_yaw_sq]
        )
        return np.dot(G, np.dot(noise, G.T))

    def update_input_time(self, msg):
        new_time = stamp_to_sec(msg.header)
        self.dt = new_time - self.last_state_transition_time
        if self.dt < 0:
            self.dt = 0.0  # out of order: no going back in time
        else:
            self.last_state_transition_time = new_time
        self.ukf.Q = self.compute_Q(self.dt)

    def initialize_input_time(self, msg):
        self.last_state_transition_time = stamp_to_sec(msg.header)

    def ukf_predict(self):
        self.ukf.predict(dt=self.dt, u=self.last_control_input)

    def print_notice_if_first(self):
        if not self.printed_filter_start_notice:
            self.node.log.info("Starting filter")
            self.printed_filter_start_notice = True

    def check_if_ready_to_filter(self):
        self.ready_to_filter = self.got_ir

    def state_transition_function(self, x, dt, u):
        accel_world = np.dot(rot_z(x[6]), u)
        F = np.eye(7)
        F[0:3, 3:6] = dt * np.eye(3)
        B = np.zeros((7, 3))
        B[0:3, :] = 0.5 * dt**2 * np.eye(3)
        B[3:6, :] = dt * np.eye(3)
        return np.dot(F, x) + np.dot(B, accel_world)

    def measurement_function_ir(self, x):
        H = np.zeros((1, 7))
        H[0, 2] = 1.0
        return np.dot(H, x)

    def measurement_function_optical_flow(self, x):
        v_world = np.array([x[3], x[4], 0.0])
        return np.dot(rot_z(x[6]).T, v_world)[:2]

    def measurement_function_camera_pose(self, x):
        return np.array([x[0], x[1], x[6]])

    def residual_camera_pose(self, a, b):
        y = np.subtract(a, b)
        y[2] = frames.wrap_angle(y[2])
        return y

    def mean_camera_pose(self, sigmas, weights):
        mean = np.dot(weights, sigmas)
        reference = sigmas[0, 2]
        offsets = np.array([frames.wrap_angle(yaw - reference) for yaw in sigmas[:, 2]])
        mean[2] = frames.wrap_angle(reference + np.dot(weights, offsets))
        return mean

    def imu_data_callback(self, data):
        self.lock.acquire()
        try:
            if self.ready_to_filter:
                self.print_notice_if_first()
                self.update_input_time(data)
                self.ukf_predict()
                self.publish_current_state()
            self.last_control_input = frames.level_acceleration(data)
        finally:
            self.lock.release()

    def ir_data_callback(self, data):
        self.lock.acquire()
        try:
            if self.ready_to_filter:
                self.print_notice_if_first()
                self.update_input_time(data)
                self.ukf_predict()
                measurement_z = np.array([data.range])
                self.ukf.update(
                    measurement_z, hx=self.measurement_function_ir, R=self.measurement_cov_ir
                )
            else:
                self.initialize_input_time(data)
                self.ukf.x = np.zeros(7)
                self.ukf.x[2] = data.range
                self.ukf.P[2, 2] = self.measurement_cov_ir[0, 0]
                pose = self.last_camera_pose_msg
                if pose is not None:
                    self.ukf.x[0] = pose.x
                    self.ukf.x[1] = pose.y
                    self.ukf.x[6] = pose.yaw
                    self.ukf.P[0, 0] = self.measurement_cov_camera_pose[0, 0]
                    self.ukf.P[1, 1] = self.measurement_cov_camera_pose[1, 1]
                    self.ukf.P[6, 6] = self.measurement_cov_camera_pose[2, 2]
                self.got_ir = True
                self.check_if_ready_to_filter()
            self.publish_current_state()
        finally:
            self.lock.release()

    def optical_flow_data_callback(self, data):
        self.lock.acquire()
        try:
            if self.ready_to_filter and data.quality > 0:
                self.update_input_time(data)
                self.ukf_predict()
                measurement_z = np.array([data.vx, data.vy])
                self.ukf.update(
                    measurement_z,
                    hx=self.measurement_function_optical_flow,
                    R=self.measurement_cov_optical_flow,
                )
                self.publish_current_state()
        finally:
            self.lock.release()

    def camera_pose_data_callback(self, data):
        self.lock.acquire()
        try:
            if not data.valid:
                return
            if not self.ready_to_filter:
                self.last_camera_pose_msg = data
                return
            self.update_input_time(data)
            self.ukf_predict()
            measurement_z = np.array([data.x, data.y, data.yaw])
            self.ukf.residual_z = self.residual_camera_pose
            self.ukf.z_mean = self.mean_camera_pose
            try:
                self.ukf.update(
                    measurement_z,
                    hx=self.measurement_function_camera_pose,
                    R=self.measurement_cov_camera_pose,
                )
            finally:
                self.ukf.residual_z = np.subtract
                self.ukf.z_mean = None
            self.publish_current_state()
        finally:
            self.lock.release()

    def publish_current_state(self):
        state_msg = state_t()
        state_msg.header.utime = round(self.last_state_transition_time * 1e6)
        state_msg.header.frame_id = "global"
        state_msg.estimator = "ukf7d_student"
        state_msg.n = 7
        state_msg.mean = [float(v) for v in self.ukf.x]
        state_msg.covariance = [[float(self.ukf.P[i, j]) for j in range(7)] for i in range(7)]
        self.state_pub.publish(state_msg)

    def start_loop(self):
        rate = self.node.rate(self.loop_hz)
        while self.node.ok():
            rate.sleep()
