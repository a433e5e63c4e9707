"""Every rotation written out by hand with cos and sin (no frames helper): the IMU's yaw read
off its quaternion, its world acceleration turned back into the level frame, u turned into the
world frame in the prediction, the flow's R_z(psi)^T; the yaw wrapped with atan2(sin, cos), in
the pose's residual and in the state after each pose update. Prediction and update in the
callbacks, behind a threading.Lock."""

import math
import threading

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import camera_pose_t, flow_t, imu_t, range_t, state_t


def angle_diff(a, b):
    # atan2 of sin and cos lands in (-pi, pi]: 3.1 - (-3.1) comes out as -0.08, not 6.2
    d = a - b
    return math.atan2(math.sin(d), math.cos(d))


def yaw_from_quaternion(q):
    # q is (w, x, y, z); the z-y-x yaw, the same formula as tf's euler_from_quaternion
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class UKFStateEstimator7D:
    def __init__(self, node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz
        self.ir_throttled = ir_throttled
        self.imu_throttled = imu_throttled
        self.lock = threading.Lock()
        self.ready_to_filter = False
        self.t_last = None  # seconds, header time of the estimate
        self.u_level = np.zeros(3)
        self.pose0 = None  # (x, y, yaw) of the last valid pose before the first range
        self.initialize_ukf()
        self.state_pub = node.publisher(node.keys.state("ukf7d_student"), state_t)
        node.subscribe(node.keys.range, range_t, self.ir_data_callback)
        node.subscribe(node.keys.imu, imu_t, self.imu_data_callback)
        node.subscribe(node.keys.flow, flow_t, self.optical_flow_data_callback)
        node.subscribe(node.keys.camera_pose, camera_pose_t, self.camera_pose_data_callback)

    def initialize_ukf(self):
        sp = MerweScaledSigmaPoints(7, alpha=0.1, beta=2.0, kappa=-4.0)
        self.ukf = UnscentedKalmanFilter(
            dim_x=7,
            dim_z=1,
            dt=1.0 / self.loop_hz,
            hx=self.measurement_function_ir,
            fx=self.state_transition_function,
            points=sp,
        )
        self.initialize_ukf_matrices()

    def initialize_ukf_matrices(self):
        self.ukf.P = np.diag([1.0, 1.0, 1.0, 0.1, 0.1, 0.1, (math.pi / 2) ** 2])
        self.ukf.Q = self.make_Q(1.0 / self.loop_hz)
        # my sample variance of the IR, and the simulator's std devs squared for the rest
        self.R_ir = np.array([[5.0e-4]])
        self.R_flow = np.diag([0.05**2, 0.05**2])
        self.R_pose = np.diag([0.03**2, 0.03**2, 0.03**2])

    def make_Q(self, dt):
        Q = np.zeros((7, 7))
        g = np.array([0.5 * dt * dt, dt])  # how a constant acceleration moves (p, v) over dt
        for i, q in ((0, 0.1), (1, 0.1), (2, 0.05)):
            idx = [i, i + 3]
            Q[np.ix_(idx, idx)] = q * np.outer(g, g)
        Q[6, 6] = 0.03 * dt
        return Q

    def state_transition_function(self, x, dt, u):
        c, s = math.cos(x[6]), math.sin(x[6])
        ax = c * u[0] - s * u[1]
        ay = s * u[0] + c * u[1]
        az = u[2]
        px, py, pz, vx, vy, vz, yaw = x
        return np.array(
            [
                px + vx * dt + 0.5 * ax * dt**2,
                py + vy * dt + 0.5 * ay * dt**2,
                pz + vz * dt + 0.5 * az * dt**2,
                vx + ax * dt,
                vy + ay * dt,
                vz + az * dt,
                yaw,
            ]
        )

    def measurement_function_ir(self, x):
        return np.array([x[2]])

    def measurement_function_optical_flow(self, x):
        # world velocity seen from a drone heading x[6]: rotate by -yaw
        c, s = math.cos(x[6]), math.sin(x[6])
        return np.array([c * x[3] + s * x[4], -s * x[3] + c * x[4]])

    def measurement_function_camera_pose(self, x):
        return np.array([x[0], x[1], x[6]])

    def residual_camera_pose(self, a, b):
        return np.array([a[0] - b[0], a[1] - b[1], angle_diff(a[2], b[2])])

    def level_accel(self, imu):
        # linear_acceleration is in the world frame: undo the IMU's own heading
        yaw = yaw_from_quaternion(imu.orientation)
        c, s = math.cos(yaw), math.sin(yaw)
        ax, ay, az = imu.linear_acceleration
        return np.array([c * ax + s * ay, -s * ax + c * ay, az])

    def initialize_input_time(self, msg):
        self.t_last = msg.header.utime / 1e6

    def predict_to(self, msg):
        t = msg.header.utime / 1e6
        dt = t - self.t_last
        if dt < 0:
            dt = 0.0  # came in late: fuse it where we are, don't go back
        else:
            self.t_last = t
        self.ukf.Q = self.make_Q(dt)
        self.ukf.predict(dt=dt, u=self.u_level)

    def ir_data_callback(self, data):
        with self.lock:
            if not self.ready_to_filter:
                self.initialize_input_time(data)
                x0 = np.zeros(7)
                x0[2] = data.range
                self.ukf.P[2, 2] = self.R_ir[0, 0]
                if self.pose0 is not None:
                    x0[0], x0[1], x0[6] = self.pose0
                    self.ukf.P[0, 0] = self.R_pose[0, 0]
                    self.ukf.P[1, 1] = self.R_pose[1, 1]
                    self.ukf.P[6, 6] = self.R_pose[2, 2]
                self.ukf.x = x0
                self.ready_to_filter = True
            else:
                self.predict_to(data)
                self.ukf.update(
                    np.array([data.range]), R=self.R_ir, hx=self.measurement_function_ir
                )
            self.publish_current_state()

    def imu_data_callback(self, data):
        with self.lock:
            if self.ready_to_filter:
                self.predict_to(data)
                self.publish_current_state()
            self.u_level = self.level_accel(data)

    def optical_flow_data_callback(self, data):
        if data.quality == 0:
            return
        with self.lock:
            if not self.ready_to_filter:
                return
            self.predict_to(data)
            self.ukf.update(
                np.array([data.vx, data.vy]),
                R=self.R_flow,
                hx=self.measurement_function_optical_flow,
            )
            self.publish_current_state()

    def camera_pose_data_callback(self, data):
        if not data.valid:
            return
        with self.lock:
            if not self.ready_to_filter:
                self.pose0 = (data.x, data.y, data.yaw)
                return
            self.predict_to(data)
            self.ukf.residual_z = self.residual_camera_pose
            self.ukf.update(
                np.array([data.x, data.y, data.yaw]),
                R=self.R_pose,
                hx=self.measurement_function_camera_pose,
            )
            self.ukf.residual_z = np.subtract
            # keep the heading in (-pi, pi] so it never winds up during a spin
            self.ukf.x[6] = angle_diff(self.ukf.x[6], 0.0)
            self.publish_current_state()

    def publish_current_state(self):
        msg = state_t()
        msg.header.utime = round(self.t_last * 1e6)
        msg.estimator = "ukf7d_student"
        msg.n = 7
        msg.mean = [float(v) for v in self.ukf.x]
        msg.covariance = [[float(v) for v in row] for row in self.ukf.P]
        self.state_pub.publish(msg)

    def start_loop(self):
        rate = self.node.rate(self.loop_hz)
        while self.node.ok():
            rate.sleep()
