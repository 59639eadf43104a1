"""TDE control of eqs. (24)-(26) on the MuJoCo model and on the numpy reference."""

import numpy as np
import pytest

from pneuseal_mj import controllers, runner
from pneuseal_mj.simulation import Settings

DT = Settings().control_period_s  # the loop's sample period: controllers are given it


@pytest.mark.slow
def test_default_scenario_tracks_well_below_a_milliradian():
    r = runner.run()  # 10 s, tde, friction + disturbances on, no noise
    m = r.metrics()[0]
    # The required bound is 1e-3 rad. Measured: 6.4e-4 rad. The residual is the TDE error of
    # the one-sample delay (it scales with L, see the next test), not a modelling artefact.
    assert m["rms_error_rad"] < 1e-3
    assert m["max_abs_error_rad"] < 2e-3
    assert r.status == "completed" and np.isfinite(r.force).all()


def test_tde_error_scales_with_the_sampling_period():
    # With the uncertainties off the remaining error is pure TDE error: H changes over the
    # delay of one sample, so the error is proportional to L (first-order in L).
    # 1 s of metrics after a 1 s settle: the ratio is 1.994 (2 s after 2 s: 1.998), 0.3 % off
    # first order (the O(L^2) remainder); 1 % is 3 x that, and a loop whose differentiator
    # ignores L fails it just as the longer run does
    errs = []
    for L in (1e-3, 5e-4):
        s = Settings(
            duration_s=2.0, settle_time_s=1.0, control_period_s=L, friction=False, disturbance=False
        )
        errs.append(runner.run(settings=s).metrics()[0]["rms_error_rad"])
    assert errs[0] / errs[1] == pytest.approx(2.0, rel=0.01)


@pytest.mark.slow
def test_tde_on_the_numpy_reference_matches_mujoco():
    # 0.5 s: the start-up transient and a quarter period of the cosine; every modelled term (gas,
    # friction, disturbance, gravity) acts from the first step, so a difference between the
    # plants shows within it. A whole period under every controller, with tighter bounds
    # (1e-10 rad, 2e-6 N), is tests/test_controllers.py's.
    s = Settings(duration_s=0.5)
    a = runner.run(settings=s, plant="mujoco")
    b = runner.run(settings=s, plant="numpy")
    # closed loop amplifies round-off through 1/beta_bar and double differencing, but the two
    # stay within a tiny fraction of the error itself (6e-4 rad)
    assert np.abs(a.theta - b.theta).max() < 1e-9
    assert np.abs(a.force - b.force).max() < 1e-4


def test_tde_update_is_eq_25(table1):
    c = controllers.TDE(DT, beta_bar=250.0, tau_c=1 / 15)
    c.reset()
    y = controllers.Measurement(0.01, 0.1, 1.0, 5.0, 30.0)
    ref = (0.02, 0.2, 2.0, 4.0, 40.0)
    c1, c2, c3, c4 = 60.0, 1350.0, 13500.0, 50625.0
    v = 40.0 + c1 * (4 - 5) + c2 * (2 - 1) + c3 * (0.2 - 0.1) + c4 * (0.02 - 0.01)
    assert c.update(0.0, y, ref) == pytest.approx((v - 30.0) / 250.0)
    f1 = c.previous_command
    assert c.update(1e-3, y, ref) == pytest.approx(f1 + (v - 30.0) / 250.0)
    assert c.signal_values()[0] == pytest.approx(30.0 - 250.0 * f1)
