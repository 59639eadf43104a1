"""Time-delay-estimation (TDE) control in sampled-data form, paper eqs. (24)-(26).

With the plant written as z1'''' = H + beta_bar F (eq. 22), the estimate of H at t_k uses the
measured snap at t_k and the command held over [t_{k-1}, t_k) that produced it (eq. 24):

    H_hat(k) = z1''''(k) - beta_bar F(k-1)
    F(k)     = F(k-1) + (v(k) - z1''''(k)) / beta_bar                                  (25)
    v(k)     = z_d'''' + c1 e''' + c2 e'' + c3 e' + c4 e,   e = z_d - z1               (26)

(eq. 26 prints ``c4 e`` twice; the third term is c3 e'). The gains place the closed-loop error
poles at (1 + tau_c s)^4.

beta_bar may be scheduled on the measured angle (``beta_bar_schedule``): a table of (angle,
beta_bar) points, interpolated linearly and held at its end values beyond them, evaluated at
every sample's measured position and used in place of the constant beta_bar in (24)-(25).
Without a table (the default) the law and its arithmetic are the constant gain's.
"""

import copy

import numpy as np

from .base import Controller, repeated_pole_gains
from .tunables import POSITIVE, SCHEDULE, check


def interp_rows(x, xp, fp):
    """``np.interp`` row by row: x (n,), tables xp, fp (n, m), each row's angles increasing
    (a row may end in repeated points: padding, zero-width segments that are never used)."""
    x = np.asarray(x, dtype=float)
    rows = np.arange(xp.shape[0])
    j = np.clip((xp <= x[:, None]).sum(axis=1) - 1, 0, xp.shape[1] - 2)
    x0, x1, f0, f1 = xp[rows, j], xp[rows, j + 1], fp[rows, j], fp[rows, j + 1]
    width = x1 - x0
    slope = np.divide(f1 - f0, width, out=np.zeros_like(width), where=width > 0)
    out = slope * (x - x0) + f0  # np.interp's own form, so one row agrees with it
    out = np.where(x <= xp[:, 0], fp[:, 0], out)
    return np.where(x >= xp[:, -1], fp[:, -1], out)


class TDE(Controller):
    """TDE control, eqs. (24)-(26).

    Args:
        dt: sample period L [s], given by the loop
        beta_bar: TDE gain beta_bar, the nominal input gain of eq. (22) [rad/s^4/N]
        tau_c: time constant of the error poles (1 + tau_c s)^4 [s]
        beta_bar_schedule: beta_bar scheduled on the measured angle: (angle [rad], beta_bar
            [rad/s^4/N]) points, linear between them, the end values beyond (text
            ANGLE:BETA_BAR,...); it replaces the constant beta_bar at every sample. None: the
            constant beta_bar
    """

    vectorized = True  # update is array arithmetic: one stack serves a batch
    signals = ("H_hat", "v")
    signal_units = {"H_hat": "rad/s^4", "v": "rad/s^4"}

    def __init__(
        self,
        dt: POSITIVE,
        beta_bar: POSITIVE = 250.0,
        tau_c: POSITIVE = 1.0 / 15.0,
        beta_bar_schedule: SCHEDULE = None,
    ):
        self.dt = POSITIVE.check("dt", dt)
        self.beta_bar = check(self, "beta_bar", beta_bar)
        self.tau_c = check(self, "tau_c", tau_c)
        self.gains = repeated_pole_gains(tau_c, 4)
        self.beta_bar_schedule = check(self, "beta_bar_schedule", beta_bar_schedule)
        self._angles = self._table = None  # the schedule as arrays (None: constant beta_bar)
        if self.beta_bar_schedule is not None:
            self._angles, self._table = (
                np.array(col, dtype=float) for col in zip(*self.beta_bar_schedule, strict=True)
            )
        self.reset()

    def reset(self):
        self.previous_command = 0.0
        self._H_hat = 0.0
        self._v = 0.0
        self._gain = self.beta_bar  # the beta_bar of the current sample

    def scheduled_beta_bar(self, theta):
        """beta_bar at measured angle(s) ``theta`` [rad]: the schedule's value, else beta_bar."""
        if self._angles is None:
            return self.beta_bar
        if self._angles.ndim == 1:
            return np.interp(theta, self._angles, self._table)
        return interp_rows(theta, self._angles, self._table)  # a stack of different tables

    def linear_gain(self, theta0=None, command_step_n=0.0):
        """(beta_bar, k_theta) of the law linearised at angle ``theta0`` [rad].

        The command update is F(k) = F(k-1) + a W(k) / b(theta_k), W the increment
        (``increment``: v - snap, plus eps_hat with learning) and a the share of it applied (1,
        or the low-pass filter's). About an operating point where the applied command changes by
        dF0 = a W0 / b(theta0) per sample [N], to first order

            dF(k) = dF(k-1) + (a / b0) dW(k) - (a W0 / b0^2) b'(theta0) dtheta(k)
                  = dF(k-1) + (a / b0) dW(k) + k_theta dtheta(k),
            k_theta = -dF0 b'(theta0) / b0                                      [N/rad]

        with b0 = b(theta0) and b' the slope of the table's segment holding theta0 (0 beyond
        its ends). At a static point dF0 = 0: the scheduled loop is the constant loop at
        beta_bar = b(theta0). Along a trajectory dF0 = F'(t) L, ``command_step_n``.
        """
        if self._angles is None:
            return self.beta_bar, 0.0
        if theta0 is None:
            raise ValueError("a scheduled beta_bar is linearised at an angle: give theta0")
        a, b = self._angles, self._table
        b0 = float(np.interp(theta0, a, b))
        j = int(np.searchsorted(a, theta0, side="right")) - 1
        slope = (b[j + 1] - b[j]) / (a[j + 1] - a[j]) if 0 <= j < len(a) - 1 else 0.0
        return b0, -float(command_step_n) * float(slope) / b0

    @classmethod
    def stack(cls, controllers):
        """``Controller.stack``; tables of different lengths, or a mix of tables and constant
        gains, become tables of one length: a constant beta_bar a flat two-point table (whose
        value is beta_bar exactly), a short table padded with its last point."""
        if any(type(c) is not cls for c in controllers) or all(
            c._angles is None for c in controllers
        ):
            return super().stack(controllers)  # which refuses other classes
        tables = [
            (c._angles, c._table)
            if c._angles is not None
            else (np.array([0.0, 1.0]), np.full(2, float(c.beta_bar)))
            for c in controllers
        ]
        m = max(len(a) for a, _ in tables)
        copies = []
        for c, (a, b) in zip(controllers, tables, strict=True):
            c = copy.copy(c)
            c._angles = np.concatenate((a, np.full(m - len(a), a[-1])))
            c._table = np.concatenate((b, np.full(m - len(b), b[-1])))
            c.beta_bar_schedule = None  # the record, per simulation, is set below
            copies.append(c)
        out = super().stack(copies)
        out.beta_bar_schedule = [c.beta_bar_schedule for c in controllers]
        return out

    def settings(self):
        s = super().settings()
        if s.get("beta_bar_schedule") is None:
            s.pop("beta_bar_schedule", None)  # a constant gain's settings as before the option
        return s

    def increment(self, y, ref):
        """beta_bar times the command change, v - z1'''' [rad/s^4] (eq. 32's w, no learning).

        v is eq. (26): desired snap plus error feedback [rad/s^4] (``signal_values``).
        """
        c1, c2, c3, c4 = self.gains
        self._v = (
            ref[4]
            + c1 * (ref[3] - y.jerk)
            + c2 * (ref[2] - y.acceleration)
            + c3 * (ref[1] - y.velocity)
            + c4 * (ref[0] - y.position)
        )
        self._H_hat = y.snap - self._gain * self.previous_command
        return self._v - y.snap

    def update(self, t, y, ref):
        if self._angles is not None:
            self._gain = self.scheduled_beta_bar(y.position)
        command = self.previous_command + self.increment(y, ref) / self._gain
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

    def state_space(self, theta0=None, command_step_n=0.0):
        """(Ac, Bc, Cc, Dc) with zero reference: x_c(k+1) = Ac x_c + Bc m, u = Cc x_c + Dc m.

        State: the previous command F(k-1). With a schedule, linearised at angle ``theta0``
        [rad] where the command changes by ``command_step_n`` [N] per sample (``linear_gain``;
        m[0] is the measured position).
        """
        bb, k_theta = self.linear_gain(theta0, command_step_n)
        Ac = np.array([[1.0]])
        Bc = (self.feedback_row() / bb)[None, :]
        if k_theta:
            Bc[0, 0] += k_theta
        return Ac, Bc, Ac.copy(), Bc.copy()
