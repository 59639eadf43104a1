"""The extended state observer alone, on a known fourth-order system."""

import math

import numpy as np
import pytest

from pneuseal_mj import controllers as ctl
from pneuseal_mj.controllers.base import Measurement


def test_observer_estimates_converge_at_the_pole_rate():
    """Known system: theta'''' = c + b0 u (so z5 = c, constant), true output fed to the ESO.

    With a constant lumped term the estimation error obeys e' = (A - g C) e exactly in
    continuous time, all poles at -1/tau_o; the sampled observer must follow
    exp((A - g C) t) e(0) up to its first-order-hold error on y.
    """
    L, tau_o, b0, c_lumped = 1e-3, 1 / 30, 150.0, 40.0
    eso = ctl.ESO(dt=L, b0=b0, tau_o=tau_o)
    eso.reset()
    # exact sampled plant: state (theta, theta', theta'', theta''', c), u held over each sample
    A = np.diag(np.ones(4), 1)
    Bu = np.zeros(5)
    Bu[3] = b0
    # A is nilpotent (A^5 = 0), so the series of exp(A L) and of its integral end after five
    # terms: exact, and sharing no code with the observer's own discretisation (linsys)
    Ad = sum(np.linalg.matrix_power(A * L, k) / math.factorial(k) for k in range(5))
    Bd = (
        sum(np.linalg.matrix_power(A, k) * L ** (k + 1) / math.factorial(k + 1) for k in range(5))
        @ Bu
    )
    x = np.array([0.1, 0.5, -2.0, 10.0, c_lumped])
    F = np.diag(np.ones(4), 1)
    F[:, 0] -= np.array(eso.observer_gains)
    # every pole of F at -1/tau_o: N = F + I/tau_o is nilpotent and exp(F t) = e^{-t/tau_o}
    # sum_{j<5} (N t)^j / j!, a closed form (not linsys.expm, which the observer uses)
    N = F + np.eye(5) / tau_o

    def exp_F(t):
        terms = (np.linalg.matrix_power(N * t, j) / math.factorial(j) for j in range(5))
        return math.exp(-t / tau_o) * sum(terms)

    ref = (0.0,) * 5
    errors, predicted = [], []
    e0 = None
    n = int(20 * tau_o / L)
    for k in range(n):
        u = eso.update(k * L, Measurement(x[0], 0.0, 0.0, 0.0, 0.0), ref)
        e = eso._z - x
        if e0 is None:
            e0 = e.copy()  # zh(0) = (y0, 0, 0, 0, 0): known initial error
        errors.append(e.copy())
        predicted.append(exp_F(k * L) @ e0)
        x = Ad @ x + Bd * u
    errors, predicted = np.array(errors), np.array(predicted)
    # compare per component relative to the largest initial error of that component's scale
    scale = np.abs(predicted).max(axis=0)
    # the first-order hold on a smooth y is off by O((L / tau_o)^2) ~ 1e-3 relative (measured
    # 9.3e-4 on zh1, < 2e-4 on the others); 5e-3 keeps a margin without hiding a wrong pole
    assert np.all(np.abs(errors - predicted) <= 5e-3 * scale)
    # after 20 time constants the repeated pole (t^4 e^{-t/tau}) leaves < 1e-3 of the peak
    assert np.all(np.abs(errors[-1]) < 1e-3 * scale)
    # lumped term: the remaining 1.6e-4 of the peak error is the first-order-hold floor;
    # measured 0.37 % off c, 1 % is 2.7 x that
    assert eso._z[4] == pytest.approx(c_lumped, rel=1e-2)
