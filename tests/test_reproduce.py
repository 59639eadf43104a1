"""`pneuseal reproduce`: outputs exist and the paper's comparative claims hold where documented."""

import csv

import pytest

from pneuseal_mj import cli
from pneuseal_mj.reproduce import run_study


def _rows(path):
    with open(path) as f:
        return {r["run"] + ("|noise" if r.get("noise") == "yes" else ""): r for r in csv.DictReader(f)}


@pytest.fixture(scope="module")
def outdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("rep")
    for s in ("fig4", "fig5", "lpf"):
        run_study(s, str(d), workers=2, log=None)
    return d


def test_fig1b_cli(tmp_path, capsys):
    assert cli.main(["reproduce", "fig1b", "--outdir", str(tmp_path)]) == 0
    png = tmp_path / "fig1b.png"
    assert png.stat().st_size > 5000
    rows = list(csv.DictReader(open(tmp_path / "fig1b_points.csv")))
    # k = m R T / (l + x)^2 = 0.0012 * 287 * 293 / 0.16 at x = 0
    k0 = [float(r["stiffness_n_per_m"]) for r in rows if float(r["x_m"]) == 0.0][0]
    assert k0 == pytest.approx(0.0012 * 287 * 293 / 0.16)


def test_fig4_tde_more_accurate_than_eso_at_similar_effort(outdir):
    rows = _rows(outdir / "fig4_metrics.csv")
    tde, eso = rows["TDE (beta_bar 250, tau_c 1/15)"], rows["ESO (deviation: tau_o 1/400)"]
    assert rows["ESO (paper: tau_o 1/30)"]["status"].startswith("stopped")
    assert tde["status"] == eso["status"] == "completed"
    # measured: error 6.4e-4 vs 5.9e-3 rad (x9), RMS force 331 vs 292 N (+13 %)
    assert float(tde["rms_error_rad"]) < float(eso["rms_error_rad"]) / 5
    assert abs(float(tde["rms_force_n"]) / float(eso["rms_force_n"]) - 1) < 0.3
    assert (outdir / "fig4.png").stat().st_size < 150_000


def test_fig5_tde_less_affected_by_noise(outdir):
    clean, noisy = _rows(outdir / "fig4_metrics.csv"), _rows(outdir / "fig5_metrics.csv")
    t, e = "TDE (beta_bar 250, tau_c 1/15)", "ESO (deviation: tau_o 1/400)"
    tde_ratio = float(noisy[t + "|noise"]["rms_force_n"]) / float(clean[t]["rms_force_n"])
    eso_ratio = float(noisy[e + "|noise"]["rms_force_n"]) / float(clean[e]["rms_force_n"])
    # measured: x1.000 for TDE, x4.9 for the ESO
    assert tde_ratio < 1.01
    assert eso_ratio > 2.0


def test_lpf_beta_bar_acts_as_low_pass(outdir):
    rows = list(csv.DictReader(open(outdir / "lpf_noise.csv")))
    noise = [float(r["rms_noise_induced_force_n"]) for r in rows[:3]]   # beta_bar 250, 400, 600
    # measured 2.39, 1.14, 0.70 N: roughly proportional to 1 / beta_bar
    assert noise[0] > noise[1] > noise[2]
    assert float(rows[3]["rms_noise_induced_force_n"]) < 1e-6   # LPF form == plain form [N]
