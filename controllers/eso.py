"""Baseline: feedback linearisation with a fifth-order extended state observer (ref. [42]).

Talole, Kolhe and Phadke (IEEE TIE 2010) treat the link as the chain z1' = z2, ..., z4' = z5 +
b0 u, z5 = alpha + (beta - b0) u the lumped unknown (its derivative unmodelled). The observer on
the measured link angle y [rad] is

    zh' = A zh + b0 e4 u + g (y - zh1),   s^5 + g1 s^4 + ... + g5 = (s + 1/tau_o)^5,

and the control cancels zh5 and places the error poles at (1 + tau_c s)^4:

    u = (z_d'''' - zh5 + k1 (z_d''' - zh4) + k2 (z_d'' - zh3)
         + k3 (z_d' - zh2) + k4 (z_d - zh1)) / b0.

Discretisation at the sampling period L (``discretization``; ref. [42] designs in continuous
time, the paper does not say how its ESO was sampled, and the choice decides its stability):

* ``"foh"`` (default): the observer ODE integrated exactly over [t_{k-1}, t_k] for the inputs
  it actually had there: the command u(k-1) held by the zero-order hold and the measured angle
  interpolated linearly from y(k-1) to y(k) (first-order hold). zh(k) uses the newest
  measurement before u(k) is computed, as the continuous design does.
* ``"zoh"``: integrated exactly with the angle y(k-1) held over the sample, like the command:
  zh(k) does not yet see y(k) (one sample of extra delay in the output injection).
* ``"euler"``: forward Euler with ``euler_substeps`` steps per sample (10 = the physics steps per
  sample at the defaults, L = 1 ms, 0.1 ms), fed the held u(k-1) and y(k-1).

Each is one linear map per sample (``linsys.observer_matrices``); the update is the same dot.
"""

import numpy as np

from .base import Controller, repeated_pole_gains
from .linsys import OBSERVER_DISCRETISATIONS, observer_matrices
from .tunables import POSITIVE, Choice, Count, check


class ESO(Controller):
    """Feedback linearisation with a fifth-order ESO on the link angle, nominal gain b0 [rad/s^4/N].

    Args:
        dt: sample period L [s], given by the loop
        b0: ESO nominal input gain b0 [rad/s^4/N]
        tau_c: time constant of the error poles (1 + tau_c s)^4 [s]
        tau_o: ESO observer time constant, poles (s + 1/tau_o)^5 [s]
        discretization: how the ESO observer is sampled (module docstring of controllers/eso.py)
        euler_substeps: forward-Euler steps per sample of the euler discretisation
    """

    vectorized = True  # update is array arithmetic: one stack serves a batch
    signals = ("z1", "z2", "z3", "z4", "z5")
    signal_units = {"z1": "rad", "z2": "rad/s", "z3": "rad/s^2", "z4": "rad/s^3", "z5": "rad/s^4"}

    def __init__(
        self,
        dt: POSITIVE,
        b0: POSITIVE = 150.0,
        tau_c: POSITIVE = 1.0 / 15.0,
        tau_o: POSITIVE = 1.0 / 30.0,
        discretization: Choice(OBSERVER_DISCRETISATIONS) = "foh",
        euler_substeps: Count(1) = 10,
    ):
        self.discretization = check(self, "discretization", discretization)
        self.euler_substeps = check(self, "euler_substeps", euler_substeps)
        self.dt = POSITIVE.check("dt", dt)
        self.b0 = check(self, "b0", b0)
        self.tau_c = check(self, "tau_c", tau_c)
        self.tau_o = check(self, "tau_o", tau_o)
        self.gains = repeated_pole_gains(tau_c, 4)
        self.observer_gains = repeated_pole_gains(tau_o, 5)
        A = np.diag(np.ones(4), 1)
        g = np.array(self.observer_gains)
        F = A.copy()
        F[:, 0] -= g
        b = np.zeros(5)
        b[3] = self.b0
        Phi, Gu, G0, G1 = observer_matrices(F, b, g, dt, discretization, self.euler_substeps)
        # one (5, 8) matrix acting on (zh(k-1), u(k-1), y(k-1), y(k)): a single product per sample
        self._M = np.column_stack((Phi, Gu, G0, G1))
        self.reset()

    def observer_matrices(self):
        """(Phi, Gamma_u, Gamma_y0, Gamma_y1) of the discretised observer.

        See ``linsys.observer_matrices``. Stacked over simulations (``stack``): shapes
        (nsim, 5, 5) and (nsim, 5).
        """
        M = self._M
        return M[..., :5].copy(), M[..., 5].copy(), M[..., 6].copy(), M[..., 7].copy()

    def reset(self):
        # fresh arrays: a stack (a shallow copy) must not share its state with the original
        self._z = np.zeros(self.batch_shape + (5,))
        self._w = np.zeros(self.batch_shape + (8,))
        # column views for the in-place product (made once: views cost as much as the product)
        self._z_col, self._w_col = self._z[..., None], self._w[..., None]
        self._started = False
        self._y_prev = 0.0
        self.previous_command = 0.0

    def start_from(self, command_n):
        # at rest the snap z5 + b0 u is zero: the lumped term balances the held force
        super().start_from(command_n)
        self._z[..., 4] = -self.b0 * self.previous_command

    def observe(self, y):
        """Advance the observer to the new measured angle y [rad]; returns the estimate (view)."""
        z = self._z
        if not self._started:
            # at rest at t = 0: position known, derivatives and lumped term taken as zero
            z[..., 0] = y
            self._started = True
        else:
            w = self._w
            w[..., :5] = z
            w[..., 5] = self.previous_command
            w[..., 6] = self._y_prev
            w[..., 7] = y
            np.matmul(self._M, self._w_col, out=self._z_col)
        self._y_prev = y
        return z

    def update(self, t, y, ref):
        z1, z2, z3, z4, z5 = self.observe(y.position).T  # scalars, or (nsim,) rows of a stack
        k1, k2, k3, k4 = self.gains
        u = (
            ref[4]
            - z5
            + k1 * (ref[3] - z4)
            + k2 * (ref[2] - z3)
            + k3 * (ref[1] - z2)
            + k4 * (ref[0] - z1)
        ) / self.b0
        self.previous_command = u
        return u

    def signal_values(self):
        return tuple(self._z.T)

    def state_space(self):
        """(Ac, Bc, Cc, Dc) with zero reference: x_c(k+1) = Ac x_c + Bc m, u = Cc x_c + Dc m.

        m = (position, velocity, acceleration, jerk, snap); state (zh(k-1), y(k-1), u(k-1)).
        """
        Phi, Gu, G0, G1 = self.observer_matrices()
        k = np.array(self.gains)
        # u(k) = -(zh5 + k1 zh4 + k2 zh3 + k3 zh2 + k4 zh1) / b0 = K zh(k)
        K = -np.array([k[3], k[2], k[1], k[0], 1.0]) / self.b0
        Ac = np.zeros((7, 7))
        Bc = np.zeros((7, 5))
        Ac[:5, :5] = Phi
        Ac[:5, 5] = G0
        Ac[:5, 6] = Gu
        Bc[:5, 0] = G1
        Bc[5, 0] = 1.0
        Ac[6] = K @ Ac[:5]
        Bc[6] = K @ Bc[:5]
        return Ac, Bc, Ac[6:7].copy(), Bc[6:7].copy()

    def settings(self):
        return {
            "dt": self.dt,
            "b0": self.b0,
            "tau_c": self.tau_c,
            "tau_o": self.tau_o,
            "gains": list(self.gains),
            "observer_gains": list(self.observer_gains),
            "discretization": self.discretization,
            "euler_substeps": self.euler_substeps,
        }
