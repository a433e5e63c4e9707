"""What each entry of a ``state_t``'s mean is: the layouts of the states the estimators publish.

    n = 1   [z]                          ema
    n = 2   [z, ż]                       ukf2d, ukf2d_student
    n = 7   [x, y, z, ẋ, ẏ, ż, ψ]        ukf7d, ukf7d_student (course_docs/ukf7d.md)

Metres, m/s and radians in the world frame (z up); ψ is the yaw, counter-clockwise from the
world x axis. Any other n is read as an altitude estimator's, z first and ż second: what every
viewer of a state did before the 7-D state came. A tool that shows or scores altitude
(analytics, the dashboard, fc_feed) asks ``altitude_index`` rather than reading ``mean[0]``, so
that a 7-D state is judged by its z and not by its x.

>>> altitude_index(2), altitude_index(7), vertical_velocity_index(7), altitude_index(0)
(0, 2, 5, None)
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from pidrone.interfaces.lcmtypes.pidrone.ground_truth_7d_t import ground_truth_7d_t
    from pidrone.interfaces.lcmtypes.pidrone.state_t import state_t

STATE_2D: tuple[str, ...] = ("z", "z_dot")
STATE_7D: tuple[str, ...] = ("x", "y", "z", "x_dot", "y_dot", "z_dot", "yaw")
# Indices into a 7-D mean (and the rows and columns of its covariance).
X, Y, Z, X_DOT, Y_DOT, Z_DOT, YAW = range(len(STATE_7D))


def altitude_index(n: int) -> int | None:
    """Where z is in a mean of ``n`` entries; None when there is none (n < 1)."""
    if n == len(STATE_7D):
        return Z
    return 0 if n >= 1 else None


def vertical_velocity_index(n: int) -> int | None:
    """Where ż is in a mean of ``n`` entries; None when there is none (n < 2)."""
    if n == len(STATE_7D):
        return Z_DOT
    return 1 if n >= 2 else None


def altitude(msg: state_t) -> tuple[float, float] | None:
    """(z in m, its variance in m²) of a state; None for a state with no entries, or one whose
    covariance is too short to hold z's variance."""
    i = altitude_index(msg.n)
    if i is None or len(msg.mean) <= i or len(msg.covariance) <= i or len(msg.covariance[i]) <= i:
        return None
    return float(msg.mean[i]), float(msg.covariance[i][i])


def truth_7d_vector(msg: ground_truth_7d_t) -> np.ndarray:
    """The true 7-D state [x, y, z, ẋ, ẏ, ż, ψ] of a ``ground_truth_7d_t`` (ψ in [-π, π))."""
    return np.array([getattr(msg, name) for name in STATE_7D], dtype=float)
