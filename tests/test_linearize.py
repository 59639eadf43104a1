"""Linearisation of the MuJoCo model and the sampled-data loop matrices."""

import numpy as np
import pytest

from pneuseal_mj import controllers as ctl
from pneuseal_mj import gas, runner
from pneuseal_mj import linearize as lz
from pneuseal_mj.controllers.base import Measurement
from pneuseal_mj.errors import SimulationError
from pneuseal_mj.simulation import Settings
from pneuseal_mj.trajectories import Constant

DT = Settings().control_period_s  # the loop's sample period: controllers are given it

I_LINK, B_PISTON, MGH = 0.04, 1.5, 2.0


@pytest.fixture(scope="module")
def plant0():
    return lz.linearize()


@pytest.mark.parametrize("theta", [0.0, 0.5])
def test_jacobian_matches_gas_stiffnesses(theta, table1):
    P = lz.linearize(theta=theta, viscous=False)
    x0 = P.x0[0]
    g = table1.geometry()
    # state (x, theta, x', theta'): rows 2, 3 are the accelerations
    expected = {
        (3, 1): (-gas.stiffness_theta(x0, theta, *g) - MGH * np.cos(theta)) / I_LINK,
        (3, 0): gas.stiffness_cross(x0, theta, *g) / I_LINK,
        (2, 0): -gas.stiffness_x(x0, theta, *g) / B_PISTON,
        (2, 1): gas.stiffness_cross(x0, theta, *g) / B_PISTON,
    }
    # central differences with a 1e-6 step: truncation ~1e-12 and rounding ~1e-10 relative;
    # 1e-6 leaves room for MuJoCo's own arithmetic, far below any modelling difference.
    for (i, j), v in expected.items():
        assert P.A[i, j] == pytest.approx(v, rel=1e-6)
    assert P.B[2, 0] == pytest.approx(1 / B_PISTON, rel=1e-9)
    # equilibrium: gas torque holds gravity at theta
    _, tau, _, _ = gas.coupling(x0, theta, *g, table1.ambient_pressure_pa)
    assert tau == pytest.approx(MGH * np.sin(theta), abs=1e-7)


def test_beta_at_origin_is_the_papers(plant0, table1):
    beta = plant0.beta()[0]
    analytic = gas.stiffness_cross(0.0, 0.0, *table1.geometry()) / (I_LINK * B_PISTON)
    assert beta == pytest.approx(analytic, rel=1e-6)
    assert beta == pytest.approx(152.0, abs=0.5)  # "the real value of b is around 152"


def _lti_outputs(Ac, Bc, Cc, Dc, x0, ms):
    x, out = x0.copy(), []
    for m in ms:
        out.append(float(Cc[0] @ x + Dc[0] @ m))
        x = Ac @ x + Bc @ m
    return np.array(out)


@pytest.mark.parametrize(
    "make",
    [
        lambda: ctl.TDE(DT),
        lambda: ctl.TDELearning(DT, gamma=0.05),
        lambda: ctl.TDELowPass(DT, gamma=0.02),
        lambda: ctl.TDELowPass(DT),
        lambda: ctl.ESO(DT, tau_o=1 / 100),
        lambda: ctl.ESO(DT, tau_o=1 / 100, discretization="zoh"),
        lambda: ctl.ESO(DT, tau_o=1 / 100, discretization="euler"),
        lambda: ctl.TDELearning(DT, gamma=0.05, learning_gains="normalized"),
    ],
)
def test_controller_state_space_matches_update(make):
    """Each controller's own state_space() against its update(), sample by sample."""
    rng = np.random.default_rng(1)
    ms = rng.normal(size=(200, 5)) * np.array([1e-2, 1e-1, 1.0, 10.0, 100.0])
    c = make()
    c.reset()
    zero = (0.0,) * 5
    actual = np.array([c.update(0.0, Measurement(*m), zero) for m in ms])
    Ac, Bc, Cc, Dc = c.state_space()
    if isinstance(c, ctl.ESO):
        # the ESO initialises zh = (y0, 0, 0, 0, 0) at its first sample; start the LTI after it
        x0 = np.zeros(7)
        x0[0], x0[5], x0[6] = ms[0, 0], ms[0, 0], actual[0]
        lin = _lti_outputs(Ac, Bc, Cc, Dc, x0, ms[1:])
        actual = actual[1:]
    else:
        lin = _lti_outputs(Ac, Bc, Cc, Dc, np.zeros(len(Ac)), ms)
    # same arithmetic in a different order: agreement to rounding (1e-9 relative is generous)
    np.testing.assert_allclose(lin, actual, rtol=1e-9, atol=1e-9 * np.abs(actual).max())


def test_paper_eso_gains_unstable_printed_tde_stable(plant0):
    assert not lz.closed_loop(plant0, ctl.ESO(DT, tau_o=1 / 30), 1e-3).stable
    assert lz.closed_loop(plant0, ctl.ESO(DT, tau_o=1 / 400), 1e-3).stable
    assert lz.closed_loop(plant0, ctl.TDE(DT), 1e-3).stable
    # too fast an observer for 1 kHz sampling is unstable again
    assert not lz.closed_loop(plant0, ctl.ESO(DT, tau_o=1 / 1000), 1e-3).stable
    lim = lz.largest_stable(lambda t: ctl.ESO(DT, tau_o=t), plant0, 1e-3, 1 / 400, 1 / 10)
    assert 1 / 40 < lim < 1 / 30


def test_learning_sign_convention(plant0):
    """With the printed minus sign (gamma < 0 here) the learning loop is unstable."""
    c = ctl.TDELearning(DT, gamma=0.01)
    assert lz.closed_loop(plant0, c, 1e-3).stable
    c.gamma = -0.01
    assert not lz.closed_loop(plant0, c, 1e-3).stable


def _growth_rate(plant, opts):
    """Envelope growth rate [1/s] of |theta| between 1.5 s and 4.5 s from a 1e-5 rad offset."""
    # 4.5 s: samples 0 .. 4499 ms, so the last window [4.0 s, 4.5 s) is whole, and these are the
    # samples a longer run would have (the loop is causal); the numpy plant costs ~5 s CPU per s
    s = Settings(duration_s=4.5, friction=False, disturbance=False)
    try:
        r = runner.run(
            controller="eso" if "tau_o" in opts else "tde",
            controller_options=opts,
            references=Constant(0.0),
            settings=s,
            initial_theta=[1e-5],
            plant=plant,
        )
    except SimulationError as exc:  # pragma: no cover - would itself be a failure below
        r = exc.result
    th, t = np.abs(r.theta[:, 0]), r.t
    peak = lambda a: th[(t >= a) & (t < a + 0.5)].max()  # noqa: E731
    return np.log(peak(4.0) / peak(1.5)) / 2.5


@pytest.mark.parametrize("plant", ["numpy", "mujoco"])
@pytest.mark.slow
def test_linear_growth_rate_predicts_nonlinear_divergence(plant):
    P = lz.linearize(viscous=False)  # friction off in the run below
    rate = lz.closed_loop(P, ctl.ESO(DT, tau_o=1 / 30), 1e-3).continuous_rates[0].real
    measured = _growth_rate(plant, {"tau_o": 1 / 30})
    # Envelope peaks over half-second windows of a 38 rad/s oscillation: |theta| peaks every
    # half period (pi/38 = 0.083 s), so each window's peak sits up to 0.083 s before its end,
    # and the log ratio over the 2.5 s between windows is off by at most 0.083/2.5 = 3.3 % of
    # the rate; the slower decaying mode adds less (measured on both plants: -2.84 %). 5 %.
    assert rate > 1.0
    assert measured == pytest.approx(rate, rel=0.05)


@pytest.mark.parametrize("kind", ["backward", "lag-compensated"])
def test_sensor_state_space_matches_the_sensor(kind):
    from pneuseal_mj.sensors import DifferentiatingSensor

    L = 1e-3
    sensor = DifferentiatingSensor(L, kind)
    As, Bs, Cs, Ds = sensor.state_space()
    rng = np.random.default_rng(0)
    u = rng.normal(size=(40, 2)) * (1e-2, 5.0)
    sensor.measure(*u[0])  # the first sample primes the history with itself,
    x = np.array([u[0, 0], u[0, 1], 0.0])  # so: previous position, acceleration, zero jerk
    for k in range(1, len(u)):
        m = Cs @ x + Ds @ u[k]
        # identical arithmetic up to ordering: agreement to round-off of the 1/L^2 terms
        assert np.allclose(m, sensor.measure(*u[k]), rtol=1e-12, atol=1e-6)
        x = As @ x + Bs @ u[k]


# --- ESO discretisations: the linear map checked against nonlinear runs ----------------
@pytest.mark.parametrize(
    "scheme,inv_tau_o,stable",
    [
        ("foh", 400, True),
        ("foh", 1000, False),  # linear rho at theta = 0: 0.9939, 1.054
        ("zoh", 100, True),
        ("zoh", 400, False),  # 0.9977, 1.095
        ("euler", 100, True),
        ("euler", 400, False),  # 0.9977, 1.098
    ],
)
def test_eso_discretisation_stability_map_matches_nonlinear_runs(plant0, scheme, inv_tau_o, stable):
    c = ctl.ESO(DT, tau_o=1 / inv_tau_o, discretization=scheme)
    assert lz.closed_loop(plant0, c, 1e-3).stable == stable
    s = Settings(duration_s=3.0, friction=False, disturbance=False)
    try:
        r = runner.run(
            controller="eso",
            controller_options={"tau_o": 1 / inv_tau_o, "discretization": scheme},
            references=Constant(0.0),
            settings=s,
            initial_theta=[1e-5],
        )
    except SimulationError as exc:
        r = exc.result
    th = np.abs(r.theta[:, 0])
    if stable:
        # measured: the 1e-5 rad offset decays to 6e-12 (foh) and 7e-8 rad (zoh, euler:
        # slowest mode -2.3 1/s) over the last 0.5 s; unstable runs collapse within 0.3 s
        assert r.status == "completed" and th[r.t >= 2.5].max() < 1e-6
    else:
        assert r.status != "completed" and r.t[-1] < 1.0


def test_zoh_and_euler_leave_no_stable_tau_o_beyond_half_a_radian():
    """The stability map's verdict (docs/REPRODUCTION.md): only the first-order hold keeps a
    tau_o stable along the whole 0 ... 1 rad trajectory."""
    P = lz.linearize(theta=0.7)
    for inv in (50, 100, 122, 154, 200, 400):
        for scheme in ("zoh", "euler"):
            assert not lz.closed_loop(
                P, ctl.ESO(DT, tau_o=1 / inv, discretization=scheme), 1e-3
            ).stable
    assert lz.closed_loop(P, ctl.ESO(DT, tau_o=1 / 400), 1e-3).stable


def test_euler_observer_converges_to_the_zoh_one():
    from pneuseal_mj.controllers.linsys import observer_matrices

    F = np.diag(np.ones(4), 1)
    g = np.array(ctl.repeated_pole_gains(1 / 100, 5))
    F[:, 0] -= g
    b = np.zeros(5)
    b[3] = 150.0
    zoh = observer_matrices(F, b, g, 1e-3, "zoh")
    # forward Euler's error is O(h): 10x the substeps, about 10x closer
    errs = [
        max(
            np.abs(e - z).max() / np.abs(z).max()
            for e, z in zip(observer_matrices(F, b, g, 1e-3, "euler", n)[:3], zoh[:3], strict=False)
        )
        for n in (100, 1000)
    ]
    assert errs[1] < errs[0] / 8 and errs[1] < 1e-2
    assert np.all(zoh[3] == 0.0)


def test_learning_gain_readings_against_gamma(plant0):
    """all-monic (100x the normalized gains) is unstable from gamma = 0.01 on; the other two
    readings are stable over the paper's gammas (linear_learning_gains in the docs)."""
    for g in (0.01, 0.05, 0.1, 0.2):
        assert not lz.closed_loop(
            plant0, ctl.TDELearning(DT, gamma=g, learning_gains="all-monic"), 1e-3
        ).stable
        for reading in ("unit-lead", "normalized"):
            assert lz.closed_loop(
                plant0, ctl.TDELearning(DT, gamma=g, learning_gains=reading), 1e-3
            ).stable


def test_a_kept_discretisation_follows_the_plant_matrices():
    from pneuseal_mj.controllers import linsys

    P = lz.linearize(theta=0.3)
    Ad, Bd = P.discretise(DT)
    Ad[:] = 0.0  # a copy: the kept exponential is not the caller's to change
    again, _ = P.discretise(DT)
    assert np.array_equal(again, linsys.discretise(P.A, P.B, DT)[0]) and again.any()
    P.A[0, 0] += 1.0  # changed in place: discretised anew
    changed, _ = P.discretise(DT)
    assert np.array_equal(changed, linsys.discretise(P.A, P.B, DT)[0])
    assert not np.array_equal(changed, again)
    assert not np.array_equal(P.discretise(DT / 2)[0], changed)  # and per period
