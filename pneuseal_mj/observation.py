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


# The true state as one tuple of floats (``plants.MuJoCoPlant.observe_state``, what a single
# run works on): these fields in this order, n_units values each.
STATE = Observation._fields


def state_lists(state, n_units):
    """A state tuple as five lists (``STATE`` order) of ``n_units`` floats."""
    return tuple(list(state[i * n_units : (i + 1) * n_units]) for i in range(len(STATE)))


def state_tuple(values):
    """Five per-unit sequences (``STATE`` order) as one state tuple."""
    return tuple(v for seq in values for v in seq)
