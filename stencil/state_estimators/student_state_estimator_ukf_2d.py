"""A 2D Unscented Kalman Filter for the PiDrone: altitude z and vertical velocity z_dot.

State:        x = [z, z_dot]           (metres, metres per second, z up from the floor)
Control:      u = [a_z]                (IMU vertical acceleration, m/s^2, gravity removed)
Measurement:  z_meas = [range]         (downward IR / time-of-flight range, metres)

The filter runs on the pidrone Node API (the rospy of this course): `node.subscribe(key, type,
callback)`, `node.publisher(key, type)`, `node.rate(hz)`, `node.ok()`. Header times are in
microseconds (`msg.header.utime`) on the sensor's own clock: take dt from them, never from the
wall clock, so a replay of a flight gives exactly the numbers the flight gave.

Run it against the simulator:
    pidrone up --student state_estimators/student_state_estimator_ukf_2d.py \
        --primary ukf2d --others simulator ema --ir_var 0.0005
"""

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from pidrone.interfaces import Node, imu_t, range_t, state_t

ESTIMATOR_NAME = "ukf2d_student"


class UKFStateEstimator2D:
    """2D UKF estimating the drone's altitude and vertical velocity.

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
        # The handout's simple callback-blocking scheme: callbacks run on the transport's
        # threads, so a callback that finds another one running drops its message
        self.in_callback = False

        self.last_time = None  # header time of the current estimate, seconds
        self.dt = 0.0
        self.last_control_input = np.array([0.0])
        self.last_measurement_vector = None

        self.initialize_ukf()

        self.state_pub = node.publisher(node.keys.state(ESTIMATOR_NAME), state_t)
        node.subscribe(node.keys.range, range_t, self.ir_data_callback)
        node.subscribe(node.keys.imu, imu_t, self.imu_data_callback)

    def initialize_ukf(self):
        """Create the FilterPy UKF with Merwe's scaled sigma points."""
        self.state_vector_dim = 2
        self.measurement_vector_dim = 1
        sigma_points = MerweScaledSigmaPoints(
            n=self.state_vector_dim, alpha=0.1, beta=2.0, kappa=1.0
        )
        self.ukf = UnscentedKalmanFilter(
            dim_x=self.state_vector_dim,
            dim_z=self.measurement_vector_dim,
            dt=1.0 / self.loop_hz,
            hx=self.measurement_function,
            fx=self.state_transition_function,
            points=sigma_points,
        )
        self.initialize_ukf_matrices()

    def initialize_ukf_matrices(self):
        """Initialise the covariance matrices: process noise Q and measurement noise R."""
        # Process noise. Q models random acceleration of variance `accel_var` (m/s^2)^2 acting
        # over each prediction; it depends on dt, so update_input_time() recomputes it before
        # every prediction. Tune the filter by scaling this one number (handout: "the scalar
        # that multiplies the values of the matrix self.ukf.Q").
        self.accel_var = 0.05
        self.ukf.Q = self.process_noise(1.0 / self.loop_hz)

        # Keep the velocity variance modest: the drone may be moving when the filter starts.
        self.ukf.P = np.diag([1.0, 0.1])

        # TODO (Written Section 1.3.3): set the measurement covariance R (1x1) to the sample
        # variance of your IR sensor, from ir_sample_variance_calculation.py.
        raise NotImplementedError("TODO 1.3.3: set self.ukf.R")

    def process_noise(self, dt):
        """Discrete white-acceleration process noise for [z, z_dot] over dt seconds (2x2)."""
        return self.accel_var * np.array([[dt**4 / 4.0, dt**3 / 2.0], [dt**3 / 2.0, dt**2]])

    def update_input_time(self, msg):
        """Compute self.dt, the seconds since the current estimate, from a message's header
        time, and refresh Q for that interval. Call it before each prediction."""
        time = msg.header.utime / 1e6
        self.dt = time - self.last_time
        if self.dt < 0.0:
            # an out-of-order message: never predict backwards in time
            self.node.log.warning("header time went back %.1f ms: dt = 0", -self.dt * 1e3)
            self.dt = 0.0
        else:
            self.last_time = time
        self.ukf.Q = self.process_noise(self.dt)

    def initialize_input_time(self, msg):
        """Start the filter's clock at a message's header time (seconds)."""
        self.last_time = msg.header.utime / 1e6

    def state_transition_function(self, x, dt, u):
        """The motion model: propagate state x = [z, z_dot] forward by dt seconds under the
        control input u = [a_z] (shape (1,)). Returns the predicted state, shape (2,).
        """
        # TODO (Written Section 1.2.2): implement the state transition with constant
        # acceleration kinematics, x' = F x + B u, and return it as a (2,) array.
        raise NotImplementedError("TODO 1.2.2 in state_transition_function")

    def measurement_function(self, x):
        """The measurement model: the range the IR sensor would read in state x.
        Returns shape (1,), like the measurement vector.
        """
        # TODO (Written Section 1.3.2): implement h(x) = H x for this state and measurement.
        raise NotImplementedError("TODO 1.3.2 in measurement_function")

    def ir_data_callback(self, data):
        """Handle a range reading: initialise the filter on the first one; afterwards predict
        to the reading's time and update with it."""
        if self.in_callback:
            return
        self.in_callback = True
        try:
            self.last_measurement_vector = np.array([data.range])
            if self.ready_to_filter:
                # TODO (Asynchronous Inputs): predict forward to this reading's time, holding
                # the last control input, then update with the measurement vector.
                raise NotImplementedError("TODO predict and update in ir_data_callback")
            else:
                # TODO (Initialize the Filter): start the clock with initialize_input_time,
                # set the state estimate x from this reading (z_dot = 0), and the position
                # variance in P from the IR variance.
                # Then set self.ready_to_filter to True: the next readings predict and update.
                raise NotImplementedError("TODO: initialize in ir_data_callback")
            self.publish_current_state()
        finally:
            self.in_callback = False

    def imu_data_callback(self, data):
        """Handle an IMU reading: predict to its time with the control input that held until
        now, then keep its vertical acceleration as the new control input."""
        if self.in_callback:
            return
        self.in_callback = True
        try:
            if self.ready_to_filter:
                # TODO (Asynchronous Inputs): predict forward to this message's time.
                # Then publish the new estimate with publish_current_state().
                raise NotImplementedError("TODO predict in imu_data_callback")
            self.last_control_input = np.array([data.linear_acceleration[2]])
        finally:
            self.in_callback = False

    def publish_current_state(self):
        """Publish the current estimate (x, P) as a state_t, stamped with its header time."""
        msg = state_t()
        msg.header.utime = round(self.last_time * 1e6)
        msg.header.frame_id = "world_z_up"
        msg.estimator = ESTIMATOR_NAME
        msg.n = self.state_vector_dim
        msg.mean = [float(v) for v in np.ravel(self.ukf.x)]
        msg.covariance = [[float(v) for v in row] for row in np.reshape(self.ukf.P, (2, 2))]
        self.state_pub.publish(msg)

    def start_loop(self):
        """Run until the node shuts down; the callbacks do the filtering."""
        rate = self.node.rate(self.loop_hz)
        while self.node.ok():
            rate.sleep()
