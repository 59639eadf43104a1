"""`pneuseal reproduce`: outputs exist and the paper's comparative claims hold where documented."""

import csv
import os
import runpy
from pathlib import Path

import numpy as np
import pytest

from pneuseal_mj import cli
from pneuseal_mj.studies import run_study, study_runs
from pneuseal_mj.studies.fig6 import tde_error_split

pytestmark = pytest.mark.slow  # the paper's studies, run whole


def _rows(path):
    with open(path) as f:
        return {
            r["run"] + ("|noise" if r.get("noise") == "yes" else ""): r for r in csv.DictReader(f)
        }


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    # fig4 is the session's `fig4_rrd` run (the same study, with a recording), not a second one
    d = tmp_path_factory.mktemp("rep")
    return d, {s: run_study(s, str(d), workers=2, log=None) for s in ("fig5", "lpf")}


@pytest.fixture(scope="module")
def outdir(studies, fig4_rrd):
    """Where each study wrote: {study: directory}."""
    return {"fig4": fig4_rrd["out"], "fig5": studies[0], "lpf": studies[0]}


def test_every_written_file_is_listed(studies, fig4_rrd, tmp_path, capsys):
    d, listed = studies
    paths = [p for ps in listed.values() for p in ps]
    assert len(paths) == len(set(paths))
    assert sorted(os.path.basename(p) for p in paths) == sorted(os.listdir(d))
    # fig4 through the CLI: every file of its output directory printed once, then its recording
    printed, out = fig4_rrd["printed"], fig4_rrd["out"]
    assert len(printed) == len(set(printed))
    assert sorted(printed) == sorted(
        [str(out / f) for f in os.listdir(out)] + [str(fig4_rrd["rrd"])]
    )
    assert {"fig4_startup.md", "fig4_startup.csv", "fig4_startup.png", "fig4_metrics.csv"} <= set(
        os.listdir(out)
    )
    # and the CLI prints them, one per line (fig1b and linear: the studies without simulations)
    for study in ("fig1b", "linear"):
        out = tmp_path / study
        assert cli.main(["reproduce", study, "--outdir", str(out)]) == 0
        printed = capsys.readouterr().out.split()
        assert sorted(os.path.basename(p) for p in printed) == sorted(os.listdir(out))
        assert all(os.path.dirname(p) == str(out) for p in printed)
    assert "eso_stability_map.png" in os.listdir(tmp_path / "linear")


def test_fig4_has_no_figure_for_schemes_without_a_whole_trajectory_tau_o(outdir):
    from pneuseal_mj.studies.linear import whole_trajectory_tau_o

    assert whole_trajectory_tau_o() == {"foh": 1 / 400, "zoh": None, "euler": None}
    assert not [f for f in os.listdir(outdir["fig4"]) if f.startswith(("fig4_zoh", "fig4_euler"))]


def test_sensor_startup_changes_only_the_first_samples(outdir):
    rows = list(csv.DictReader(open(outdir["fig4"] / "fig4_startup.csv")))
    tde_d, tde_z, eso_d, eso_z = rows
    # measured F(1) = -1.71 kN (difference) against -49 N (zero)
    assert (
        float(tde_d["force_at_sample_1_n"]) < -1000
        and abs(float(tde_z["force_at_sample_1_n"])) < 100
    )
    # after 2 s the start-up is forgotten (metrics to the table's 4 digits); the ESO uses only
    # the position and is unaffected
    for a, b in ((tde_d, tde_z), (eso_d, eso_z)):
        assert float(a["rms_error_rad"]) == pytest.approx(float(b["rms_error_rad"]), rel=1e-4)
        assert float(a["rms_force_n"]) == pytest.approx(float(b["rms_force_n"]), rel=1e-4)
    assert eso_d["max_abs_force_first_50ms_n"] == eso_z["max_abs_force_first_50ms_n"]


def test_fig1b_cli(tmp_path, capsys):
    assert cli.main(["reproduce", "fig1b", "--outdir", str(tmp_path)]) == 0
    png = tmp_path / "fig1b.png"
    assert png.stat().st_size > 5000
    rows = list(csv.DictReader(open(tmp_path / "fig1b_points.csv")))
    # k = m R T / (l + x)^2 = 0.0012 * 287 * 293 / 0.16 at x = 0
    k0 = [float(r["stiffness_n_per_m"]) for r in rows if float(r["x_m"]) == 0.0][0]
    assert k0 == pytest.approx(0.0012 * 287 * 293 / 0.16)


def test_fig4_tde_more_accurate_than_eso_at_similar_effort(outdir):
    rows = _rows(outdir["fig4"] / "fig4_metrics.csv")
    tde, eso = rows["TDE (beta_bar 250, tau_c 1/15)"], rows["ESO (deviation: tau_o 1/400)"]
    assert rows["ESO (paper: tau_o 1/30)"]["status"].startswith("stopped")
    assert tde["status"] == eso["status"] == "completed"
    # measured (deterministic runs): error 6.40e-4 vs 5.91e-3 rad (x9.23), RMS force 331.1 vs
    # 291.9 N (+13.45 %); the bounds sit 1.5 points / 13 % past the measured values, so "more
    # accurate at similar effort" keeps its numbers: x8 at least, +16 % at most
    assert float(tde["rms_error_rad"]) < float(eso["rms_error_rad"]) / 8
    assert 0.115 < float(tde["rms_force_n"]) / float(eso["rms_force_n"]) - 1 < 0.16
    assert (outdir["fig4"] / "fig4.png").stat().st_size < 150_000


def test_fig5_tde_less_affected_by_noise(outdir):
    clean = _rows(outdir["fig4"] / "fig4_metrics.csv")
    noisy = _rows(outdir["fig5"] / "fig5_metrics.csv")
    t, e = "TDE (beta_bar 250, tau_c 1/15)", "ESO (deviation: tau_o 1/400)"
    tde_ratio = float(noisy[t + "|noise"]["rms_force_n"]) / float(clean[t]["rms_force_n"])
    eso_ratio = float(noisy[e + "|noise"]["rms_force_n"]) / float(clean[e]["rms_force_n"])
    # measured: x1.000 for TDE, x4.9 for the ESO
    assert tde_ratio < 1.01
    assert eso_ratio > 2.0


def test_lpf_beta_bar_acts_as_low_pass(outdir):
    rows = list(csv.DictReader(open(outdir["lpf"] / "lpf_noise.csv")))
    noise = [float(r["rms_noise_induced_force_n"]) for r in rows[:3]]  # beta_bar 250, 400, 600
    # measured 2.42, 1.16, 0.71 N: roughly proportional to 1 / beta_bar
    assert noise[0] > noise[1] > noise[2]
    assert float(rows[3]["rms_noise_induced_force_n"]) < 1e-6  # LPF form == plain form [N]


def test_fig6_runs_both_sensors_and_the_tde_error_split():
    runs = study_runs("fig6")
    lag = [r for r in runs if r.group == "lagcomp"]
    assert len(lag) == 4 and all(
        r.settings == {"velocity_estimate": "lag-compensated"} for r in lag
    )
    assert all("deviation: lag-compensated velocity" in r.label for r in lag)
    readings = {r.options["learning_gains"] for r in runs if r.controller == "tde-learning"}
    assert readings == {"unit-lead", "normalized", "all-monic"}
    assert all(
        r.options["learning_gains"] == "unit-lead" for r in runs if r.group in ("paper", "lagcomp")
    )
    split = [r for r in runs if r.group == "tde-error"]
    # pairs (backward, lag-compensated) at one period, as tde_error_split reads them
    assert [r.settings["velocity_estimate"] for r in split] == ["backward", "lag-compensated"] * (
        len(split) // 2
    )
    assert all(
        a.settings["control_period_s"] == b.settings["control_period_s"]
        for a, b in zip(split[::2], split[1::2], strict=False)
    )


def test_tde_error_split_adds_uncorrelated_parts_in_quadrature():
    # synthetic: backward error = lag part (cos) + rest (sin), orthogonal over whole periods
    t = np.arange(0.0, 10.0, 1e-3)
    lag, rest = 3e-4 * np.cos(np.pi * t), 4e-4 * np.sin(np.pi * t)

    def res(err, vel):
        return {
            "t": t,
            "theta_ref": err,
            "theta": np.zeros_like(t),
            "status": "completed",
            "settings": {"control_period_s": 1e-3, "friction": False, "velocity_estimate": vel},
        }

    (row,) = tde_error_split([res(lag + rest, "backward"), res(rest, "lag-compensated")])
    # RMS of A cos = A / sqrt(2); the window t >= 2 s holds 4 whole periods
    assert row["rms_velocity_lag_part_rad"] == pytest.approx(3e-4 / np.sqrt(2), rel=1e-6)
    assert row["rms_error_backward_rad"] == pytest.approx(5e-4 / np.sqrt(2), rel=1e-3)
    assert abs(row["corr_lag_part_vs_rest"]) < 1e-3
    assert row["rms_reduction_by_compensation"] == pytest.approx(1 - 4 / 5, rel=1e-3)
    assert row["rms_error_lag_compensated_per_L_rad_per_s"] == pytest.approx(
        4e-4 / np.sqrt(2) / 1e-3, rel=1e-3
    )


# --- the polytropic study (beyond the paper): short runs, the claims' numbers are the
# 10 s study's (docs/REPRODUCTION.md) --------------------------------------------------
POLY_DURATION_S = 2.3  # just past the 2 s settle time, so every metric has a window


@pytest.fixture(scope="module")
def polytropic(tmp_path_factory):
    d = tmp_path_factory.mktemp("poly")
    (d / "rrd").mkdir()
    paths = run_study(
        "polytropic",
        str(d / "out"),
        workers=2,
        duration_s=POLY_DURATION_S,
        log=None,
        rrd_dir=str(d / "rrd"),
    )
    return d, paths


def test_polytropic_study_writes_and_lists_its_files(polytropic):
    d, paths = polytropic
    assert sorted(os.path.basename(p) for p in paths) == sorted(os.listdir(d / "out"))
    assert {
        "polytropic.png",
        "polytropic_metrics.md",
        "polytropic_beta.md",
        "polytropic_claims.md",
    } <= set(os.listdir(d / "out"))
    # its runs go through simulate_runs like the others: one recording of all of them
    assert (d / "rrd" / "polytropic.rrd").stat().st_size > 10_000
    from pneuseal_mj.studies import STUDIES

    assert "polytropic" in STUDIES  # hence in `all` and in the CLI's choices


def test_polytropic_study_is_in_the_cli(tmp_path, capsys):
    # the choice is accepted; a bad output directory then fails before any simulation
    bad = tmp_path / "file"
    bad.write_text("")
    assert cli.main(["reproduce", "polytropic", "--outdir", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a directory" in err[0]


def test_polytropic_beta_scales_with_n_at_the_origin(polytropic):
    rows = list(csv.DictReader(open(polytropic[0] / "out" / "polytropic_beta.csv")))
    origin = rows[0]
    assert float(origin["theta_rad"]) == 0.0
    # at the origin V = V0 whatever n, so P = P0 and every stiffness is n times the isothermal
    # one; beta = k_cross / (m_piston I) is then 1.4 x 151.9 (finite differences: 1e-6)
    assert float(origin["beta_n1"]) == pytest.approx(151.9, abs=0.05)
    assert float(origin["beta_n1.4"]) == pytest.approx(1.4 * float(origin["beta_n1"]), rel=1e-5)
    # away from it the adiabatic plant is stiffer everywhere, by less (the equilibria differ)
    ratios = [float(r["beta_ratio"]) for r in rows]
    assert all(1.0 < r <= 1.4 + 1e-5 for r in ratios) and ratios[-1] < ratios[0]


def test_polytropic_linear_verdicts(polytropic):
    from pneuseal_mj.studies.polytropic import polytropic_linear

    lin = polytropic_linear()
    # TDE (beta_bar 250) stays stable on both plants at every angle; beta / beta_bar <= 1.64 < 2
    assert all(r["rho_tde"] < 1.0 for n in lin for r in lin[n])
    assert max(r["beta"] for r in lin[1.4]) / 250.0 < 2.0
    # the stable ESO of Fig. 4 (tau_o 1/400) is stable along the isothermal trajectory only:
    # measured rho 0.9950 (n = 1) against 1.0144 (n = 1.4) at 1 rad
    assert all(r["rho_eso"] < 1.0 for r in lin[1.0])
    assert lin[1.4][-1]["rho_eso"] > 1.0
    claims = {
        r["quantity"]: r
        for r in csv.DictReader(open(polytropic[0] / "out" / "polytropic_claims.csv"))
    }
    band = claims["linear: ESO 1/tau_o stable at every angle (grid 30 ... 1000)"]
    assert band["n=1"].startswith("349") and band["n=1.4"] == "none"


def test_polytropic_runs_n1_are_the_paper_runs_and_n1p4_differs(polytropic):
    from pneuseal_mj.studies.runs import _execute

    rows = list(csv.DictReader(open(polytropic[0] / "out" / "polytropic_metrics.csv")))
    by = {(r["run"], r["polytropic_exponent"]): r for r in rows}
    tde = study_runs("fig4")[0]
    alone = _execute(tde, POLY_DURATION_S)["metrics"]
    iso, adi = by[(tde.label + ", n = 1", "1.0")], by[(tde.label + ", n = 1.4", "1.4")]
    # n = 1 is the bundled model untouched: the Fig. 4 run's numbers, to the digit
    assert float(iso["rms_error_rad"]) == alone["rms_error_rad"]
    assert float(adi["rms_force_n"]) != float(iso["rms_force_n"])
    assert all(
        r.overrides == {"sea.polytropic_exponent": 1.4}
        for r in study_runs("polytropic")
        if r.group.endswith("n=1.4")
    )
    assert len(rows) == 2 * (3 + 4 + 1)


def test_polytropic_eso_held_at_1_rad_diverges_only_on_the_adiabatic_plant(polytropic):
    # the linear verdict checked nonlinearly: from the equilibrium at 1 rad, tau_o = 1/400
    # holds on the isothermal plant and collapses a chamber at 0.41 s on the adiabatic one
    claims = {
        r["quantity"]: r
        for r in csv.DictReader(open(polytropic[0] / "out" / "polytropic_claims.csv"))
    }
    hold = claims["ESO 1/400 holding 1 rad from its equilibrium"]
    assert hold["n=1"] == "completed"
    assert hold["n=1.4"].startswith("stopped at t = 0.4")


def test_simulate_runs_the_adiabatic_plant(tmp_path, capsys):
    from pneuseal_mj.results import load_npz

    npz = tmp_path / "a.npz"
    assert (
        cli.main(
            [
                "simulate",
                "--duration",
                "0.3",
                "--quiet",
                "--out",
                str(npz),
                "--param",
                "sea.polytropic_exponent=1.4",
            ]
        )
        == 0
    )
    z = load_npz(npz)
    # the recorded pressure is P0 (V0 / V1)^1.4 at the recorded state (hand formula, Table 1)
    A1, V0, P0, C = 0.0011, 3e-4, 3.6123e-4 * 287 * 293 / 3e-4, 1.5 * 0.03 * (0.02**2 - 0.01**2)
    V1 = V0 - A1 * z["x"] + C * z["theta"]
    assert np.abs(V1 / V0 - 1).max() > 1e-3  # the chamber really moved
    assert z["p1"] == pytest.approx(P0 * (V0 / V1) ** 1.4, rel=1e-12)
    assert (
        cli.main(
            ["simulate", "--duration", "0.01", "--quiet", "--param", "sea.polytropic_exponent=0"]
        )
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "polytropic_exponent" in err[0]


# --- the two-joint arm (docs/MULTIJOINT.md): short runs, the docs' numbers are the 10 s study's
MJ_DURATION_S = POLY_DURATION_S  # every metric needs samples after the 2 s settle time


def test_multijoint_study_is_in_the_cli_but_not_in_all(tmp_path, capsys):
    from pneuseal_mj.studies import NAMED_ONLY, STUDIES

    assert "multijoint" in NAMED_ONLY and "multijoint" not in STUDIES
    bad = tmp_path / "file"
    bad.write_text("")
    assert cli.main(["reproduce", "multijoint", "--outdir", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a directory" in err[0]


def test_multijoint_study_lists_its_files_and_its_script_prints_the_same_report(
    tmp_path, capsys, monkeypatch
):
    from pneuseal_mj.studies import multijoint

    # The study's runs are simulated once: the script is handed what the study computed (it is
    # deterministic, so a second computation would only repeat it), and must print and draw the
    # same from it.
    computed, calls, study = [], [], multijoint.study

    def computed_once(duration_s):
        calls.append(duration_s)
        if not computed:
            computed.append((duration_s, study(duration_s)))
        assert computed[0][0] == duration_s
        return computed[0][1]

    monkeypatch.setattr(multijoint, "study", computed_once)
    paths = run_study("multijoint", str(tmp_path / "out"), duration_s=MJ_DURATION_S, log=None)
    assert (
        sorted(os.path.basename(p) for p in paths)
        == sorted(os.listdir(tmp_path / "out"))
        == ["multijoint.md", "multijoint.png"]
    )
    report = (tmp_path / "out" / "multijoint.md").read_text()
    # 2 controllers x (paper joint, 2 joints x 2 beta_bar alone,
    #                  2 joints coupled, 2 other joint still)
    assert (
        len(
            [
                line
                for line in report.splitlines()
                if line.startswith(("| tde |", "| tde-learning |"))
            ]
        )
        == 18
    )
    # the thin entry point the docs name prints the same report and draws the same figure
    script = runpy.run_path(
        str(Path(__file__).resolve().parents[1] / "scripts" / "multijoint_study.py")
    )
    fig = tmp_path / "figure.png"
    assert script["main"](["--duration", str(MJ_DURATION_S), "--figure", str(fig)]) == 0
    assert len(computed) == 1 and len(calls) == 2  # the study's writer, then the script
    assert capsys.readouterr().out == report + f"\nwrote {fig}\n"
    assert fig.read_bytes() == (tmp_path / "out" / "multijoint.png").read_bytes()
