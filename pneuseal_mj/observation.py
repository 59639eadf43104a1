"""What a plant reports each sample: the true state of every unit (before any sensor model).

Its own module, below both plants: the MuJoCo plant (``plants``) and the independent numpy
reference (``reference_plant``) return the same record, and neither may import the other.
"""

from typing import NamedTuple

import numpy as np


class Observation(NamedTuple):
    """True state of every unit at one instant; arrays of shape (n_units,)."""

    theta: np.ndarray  # hinge angle [rad]
    theta_dot: np.ndarray  # [rad/s]
    theta_ddot: np.ndarray  # [rad/s^2]
    x: np.ndarray  # piston position [m]
    x_dot: np.ndarray  # [m/s]
