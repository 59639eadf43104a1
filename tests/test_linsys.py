"""The observer and plant discretisations on scipy equal the hand-written ones they replaced.

``tests/data/linsys_reference.json`` holds the matrices the hand-written code (Parlett-Reinsch
balancing, scaling and squaring, degree-20 Taylor series) computed, written once from that code
before scipy replaced it: literals, so this test shares no code with what it checks. That code
agreed with a 60-digit mpmath exponential to <= 1.3e-14 of each matrix's largest entry on these
cases (1e-15 below tau_o = 1/400 s).
"""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pneuseal_mj.controllers.base import repeated_pole_gains
from pneuseal_mj.controllers.linsys import discretise, hold_ramp, observer_matrices

REFERENCE = json.loads((Path(__file__).parent / "data" / "linsys_reference.json").read_text())
NAMES = ("Phi", "Gamma_u", "Gamma_y0", "Gamma_y1")
# relative to each matrix's largest entry: both sides are within ~1e-14 of the exact value
# (the reference by the mpmath check above, scipy's balanced exponential likewise), so 1e-12
# leaves a margin of ~100 and still fails cont2discrete's unbalanced "foh" (1.3e-11 on Gamma_y0
# at tau_o = 1/400 s) or any wrong term
TOL = 1e-12


def observer_system(tau_o, b0):
    g = np.array(repeated_pole_gains(tau_o, 5))
    F = np.diag(np.ones(4), 1)
    F[:, 0] -= g
    b = np.zeros(5)
    b[3] = b0
    return F, b, g


def assert_close(name, got, want):
    want = np.asarray(want)
    scale = np.abs(want).max() or 1.0
    err = np.abs(np.asarray(got) - want).max() / scale
    assert err <= TOL, f"{name}: {err:.2e} of its largest entry off the hand-written result"


@pytest.mark.parametrize(
    "case", REFERENCE["observer"], ids=lambda c: f"{c['scheme']}-1/{1 / c['tau_o_s']:.0f}"
)
def test_observer_matrices_equal_the_hand_written_ones(case):
    F, b, g = observer_system(case["tau_o_s"], case["b0"])
    got = observer_matrices(F, b, g, case["dt_s"], case["scheme"], case["euler_substeps"])
    for name, value in zip(NAMES, got, strict=False):
        assert_close(f"{case['scheme']} {name}", value, case[name])
    if case["scheme"] == "euler":
        # I + h F and h B are the same floating-point operations as before: bit for bit
        assert all(np.array_equal(v, case[n]) for n, v in zip(NAMES, got, strict=False))


def test_plant_zoh_equals_the_hand_written_one():
    p = REFERENCE["plant"]
    Phi, Gamma = discretise(p["A"], p["B"], p["dt_s"])
    assert_close("plant Phi", Phi, p["Phi"])
    assert_close("plant Gamma", Gamma, p["Gamma"])


def test_hold_ramp_phi_matches_the_nilpotent_closed_form():
    # F = A - g C has the single eigenvalue -1/tau, so with N = F + I/tau (N^5 = 0):
    # exp(F t) = e^{-t/tau} sum_j (N t)^j / j!
    tau, t = 1 / 30, 0.01
    F, b, g = observer_system(tau, 150.0)
    N = F + np.eye(5) / tau
    closed = math.exp(-t / tau) * sum(
        np.linalg.matrix_power(N * t, j) / math.factorial(j) for j in range(5)
    )
    Phi, _, _, _ = hold_ramp(F, b, g, t)
    np.testing.assert_allclose(Phi, closed, rtol=1e-10, atol=1e-12 * np.abs(closed).max())


def test_hold_ramp_is_exact_for_an_integrator():
    # x' = u + y, u held, y ramping from y0 to y1 over dt: x(dt) = x0 + dt u + dt (y0 + y1) / 2
    Phi, Gu, G0, G1 = hold_ramp([[0.0]], [[1.0]], [[1.0]], 0.1)
    assert Phi[0, 0] == pytest.approx(1.0, rel=1e-15)
    assert Gu[0, 0] == pytest.approx(0.1, rel=1e-15)
    assert G0[0, 0] == pytest.approx(0.05, rel=1e-14)
    assert G1[0, 0] == pytest.approx(0.05, rel=1e-14)


def test_non_finite_matrices_are_refused():
    F, b, g = observer_system(1 / 30, 150.0)
    F[0, 0] = np.inf
    for scheme in ("foh", "zoh", "euler"):
        with pytest.raises(ValueError, match="non-finite"):
            observer_matrices(F, b, g, 1e-3, scheme)
    with pytest.raises(ValueError, match="discretization must be one of"):
        observer_matrices(F, b, g, 1e-3, "tustin")


@pytest.mark.slow
def test_controllers_import_without_scipy():
    # the TDE run needs none of this: scipy loads when an ESO or a linearisation asks for it
    code = (
        "import sys, controllers, controllers.linsys; assert 'scipy' not in sys.modules; "
        "controllers.ESO(1e-3); assert 'scipy.linalg' in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_the_exponential_runs_on_one_blas_thread_and_the_limits_come_back(monkeypatch):
    import scipy.linalg
    from threadpoolctl import threadpool_info, threadpool_limits

    def blas_threads():
        return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]

    seen, expm = [], scipy.linalg.expm

    def watched(M):
        seen.append(blas_threads())
        return expm(M)

    monkeypatch.setattr(scipy.linalg, "expm", watched)
    with threadpool_limits(limits=2, user_api="blas"):  # what a 2-core machine starts with
        before = blas_threads()
        hold_ramp(-np.eye(3), np.ones(3), np.ones(3), 1e-3)
        assert blas_threads() == before and 2 in before
    assert seen and all(n == 1 for n in seen[0]), seen
