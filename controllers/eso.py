"""Baseline: feedback linearisation with a fifth-order extended state observer (ref. [42]).

Talole, Kolhe and Phadke (IEEE TIE 2010) treat the link as the chain z1' = z2, ..., z4' = z5 +
b0 u, z5 = alpha + (beta - b0) u the lumped unknown (its derivative unmodelled). The observer on
the measured link angle y [rad] is

    zh' = A zh + b0 e4 u + g (y - zh1),   s^5 + g1 s^4 + ... + g5 = (s + 1/tau_o)^5,

and the control cancels zh5 and places the error poles at (1 + tau_c s)^4:

    u = (z_d'''' - zh5 + k1 (z_d''' - zh4) + k2 (z_d'' - zh3) + k3 (z_d' - zh2) + k4 (z_d - zh1)) / b0.

Discretisation at the sampling period L: the observer ODE is integrated exactly over
[t_{k-1}, t_k] for the inputs it actually had there: the command u(k-1) held by the zero-order
hold, and the measured angle interpolated linearly from y(k-1) to y(k) (first-order hold).
The matrices come from one matrix exponential of the augmented system (``zoh_discretise``), so
zh(k) uses the newest measurement before u(k) is computed, as the continuous design does.
"""

import math

import numpy as np

from .base import Controller, repeated_pole_gains, require


def _balance(M):
    """Diagonal D (powers of two) making D^-1 M D better scaled (Parlett-Reinsch)."""
    n = M.shape[0]
    d = np.ones(n)
    M = M.copy()
    for _ in range(100):
        done = True
        for i in range(n):
            c = np.abs(M[:, i]).sum() - abs(M[i, i])
            r = np.abs(M[i, :]).sum() - abs(M[i, i])
            if c == 0.0 or r == 0.0:
                continue
            f = 1.0
            while c < r / 2.0:
                c, r, f = c * 2.0, r / 2.0, f * 2.0
            while c >= r * 2.0:
                c, r, f = c / 2.0, r * 2.0, f / 2.0
            if f != 1.0:
                done = False
                d[i] *= f
                M[:, i] *= f
                M[i, :] /= f
        if done:
            break
    return d


def expm(M):
    """Matrix exponential by balancing, scaling and squaring, and a degree-20 Taylor series.

    The observer matrices are far from normal (gains up to 1e7 against eigenvalues of -30 s^-1);
    balancing first keeps the squaring accurate.
    """
    M = np.asarray(M, dtype=float)
    if not np.isfinite(M).all():
        raise ValueError("matrix exponential of a non-finite matrix (observer gains overflow?)")
    d = _balance(M)
    Mb = M * d[None, :] / d[:, None]
    norm = np.abs(Mb).sum(axis=0).max()
    s = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0 else 0
    X = Mb / 2.0**s
    E = np.eye(len(M))
    term = np.eye(len(M))
    for j in range(1, 21):
        term = term @ X / j
        E = E + term
    for _ in range(s):
        E = E @ E
    return E * d[:, None] / d[None, :]


def zoh_discretise(F, B_hold, G_ramp, dt):
    """Exact discretisation of x' = F x + B_hold u + G_ramp y over one period dt [s].

    ``u`` is held constant; ``y`` ramps linearly from y(k-1) to y(k). Returns
    (Phi, Gamma_u, Gamma_y0, Gamma_y1) with
    x(k) = Phi x(k-1) + Gamma_u u(k-1) + Gamma_y0 y(k-1) + Gamma_y1 y(k).
    ``G_ramp`` may have zero columns (pure ZOH system).
    """
    F = np.atleast_2d(np.asarray(F, float))
    n = F.shape[0]
    Bu = np.asarray(B_hold, float).reshape(n, -1)
    Gy = np.asarray(G_ramp, float).reshape(n, -1)
    m, p = Bu.shape[1], Gy.shape[1]
    # augmented state (x, u, y, y'): u' = 0, y' = r, r' = 0 with r = (y(k) - y(k-1)) / dt
    N = n + m + 2 * p
    M = np.zeros((N, N))
    M[:n, :n] = F
    M[:n, n:n + m] = Bu
    M[:n, n + m:n + m + p] = Gy
    M[n + m:n + m + p, n + m + p:] = np.eye(p)
    E = expm(M * dt)
    Phi = E[:n, :n]
    Gu = E[:n, n:n + m]
    G0 = E[:n, n + m:n + m + p]
    Gr = E[:n, n + m + p:] / dt          # per unit of (y(k) - y(k-1))
    return Phi, Gu, G0 - Gr, Gr


class ESO(Controller):
    """Feedback linearisation with a fifth-order ESO on the link angle, nominal gain b0 [rad/s^4/N]."""

    signals = ("z1", "z2", "z3", "z4", "z5")
    signal_units = {"z1": "rad", "z2": "rad/s", "z3": "rad/s^2", "z4": "rad/s^3", "z5": "rad/s^4"}

    def __init__(self, dt=1e-3, b0=150.0, tau_c=1.0 / 15.0, tau_o=1.0 / 30.0):
        self.dt = require("dt", dt)
        self.b0 = require("b0", b0)
        self.tau_c = require("tau_c", tau_c)
        self.tau_o = require("tau_o", tau_o)
        self.gains = repeated_pole_gains(tau_c, 4)
        self.observer_gains = repeated_pole_gains(tau_o, 5)
        A = np.diag(np.ones(4), 1)
        g = np.array(self.observer_gains)
        F = A.copy()
        F[:, 0] -= g
        b = np.zeros(5)
        b[3] = self.b0
        Phi, Gu, G0, G1 = zoh_discretise(F, b, g, dt)
        # one (5, 8) matrix acting on (zh(k-1), u(k-1), y(k-1), y(k)): a single product per sample
        self._M = np.hstack((Phi, Gu, G0, G1))
        self.reset()

    def observer_matrices(self):
        """(Phi, Gamma_u, Gamma_y0, Gamma_y1) of the discretised observer (see ``zoh_discretise``).

        Stacked over simulations (``stack``): shapes (nsim, 5, 5) and (nsim, 5).
        """
        M = self._M
        return M[..., :5].copy(), M[..., 5].copy(), M[..., 6].copy(), M[..., 7].copy()

    def reset(self):
        # fresh arrays: a stack (a shallow copy) must not share its state with the original
        self._z = np.zeros(self.batch_shape + (5,))
        self._w = np.zeros(self.batch_shape + (8,))
        self._started = False
        self._y_prev = 0.0
        self.previous_command = 0.0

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
            np.matmul(self._M, w[..., None], out=z[..., None])
        self._y_prev = y
        return z

    def update(self, t, y, ref):
        z1, z2, z3, z4, z5 = np.moveaxis(self.observe(y.position), -1, 0)
        k1, k2, k3, k4 = self.gains
        u = (ref[4] - z5 + k1 * (ref[3] - z4) + k2 * (ref[2] - z3) + k3 * (ref[1] - z2)
             + k4 * (ref[0] - z1)) / self.b0
        self.previous_command = u
        return u

    def signal_values(self):
        return tuple(np.moveaxis(self._z, -1, 0))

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
        return {"dt": self.dt, "b0": self.b0, "tau_c": self.tau_c, "tau_o": self.tau_o,
                "gains": list(self.gains), "observer_gains": list(self.observer_gains),
                "discretisation": "exact: ZOH command, first-order-hold measurement"}
