"""Open-loop sinusoidal force, for checks of the plant."""

import math

import numpy as np

from .base import Controller
from .tunables import FINITE, NONNEGATIVE, POSITIVE, check


class OpenLoop(Controller):
    """F_m(t_k) = F0 sin(2 pi f t_k) [N], ignoring the measurement.

    Args:
        dt: sample period L [s], given by the loop
        amplitude_n: open-loop force amplitude F0 [N]
        frequency_hz: open-loop force frequency f [Hz]
    """

    vectorized = True  # update is array arithmetic: one stack serves a batch
    signals = ()

    def __init__(self, dt: POSITIVE, amplitude_n: FINITE = 20.0, frequency_hz: NONNEGATIVE = 1.0):
        self.dt = POSITIVE.check("dt", dt)
        self.amplitude_n = check(self, "amplitude_n", amplitude_n)
        self.frequency_hz = check(self, "frequency_hz", frequency_hz)

    def reset(self):
        pass

    def start_from(self, command_n):
        pass  # its command is a fixed function of time

    def update(self, t, y, ref):
        return self.amplitude_n * np.sin(2.0 * math.pi * self.frequency_hz * t)

    def state_space(self):
        """No state, no feedback: u = 0 with zero reference (the drive is an input)."""
        return np.zeros((0, 0)), np.zeros((0, 5)), np.zeros((1, 0)), np.zeros((1, 5))
