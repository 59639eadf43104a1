"""The settings Section 4 of the paper states, written once for every study that reruns it.

A study pins these instead of reading the controllers' defaults, so its figures stay the
paper's when a default moves. ``tests/test_studies.py`` checks that the defaults still equal
them (the bundled controllers' defaults are the paper's settings).
"""

PERIOD_S = 1e-3                                      # L, the sample period [s]
TDE = {"beta_bar": 250.0, "tau_c": 1 / 15}           # beta_bar [rad/s^4/N], tau_c [s]
TDE_LEARNING = {"beta_bar": 250.0, "tau_c": 1 / 20, "tau_l": 1 / 20}
TDE_LPF = {"beta_bar": 150.0, "lpf_cutoff_rad_s": 1500.0}
ESO = {"b0": 150.0, "tau_c": 1 / 15, "tau_o": 1 / 30}  # b0 [rad/s^4/N], tau_o [s]
