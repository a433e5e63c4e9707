"""The 7-D filter in the handout's loop form: the callbacks only keep the newest inputs (the
IMU's level-frame acceleration, each sensor's latest reading), and start_loop() predicts to
each new reading's header time and fuses it, oldest first, once."""

import math

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import Node, camera_pose_t, flow_t, frames, imu_t, range_t, state_t

R_RANGE = np.array([[5e-4]])
R_FLOW = np.diag([0.05**2, 0.05**2])
R_POSE = np.diag([0.03**2, 0.03**2, 0.03**2])


class UKFStateEstimator7D:
    def __init__(self, node: Node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz
        self.started = False
        self.stamp = None  # header time (s) of the estimate
        self.accel = np.zeros(3)
        self.pose_before_start = None
        self.waiting = []  # (header time s, kind, z) read but not fused yet
        points = MerweScaledSigmaPoints(n=7, alpha=0.1, beta=2.0, kappa=-4.0)
        self.ukf = UnscentedKalmanFilter(
            dim_x=7, dim_z=1, dt=1.0 / loop_hz, hx=self.measurement_function_ir,
            fx=self.state_transition_function, points=points,
        )  # fmt: skip
        self.ukf.P = np.diag([1.0, 1.0, 1.0, 0.1, 0.1, 0.1, (math.pi / 2) ** 2])
        self.pub = node.publisher(node.keys.state("ukf7d_student"), state_t)
        node.subscribe(node.keys.range, range_t, self.ir_data_callback)
        node.subscribe(node.keys.imu, imu_t, self.imu_data_callback)
        node.subscribe(node.keys.flow, flow_t, self.optical_flow_data_callback)
        node.subscribe(node.keys.camera_pose, camera_pose_t, self.camera_pose_data_callback)

    def q_for(self, dt):
        block = np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        q = np.zeros((7, 7))
        for axis, var in ((0, 0.1), (1, 0.1), (2, 0.05)):
            q[np.ix_([axis, axis + 3], [axis, axis + 3])] = var * block
        q[6, 6] = 0.03 * dt
        return q

    def state_transition_function(self, x, dt, u):
        a = frames.level_to_world(x[6], u)
        out = np.array(x, dtype=float)
        out[0:3] += x[3:6] * dt + 0.5 * a * dt * dt
        out[3:6] += a * dt
        return out

    def measurement_function_ir(self, x):
        return np.array([x[2]])

    def measurement_function_optical_flow(self, x):
        return frames.world_to_level(x[6], x[3:5])

    def measurement_function_camera_pose(self, x):
        return np.array([x[0], x[1], x[6]])

    def residual_camera_pose(self, a, b):
        y = np.subtract(a, b)
        y[2] = frames.wrap_angle(y[2])
        return y

    def ir_data_callback(self, data):
        if self.started:
            self.waiting.append((data.header.utime * 1e-6, "range", [data.range]))
            return
        self.stamp = data.header.utime * 1e-6
        self.ukf.x = np.zeros(7)
        self.ukf.x[2] = data.range
        self.ukf.P[2, 2] = R_RANGE[0, 0]
        if self.pose_before_start is not None:
            self.ukf.x[[0, 1, 6]] = self.pose_before_start
            for i, j in ((0, 0), (1, 1), (6, 2)):
                self.ukf.P[i, i] = R_POSE[j, j]
        self.started = True
        self.publish_current_state()

    def imu_data_callback(self, data):
        self.accel = frames.level_acceleration(data)

    def optical_flow_data_callback(self, data):
        if self.started and data.quality > 0:
            self.waiting.append((data.header.utime * 1e-6, "flow", [data.vx, data.vy]))

    def camera_pose_data_callback(self, data):
        if not data.valid:
            return
        if not self.started:
            self.pose_before_start = (data.x, data.y, data.yaw)
        else:
            self.waiting.append((data.header.utime * 1e-6, "pose", [data.x, data.y, data.yaw]))

    def fuse(self, kind, z):
        if kind == "range":
            self.ukf.update(np.array(z), R=R_RANGE, hx=self.measurement_function_ir)
        elif kind == "flow":
            self.ukf.update(np.array(z), R=R_FLOW, hx=self.measurement_function_optical_flow)
        else:
            self.ukf.residual_z = self.residual_camera_pose
            try:
                self.ukf.update(np.array(z), R=R_POSE, hx=self.measurement_function_camera_pose)
            finally:
                self.ukf.residual_z = np.subtract

    def publish_current_state(self):
        msg = state_t()
        msg.header.utime = round(self.stamp * 1e6)
        msg.estimator = "ukf7d_student"
        msg.n = 7
        msg.mean = [float(v) for v in self.ukf.x]
        msg.covariance = [[float(v) for v in row] for row in self.ukf.P]
        self.pub.publish(msg)

    def start_loop(self):
        rate = self.node.rate(self.loop_hz)
        while self.node.ok():
            readings, self.waiting = sorted(self.waiting, key=lambda r: r[0]), []
            for stamp, kind, z in readings:
                dt = stamp - self.stamp
                if dt < 0.0:
                    continue  # older than the estimate: dropped
                self.ukf.Q = self.q_for(dt)
                self.ukf.predict(dt=dt, u=self.accel)
                self.stamp = stamp
                self.fuse(kind, z)
                self.publish_current_state()
            rate.sleep()
