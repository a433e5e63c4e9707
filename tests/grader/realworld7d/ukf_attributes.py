"""The filter configured through its attributes: before each update() the callback sets
self.ukf.R, self.ukf.hx, self.ukf.residual_z and self.ukf.z_mean for its sensor and calls
update(z) with nothing else; the frames helpers for the rotations, FilterPy's state_add to
keep the yaw in [-pi, pi), prediction and update in the callbacks."""

import threading

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import camera_pose_t, flow_t, frames, imu_t, range_t, state_t


class UKFStateEstimator7D:
    def __init__(self, node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz
        self.ready_to_filter = False
        self.lock = threading.Lock()
        self.last_time = None
        self.dt = 0.0
        self.accel = np.zeros(3)
        self.start_pose = None
        self.initialize_ukf()
        self.state_pub = node.publisher(node.keys.state("ukf7d_student"), state_t)
        node.subscribe(node.keys.imu, imu_t, self.imu_data_callback)
        node.subscribe(node.keys.range, range_t, self.ir_data_callback)
        node.subscribe(node.keys.flow, flow_t, self.optical_flow_data_callback)
        node.subscribe(node.keys.camera_pose, camera_pose_t, self.camera_pose_data_callback)

    def initialize_ukf(self):
        points = MerweScaledSigmaPoints(n=7, alpha=0.1, beta=2.0, kappa=3.0 - 7)
        self.ukf = UnscentedKalmanFilter(
            dim_x=7,
            dim_z=1,
            dt=1.0 / self.loop_hz,
            hx=self.measurement_function_ir,
            fx=self.state_transition_function,
            points=points,
            state_add=self.add_to_state,
        )
        self.initialize_ukf_matrices()

    def initialize_ukf_matrices(self):
        self.q_xy, self.q_z, self.q_yaw = 0.1, 0.05, 0.03
        self.ukf.Q = self.process_noise(1.0 / self.loop_hz)
        self.ukf.P = np.diag([1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 2.5])
        self.ir_R = np.array([[0.0005]])
        self.flow_R = 0.05**2 * np.eye(2)
        self.pose_R = 0.03**2 * np.eye(3)  # x, y in m^2 and yaw in rad^2, all 0.03 std
        self.ukf.R = self.ir_R

    def process_noise(self, dt):
        q = np.zeros((7, 7))
        block = np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        for i, var in enumerate((self.q_xy, self.q_xy, self.q_z)):
            q[i, i], q[i, i + 3] = var * block[0]
            q[i + 3, i], q[i + 3, i + 3] = var * block[1]
        q[6, 6] = self.q_yaw * dt
        return q

    def initialize_input_time(self, msg):
        self.last_time = msg.header.utime * 1e-6

    def update_input_time(self, msg):
        now = msg.header.utime * 1e-6
        self.dt = max(0.0, now - self.last_time)  # a late message predicts over 0
        self.last_time = max(self.last_time, now)
        self.ukf.Q = self.process_noise(self.dt)

    def state_transition_function(self, x, dt, u):
        acc = frames.level_to_world(x[6], u)
        new_x = np.copy(x)
        new_x[:3] = x[:3] + x[3:6] * dt + 0.5 * acc * dt**2
        new_x[3:6] = x[3:6] + acc * dt
        return new_x

    def measurement_function_ir(self, x):
        return x[2:3]

    def measurement_function_optical_flow(self, x):
        return frames.world_to_level(x[6], x[3:5])

    def measurement_function_camera_pose(self, x):
        return x[[0, 1, 6]]

    def residual_camera_pose(self, a, b):
        diff = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
        diff[2] = frames.wrap_angle(diff[2])
        return diff

    def mean_camera_pose(self, sigmas, weights):
        mean = np.dot(weights, sigmas)
        ref = sigmas[0, 2]
        offsets = [frames.wrap_angle(yaw - ref) for yaw in sigmas[:, 2]]
        mean[2] = frames.wrap_angle(ref + np.dot(weights, offsets))
        return mean

    def add_to_state(self, x, dx):
        out = x + dx
        out[6] = frames.wrap_angle(out[6])
        return out

    def use_sensor(self, R, hx, residual=np.subtract, z_mean=None):
        # FilterPy falls back on these attributes when update() is not given them
        self.ukf.R = R
        self.ukf.hx = hx
        self.ukf.residual_z = residual
        self.ukf.z_mean = z_mean

    def predict(self, msg):
        self.update_input_time(msg)
        self.ukf.predict(dt=self.dt, u=self.accel)

    def ir_data_callback(self, data):
        with self.lock:
            if self.ready_to_filter:
                self.predict(data)
                self.use_sensor(self.ir_R, self.measurement_function_ir)
                self.ukf.update(np.array([data.range]))
            else:
                self.initialize_input_time(data)
                x, y, yaw = self.start_pose if self.start_pose is not None else (0.0, 0.0, 0.0)
                self.ukf.x = np.array([x, y, data.range, 0.0, 0.0, 0.0, yaw])
                self.ukf.P[2, 2] = self.ir_R[0, 0]
                if self.start_pose is not None:
                    for i, j in ((0, 0), (1, 1), (6, 2)):
                        self.ukf.P[i, i] = self.pose_R[j, j]
                self.ready_to_filter = True
            self.publish_current_state()

    def imu_data_callback(self, data):
        with self.lock:
            if self.ready_to_filter:
                self.predict(data)
                self.publish_current_state()
            self.accel = frames.level_acceleration(data)

    def optical_flow_data_callback(self, data):
        with self.lock:
            if not self.ready_to_filter or data.quality == 0:
                return
            self.predict(data)
            self.use_sensor(self.flow_R, self.measurement_function_optical_flow)
            self.ukf.update(np.array([data.vx, data.vy]))
            self.publish_current_state()

    def camera_pose_data_callback(self, data):
        with self.lock:
            if not data.valid:
                return
            if not self.ready_to_filter:
                self.start_pose = (data.x, data.y, data.yaw)
                return
            self.predict(data)
            self.use_sensor(
                self.pose_R,
                self.measurement_function_camera_pose,
                self.residual_camera_pose,
                self.mean_camera_pose,
            )
            self.ukf.update(np.array([data.x, data.y, data.yaw]))
            self.publish_current_state()

    def publish_current_state(self):
        msg = state_t()
        msg.header.utime = int(self.last_time * 1e6 + 0.5)
        msg.header.frame_id = "world"
        msg.estimator = "ukf7d_student"
        msg.n = 7
        msg.mean = self.ukf.x.tolist()
        msg.covariance = self.ukf.P.tolist()
        self.state_pub.publish(msg)

    def start_loop(self):
        rate = self.node.rate(self.loop_hz)
        while self.node.ok():
            rate.sleep()
