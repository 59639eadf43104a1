"""Sampled sensors of one joint: noisy position and acceleration, differentiated numerically.

Section 4 of the paper measures the position and the acceleration of the driven part; velocity
is the backward difference of the measured position, jerk and snap (z1^(4)) are first and
second backward differences of the measured acceleration. Noise is zero-mean Gaussian; the
paper writes "sigma = 0.005^2" and "0.01^2", taken literally here: 2.5e-5 rad and 1e-4 rad/s^2.
"""

from controllers.base import Measurement

from .errors import ParameterError

POSITION_NOISE_RAD = 0.005**2
ACCELERATION_NOISE_RAD_S2 = 0.01**2
# "backward": the paper's velocity, (theta_k - theta_{k-1}) / L, which lags by half a sample:
#   it equals v - (L/2) a + O(L^2). "lag-compensated" adds (L/2) a_k from the accelerometer,
#   making the estimate second-order accurate at t_k. Not in the paper: an option for studies.
VELOCITY_ESTIMATES = ("backward", "lag-compensated")


class DifferentiatingSensor:
    """Turns (position, acceleration) samples into a ``Measurement`` (one instance per joint).

    At the first sample there is no history: the previous values are taken equal to the current
    ones and the previous jerk is zero, so the differences start at zero (the plant starts at rest).
    """

    def __init__(self, dt, velocity_estimate="backward"):
        if not dt > 0:
            raise ParameterError(f"sensor period must be > 0, got {dt}")
        if velocity_estimate not in VELOCITY_ESTIMATES:
            raise ParameterError(f"velocity estimate must be one of {VELOCITY_ESTIMATES}, got {velocity_estimate!r}")
        self.dt = dt
        self._lead = 0.5 * dt if velocity_estimate == "lag-compensated" else 0.0
        self.reset()

    def reset(self):
        self._first = True
        self._pos = self._acc = self._jerk = 0.0

    def measure(self, position, acceleration):
        if self._first:
            self._pos, self._acc, self._first = position, acceleration, False
        inv = 1.0 / self.dt
        velocity = (position - self._pos) * inv + self._lead * acceleration
        jerk = (acceleration - self._acc) * inv
        snap = (jerk - self._jerk) * inv
        self._pos, self._acc, self._jerk = position, acceleration, jerk
        return Measurement(position, velocity, acceleration, jerk, snap)

