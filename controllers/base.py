"""The controller interface and pole-placement helpers."""

import abc
import math
from typing import NamedTuple


class Measurement(NamedTuple):
    """What a controller receives at sample t_k for its joint (all measured, never true state).

    ``position`` [rad] and ``acceleration`` [rad/s^2] come from sensors; ``velocity`` [rad/s],
    ``jerk`` [rad/s^3] and ``snap`` [rad/s^4] are backward differences of them (paper Section 4).
    """

    position: float
    velocity: float
    acceleration: float
    jerk: float
    snap: float


class Controller(abc.ABC):
    """Base class: ``reset()`` then one ``update(t, y, ref)`` per sample.

    ``y`` is a ``Measurement``; ``ref`` is the tuple (theta_d, theta_d', theta_d'', theta_d''',
    theta_d'''') at t_k. The returned motor force [N] is held over [t_k, t_k + dt).
    ``signals`` names the internal quantities ``signal_values()`` returns after each update
    (recorded and logged by the simulation); ``signal_units`` gives their units.
    """

    dt: float
    signals: tuple = ()
    signal_units: dict = {}   # signal name -> SI unit, for labels (e.g. {"H_hat": "rad/s^4"})

    @abc.abstractmethod
    def reset(self):
        """Return to the state before the first sample."""

    @abc.abstractmethod
    def update(self, t, y, ref):
        """One sample: the command [N] to hold until the next sample."""

    def signal_values(self):
        return ()

    def settings(self):
        """Plain dict of the controller's parameters, saved with the results."""
        return {k: v for k, v in vars(self).items() if not k.startswith("_")}


def poly_gains(coeffs):
    """Gains of ``s^n + g1 s^(n-1) + ... + gn`` from polynomial coefficients, highest power first.

    The polynomial need not be monic: it is normalised by its leading coefficient.
    """
    lead = coeffs[0]
    if lead == 0:
        raise ValueError("leading coefficient must be non-zero")
    return tuple(c / lead for c in coeffs[1:])


def repeated_pole_gains(tau, order):
    """Monic gains placing all ``order`` poles at -1/tau, i.e. the polynomial (1 + tau s)^order.

    (1 + tau s)^n = sum_k binom(n, k) tau^k s^k, so the monic gain of s^(n-i) is
    binom(n, i) / tau^i. For tau = 1/15, order 4: (60, 1350, 13500, 50625).
    """
    if not tau > 0:
        raise ValueError(f"tau must be > 0, got {tau}")
    coeffs = [math.comb(order, k) * tau**k for k in range(order, -1, -1)]
    return poly_gains(coeffs)
