"""The extended state observer alone, on a known fourth-order system."""

import numpy as np
import pytest
from scipy.linalg import expm

import controllers as ctl
from controllers.base import Measurement
from controllers.linsys import discretise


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
    Ad, Bd = discretise(A, Bu, L)
    x = np.array([0.1, 0.5, -2.0, 10.0, c_lumped])
    F = np.diag(np.ones(4), 1)
    F[:, 0] -= np.array(eso.observer_gains)
    ref = (0.0,) * 5
    errors, predicted = [], []
    e0 = None
    n = int(20 * tau_o / L)
    for k in range(n):
        u = eso.update(k * L, Measurement(x[0], 0.0, 0.0, 0.0, 0.0), ref)
        e = eso._z - x
        if e0 is None:
            e0 = e.copy()     # zh(0) = (y0, 0, 0, 0, 0): known initial error
        errors.append(e.copy())
        predicted.append(expm(F * (k * L)) @ e0)
        x = Ad @ x + Bd[:, 0] * u
    errors, predicted = np.array(errors), np.array(predicted)
    # compare per component relative to the largest initial error of that component's scale
    scale = np.abs(predicted).max(axis=0)
    # the first-order hold on a smooth y is off by O((L / tau_o)^2) ~ 1e-3 relative (measured
    # 9.3e-4 on zh1, < 2e-4 on the others); 5e-3 keeps a margin without hiding a wrong pole
    assert np.all(np.abs(errors - predicted) <= 5e-3 * scale)
    # after 20 time constants the repeated pole (t^4 e^{-t/tau}) leaves < 1e-3 of the peak
    assert np.all(np.abs(errors[-1]) < 1e-3 * scale)
    # lumped term: the remaining 1.6e-4 of the peak error is the first-order-hold floor
    assert eso._z[4] == pytest.approx(c_lumped, rel=1e-2)
