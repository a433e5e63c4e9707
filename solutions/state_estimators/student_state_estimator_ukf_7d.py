"""A 7D Unscented Kalman Filter for the PiDrone: where the drone is over the floor, how fast it
moves, and which way its nose points.

State:        x = [x, y, z, x_dot, y_dot, z_dot, yaw]   (metres, m/s, radians; world frame, z up,
                                                        yaw counter-clockwise from the world x axis)
Control:      u = [a_x, a_y, a_z]      (IMU acceleration in the level frame, m/s^2, gravity removed)
Measurements: IR range        [z]                 (sensor/range, metres)
              optical flow    [v_x, v_y]          (sensor/flow, m/s in the level frame)
              camera pose     [x, y, yaw]         (sensor/camera_pose, metres and radians)

The model is course_docs/ukf7d.md (docs/ukf7d.md in your repository): read it first. The
rotations between the world and the level frame are in pidrone.interfaces.frames
(`level_to_world`, `world_to_level`, `wrap_angle`, `level_acceleration`), the indices of the
state in pidrone.interfaces.states (`X, Y, Z, X_DOT, Y_DOT, Z_DOT, YAW`).

As in the 2D filter, the filter runs on the pidrone Node API and takes dt from header times
(`msg.header.utime`, microseconds on the sensor's clock), never from the wall clock.

Run it against the simulator flying a square, beside the reference 7D filter:
    pidrone up --student state_estimators/student_state_estimator_ukf_7d.py \
        --primary ukf7d --others simulator ukf7d
"""

import math
import threading

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import Node, camera_pose_t, flow_t, frames, imu_t, range_t, state_t
from pidrone.interfaces.states import X_DOT, YAW, Z_DOT, X, Y, Z

ESTIMATOR_NAME = "ukf7d_student"
POSITION = slice(X, Z + 1)  # x[POSITION] is [x, y, z]
VELOCITY = slice(X_DOT, Z_DOT + 1)  # x[VELOCITY] is [x_dot, y_dot, z_dot]


class UKFStateEstimator7D:
    """7D UKF estimating the drone's position, velocity and yaw.

    Parameters
    ----------
    node : the pidrone Node this estimator subscribes and publishes on
    loop_hz : rate of the main loop in start_loop (the handout's -hz flag)
    ir_throttled, imu_throttled : kept for the handout's flags; the launcher throttles
    """

    def __init__(self, node: Node, loop_hz=30.0, ir_throttled=False, imu_throttled=False):
        self.node = node
        self.loop_hz = loop_hz
        self.ir_throttled = ir_throttled
        self.imu_throttled = imu_throttled

        # True once the first IR reading has initialised the state
        self.ready_to_filter = False
        # Callbacks run on the transport's threads. With four inputs, dropping a message that
        # finds another callback running (the 2D filter's scheme) would drop camera poses,
        # the only readings of the yaw; a lock makes each callback wait its turn instead.
        self.lock = threading.Lock()

        self.last_time = None  # header time of the current estimate, seconds
        self.dt = 0.0
        self.last_control_input = np.zeros(3)
        # The last valid camera pose heard before the filter starts: where it starts in x, y, yaw
        self.last_camera_pose = None

        self.initialize_ukf()

        self.state_pub = node.publisher(node.keys.state(ESTIMATOR_NAME), state_t)
        node.subscribe(node.keys.range, range_t, self.ir_data_callback)
        node.subscribe(node.keys.imu, imu_t, self.imu_data_callback)
        node.subscribe(node.keys.flow, flow_t, self.optical_flow_data_callback)
        node.subscribe(node.keys.camera_pose, camera_pose_t, self.camera_pose_data_callback)

    def initialize_ukf(self):
        """Create the FilterPy UKF with Merwe's scaled sigma points."""
        self.state_vector_dim = 7
        # Each sensor's update passes its own measurement function, R and size to update();
        # dim_z is only the size FilterPy starts with.
        self.measurement_vector_dim = 1
        # kappa = 3 - n, the usual choice for Gaussian noise (the 2D filter's 1 for its n = 2)
        sigma_points = MerweScaledSigmaPoints(
            n=self.state_vector_dim, alpha=0.1, beta=2.0, kappa=3.0 - self.state_vector_dim
        )
        self.ukf = UnscentedKalmanFilter(
            dim_x=self.state_vector_dim,
            dim_z=self.measurement_vector_dim,
            dt=1.0 / self.loop_hz,
            hx=self.measurement_function_ir,
            fx=self.state_transition_function,
            points=sigma_points,
            state_add=self.add_to_state,
        )
        self.initialize_ukf_matrices()

    def initialize_ukf_matrices(self):
        """Initialise the covariance matrices: process noise Q, the starting P, and each
        sensor's measurement noise R."""
        # Process noise. Random acceleration of variance accel_var_xy (m/s^2)^2 on x and y and
        # accel_var on z, as in the 2D filter, and a random walk of the yaw of yaw_var rad^2
        # a second: the model holds the yaw, so Q must let it turn as far as the drone turns
        # between two camera poses. update_input_time() recomputes Q for each prediction.
        self.accel_var_xy = 0.1
        self.accel_var = 0.05
        self.yaw_var = 0.03
        self.ukf.Q = self.process_noise(1.0 / self.loop_hz)

        # Before any camera pose, x, y and the yaw are unknown: wide variances. Keep the
        # velocity variances modest: the drone may be moving when the filter starts.
        self.ukf.P = np.diag([1.0, 1.0, 1.0, 0.1, 0.1, 0.1, (math.pi / 2) ** 2])

        # TODO (Written Section 1.3.6): set the three measurement covariances: the IR range's
        # (1x1, your sample variance, as in the 2D filter), the optical flow's (2x2, on v_x and
        # v_y) and the camera pose's (3x3, on x, y and yaw). The simulator's noise is
        # --flow-std 0.05 m/s, --pose-std 0.03 m and --pose-yaw-std 0.03 rad (standard
        # deviations: R holds variances).
        # STENCIL: raise NotImplementedError("TODO 1.3.6: set the three measurement covariances")
        # BEGIN SOLUTION
        self.measurement_cov_ir = np.array([[0.0005]])
        self.measurement_cov_optical_flow = np.diag([0.05**2, 0.05**2])
        self.measurement_cov_camera_pose = np.diag([0.03**2, 0.03**2, 0.03**2])
        # END SOLUTION

    def process_noise(self, dt):
        """Discrete process noise over dt seconds (7x7): white acceleration on each axis, each
        position with its velocity as in the 2D filter, and a random walk of the yaw."""
        block = np.array([[dt**4 / 4.0, dt**3 / 2.0], [dt**3 / 2.0, dt**2]])
        q = np.zeros((7, 7))
        for position, var in ((X, self.accel_var_xy), (Y, self.accel_var_xy), (Z, self.accel_var)):
            rows = [position, position + X_DOT]  # a position and its velocity
            q[np.ix_(rows, rows)] = var * block
        q[YAW, YAW] = self.yaw_var * dt
        return q

    def update_input_time(self, msg):
        """Compute self.dt, the seconds since the current estimate, from a message's header
        time, and refresh Q for that interval. Call it before each prediction."""
        time = msg.header.utime / 1e6
        self.dt = time - self.last_time
        if self.dt < 0.0:
            # an out-of-order message: never predict backwards in time
            self.node.warn.warning("dt", f"header time went back {-self.dt * 1e3:.1f} ms: dt = 0")
            self.dt = 0.0
        else:
            self.last_time = time
        self.ukf.Q = self.process_noise(self.dt)

    def initialize_input_time(self, msg):
        """Start the filter's clock at a message's header time (seconds)."""
        self.last_time = msg.header.utime / 1e6

    def state_transition_function(self, x, dt, u):
        """The motion model: propagate state x = [x, y, z, x_dot, y_dot, z_dot, yaw] forward by
        dt seconds under the control input u = [a_x, a_y, a_z], the acceleration in the level
        frame (shape (3,)). Returns the predicted state, shape (7,).
        """
        # TODO (Written Section 1.2): turn the level acceleration into the world frame by the
        # yaw of this state x (frames.level_to_world), then apply the constant-acceleration
        # kinematics to each of x, y and z. The yaw is held: the model has no yaw rate.
        # STENCIL: raise NotImplementedError("TODO 1.2 in state_transition_function")
        # BEGIN SOLUTION
        a_world = frames.level_to_world(x[YAW], u)
        x_new = np.array(x, dtype=float)
        x_new[POSITION] += x[VELOCITY] * dt + 0.5 * a_world * dt * dt
        x_new[VELOCITY] += a_world * dt
        return x_new
        # END SOLUTION

    def measurement_function_ir(self, x):
        """The range the IR sensor would read in state x (already tilt-compensated: the
        height). Returns shape (1,)."""
        # TODO (Written Section 1.3.1): implement h_range(x).
        # STENCIL: raise NotImplementedError("TODO 1.3.1 in measurement_function_ir")
        # BEGIN SOLUTION
        return np.array([x[Z]])
        # END SOLUTION

    def measurement_function_optical_flow(self, x):
        """The optical flow the downward camera would measure in state x: the velocity in the
        level frame of a drone heading x[YAW]. Returns shape (2,)."""
        # TODO (Written Section 1.3.2): implement h_flow(x) (frames.world_to_level).
        # STENCIL: raise NotImplementedError("TODO 1.3.2 in measurement_function_optical_flow")
        # BEGIN SOLUTION
        return frames.world_to_level(x[YAW], x[VELOCITY][:2])
        # END SOLUTION

    def measurement_function_camera_pose(self, x):
        """The camera pose the map matching would find in state x. Returns shape (3,)."""
        # TODO (Written Section 1.3.4): implement h_pose(x).
        # STENCIL: raise NotImplementedError("TODO 1.3.4 in measurement_function_camera_pose")
        # BEGIN SOLUTION
        return np.array([x[X], x[Y], x[YAW]])
        # END SOLUTION

    def residual_camera_pose(self, a, b):
        """FilterPy's residual_z for the pose update: a - b of two poses [x, y, yaw]. Returns
        shape (3,)."""
        # TODO (Written Section 1.3.5): the difference of two yaws is an angle: wrap it into
        # [-pi, pi) (frames.wrap_angle), so that a heading of 179 degrees measured as -179 is
        # 2 degrees off, not 358.
        # STENCIL: raise NotImplementedError("TODO 1.3.5 in residual_camera_pose")
        # BEGIN SOLUTION
        y = np.subtract(a, b)
        y[2] = frames.wrap_angle(y[2])
        return y
        # END SOLUTION

    def mean_camera_pose(self, sigmas, weights):
        """FilterPy's z_mean_fn for the pose update: the weighted mean of the sigma points'
        poses (shape (15, 3)), their yaws averaged on the circle. Returns shape (3,)."""
        mean = np.dot(weights, sigmas)
        # Each yaw as its offset from the first sigma point's (the one at the mean), the short
        # way round: yaws of 3.1 and -3.1 average to pi, not 0.
        reference = sigmas[0, 2]
        offsets = np.array([frames.wrap_angle(yaw - reference) for yaw in sigmas[:, 2]])
        mean[2] = frames.wrap_angle(reference + np.dot(weights, offsets))
        return mean

    def add_to_state(self, x, dx):
        """FilterPy's state_add: x + dx after an update, the yaw kept in [-pi, pi). The
        prediction never wraps it, so the sigma points of one prediction stay side by side."""
        x_new = np.add(x, dx)
        x_new[YAW] = frames.wrap_angle(x_new[YAW])
        return x_new

    def ir_data_callback(self, data):
        """Handle a range reading: initialise the filter on the first one; afterwards predict
        to the reading's time and update with it."""
        with self.lock:
            if self.ready_to_filter:
                # TODO (Asynchronous Inputs): predict forward to this reading's time, holding
                # the last control input, then update with the range, passing its measurement
                # function and R to update().
                # STENCIL: raise NotImplementedError("TODO predict and update in ir_data_callback")
                # BEGIN SOLUTION
                self.update_input_time(data)
                self.ukf.predict(dt=self.dt, u=self.last_control_input)
                self.ukf.update(
                    np.array([data.range]),
                    R=self.measurement_cov_ir,
                    hx=self.measurement_function_ir,
                )
                # END SOLUTION
            else:
                # TODO (Initialize the Filter): start the clock with initialize_input_time, set
                # z from this reading (every velocity 0) and its variance in P from the IR's R;
                # x, y and the yaw from self.last_camera_pose when a pose came before, with
                # their variances from the pose's R (else 0, with P's wide variances).
                # Then set self.ready_to_filter to True: the next readings predict and update.
                # STENCIL: raise NotImplementedError("TODO: initialize in ir_data_callback")
                # BEGIN SOLUTION
                self.initialize_input_time(data)
                self.ukf.x = np.zeros(self.state_vector_dim)
                self.ukf.x[Z] = data.range
                self.ukf.P[Z, Z] = self.measurement_cov_ir[0, 0]
                if self.last_camera_pose is not None:
                    self.ukf.x[[X, Y, YAW]] = self.last_camera_pose
                    self.ukf.P[X, X] = self.measurement_cov_camera_pose[0, 0]
                    self.ukf.P[Y, Y] = self.measurement_cov_camera_pose[1, 1]
                    self.ukf.P[YAW, YAW] = self.measurement_cov_camera_pose[2, 2]
                self.ready_to_filter = True
                # END SOLUTION
            self.publish_current_state()

    def imu_data_callback(self, data):
        """Handle an IMU reading: predict to its time with the control input that held until
        now, then keep its level-frame acceleration as the new control input."""
        with self.lock:
            if self.ready_to_filter:
                # TODO (Asynchronous Inputs): predict forward to this message's time.
                # Then publish the new estimate with publish_current_state().
                # STENCIL: raise NotImplementedError("TODO predict in imu_data_callback")
                # BEGIN SOLUTION
                self.update_input_time(data)
                self.ukf.predict(dt=self.dt, u=self.last_control_input)
                self.publish_current_state()
                # END SOLUTION
            # imu_t's acceleration is in the world frame; the model's control input is the
            # level frame's (the flight controller's yaw taken out, docs/ukf7d.md)
            self.last_control_input = frames.level_acceleration(data)

    def optical_flow_data_callback(self, data):
        """Handle an optical flow reading: predict to its time and update with its velocity."""
        if data.quality == 0:
            return  # the camera saw no flow: there is no velocity in it
        with self.lock:
            if not self.ready_to_filter:
                return
            # TODO (Asynchronous Inputs): predict forward to this reading's time, then update
            # with [vx, vy], the flow's measurement function and R.
            # STENCIL: raise NotImplementedError("TODO predict and update in the flow callback")
            # BEGIN SOLUTION
            self.update_input_time(data)
            self.ukf.predict(dt=self.dt, u=self.last_control_input)
            self.ukf.update(
                np.array([data.vx, data.vy]),
                R=self.measurement_cov_optical_flow,
                hx=self.measurement_function_optical_flow,
            )
            # END SOLUTION
            self.publish_current_state()

    def camera_pose_data_callback(self, data):
        """Handle a camera pose: before the filter starts, keep it as where to start; then
        predict to its time and update with it, the yaw on the circle."""
        if not data.valid:
            return  # the image matched nothing on the map: x, y and yaw mean nothing
        with self.lock:
            if not self.ready_to_filter:
                self.last_camera_pose = (data.x, data.y, data.yaw)
                return
            # TODO (Asynchronous Inputs): predict forward to this reading's time, then update
            # with [x, y, yaw], the pose's measurement function and R. For this update only,
            # set the UKF's residual_z to residual_camera_pose and its z_mean to
            # mean_camera_pose; set them back to np.subtract and None after it (the range
            # and the flow hold no angle).
            # STENCIL: raise NotImplementedError("TODO predict and update in the pose callback")
            # BEGIN SOLUTION
            self.update_input_time(data)
            self.ukf.predict(dt=self.dt, u=self.last_control_input)
            self.ukf.residual_z = self.residual_camera_pose
            self.ukf.z_mean = self.mean_camera_pose
            try:
                self.ukf.update(
                    np.array([data.x, data.y, data.yaw]),
                    R=self.measurement_cov_camera_pose,
                    hx=self.measurement_function_camera_pose,
                )
            finally:
                self.ukf.residual_z = np.subtract
                self.ukf.z_mean = None
            # END SOLUTION
            self.publish_current_state()

    def publish_current_state(self):
        """Publish the current estimate (x, P) as a state_t (n = 7), stamped with its header
        time."""
        msg = state_t()
        msg.header.utime = round(self.last_time * 1e6)
        msg.header.frame_id = "world_z_up"
        msg.estimator = ESTIMATOR_NAME
        msg.n = self.state_vector_dim
        msg.mean = [float(v) for v in np.ravel(self.ukf.x)]
        msg.covariance = [[float(v) for v in row] for row in np.reshape(self.ukf.P, (7, 7))]
        self.state_pub.publish(msg)

    def start_loop(self):
        """Run until the node shuts down; the callbacks do the filtering."""
        rate = self.node.rate(self.loop_hz)
        while self.node.ok():
            rate.sleep()
