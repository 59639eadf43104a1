"""The settings Section 4 of the paper states, written once for every study that reruns it.

A study pins these instead of reading the controllers' defaults, so its figures stay the
paper's when a default moves. ``tests/test_studies.py`` checks that the defaults still equal
them (the bundled controllers' defaults are the paper's settings). Below them, the constants
that several studies share (so that no study imports another for a number).
"""

import numpy as np

PERIOD_S = 1e-3  # L, the sample period [s]
TDE = {"beta_bar": 250.0, "tau_c": 1 / 15}  # beta_bar [rad/s^4/N], tau_c [s]
TDE_LEARNING = {"beta_bar": 250.0, "tau_c": 1 / 20, "tau_l": 1 / 20}
TDE_LPF = {"beta_bar": 150.0, "lpf_cutoff_rad_s": 1500.0}
ESO = {"b0": 150.0, "tau_c": 1 / 15, "tau_o": 1 / 30}  # b0 [rad/s^4/N], tau_o [s]

# --- shared by the studies ------------------------------------------------------------------
# readings of eq. (30)'s learning gains (controllers/tde_learning.py); the first is the default
LEARNING_READINGS = ("unit-lead", "normalized", "all-monic")
LEARNING_GAMMAS = (0.0, 0.01, 0.05, 0.1)  # Fig. 6's learning factors gamma
# Deviation from the paper, chosen by the linear study: the largest round observer time constant
# that is stable at every static operating point of the trajectory [s].
ESO_STABLE_TAU_O = 1.0 / 400.0
# ESO stability map: inverse observer time constants 30 ... 1000 s^-1, operating angles 0 ... 1 rad
MAP_INV_TAU_O = tuple(float(v) for v in np.round(np.geomspace(30.0, 1000.0, 31), 1))
MAP_THETA = tuple(float(v) for v in np.round(np.linspace(0.0, 1.0, 11), 2))
