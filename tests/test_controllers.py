"""TDE with learning, the low-pass form and the ESO baseline, on both plants and in the CLI."""

import numpy as np
import pytest

from pneuseal_mj import cli, runner
from pneuseal_mj import controllers as ctl
from pneuseal_mj.controllers.base import Measurement
from pneuseal_mj.controllers.tde_lpf import equivalent_beta_bar
from pneuseal_mj.results import load_npz
from pneuseal_mj.simulation import Settings

DT = Settings().control_period_s  # the loop's sample period: controllers are given it

CASES = {
    # name, options, bound on the RMS error from 1 s to 2 s [rad]: 1.5x the value measured on
    # the default cosine with all uncertainties from 2 s to 3 s (6.41e-4, 2.60e-4 with the
    # normalized gains and less with the default unit-lead ones, 6.41e-4, 5.90e-3 rad); from 1 s
    # to 2 s the errors are no larger (measured 6.36e-4, 2.18e-4, 6.36e-4, 5.82e-3 rad)
    "tde": ({}, 9.6e-4),
    "tde-learning": ({"gamma": 0.01}, 3.9e-4),
    "tde-lpf": ({}, 9.6e-4),
    "eso": ({"tau_o": 1 / 400}, 8.9e-3),
}


# 2 s: one whole period of the default cosine (omega = pi rad/s), so the comparison and the
# tracking cover the reference's whole range, 0 to 1 rad, and both signs of every velocity (each
# branch of the Coulomb terms); the transient is over by 1 s (the errors from 1 s on match those
# from 2 s on, above).
BOTH = Settings(duration_s=2.0, settle_time_s=1.0)


@pytest.fixture(scope="module")
def both_plants():
    out = {}
    for name, (opts, _) in CASES.items():
        for plant in ("numpy", "mujoco"):
            out[name, plant] = runner.run(
                controller=name,
                controller_options=opts,
                plant=plant,
                settings=BOTH,
            )
    return out


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("plant", ["numpy", "mujoco"])
@pytest.mark.slow
def test_tracks_on_both_plants(both_plants, name, plant):
    r = both_plants[name, plant]
    assert r.status == "completed"
    m = r.metrics()[0]
    assert m["rms_error_rad"] < CASES[name][1]
    assert np.isfinite(r.force).all()


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.slow
def test_plants_agree_to_round_off_under_every_controller(both_plants, name):
    a, b = both_plants[name, "numpy"], both_plants[name, "mujoco"]
    # the same RK4 on the same equations, written twice: measured over 3 s (these 2 s runs are
    # the first 2000 samples of those, bit for bit), max |d theta| 3.3e-16 rad (TDE forms) and
    # 1.3e-11 rad (ESO, whose fast observer amplifies round-off), max |d F| 1.1e-9 N and
    # 2.3e-7 N, metrics within 1e-13 and 1e-10 relative; the bounds are 10 x the ESO's, and no
    # Coulomb sign flip lands on another step (none measured)
    np.testing.assert_allclose(a.theta, b.theta, rtol=0, atol=1e-10)
    np.testing.assert_allclose(a.force, b.force, rtol=0, atol=2e-6)
    np.testing.assert_allclose(
        a.metrics()[0]["rms_error_rad"], b.metrics()[0]["rms_error_rad"], rtol=1e-9
    )
    np.testing.assert_allclose(
        a.metrics()[0]["rms_force_n"], b.metrics()[0]["rms_force_n"], rtol=1e-9
    )


def test_learning_with_zero_gamma_is_plain_tde():
    s = Settings(duration_s=1.0)
    a = runner.run(controller="tde", controller_options={"tau_c": 0.05}, settings=s)
    b = runner.run(
        controller="tde-learning", controller_options={"tau_c": 0.05, "gamma": 0.0}, settings=s
    )
    np.testing.assert_array_equal(a.force, b.force)
    assert np.all(b.signals[0]["eps_hat"] == 0.0)


# --- low-pass form: eqs. (33)-(35) ------------------------------------------------------
def test_lpf_equals_plain_form_on_the_same_measurements():
    """Condition: the filtered command F_f is applied and both start from F(-1) = 0; then
    F_f(k) = F_f(k-1) + w(k) / b_bar exactly, b_bar = beta_bar (1 + lambda L) / (lambda L)."""
    rng = np.random.default_rng(3)
    L, bb, lam = 1e-3, 150.0, 1500.0
    lpf = ctl.TDELowPass(dt=L, beta_bar=bb, lpf_cutoff_rad_s=lam, gamma=0.02)
    plain = ctl.TDELearning(
        dt=L, beta_bar=equivalent_beta_bar(bb, lam, L), tau_c=1 / 15, gamma=0.02
    )
    assert plain.beta_bar == pytest.approx(250.0)
    ref = (0.1, 0.2, 0.3, 0.4, 0.5)
    f_lpf, f_plain, f_unf = [], [], []
    for m in rng.normal(size=(2000, 5)) * np.array([1e-2, 1e-1, 1.0, 10.0, 100.0]):
        y = Measurement(*m)
        f_lpf.append(lpf.update(0.0, y, ref))
        f_unf.append(lpf.signal_values()[-1])
        f_plain.append(plain.update(0.0, y, ref))
    f_lpf, f_plain = np.array(f_lpf), np.array(f_plain)
    # two algebraically equal recursions; rounding only (measured ~1e-14 relative)
    assert np.abs(f_lpf - f_plain).max() <= 1e-9 * np.abs(f_plain).max()
    # the condition matters: the unfiltered F(k) of eq. (33) is a different sequence,
    # F(k) - F_f(k) = (1 - a) w / beta_bar = ((1 - a) / a) (F_f(k) - F_f(k-1)),
    # a = lambda L / (1 + lambda L)
    a = lam * L / (1 + lam * L)
    step = np.diff(np.concatenate(([0.0], f_plain)))
    np.testing.assert_allclose(
        np.array(f_unf) - f_plain, (1 - a) / a * step, rtol=1e-6, atol=1e-9 * np.abs(f_plain).max()
    )
    assert np.abs((1 - a) / a * step).max() > 1.0  # N: not a negligible difference


def test_lpf_equals_plain_form_in_closed_loop():
    s = Settings(duration_s=3.0)
    a = runner.run(
        controller="tde-lpf",
        controller_options={"beta_bar": 150.0, "lpf_cutoff_rad_s": 1500.0},
        settings=s,
    )
    b = runner.run(controller="tde", controller_options={"beta_bar": 250.0}, settings=s)
    # rounding differences fed back through the loop stay at ~1e-13 relative over 1e4 samples
    # (measured 3e-13 over 10 s); 1e-9 relative is the required tolerance
    assert np.abs(a.force - b.force).max() <= 1e-9 * np.abs(b.force).max()


# --- learning compensation: the paper's Fig. 6 claim ------------------------------------
GAMMAS = (0.0, 0.01, 0.05, 0.1)


def _sweep(reading, velocity_estimate="backward"):
    # the 10 s runs of `pneuseal reproduce fig6`, so the numbers match the docs
    s = Settings(duration_s=10.0, velocity_estimate=velocity_estimate)
    return {
        g: runner.run(
            controller="tde-learning",
            settings=s,
            controller_options={
                "gamma": g,
                "tau_c": 0.05,
                "tau_l": 0.05,
                "learning_gains": reading,
            },
        ).metrics()[0]
        for g in GAMMAS
    }


@pytest.fixture(scope="module")
def learning_runs():
    """Default gains (unit-lead), the paper's sensor."""
    return _sweep("unit-lead")


def test_default_learning_gains_are_unit_lead():
    c = ctl.TDELearning(DT, tau_l=0.05)
    assert c.learning_gains == pytest.approx((1.0, 100.0, 4000.0, 80000.0, 800000.0), rel=1e-12)
    assert ctl.TDELearning(DT, learning_gains="normalized").learning_gains == pytest.approx(
        (1.0, 40.0, 800.0, 8000.0, 32000.0), rel=1e-12
    )
    assert ctl.TDELearning(DT, learning_gains="all-monic").learning_gains[0] == pytest.approx(
        100.0, rel=1e-12
    )
    assert (
        ctl.TDELearning(DT, learning_gains=[1, 2, 3, 4, 5]).settings()["learning_gains_reading"]
        == "explicit"
    )
    assert ctl.TDELowPass(DT, learning_gains="normalized").learning_gains[1] == pytest.approx(40.0)
    for bad in ("monic", (1, 2, 3), (1, 2, 3, 4, float("nan"))):
        with pytest.raises(ValueError):
            ctl.TDELearning(DT, learning_gains=bad)


@pytest.mark.slow
def test_learning_reduces_error_at_small_gamma(learning_runs):
    m0, m1 = learning_runs[0.0], learning_runs[0.01]
    # measured: error x0.59, RMS force x1.04; thresholds 0.8 and 1.10 ("no significant increase")
    assert m1["rms_error_rad"] < 0.8 * m0["rms_error_rad"]
    assert m1["rms_force_n"] < 1.10 * m0["rms_force_n"]


@pytest.mark.slow
def test_paper_claim_larger_gamma_more_accurate(learning_runs):
    """Default (unit-lead) gains: the accuracy half of Fig. 6 reproduces with the paper's sensor."""
    e = [learning_runs[g]["rms_error_rad"] for g in GAMMAS]
    # measured 3.81e-4, 2.23e-4, 2.12e-4, 1.89e-4 rad (x0.50 at 0.1); the smallest step
    # (0.01 -> 0.05) is 5 %, deterministic runs; 0.8 is the "clearly more accurate" bound above
    assert all(b <= a for a, b in zip(e, e[1:], strict=False))
    assert e[-1] < 0.8 * e[0]


@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="does not reproduce with any reading: RMS force 350, 363, 415, "
    "535 N for gamma 0, 0.01, 0.05, 0.1 (+53 %, see docs/REPRODUCTION.md)",
)
@pytest.mark.slow
def test_paper_claim_no_significant_increase_in_control_input(learning_runs):
    f = [learning_runs[g]["rms_force_n"] for g in GAMMAS]
    assert f[-1] < 1.10 * f[0]


@pytest.mark.slow
def test_normalized_gains_do_not_reproduce_the_accuracy_trend():
    """Why normalized is not the default: with the paper's sensor, error rises again past 0.01."""
    e = [m["rms_error_rad"] for m in _sweep("normalized").values()]
    # measured 3.81e-4, 2.80e-4, 3.39e-4, 3.63e-4 rad: +21 % from 0.01 to 0.05
    assert e[2] > 1.1 * e[1] and e[3] > e[1]


@pytest.fixture(scope="module")
def lagcomp_learning_runs():
    return _sweep("unit-lead", "lag-compensated")


@pytest.mark.slow
def test_learning_accuracy_claim_with_lag_compensated_velocity(lagcomp_learning_runs):
    """Deviation from the paper's sensor: without the half-sample velocity lag in xi, larger
    gamma gives a smaller error, as Fig. 6 claims (and by more than with the paper's sensor)."""
    e = [lagcomp_learning_runs[g]["rms_error_rad"] for g in GAMMAS]
    # measured 2.21e-4, 1.49e-4, 1.24e-4, 7.80e-5 rad: each step lowers the error (the smallest
    # step, 0.01 -> 0.05, by 16 %), x2.84 from gamma 0 to 0.1. The runs are deterministic, so
    # the margin is for small model edits: a factor 2 leaves 42 % of the error at 0.1 to change
    assert all(b <= a for a, b in zip(e, e[1:], strict=False))
    assert e[-1] <= 0.5 * e[0]


@pytest.mark.slow
def test_learning_control_effort_claim_fails_with_lag_compensated_velocity(lagcomp_learning_runs):
    """The other half of the claim, "without significant increase in control input", does not
    reproduce even with the lag-compensated velocity: the friction spikes in the differenced
    snap are integrated into eps_hat (docs/REPRODUCTION.md, Fig. 6)."""
    f0, f1 = lagcomp_learning_runs[0.0]["rms_force_n"], lagcomp_learning_runs[0.1]["rms_force_n"]
    # measured 351 -> 536 N (+53 %); +25 % is half the measured rise and 2.5x the +10 % this file
    # takes as "no significant increase"
    assert f1 > 1.25 * f0


def test_learning_rejects_negative_gamma():
    with pytest.raises(ValueError):
        ctl.TDELearning(DT, gamma=-0.1)


# --- CLI ------------------------------------------------------------------------------
def test_cli_eso_and_learning_options(tmp_path, capsys):
    out = tmp_path / "l.npz"
    assert (
        cli.main(
            [
                "simulate",
                "--controller",
                "tde-learning",
                "--gamma",
                "0.01",
                "--tau-l",
                "0.05",
                "--duration",
                "0.3",
                "--quiet",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    d = load_npz(out)
    assert "eps_hat" in d and "sea.eps_hat" in d
    assert (
        cli.main(
            [
                "simulate",
                "--controller",
                "eso",
                "--tau-o",
                "0.0025",
                "--b0",
                "150",
                "--duration",
                "0.3",
                "--quiet",
            ]
        )
        == 0
    )
    assert (
        cli.main(
            [
                "simulate",
                "--controller",
                "tde-lpf",
                "--lpf-cutoff",
                "1500",
                "--duration",
                "0.3",
                "--quiet",
            ]
        )
        == 0
    )
    assert (
        cli.main(["simulate", "--controller", "tde", "--tau-o", "0.01", "--duration", "0.3"]) == 2
    )
    assert "--tau-o does not apply" in capsys.readouterr().err
    out = tmp_path / "k.npz"
    assert (
        cli.main(
            [
                "simulate",
                "--controller",
                "tde-learning",
                "--learning-gains",
                "1,40,800,8000,32000",
                "--duration",
                "0.3",
                "--quiet",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert (
        cli.main(
            [
                "simulate",
                "--controller",
                "tde-learning",
                "--learning-gains",
                "normalized",
                "--duration",
                "0.3",
                "--quiet",
            ]
        )
        == 0
    )
    for bad in ("1,2,3", "monic", "1,2,3,4,nan"):
        capsys.readouterr()
        with pytest.raises(SystemExit) as info:  # argparse rejects it before any simulation
            cli.main(["simulate", "--controller", "tde-learning", "--learning-gains", bad])
        assert info.value.code == 2 and "--learning-gains" in capsys.readouterr().err
    assert (
        cli.main(
            [
                "simulate",
                "--controller",
                "eso",
                "--tau-o",
                "0.02",
                "--eso-discretization",
                "euler",
                "--duration",
                "0.1",
                "--quiet",
            ]
        )
        == 0
    )
    with pytest.raises(SystemExit) as info:
        cli.main(["simulate", "--controller", "eso", "--eso-discretization", "rk4"])
    assert info.value.code == 2
    capsys.readouterr()
    assert (
        cli.main(
            ["simulate", "--controller", "tde", "--eso-discretization", "zoh", "--duration", "0.3"]
        )
        == 2
    )
    assert "--eso-discretization does not apply" in capsys.readouterr().err


def test_cli_paper_eso_stops_and_keeps_data(tmp_path, capsys):
    out = tmp_path / "eso.npz"
    assert (
        cli.main(
            ["simulate", "--controller", "eso", "--duration", "2", "--quiet", "--out", str(out)]
        )
        == 1
    )
    err = capsys.readouterr().err
    assert "simulation stopped" in err and "saved" in err
    d = load_npz(out)
    assert 0 < len(d["t"]) < 2000
