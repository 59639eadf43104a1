"""TDE control with learning compensation of the TDE error, paper eqs. (29)-(31).

The TDE loop of eq. (25) leaves the error dynamics

    e'''' + c1 e''' + c2 e'' + c3 e' + c4 e = eps - eps_hat,                           (57)

where eps = H_hat - H (eq. 27) is the TDE error and eps_hat its running estimate, added to the
command (eq. 31):

    F(k)       = F(k-1) + (v(k) + eps_hat(k) - z1''''(k)) / beta_bar
    eps_hat(k) = eps_hat(k-1) + gamma xi(k)
    xi(k)      = k1 e'''' + k2 e''' + k3 e'' + k4 e' + k5 e,      e = z_d - z1.

Conventions (the text leaves both open; see docs/REPRODUCTION.md):

* Sign: **plus**. With e = z_d - z1 a positive TDE error drives e positive (eq. 57), so eps_hat
  must grow while xi > 0. Lemma 2's proof uses exactly this: eq. (64) substitutes
  ``xi = (eps_hat(k) - eps_hat(k-1)) / gamma`` and needs ``-m gamma xi eps~`` to cancel
  ``+2 e^T D eps~`` with positive P2, P3 (eq. 69), i.e. xi a positive combination of e and
  its derivatives. The minus sign printed in eq. (29) contradicts the proof's own substitution.
* Gains (``learning_gains``): "k1..k5 selected by placing the poles (1 + tau_l s)^5" admits
  several readings. With g1..g5 the monic gains of (1 + tau_l s)^5 (s^5 + g1 s^4 + ... + g5):

  - ``"normalized"``: (g1, ..., g5) / g1, so k1 = 1: xi = e'''' + (2/tau_l) e''' +
    (2/tau_l^2) e'' + (1/tau_l^3) e' + (1/(5 tau_l^4)) e; xi has the units of eps [rad/s^4]
    and gamma is the dimensionless fraction of xi learned per sample;
  - ``"all-monic"``: k_i = g_i as they are (k1 = 5/tau_l): the direction of "normalized",
    5/tau_l times larger (gamma x 100 at tau_l = 1/20);
  - ``"unit-lead"``: k1 = 1 on e'''', then (k2, k3, k4, k5) = (g1, g2, g3, g4);
  - five numbers (k1, ..., k5).

  Lemma 2 fixes only the direction of (k1..k5) (Remark 1: the coefficients of eq. 55, scaled
  by the free constants a, m of eqs. 55 and 69), so the scale is a choice; the default reading
  and why it is the default are in docs/REPRODUCTION.md ("The learning gains of eq. 30").
  In continuous time eps_hat' ~ (gamma / L) xi adds the zero polynomial
  (gamma / L) (k1 s^4 + ... + k5) to s (s^4 + c1 s^3 + ... + c4): an integral action on e.
"""

import math

import numpy as np

from .base import repeated_pole_gains
from .tde import TDE
from .tunables import NONNEGATIVE, POSITIVE, SCHEDULE, Kind, check

LEARNING_GAIN_READINGS = ("normalized", "all-monic", "unit-lead")
DEFAULT_LEARNING_GAINS = "unit-lead"


class LearningGainsKind(Kind):
    """The kind of ``learning_gains``: a reading of ``LEARNING_GAIN_READINGS`` or five numbers."""

    metavar = "READING|K1,...,K5"

    def check(self, name, value):
        """The reading name, or the five numbers as a tuple of floats."""
        if isinstance(value, str):
            if value not in LEARNING_GAIN_READINGS:
                raise ValueError(
                    f"{name} must be one of {LEARNING_GAIN_READINGS} or five numbers, got {value!r}"
                )
            return value
        try:
            ks = tuple(float(k) for k in value)
        except (TypeError, ValueError):
            raise ValueError(
                f"{name} must be a reading name or five numbers, got {value!r}"
            ) from None
        if len(ks) != 5 or not all(math.isfinite(k) for k in ks):
            raise ValueError(f"{name} needs five finite numbers k1..k5, got {value!r}")
        return ks

    def parse(self, text):
        """A reading name or five comma-separated numbers k1,k2,k3,k4,k5."""
        try:
            return self.check(
                "learning_gains", text if text in LEARNING_GAIN_READINGS else text.split(",")
            )
        except ValueError:
            raise ValueError(
                f"{text!r}: expected one of {', '.join(LEARNING_GAIN_READINGS)} "
                "or five numbers k1,k2,k3,k4,k5"
            ) from None


LEARNING_GAINS = LearningGainsKind()


def learning_gains(tau_l, reading=DEFAULT_LEARNING_GAINS):
    """(k1..k5) of xi: a reading of ``LEARNING_GAIN_READINGS`` or five numbers (see the module)."""
    reading = LEARNING_GAINS.check("learning_gains", reading)
    if not isinstance(reading, str):
        return reading
    g = repeated_pole_gains(tau_l, 5)
    if reading == "normalized":
        return tuple(k / g[0] for k in g)
    if reading == "all-monic":
        return tuple(g)
    return (1.0, *g[:4])  # unit-lead


_gains = learning_gains  # the constructor's argument of the same name shadows it


class TDELearning(TDE):
    """TDE (eq. 25) plus the learned TDE-error estimate eps_hat [rad/s^4] (eqs. 29-31).

    Args:
        dt: sample period L [s], given by the loop
        gamma: learning factor gamma of eq. (31), the share of xi learned per sample
        tau_l: time constant of the learning gains' poles (1 + tau_l s)^5 [s]
        learning_gains: gains k1..k5 of eq. (30): a reading (unit-lead, normalized, all-monic;
            see controllers/tde_learning.py and docs/REPRODUCTION.md) or five numbers
    """

    signals = ("H_hat", "v", "xi", "eps_hat")
    signal_units = {"H_hat": "rad/s^4", "v": "rad/s^4", "xi": "rad/s^4", "eps_hat": "rad/s^4"}

    def __init__(
        self,
        dt: POSITIVE,
        beta_bar: POSITIVE = 250.0,
        tau_c: POSITIVE = 1.0 / 20.0,
        gamma: NONNEGATIVE = 0.1,
        tau_l: POSITIVE = 1.0 / 20.0,
        learning_gains: LEARNING_GAINS = DEFAULT_LEARNING_GAINS,
        beta_bar_schedule: SCHEDULE = None,
    ):
        self.gamma = check(self, "gamma", gamma)
        self.tau_l = check(self, "tau_l", tau_l)
        self.learning_gains_reading = (
            learning_gains if isinstance(learning_gains, str) else "explicit"
        )
        self.learning_gains = _gains(tau_l, learning_gains)
        super().__init__(dt=dt, beta_bar=beta_bar, tau_c=tau_c, beta_bar_schedule=beta_bar_schedule)

    def reset(self):
        super().reset()
        self.eps_hat = 0.0
        self._xi = 0.0

    def learning_error(self, y, ref):
        """xi of eq. (30) [rad/s^4]."""
        k1, k2, k3, k4, k5 = self.learning_gains
        return (
            k1 * (ref[4] - y.snap)
            + k2 * (ref[3] - y.jerk)
            + k3 * (ref[2] - y.acceleration)
            + k4 * (ref[1] - y.velocity)
            + k5 * (ref[0] - y.position)
        )

    def increment(self, y, ref):
        """w of eq. (32) [rad/s^4]: the command change times beta_bar; updates eps_hat."""
        self._xi = self.learning_error(y, ref)
        self.eps_hat += self.gamma * self._xi
        return super().increment(y, ref) + self.eps_hat

    def signal_values(self):
        return (self._H_hat, self._v, self._xi, self.eps_hat)

    def settings(self):
        s = super().settings()
        s["learning_gains"] = list(self.learning_gains)
        s["learning_gains_reading"] = self.learning_gains_reading
        return s

    command_filter = 1.0  # a of eq. (34): the share of the new command that reaches the motor

    def state_space(self, theta0=None, command_step_n=0.0):
        """(Ac, Bc, Cc, Dc) with zero reference; state (F(k-1), eps_hat(k-1)).

        With gamma = 0, eps_hat stays 0: its uncoupled (lambda = 1) state is dropped. A
        schedule is linearised as in ``TDE.state_space`` (``linear_gain``: its k_theta term
        enters the command row on the measured position m[0]).
        """
        k1, k2, k3, k4, k5 = self.learning_gains
        xi = -np.array([k5, k4, k3, k2, k1])
        w = self.feedback_row()
        a, g = self.command_filter, self.gamma
        bb, k_theta = self.linear_gain(theta0, command_step_n)
        if g == 0.0:
            Ac = np.array([[1.0]])
            Bc = (a * w / bb)[None, :]
            if k_theta:
                Bc[0, 0] += k_theta
            return Ac, Bc, Ac.copy(), Bc.copy()
        Ac = np.array([[1.0, a / bb], [0.0, 1.0]])
        Bc = np.vstack((a * (w + g * xi) / bb, g * xi))
        if k_theta:
            Bc[0, 0] += k_theta
        return Ac, Bc, Ac[:1].copy(), Bc[:1].copy()
