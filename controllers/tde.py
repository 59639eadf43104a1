"""Time-delay-estimation (TDE) control in sampled-data form, paper eqs. (24)-(26).

With the plant written as z1'''' = H + beta_bar F (eq. 22), the estimate of H at t_k uses the
measured snap at t_k and the command held over [t_{k-1}, t_k) that produced it (eq. 24):

    H_hat(k) = z1''''(k) - beta_bar F(k-1)
    F(k)     = F(k-1) + (v(k) - z1''''(k)) / beta_bar                                  (25)
    v(k)     = z_d'''' + c1 e''' + c2 e'' + c3 e' + c4 e,   e = z_d - z1               (26)

(eq. 26 prints ``c4 e`` twice; the third term is c3 e'). The gains place the closed-loop error
poles at (1 + tau_c s)^4.
"""

import numpy as np

from .base import Controller, repeated_pole_gains
from .tunables import POSITIVE, check


class TDE(Controller):
    """TDE control, eqs. (24)-(26).

    Args:
        dt: sample period L [s], given by the loop
        beta_bar: TDE gain beta_bar, the nominal input gain of eq. (22) [rad/s^4/N]
        tau_c: time constant of the error poles (1 + tau_c s)^4 [s]
    """

    vectorized = True  # update is array arithmetic: one stack serves a batch
    signals = ("H_hat", "v")
    signal_units = {"H_hat": "rad/s^4", "v": "rad/s^4"}

    def __init__(self, dt: POSITIVE, beta_bar: POSITIVE = 250.0, tau_c: POSITIVE = 1.0 / 15.0):
        self.dt = POSITIVE.check("dt", dt)
        self.beta_bar = check(self, "beta_bar", beta_bar)
        self.tau_c = check(self, "tau_c", tau_c)
        self.gains = repeated_pole_gains(tau_c, 4)
        self.reset()

    def reset(self):
        self.previous_command = 0.0
        self._H_hat = 0.0
        self._v = 0.0

    def outer_loop(self, y, ref):
        """v of eq. (26): desired snap plus error feedback [rad/s^4]."""
        c1, c2, c3, c4 = self.gains
        return (
            ref[4]
            + c1 * (ref[3] - y.jerk)
            + c2 * (ref[2] - y.acceleration)
            + c3 * (ref[1] - y.velocity)
            + c4 * (ref[0] - y.position)
        )

    def increment(self, y, ref):
        """beta_bar times the command change, v - z1'''' [rad/s^4] (eq. 32's w, no learning)."""
        self._v = self.outer_loop(y, ref)
        self._H_hat = y.snap - self.beta_bar * self.previous_command
        return self._v - y.snap

    def update(self, t, y, ref):
        command = self.previous_command + self.increment(y, ref) / self.beta_bar
        self.previous_command = command
        return command

    def signal_values(self):
        return (self._H_hat, self._v)

    def feedback_row(self):
        """v - snap as a row over m = (position, velocity, acceleration, jerk, snap).

        For a zero reference.
        """
        c1, c2, c3, c4 = self.gains
        return -np.array([c4, c3, c2, c1, 1.0])

    def state_space(self):
        """(Ac, Bc, Cc, Dc) with zero reference: x_c(k+1) = Ac x_c + Bc m, u = Cc x_c + Dc m.

        State: the previous command F(k-1).
        """
        Ac = np.array([[1.0]])
        Bc = (self.feedback_row() / self.beta_bar)[None, :]
        return Ac, Bc, Ac.copy(), Bc.copy()
