"""Open-loop sinusoidal force, for checks of the plant."""

import math

import numpy as np

from .base import Controller, require


class OpenLoop(Controller):
    """F_m(t_k) = F0 sin(2 pi f t_k) [N], ignoring the measurement."""

    signals = ()

    def __init__(self, dt=1e-3, amplitude_n=20.0, frequency_hz=1.0):
        self.dt = require("dt", dt)
        self.amplitude_n = require("amplitude_n", amplitude_n, -math.inf)
        self.frequency_hz = require("frequency_hz", frequency_hz, 0.0, strict=False)

    def reset(self):
        pass

    def start_from(self, command_n):
        pass  # its command is a fixed function of time

    def update(self, t, y, ref):
        return self.amplitude_n * np.sin(2.0 * math.pi * self.frequency_hz * t)

    def state_space(self):
        """No state, no feedback: u = 0 with zero reference (the drive is an input)."""
        return np.zeros((0, 0)), np.zeros((0, 5)), np.zeros((1, 0)), np.zeros((1, 5))
