"""Sampled sensors of one joint: noisy position and acceleration, differentiated numerically.

Section 4 of the paper measures the position and the acceleration of the driven part; velocity
is the backward difference of the measured position, jerk and snap (z1^(4)) are first and
second backward differences of the measured acceleration. Noise is zero-mean Gaussian; the
paper writes "sigma = 0.005^2" and "0.01^2", taken literally here: 2.5e-5 rad and 1e-4 rad/s^2.
"""

import numpy as np

from .controllers.base import Measurement, stack
from .errors import ParameterError

POSITION_NOISE_RAD = 0.005**2
ACCELERATION_NOISE_RAD_S2 = 0.01**2
# "backward": the paper's velocity, (theta_k - theta_{k-1}) / L, which lags by half a sample:
#   it equals v - (L/2) a + O(L^2). "lag-compensated" adds (L/2) a_k from the accelerometer,
#   making the estimate second-order accurate at t_k. Not in the paper: an option for studies.
VELOCITY_ESTIMATES = ("backward", "lag-compensated")
# Start-up, before the history a difference needs exists (the paper does not say):
#   "difference": the missing past samples are taken equal to the first one and the missing
#     jerk as zero, so differences are formed from sample 1 on: snap(1) = (a1 - a0) / L^2;
#   "zero": a derivative is 0 until the samples it needs exist: velocity, jerk and snap are 0
#     at sample 0, snap is 0 at sample 1; from sample 2 on both conventions are identical.
SENSOR_STARTUPS = ("difference", "zero")
# Measurement(...) through its generated __new__ is a Python call per sample; the tuple's
# constructor makes the same object directly
_new = tuple.__new__


class DifferentiatingSensor:
    """Turns (position, acceleration) samples into a ``Measurement`` (one instance per joint).

    ``startup`` (``SENSOR_STARTUPS``) says what the derivatives are before their history exists.
    "difference" (default): at sample 0 the previous values are taken equal to the current ones
    and the previous jerk as zero, so velocity (backward) and jerk are 0 there and the snap at
    sample 1 is the jerk's first difference from that zero, (a1 - a0) / L^2. "zero": velocity,
    jerk and snap are exactly 0 at sample 0 and the snap is 0 at sample 1; identical from
    sample 2 on.
    ``stack(sensors)`` gives one sensor over a leading simulation axis: ``measure`` then takes
    and returns (nsim,) arrays, with the same arithmetic.
    """

    batch_shape = ()

    def __init__(self, dt, velocity_estimate="backward", startup="difference"):
        if not dt > 0:
            raise ParameterError(f"sensor period must be > 0, got {dt}")
        if velocity_estimate not in VELOCITY_ESTIMATES:
            raise ParameterError(
                f"velocity estimate must be one of {VELOCITY_ESTIMATES}, got {velocity_estimate!r}"
            )
        if startup not in SENSOR_STARTUPS:
            raise ParameterError(
                f"sensor start-up must be one of {SENSOR_STARTUPS}, got {startup!r}"
            )
        self.dt = dt
        self._inv = 1.0 / dt  # the same division measure() made every sample
        self.velocity_estimate = velocity_estimate
        self.startup = startup
        self._lead = 0.5 * dt if velocity_estimate == "lag-compensated" else 0.0
        self._keep_startup = 0.0 if startup == "zero" else 1.0  # numeric, so it can be stacked
        self.reset()

    @staticmethod
    def stack(sensors):
        return stack(sensors)

    def reset(self):
        self._k = 0
        self._pos = self._acc = self._jerk = 0.0

    def measure(self, position, acceleration):
        k = self._k
        if k == 0:
            self._pos, self._acc = position, acceleration
        inv = self._inv
        velocity = (position - self._pos) * inv + self._lead * acceleration
        jerk = (acceleration - self._acc) * inv
        snap = (jerk - self._jerk) * inv
        if k < 2:
            keep = self._keep_startup
            if k == 0:
                velocity, jerk = velocity * keep, jerk * keep
            snap = snap * keep
            self._k = k + 1
        self._pos, self._acc, self._jerk = position, acceleration, jerk
        return _new(Measurement, (position, velocity, acceleration, jerk, snap))

    def state_space(self):
        """(As, Bs, Cs, Ds): x_s(k+1) = As x_s + Bs (pos, acc), m = Cs x_s + Ds (pos, acc).

        x_s = (previous position, previous acceleration, previous jerk); the steady-state
        form (the start-up samples are a transient the eigenvalues do not see).
        """
        dt = self.dt
        inv = 1.0 / dt
        As = np.array([[0, 0, 0], [0, 0, 0], [0, -inv, 0]], float)
        Bs = np.array([[1, 0], [0, 1], [0, inv]], float)
        Cs = np.array(
            [[0, 0, 0], [-inv, 0, 0], [0, 0, 0], [0, -inv, 0], [0, -inv * inv, -inv]], float
        )
        Ds = np.array([[1, 0], [inv, 0], [0, 1], [0, inv], [0, inv * inv]], float)
        Ds[1, 1] = self._lead
        return As, Bs, Cs, Ds
