"""The controller interface and pole-placement helpers."""

import abc
import copy
import math
from typing import NamedTuple

import numpy as np

from .tunables import POSITIVE, tunables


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

    The constructor's first argument is the sample period ``dt`` [s], with no default: whoever
    runs the controller gives it (``runner.build_loop`` and the batch, env and fit code take it
    from ``Settings.control_period_s``); the other arguments are the tunables, each annotated
    with its kind and given its default in the signature (``tunables.tunables``).
    ``y`` is a ``Measurement``; ``ref`` is the tuple (theta_d, theta_d', theta_d'', theta_d''',
    theta_d'''') at t_k. The returned motor force [N] is held over [t_k, t_k + dt).
    ``signals`` names the internal quantities ``signal_values()`` returns after each update
    (recorded and logged by the simulation); ``signal_units`` gives their units.
    """

    dt: float
    # True when ``update``'s arithmetic works unchanged on floats and on (nsim,) arrays, so a
    # batch runs one stacked object (``stack``) for all its simulations; False (the default)
    # runs one instance per simulation with floats (a controller using max/min/if on floats)
    vectorized: bool = False
    signals: tuple = ()
    signal_units: dict = {}  # signal name -> SI unit, for labels (e.g. {"H_hat": "rad/s^4"})
    batch_shape: tuple = ()  # () for one joint; (nsim,) for a stack (see ``stack``)

    @classmethod
    def stack(cls, controllers):
        """One controller over a leading simulation axis, from same-class instances.

        The same ``update`` serves both: its arithmetic works on floats and on (nsim,) arrays,
        so ``Measurement`` fields and references of shape (nsim,) give (nsim,) commands.
        """
        if any(type(c) is not cls for c in controllers):
            raise ValueError(f"stack needs {cls.__name__} instances only")
        return stack(controllers)

    @abc.abstractmethod
    def reset(self):
        """Return to the state before the first sample."""

    @abc.abstractmethod
    def update(self, t, y, ref):
        """One sample: the command [N] to hold until the next sample."""

    def start_from(self, command_n):
        """Start (after ``reset``) as if ``command_n`` [N] had been held at rest before t_0.

        For a run that begins at a static equilibrium: the first increment then builds on the
        force that holds it, so there is no start-up kick. Default: the previous-command state.
        """
        self.previous_command = _command(command_n, self.batch_shape)

    def signal_values(self):
        return ()

    def settings(self):
        """The constructor arguments (every tunable is one), saved with the results.

        Read from the constructor's signature, so running state never leaks into them.
        """
        return {n: getattr(self, n) for n in tunables(type(self)) if hasattr(self, n)}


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
    POSITIVE.check("pole time constant", tau)
    try:
        gains = tuple(math.comb(order, i) * (1.0 / tau) ** i for i in range(1, order + 1))
    except OverflowError:
        gains = (math.inf,)
    if not all(math.isfinite(g) for g in gains):
        raise ValueError(f"pole time constant {tau} s is too small: gains overflow")
    return gains


def _command(command_n, batch_shape):
    """A held command [N] as a float, or as a (nsim,) array for a stacked controller."""
    if batch_shape:
        return np.broadcast_to(np.asarray(command_n, dtype=float), batch_shape).copy()
    return float(command_n)


def stack(objects):
    """A copy of ``objects[0]`` whose settings are arrays over a leading axis, one row each.

    Every attribute the constructors computed (gains, matrices) is stacked: equal values stay
    as they are (scalars broadcast), numbers become (n,) arrays, tuples of numbers tuples of
    (n,) arrays, arrays (n, ...) arrays. The stack is then reset, so its running state starts
    from the single object's initial values and takes the batch shape on the first update.
    """
    if not objects:
        raise ValueError("nothing to stack")
    first = objects[0]
    if any(o.dt != first.dt for o in objects):
        raise ValueError("stacked controllers and sensors need one sampling period")
    out = copy.copy(first)
    for name, value in vars(first).items():
        values = [vars(o)[name] for o in objects]
        if all(_same(v, value) for v in values[1:]):
            continue
        if isinstance(value, tuple):
            out.__dict__[name] = tuple(
                np.array(col, dtype=float) for col in zip(*values, strict=False)
            )
        elif isinstance(value, (int, float, np.ndarray, np.floating)) and not isinstance(
            value, bool
        ):
            out.__dict__[name] = np.stack([np.asarray(v, dtype=float) for v in values])
        else:
            out.__dict__[name] = list(values)  # settings that never enter the arithmetic
    out.batch_shape = (len(objects),)
    out.reset()
    return out


def _same(a, b):
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(a, b)
    return type(a) is type(b) and a == b
