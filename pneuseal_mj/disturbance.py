"""External disturbances on a pneumatic unit's joints (paper Section 4).

Pure arithmetic on floats or numpy arrays, compiled with numba into the MuJoCo callback
(``callback.py``) from this same source.
"""

import numpy as np


def sinusoidal(t, amplitude, omega, phase):
    """a sin(omega t + phase) at time ``t`` [s]; ``amplitude`` in N (piston) or N m (hinge),
    ``omega`` [rad/s], ``phase`` [rad]. The paper's D1 = 0.61 sin(60 t), D2 = cos(60 t)."""
    return amplitude * np.sin(omega * t + phase)
