"""Reproduction of the paper's Section 4: Figs. 1(b), 4, 5, 6, metrics tables, linear analysis.

``pneuseal reproduce {fig1b,fig4,fig5,fig6,lpf,linear,polytropic,all} --outdir DIR`` (or
``scripts/reproduce.py``) writes PNG figures and, per study, ``<study>_metrics.csv`` and
``.md``. Runs use ``runner.run`` on the bundled MuJoCo model with the default trajectory
``theta_d = 0.5 (1 - cos(pi t))`` rad (the paper's own was in its lost figures), 10 s, all
uncertainties on. Independent runs go to a small process pool (2 workers by default).

``fig4`` also runs the Fig. 4 comparison for every ESO discretisation that has an observer time
constant stable along the whole trajectory (``fig4_<scheme>``), and the two sensor start-up
conventions (``fig4_startup``). ``fig6`` runs the learning sweep for every named reading of
eq. (30)'s gains (``fig6`` and ``fig6_lagcomp`` are the default reading, ``fig6_<reading>`` and
``fig6_<reading>_lagcomp`` the others), with the paper's sensor and, as a deviation, with the
lag-compensated velocity, and splits the plain TDE residual into its velocity-lag part and the
rest for several sample periods (``fig6_tde_error``). ``linear`` adds the spectral radius of
each reading against gamma (``linear_learning_gains``) and the ESO stability map over tau_o and
the operating angle for each discretisation (``eso_stability_map``). ``polytropic`` (beyond
the paper) reruns Fig. 4 and Fig. 6's default sweep on the adiabatic plant (n = 1.4) beside the
isothermal one, the controllers unchanged, and linearises both (``polytropic_claims``,
``polytropic_beta``, ``polytropic_metrics``, ``polytropic.png``). Every study returns the
list of every file it wrote; ``pneuseal reproduce`` prints it.
"""

import csv
import functools
import math
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field

import numpy as np

from . import gas
from .errors import ParameterError, SimulationError
from .files import check_writable

DURATION_S = 10.0
# Deviation from the paper, chosen by the linear analysis (``linear`` study): the largest round
# observer time constant that is stable at every static operating point of the trajectory.
ESO_STABLE_TAU_O = 1.0 / 400.0
TRAJECTORY = "cosine:0.5:3.141592653589793"
STUDIES = ("fig1b", "fig4", "fig5", "fig6", "lpf", "linear", "polytropic")


LEARNING_READINGS = ("unit-lead", "normalized", "all-monic")   # the first is the default
LEARNING_GAMMAS = (0.0, 0.01, 0.05, 0.1)
# ESO stability map: observer time constants 1/30 ... 1/1000 s and operating angles 0 ... 1 rad
MAP_INV_TAU_O = tuple(float(v) for v in np.round(np.geomspace(30.0, 1000.0, 31), 1))
MAP_THETA = tuple(float(v) for v in np.round(np.linspace(0.0, 1.0, 11), 2))
STARTUP_WINDOW_S = 0.05

LAGCOMP = "lag-compensated"
LAGCOMP_LABEL = " (deviation: lag-compensated velocity)"
# sample periods of the TDE-error split [s]: the paper's 1 ms, twice it and two shorter ones
SPLIT_PERIODS_S = (2e-3, 1e-3, 5e-4, 2e-4)


@dataclass
class Run:
    label: str
    controller: str
    options: dict = field(default_factory=dict)
    noise: bool = False
    settings: dict = field(default_factory=dict)   # Settings overrides besides duration and noise
    group: str = ""                                 # which table/figure of the study it belongs to
    overrides: dict = field(default_factory=dict)   # model parameters (batch.apply_overrides names)
    reference: str = TRAJECTORY
    initial: str = "rest"                           # or "equilibrium" (runner.run)


def study_runs(study):
    if study == "polytropic":
        return polytropic_runs()
    tde = Run("TDE (beta_bar 250, tau_c 1/15)", "tde", {"beta_bar": 250.0, "tau_c": 1 / 15})
    eso = Run("ESO (paper: tau_o 1/30)", "eso", {"b0": 150.0, "tau_c": 1 / 15, "tau_o": 1 / 30})
    eso_s = Run("ESO (deviation: tau_o 1/400)", "eso", {"b0": 150.0, "tau_c": 1 / 15, "tau_o": ESO_STABLE_TAU_O})
    if study == "fig4":
        runs = [tde, eso, eso_s]
        for scheme, tau_o in whole_trajectory_tau_o().items():
            if scheme != "foh" and tau_o is not None:
                runs.append(Run(f"ESO {scheme} (tau_o 1/{1 / tau_o:.3g})", "eso",
                                {**eso.options, "tau_o": tau_o, "discretization": scheme}, group=f"scheme-{scheme}"))
        for r in (tde, eso_s):
            runs.append(Run(r.label + ", start-up zero", r.controller, r.options,
                            settings={"sensor_startup": "zero"}, group="startup"))
        return runs
    if study == "fig5":
        return [Run(r.label, r.controller, r.options, True) for r in (tde, eso, eso_s)]
    if study == "fig6":
        runs = []
        for reading in LEARNING_READINGS:
            tag = "" if reading == LEARNING_READINGS[0] else f"{reading}:"
            learn = [Run(f"TDE + learning, gamma {g:g}" + (f", {reading} gains" if tag else ""), "tde-learning",
                         {"gamma": g, "tau_c": 1 / 20, "tau_l": 1 / 20, "beta_bar": 250.0,
                          "learning_gains": reading}, group=tag + "paper")
                     for g in LEARNING_GAMMAS]
            lagcomp = [Run(r.label + LAGCOMP_LABEL, r.controller, r.options,
                           settings={"velocity_estimate": LAGCOMP}, group=tag + "lagcomp") for r in learn]
            runs += learn + lagcomp
        return runs + tde_error_runs()
    if study == "lpf":
        runs = [Run("TDE-LPF (beta_bar 150, lambda 1500 rad/s)", "tde-lpf",
                    {"beta_bar": 150.0, "lpf_cutoff_rad_s": 1500.0})]
        for bb in (250.0, 400.0, 600.0):
            for noise in (False, True):
                runs.append(Run(f"TDE beta_bar {bb:g}", "tde", {"beta_bar": bb}, noise))
        return runs
    return []


def tde_error_runs():
    """Plain TDE (Fig. 4 gains) with both velocity estimates: at the paper's L with all
    uncertainties, and over ``SPLIT_PERIODS_S`` without friction and disturbances, where the
    residual is the discretisation error alone."""
    runs = []
    cases = [(1e-3, True)] + [(L, False) for L in SPLIT_PERIODS_S]
    for L, unc in cases:
        for vel in ("backward", LAGCOMP):
            runs.append(Run(f"TDE L {L * 1e3:g} ms, uncertainties {'on' if unc else 'off'}, {vel} velocity",
                            "tde", {"beta_bar": 250.0, "tau_c": 1 / 15}, group="tde-error",
                            settings={"velocity_estimate": vel, "control_period_s": L,
                                      "friction": unc, "disturbance": unc}))
    return runs


def _execute(run, duration_s, keep_result=False):
    """Worker: one simulation; returns plain arrays (picklable) and metrics, and with
    ``keep_result`` the whole SimulationResult as "result"."""
    from . import runner
    from .simulation import Settings
    settings = Settings(duration_s=duration_s, noise=run.noise, **run.settings)
    try:
        r = runner.run(controller=run.controller, controller_options=run.options,
                       references=run.reference, settings=settings, overrides=run.overrides or None,
                       initial=run.initial)
    except SimulationError as exc:
        r = exc.result
    # a run stopped before the settle time has no samples after it: report its whole span
    m = r.metrics()[0] if r.status == "completed" else r.metrics(settle_time_s=0.0)[0]
    return {"label": run.label, "controller": run.controller, "options": run.options,
            "noise": run.noise, "settings": run.settings, "group": run.group, "overrides": run.overrides,
            "status": r.status,
            "t": r.t, "theta": r.theta[:, 0], "theta_ref": r.theta_ref[:, 0], "force": r.force[:, 0], "metrics": m,
            **({"result": r} if keep_result else {})}


def simulate_runs(runs, duration_s=DURATION_S, workers=2, log=sys.stderr, rrd=None):
    """Results in the order of ``runs``. ``rrd``: also write a Rerun recording comparing the
    runs there (``rerun_compare``)."""
    out = [None] * len(runs)
    keep = rrd is not None
    t0 = time.perf_counter()
    if workers <= 1:
        for i, r in enumerate(runs):
            out[i] = _execute(r, duration_s, keep)
            _log(log, i + 1, len(runs), out[i], t0)
    else:
        # forkserver, not fork: a mujoco.batch.Batch alive in this process (a test's, an
        # environment's) would be freed in a forked child, which hangs it.
        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("forkserver")) as pool:
            futs = {pool.submit(_execute, r, duration_s, keep): i for i, r in enumerate(runs)}
            for n, f in enumerate(as_completed(futs), 1):
                out[futs[f]] = f.result()
                _log(log, n, len(runs), out[futs[f]], t0)
    if keep:
        record_runs(rrd, out)
    return out


def run_label(res):
    return res["label"] + (" + noise" if res["noise"] else "")


def record_runs(path, results):
    """The Rerun comparison of a study's results (which then drop their full results)."""
    from .rerun_compare import write_comparison
    write_comparison(path, [(run_label(r), r.pop("result")) for r in results], metrics=metrics_rows(results),
                     title=f"pneuseal reproduce: {os.path.splitext(os.path.basename(path))[0]}")


def _log(log, i, n, res, t0):
    if log is not None:
        st = "ok" if res["status"] == "completed" else "STOPPED: " + res["status"]
        log.write(f"  [{i}/{n}] {run_label(res)}: {st} "
                  f"({time.perf_counter() - t0:.1f} s)\n")
        log.flush()


# --- tables ----------------------------------------------------------------------------
COLUMNS = ("run", "noise", "status", "window", "rms_error_rad", "max_abs_error_rad", "rms_force_n",
           "max_abs_force_n", "controller_us_per_sample", "samples_after_settle")


def metrics_rows(results):
    rows = []
    for r in results:
        m = r["metrics"]
        rows.append({"run": r["label"], "noise": "yes" if r["noise"] else "no",
                     "status": "completed" if r["status"] == "completed" else
                     f"stopped at t = {r['t'][-1] if len(r['t']) else 0:.3f} s",
                     "window": "t >= 2 s" if r["status"] == "completed" else "whole run",
                     **{k: m[k] for k in COLUMNS[4:]}})
    return rows


def write_tables(rows, stem, columns=None):
    """``stem``.csv and ``stem``.md; returns both paths."""
    columns = columns or list(rows[0])
    with open(stem + ".csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in columns})
    with open(stem + ".md", "w") as f:
        f.write("| " + " | ".join(columns) + " |\n|" + "---|" * len(columns) + "\n")
        for r in rows:
            f.write("| " + " | ".join(_fmt(r.get(k, "")) for k in columns) + " |\n")
    return [stem + ".csv", stem + ".md"]


def _fmt(v):
    if isinstance(v, float):
        if not math.isfinite(v):
            return "n/a"
        return f"{v:.3g}" if abs(v) >= 1e-2 or v == 0 else f"{v:.3e}"
    return str(v)


def tde_error_split(results, settle_time_s=2.0):
    """Per (L, uncertainties): the backward-velocity error e_b, the lag-compensated one e_c and
    their difference e_b - e_c, the part due to the velocity lag. e_c and the difference are
    nearly uncorrelated, so their RMS add in quadrature and removing the lag lowers the total
    RMS far less than the size of its part suggests."""
    rows = []
    for b, c in zip(results[0::2], results[1::2]):
        L = b["settings"]["control_period_s"]
        base = {"period_ms": L * 1e3, "uncertainties": "on" if b["settings"]["friction"] else "off"}
        if not (b["status"] == c["status"] == "completed"):
            rows.append({**base, "status": f"stopped: {b['status']}, {c['status']}"})
            continue
        w = b["t"] >= settle_time_s
        eb = (b["theta_ref"] - b["theta"])[w]
        ec = (c["theta_ref"] - c["theta"])[w]
        lag = eb - ec
        rms_b, rms_c, rms_lag = (float(np.sqrt(np.mean(e ** 2))) for e in (eb, ec, lag))
        rows.append({**base, "status": "completed", "rms_error_backward_rad": rms_b,
                     "rms_error_lag_compensated_rad": rms_c, "rms_velocity_lag_part_rad": rms_lag,
                     "corr_lag_part_vs_rest": float(np.corrcoef(lag, ec)[0, 1]),
                     "rms_reduction_by_compensation": 1.0 - rms_c / rms_b,
                     "rms_error_backward_per_L_rad_per_s": rms_b / L,
                     "rms_error_lag_compensated_per_L_rad_per_s": rms_c / L})
    return rows


SPLIT_COLUMNS = ("period_ms", "uncertainties", "status", "rms_error_backward_rad",
                 "rms_error_lag_compensated_rad", "rms_velocity_lag_part_rad", "corr_lag_part_vs_rest",
                 "rms_reduction_by_compensation", "rms_error_backward_per_L_rad_per_s",
                 "rms_error_lag_compensated_per_L_rad_per_s")


# --- figures ---------------------------------------------------------------------------
def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


COLORS = ("tab:red", "black", "tab:blue", "tab:green", "tab:purple", "tab:orange")


def _panels(results, path, title, force_ylim_from=None):
    plt = _plt()
    fig, ax = plt.subplots(3, 1, figsize=(7.5, 7), sharex=True)
    ref = results[0]
    ax[0].plot(ref["t"], ref["theta_ref"], color="magenta", lw=2.5, label="desired")
    for c, r in zip(COLORS, results):
        lab = r["label"] + ("" if r["status"] == "completed" else " (stopped)")
        ax[0].plot(r["t"], r["theta"], color=c, lw=1, label=lab)
        ax[1].plot(r["t"], 1e3 * (r["theta_ref"] - r["theta"]), color=c, lw=0.8, label=lab)
        ax[2].plot(r["t"], r["force"], color=c, lw=0.6, label=lab)
    # every run's error, whole span: linear within +-0.1 mrad, logarithmic beyond, so a
    # 1 mrad TDE error, a 10 mrad ESO error and a diverging run all stay readable
    ax[1].set_yscale("symlog", linthresh=0.1)
    finished = [r for r in (force_ylim_from or results) if r["status"] == "completed"]
    if finished:
        # the force scale of the finished runs (a diverging run would flatten them)
        flim = max(np.abs(r["force"]).max() for r in finished) * 1.1
        ax[2].set_ylim(-flim, flim)
    ax[0].set_ylim(-0.2, 1.3)
    ax[0].set_ylabel("position theta [rad]")
    ax[1].set_ylabel("error theta_d - theta [mrad]\n(symmetric log scale)", fontsize=8)
    ax[2].set_ylabel("control input F_m [N]")
    ax[2].set_xlabel("time [s]")
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=7, loc="upper right")
    ax[0].set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)
    return path


def _startup(results, path):
    """First STARTUP_WINDOW_S of force and error, both sensor start-ups; returns the table rows."""
    plt = _plt()
    fig, ax = plt.subplots(2, 1, figsize=(7.5, 5), sharex=True)
    rows = []
    for c, r in zip(COLORS, results):
        w = r["t"] < STARTUP_WINDOW_S
        ax[0].plot(1e3 * r["t"][w], r["force"][w], color=c, lw=1, marker=".", ms=3, label=r["label"])
        ax[1].plot(1e3 * r["t"][w], 1e3 * (r["theta_ref"] - r["theta"])[w], color=c, lw=1, label=r["label"])
        m = r["metrics"]
        rows.append({"run": r["label"], "startup": r["settings"].get("sensor_startup", "difference"),
                     "force_at_sample_1_n": float(r["force"][1]),
                     "max_abs_force_first_50ms_n": float(np.abs(r["force"][w]).max()),
                     "max_abs_error_first_50ms_rad": float(np.abs((r["theta_ref"] - r["theta"])[w]).max()),
                     "rms_error_rad": m["rms_error_rad"], "max_abs_error_rad": m["max_abs_error_rad"],
                     "rms_force_n": m["rms_force_n"], "max_abs_force_n": m["max_abs_force_n"]})
    ax[0].set_ylabel("F_m [N]")
    ax[1].set_ylabel("error [mrad]")
    ax[1].set_xlabel("time [ms]")
    ax[0].set_yscale("symlog", linthresh=10.0)
    ax[0].legend(fontsize=7)
    ax[0].set_title("Fig. 4, first 50 ms: sensor start-up 'difference' (default) vs 'zero'", fontsize=9)
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)
    return rows


STARTUP_COLUMNS = ("run", "startup", "force_at_sample_1_n", "max_abs_force_first_50ms_n",
                   "max_abs_error_first_50ms_rad", "rms_error_rad", "max_abs_error_rad", "rms_force_n",
                   "max_abs_force_n")


def _fig5(results, path):
    plt = _plt()
    cols = [results[0], results[2]]   # TDE and the stable ESO, as the paper's two columns
    fig, ax = plt.subplots(3, 2, figsize=(9, 7), sharex=True)
    for j, r in enumerate(cols):
        c = "tab:red" if j == 0 else "black"
        ax[0, j].plot(r["t"], r["theta_ref"], color="magenta", lw=2.5, label="desired")
        ax[0, j].plot(r["t"], r["theta"], color=c, lw=1, label=r["label"])
        ax[1, j].plot(r["t"], 1e3 * (r["theta_ref"] - r["theta"]), color=c, lw=0.6)
        ax[2, j].plot(r["t"], r["force"], color=c, lw=0.4)
        ax[0, j].legend(fontsize=7, loc="upper right")
        ax[0, j].set_title(r["label"] + " + noise", fontsize=9)
    ax[0, 0].set_ylabel("position theta [rad]")
    ax[1, 0].set_ylabel("error [mrad]")
    ax[2, 0].set_ylabel("control input F_m [N]")
    for a in ax.flat:
        a.grid(alpha=0.3)
    ax[2, 0].set_xlabel("time [s]")
    ax[2, 1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)


# Fig. 1: air mass [kg], R [J/(kg K)], T [K], cylinder length l [m] (0.001 m^3 at A = 0.0025 m^2)
FIG1_AIR = (0.0012, 287.0, 293.0, 0.4)


def fig1b(outdir):
    """Eq. (5): stiffness of 0.001 m^3 of air (A = 0.0025 m^2, l = 0.4 m, 0.0012 kg, 293 K)."""
    plt = _plt()
    x = np.linspace(-0.3, 0.4, 400)
    k = gas.cylinder_stiffness(x, *FIG1_AIR)
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    ax.plot(x, k / 1e3, color="tab:blue")
    ax.set_xlabel("piston position x [m]")
    ax.set_ylabel("stiffness k [kN/m]")
    ax.set_title("Fig. 1(b): k = m R T / (l + x)^2, m = 1.2 g, l = 0.4 m, T = 293 K", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = os.path.join(outdir, "fig1b.png")
    fig.savefig(path, dpi=72)
    plt.close(fig)
    rows = [{"x_m": xi, "stiffness_n_per_m": float(gas.cylinder_stiffness(xi, *FIG1_AIR))}
            for xi in (-0.3, -0.2, -0.1, 0.0, 0.2, 0.4)]
    return [path] + write_tables(rows, os.path.join(outdir, "fig1b_points"))


# --- linear analysis -------------------------------------------------------------------
THETA_GRID = (0.0, 0.25, 0.5, 0.75, 1.0)   # static operating points covering the trajectory [rad]


def linear_study(outdir):
    import controllers as ctl

    from . import linearize as lz
    dt = 1e-3
    plants = {th: lz.linearize(theta=th) for th in THETA_GRID}
    rows = []

    def radius(c, th):
        return lz.closed_loop(plants[th], c, dt).spectral_radius

    cases = [("TDE beta_bar 250, tau_c 1/15", lambda: ctl.TDE(dt)),
             ("TDE + learning gamma 0.1, tau_c = tau_l = 1/20 (unit-lead gains)", lambda: ctl.TDELearning(dt, gamma=0.1)),
             ("TDE-LPF beta_bar 150, lambda 1500 rad/s", lambda: ctl.TDELowPass(dt)),
             ("ESO b0 150, tau_o 1/30 (paper)", lambda: ctl.ESO(dt, tau_o=1 / 30)),
             ("ESO b0 150, tau_o 1/100", lambda: ctl.ESO(dt, tau_o=1 / 100)),
             ("ESO b0 150, tau_o 1/400 (deviation used)", lambda: ctl.ESO(dt, tau_o=ESO_STABLE_TAU_O)),
             ("ESO b0 150, tau_o 1/1000", lambda: ctl.ESO(dt, tau_o=1 / 1000))]
    for name, make in cases:
        row = {"loop": name, "beta_at_theta0": float(plants[0.0].beta()[0])}
        for th in THETA_GRID:
            row[f"rho(theta={th:g})"] = f"{radius(make(), th):.5f}"
        rows.append(row)
    paper = lz.closed_loop(plants[0.0], ctl.ESO(dt, tau_o=1 / 30), dt).continuous_rates[0]
    limits = []
    for th in THETA_GRID:
        lim = lz.largest_stable(lambda t: ctl.ESO(dt, tau_o=t), plants[th], dt, 1 / 600, 1 / 10)
        limits.append({"theta_rad": th, "beta": float(plants[th].beta()[0]),
                       "largest_stable_tau_o_s": lim if lim is not None else float("nan"),
                       "as_1_over": 1 / lim if lim else float("nan")})
    paths = write_tables(rows, os.path.join(outdir, "linear_spectral_radius"))
    paths += write_tables(limits, os.path.join(outdir, "linear_eso_tau_o_limit"))
    summary = os.path.join(outdir, "linear_summary.md")
    with open(summary, "w") as f:
        f.write(f"Paper ESO (tau_o 1/30, b0 150) at theta = 0: least stable rate "
                f"{paper.real:+.3f} {paper.imag:+.2f}j 1/s\n")
    paths.append(summary)
    paths += learning_gains_study(plants, dt, outdir)
    paths += eso_map_study(outdir)
    return paths


LEARNING_MAP_GAMMAS = (0.0, 0.001, 0.01, 0.05, 0.1, 0.2, 0.5)


def learning_gains_study(plants, dt, outdir):
    """Spectral radius of TDE + learning (tau_c = tau_l = 1/20) per gains reading against gamma,
    worst over the operating angles of ``THETA_GRID``."""
    import controllers as ctl

    from . import linearize as lz
    rows = []
    for reading in LEARNING_READINGS:
        gains = ctl.TDELearning(dt, learning_gains=reading).learning_gains
        row = {"reading": reading, "k1..k5": " ".join(f"{k:.4g}" for k in gains)}
        for g in LEARNING_MAP_GAMMAS:
            c = ctl.TDELearning(dt, gamma=g, learning_gains=reading)
            row[f"rho(gamma={g:g})"] = f"{max(lz.closed_loop(P, c, dt).spectral_radius for P in plants.values()):.5f}"
        rows.append(row)
    return write_tables(rows, os.path.join(outdir, "linear_learning_gains"))


@functools.lru_cache(maxsize=1)
def eso_stability_map(dt=1e-3):
    """{scheme: spectral radius, shape (len(MAP_THETA), len(MAP_INV_TAU_O))} of the ESO loop
    (b0 150, tau_c 1/15) linearised at each operating angle."""
    import controllers as ctl
    from controllers.linsys import OBSERVER_DISCRETISATIONS

    from . import linearize as lz
    plants = [lz.linearize(theta=th) for th in MAP_THETA]
    return {scheme: np.array([[lz.closed_loop(P, ctl.ESO(dt, tau_o=1 / inv, discretization=scheme), dt).spectral_radius
                               for inv in MAP_INV_TAU_O] for P in plants])
            for scheme in OBSERVER_DISCRETISATIONS}


def whole_trajectory_tau_o():
    """{scheme: tau_o [s] or None}: the map's tau_o stable at every operating angle with the
    smallest worst-case spectral radius (foh: the round 1/400 s used since the first pass)."""
    out = {}
    for scheme, rho in eso_stability_map().items():
        worst = rho.max(axis=0)
        ok = np.flatnonzero(worst < 1.0)
        if scheme == "foh" and ok.size:
            out[scheme] = ESO_STABLE_TAU_O
        else:
            out[scheme] = 1.0 / MAP_INV_TAU_O[ok[np.argmin(worst[ok])]] if ok.size else None
    return out


def eso_map_study(outdir):
    rho_map = eso_stability_map()
    rows = []
    for scheme, rho in rho_map.items():
        for i, th in enumerate(MAP_THETA):
            stable = [inv for inv, r in zip(MAP_INV_TAU_O, rho[i]) if r < 1.0]
            rows.append({"scheme": scheme, "theta_rad": th,
                         "stable_1_over_tau_o": f"{min(stable):g} ... {max(stable):g}" if stable else "none",
                         "n_stable_of_grid": f"{len(stable)}/{len(MAP_INV_TAU_O)}",
                         "min_rho": float(rho[i].min()),
                         "best_1_over_tau_o": MAP_INV_TAU_O[int(np.argmin(rho[i]))]})
        worst = rho.max(axis=0)
        stable = [inv for inv, r in zip(MAP_INV_TAU_O, worst) if r < 1.0]
        rows.append({"scheme": scheme, "theta_rad": "all 0 ... 1",
                     "stable_1_over_tau_o": f"{min(stable):g} ... {max(stable):g}" if stable else "none",
                     "n_stable_of_grid": f"{len(stable)}/{len(MAP_INV_TAU_O)}",
                     "min_rho": float(worst.min()), "best_1_over_tau_o": MAP_INV_TAU_O[int(np.argmin(worst))]})
    paths = write_tables(rows, os.path.join(outdir, "eso_stability_map"))
    grid = os.path.join(outdir, "eso_stability_grid.csv")
    with open(grid, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["scheme", "theta_rad", "one_over_tau_o", "spectral_radius"])
        for scheme, rho in rho_map.items():
            for i, th in enumerate(MAP_THETA):
                for j, inv in enumerate(MAP_INV_TAU_O):
                    w.writerow([scheme, th, inv, f"{rho[i, j]:.6f}"])
    plt = _plt()
    fig, ax = plt.subplots(1, len(rho_map), figsize=(11, 4), sharey=True)
    for a, (scheme, rho) in zip(ax, rho_map.items()):
        im = a.pcolormesh(MAP_INV_TAU_O, MAP_THETA, np.log10(rho), cmap="RdBu_r", vmin=-0.004, vmax=0.004,
                          shading="nearest")
        a.contour(MAP_INV_TAU_O, MAP_THETA, rho, levels=[1.0], colors="k", linewidths=1.2)
        a.set_xscale("log")
        a.set_title(f"ESO discretised by {scheme}", fontsize=9)
        a.set_xlabel("1 / tau_o [1/s]")
    ax[0].set_ylabel("operating angle theta0 [rad]")
    fig.suptitle("ESO (b0 150, tau_c 1/15) loop stability, L = 1 ms: blue stable, red unstable, "
                 "black line rho = 1", fontsize=9)
    fig.colorbar(im, ax=ax, label="log10 spectral radius (clipped)")
    p = os.path.join(outdir, "eso_stability_map.png")
    fig.savefig(p, dpi=72)
    plt.close(fig)
    return paths + [grid, p]




# --- beyond the paper: a polytropic gas ------------------------------------------------
# The paper's gas is isothermal (n = 1); fast strokes of a sealed air spring are closer to
# adiabatic (n = 1.4 for air). The plant changes, the controllers keep the paper's settings.
POLYTROPIC_N = (1.0, 1.4)
POLYTROPIC_FIELD = "sea.polytropic_exponent"
HOLD_THETA_RAD = 1.0
SMOOTH_SAMPLES = 21   # running median of the force: its smooth part, the rest is the spikes


def _n_overrides(n):
    # n = 1 is the bundled model as it is: its rows are Fig. 4's and Fig. 6's, to the bit
    return {} if n == 1.0 else {POLYTROPIC_FIELD: n}


def polytropic_models():
    """{n: PneumaticModel} of the bundled model with each exponent of ``POLYTROPIC_N``."""
    from .batch import apply_overrides
    from .model import PneumaticModel
    iso = PneumaticModel.load()
    return {n: apply_overrides(iso, _n_overrides(n)) for n in POLYTROPIC_N}


def polytropic_runs():
    """Fig. 4's TDE and ESOs and Fig. 6's learning sweep (default gains, paper's sensor), on the
    isothermal and the adiabatic plant; the controllers unchanged."""
    fig4 = [r for r in study_runs("fig4") if not r.group]
    fig6 = [r for r in study_runs("fig6") if r.group == "paper"]
    # the stable ESO held at 1 rad from its equilibrium: the nonlinear check of the linear verdict
    hold = [Run(f"{fig4[2].label} holding {HOLD_THETA_RAD:g} rad", "eso", fig4[2].options,
                reference=f"constant:{HOLD_THETA_RAD:g}", initial="equilibrium")]
    return [Run(f"{r.label}, n = {n:g}", r.controller, r.options, r.noise, r.settings,
                group=f"{kind}:n={n:g}", overrides=_n_overrides(n), reference=r.reference, initial=r.initial)
            for n in POLYTROPIC_N for kind, runs in (("fig4", fig4), ("fig6", fig6), ("hold", hold)) for r in runs]


@functools.lru_cache(maxsize=1)
def polytropic_linear(dt=1e-3):
    """Per exponent, at the static operating points ``MAP_THETA``: beta, the spectral radius of
    the Fig. 4 TDE and of the stable ESO (tau_o 1/400, foh), the largest stable tau_o, and the
    ESO's spectral radius over the map's ``MAP_INV_TAU_O`` ("rho_map")."""
    import controllers as ctl

    from . import linearize as lz
    out = {}
    for n, pm in polytropic_models().items():
        rows = []
        for th in MAP_THETA:
            P = lz.linearize(pm, theta=th)
            lim = lz.largest_stable(lambda t: ctl.ESO(dt, tau_o=t), P, dt, 1 / 600, 1 / 10)
            rows.append({"beta": float(P.beta()[0]),
                         "rho_map": [lz.closed_loop(P, ctl.ESO(dt, tau_o=1 / inv), dt).spectral_radius
                                     for inv in MAP_INV_TAU_O],
                         "rho_tde": lz.closed_loop(P, ctl.TDE(dt), dt).spectral_radius,
                         "rho_eso": lz.closed_loop(P, ctl.ESO(dt, tau_o=ESO_STABLE_TAU_O), dt).spectral_radius,
                         "largest_stable_tau_o_s": lim if lim is not None else float("nan")})
        out[n] = rows
    return out


def polytropic_beta_rows():
    lin = polytropic_linear()
    rows = []
    for i, th in enumerate(MAP_THETA):
        row = {"theta_rad": th}
        for key, col in (("beta", "beta"), ("rho_tde", "rho_tde_250"), ("rho_eso", "rho_eso_400"),
                         ("largest_stable_tau_o_s", "largest_stable_tau_o_s")):
            for n in POLYTROPIC_N:
                v = lin[n][i][key]
                row[f"{col}_n{n:g}"] = f"{v:.5f}" if key.startswith("rho") else v
        row["beta_ratio"] = lin[1.4][i]["beta"] / lin[1.0][i]["beta"]
        row["beta_over_beta_bar_n1.4"] = lin[1.4][i]["beta"] / 250.0
        row["eso_min_1_over_tau_o_n1.4"] = 1.0 / lin[1.4][i]["largest_stable_tau_o_s"]
        rows.append(row)
    return rows


def _rms(r, key):
    """A metric, NaN where the run has none (ended before the settle time)."""
    v = r["metrics"][key]
    return float("nan") if v is None else v


def _force_parts(r, settle_time_s=2.0):
    """(RMS of the force's running median, RMS of the rest) [N] over t >= settle_time_s."""
    if r["status"] != "completed":
        return float("nan"), float("nan")
    h = SMOOTH_SAMPLES // 2
    f = r["force"]
    smooth = np.median(np.lib.stride_tricks.sliding_window_view(f, SMOOTH_SAMPLES), axis=1)
    w = r["t"][h:len(f) - h] >= settle_time_s
    if not w.any():
        return float("nan"), float("nan")
    rest = f[h:len(f) - h] - smooth
    return float(np.sqrt(np.mean(smooth[w] ** 2))), float(np.sqrt(np.mean(rest[w] ** 2)))


def polytropic_claims(results):
    """The paper's comparative claims, per exponent: Fig. 4 (TDE vs stable ESO) and Fig. 6's trend."""
    by = {r["group"]: [] for r in results}
    for r in results:
        by[r["group"]].append(r)
    rows = []

    def add(quantity, f):
        rows.append({"quantity": quantity, **{f"n={n:g}": f(n) for n in POLYTROPIC_N}})

    def fig4(n, i):
        return by[f"fig4:n={n:g}"][i]

    def fmt_status(r):
        return "completed" if r["status"] == "completed" else f"stopped at t = {r['t'][-1]:.3f} s"

    lin = polytropic_linear()

    def whole_band(n):
        worst = np.max([r["rho_map"] for r in lin[n]], axis=0)
        ok = [inv for inv, w in zip(MAP_INV_TAU_O, worst) if w < 1.0]
        return f"{min(ok):g} ... {max(ok):g}" if ok else "none"

    add("linear: max beta over 0 ... 1 rad [rad/s^4/N]", lambda n: max(r["beta"] for r in lin[n]))
    add("linear: max rho TDE 250 over 0 ... 1 rad", lambda n: f"{max(r['rho_tde'] for r in lin[n]):.5f}")
    add("linear: max rho ESO 1/400 over 0 ... 1 rad", lambda n: f"{max(r['rho_eso'] for r in lin[n]):.5f}")
    add("linear: ESO 1/tau_o stable at every angle (grid 30 ... 1000)", whole_band)
    add("Fig. 4 TDE status", lambda n: fmt_status(fig4(n, 0)))
    add("Fig. 4 paper ESO (tau_o 1/30) status", lambda n: fmt_status(fig4(n, 1)))
    add("Fig. 4 stable ESO (tau_o 1/400) status", lambda n: fmt_status(fig4(n, 2)))
    add("TDE RMS error [rad]", lambda n: _rms(fig4(n, 0), "rms_error_rad"))
    add("ESO 1/400 RMS error [rad]", lambda n: _rms(fig4(n, 2), "rms_error_rad"))
    add("ESO / TDE RMS error", lambda n: _rms(fig4(n, 2), "rms_error_rad") / _rms(fig4(n, 0), "rms_error_rad"))
    add("TDE RMS force [N]", lambda n: _rms(fig4(n, 0), "rms_force_n"))
    add("ESO 1/400 RMS force [N]", lambda n: _rms(fig4(n, 2), "rms_force_n"))
    add("TDE / ESO RMS force", lambda n: _rms(fig4(n, 0), "rms_force_n") / _rms(fig4(n, 2), "rms_force_n"))
    for i, who in ((0, "TDE"), (2, "ESO 1/400")):
        add(f"{who} RMS force, running median of {SMOOTH_SAMPLES} samples [N]",
            lambda n, i=i: _force_parts(fig4(n, i))[0])
        add(f"{who} RMS force minus that median (spikes) [N]", lambda n, i=i: _force_parts(fig4(n, i))[1])
    add(f"ESO 1/400 holding {HOLD_THETA_RAD:g} rad from its equilibrium", lambda n: fmt_status(by[f"hold:n={n:g}"][0]))
    for key, what in (("rms_error_rad", "RMS error [rad]"), ("rms_force_n", "RMS force [N]")):
        add(f"Fig. 6 {what}, gamma " + ", ".join(f"{g:g}" for g in LEARNING_GAMMAS),
            lambda n, key=key: ", ".join(_fmt(_rms(r, key)) for r in by[f"fig6:n={n:g}"]))
    add("Fig. 6 error monotone in gamma", lambda n: str(bool(np.all(np.diff(
        [_rms(r, "rms_error_rad") for r in by[f"fig6:n={n:g}"]]) < 0))))
    add("Fig. 6 RMS error gamma 0.1 / gamma 0",
        lambda n: _rms(by[f"fig6:n={n:g}"][-1], "rms_error_rad") / _rms(by[f"fig6:n={n:g}"][0], "rms_error_rad"))
    add("Fig. 6 RMS force gamma 0.1 / gamma 0",
        lambda n: _rms(by[f"fig6:n={n:g}"][-1], "rms_force_n") / _rms(by[f"fig6:n={n:g}"][0], "rms_force_n"))
    return rows


def polytropic_study(results, outdir):
    rows = []
    for r, m in zip(results, metrics_rows(results)):
        rows.append({**m, "polytropic_exponent": r["overrides"].get(POLYTROPIC_FIELD, 1.0)})
    paths = write_tables(rows, os.path.join(outdir, "polytropic_metrics"), ["polytropic_exponent", *COLUMNS])
    beta = polytropic_beta_rows()
    paths += write_tables(beta, os.path.join(outdir, "polytropic_beta"))
    paths += write_tables(polytropic_claims(results), os.path.join(outdir, "polytropic_claims"))
    paths.append(_polytropic_figure(results, os.path.join(outdir, "polytropic.png")))
    return paths


def _polytropic_figure(results, path):
    plt = _plt()
    lin = polytropic_linear()
    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    style = {1.0: ("tab:blue", "-"), 1.4: ("tab:red", "--")}
    for n in POLYTROPIC_N:
        c, ls = style[n]
        tag = f"n = {n:g}" + (" (isothermal, paper)" if n == 1.0 else " (adiabatic)")
        ax[0, 0].plot(MAP_THETA, [r["beta"] for r in lin[n]], color=c, ls=ls, marker="o", ms=3, label=tag)
        ax[0, 1].plot(MAP_THETA, [r["rho_tde"] for r in lin[n]], color=c, ls=ls, marker="o", ms=3,
                      label=f"TDE 250, {tag}")
        ax[0, 1].plot(MAP_THETA, [r["rho_eso"] for r in lin[n]], color=c, ls=ls, marker="s", ms=3, alpha=0.6,
                      label=f"ESO 1/400, {tag}")
        fig4 = [r for r in results if r["group"] == f"fig4:n={n:g}"]
        eso_colour = {1.0: "tab:cyan", 1.4: "tab:orange"}[n]
        for r, lw, rc in ((fig4[2], 0.6, eso_colour), (fig4[0], 0.9, c)):
            ax[1, 0].plot(r["t"], 1e3 * (r["theta_ref"] - r["theta"]), color=rc, ls=ls,
                          lw=lw, label=r["label"].replace(" (beta_bar 250, tau_c 1/15)", "").replace(
                              "(deviation: tau_o 1/400)", "1/400") + ("" if r["status"] == "completed" else " (stopped)"))
        fig6 = [r for r in results if r["group"] == f"fig6:n={n:g}"]
        ax[1, 1].plot(LEARNING_GAMMAS, [1e3 * _rms(r, "rms_error_rad") for r in fig6], color=c, ls=ls, marker="o",
                      label=f"RMS error, {tag}")
        tw = ax[1, 1].twinx() if n == POLYTROPIC_N[0] else tw
        tw.plot(LEARNING_GAMMAS, [_rms(r, "rms_force_n") for r in fig6], color=c, ls=ls, marker="x", alpha=0.5)
    ax[0, 0].axhline(2 * 250.0, color="gray", lw=0.8, ls=":")
    ax[0, 0].text(0.02, 2 * 250.0 * 0.97, "2 beta_bar (TDE limit, beta_bar 250)", fontsize=7, va="top")
    ax[0, 0].axhline(150.0, color="gray", lw=0.8, ls="-.")
    ax[0, 0].text(0.02, 152.0, "ESO b0 = 150", fontsize=7, va="bottom")
    ax[0, 0].set_ylabel("beta = d theta''''/dF_m [rad/s^4/N]")
    ax[0, 0].set_xlabel("static operating angle theta0 [rad]")
    ax[0, 0].set_title("beta along the trajectory (linearised)", fontsize=9)
    ax[0, 1].axhline(1.0, color="black", lw=0.8)
    ax[0, 1].set_ylabel("closed-loop spectral radius")
    ax[0, 1].set_xlabel("static operating angle theta0 [rad]")
    ax[0, 1].set_title("paper's controller settings: stable below 1", fontsize=9)
    ax[1, 0].set_yscale("symlog", linthresh=0.1)
    ax[1, 0].set_ylabel("error theta_d - theta [mrad]\n(symmetric log scale)", fontsize=8)
    ax[1, 0].set_xlabel("time [s]")
    ax[1, 0].set_title("Fig. 4 runs: TDE (|error| ~1 mrad) and ESO tau_o 1/400 (~10 mrad)", fontsize=9)
    ax[1, 1].set_xlabel("learning gain gamma")
    ax[1, 1].set_ylabel("RMS error t >= 2 s [mrad] (o)")
    tw.set_ylabel("RMS force t >= 2 s [N] (x)")
    ax[1, 1].set_title("Fig. 6 trend (unit-lead gains, paper's sensor)", fontsize=9)
    for a in ax.flat:
        a.grid(alpha=0.3)
        a.legend(fontsize=6)
    fig.suptitle("Isothermal (paper) vs adiabatic gas, controllers at the paper's settings", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)
    return path


# --- studies ---------------------------------------------------------------------------
def prepare_outdir(outdir, what="output directory"):
    """Create ``outdir`` if needed and check it takes files: ParameterError otherwise."""
    if os.path.exists(outdir) and not os.path.isdir(outdir):
        raise ParameterError(f"{what} {outdir} is an existing file, not a directory")
    try:
        os.makedirs(outdir, exist_ok=True)
    except OSError as exc:
        raise ParameterError(f"cannot create {what} {outdir}: {exc.strerror}") from None
    check_writable(os.path.join(outdir, ".pneuseal-write-test"))


def rrd_path(rrd_dir, study):
    return None if rrd_dir is None else os.path.join(rrd_dir, f"{study}.rrd")


def run_study(study, outdir, workers=2, duration_s=DURATION_S, log=sys.stderr, rrd_dir=None):
    """Run one study into ``outdir``; returns the path of every file it wrote. With
    ``rrd_dir``, a study that simulates also writes ``<rrd_dir>/<study>.rrd`` comparing its runs."""
    prepare_outdir(outdir)
    if study == "fig1b":
        return fig1b(outdir)
    if study == "linear":
        return linear_study(outdir)
    results = simulate_runs(study_runs(study), duration_s, workers, log, rrd=rrd_path(rrd_dir, study))
    if study == "fig6":
        return _fig6(results, outdir)
    if study == "polytropic":
        return polytropic_study(results, outdir)
    main = [r for r in results if not r["group"]]
    paths = write_tables(metrics_rows(main), os.path.join(outdir, f"{study}_metrics"), list(COLUMNS))
    if study == "fig4":
        paths.append(_panels(main, os.path.join(outdir, "fig4.png"),
                             "Fig. 4: TDE vs ESO (foh), no measurement noise, all uncertainties",
                             force_ylim_from=[main[0]]))
        for scheme in sorted({r["group"][7:] for r in results if r["group"].startswith("scheme-")}):
            runs = [main[0]] + [r for r in results if r["group"] == f"scheme-{scheme}"]
            paths += write_tables(metrics_rows(runs), os.path.join(outdir, f"fig4_{scheme}_metrics"), list(COLUMNS))
            paths.append(_panels(runs, os.path.join(outdir, f"fig4_{scheme}.png"),
                                 f"Fig. 4 with the ESO discretised by {scheme}", force_ylim_from=[main[0]]))
        startup = [main[0], *[r for r in results if r["group"] == "startup"][:1], main[2],
                   *[r for r in results if r["group"] == "startup"][1:]]
        p = os.path.join(outdir, "fig4_startup.png")
        paths += write_tables(_startup(startup, p), os.path.join(outdir, "fig4_startup"), list(STARTUP_COLUMNS))
        paths.append(p)
    elif study == "fig5":
        p = os.path.join(outdir, "fig5.png")
        _fig5(results, p)
        paths.append(p)
    elif study == "lpf":
        clean = {r["label"]: r for r in results if not r["noise"]}
        extra = []
        for r in results:
            if r["noise"]:
                base = clean[r["label"]]
                extra.append({"run": r["label"] + " + noise",
                              "rms_noise_induced_force_n": float(np.sqrt(np.mean((r["force"] - base["force"]) ** 2))),
                              "rms_force_n": r["metrics"]["rms_force_n"],
                              "rms_error_rad": r["metrics"]["rms_error_rad"]})
        lpf, plain = results[0], clean["TDE beta_bar 250"]
        extra.append({"run": "max |F(TDE-LPF 150, 1500 rad/s) - F(TDE 250)| [N]",
                      "rms_noise_induced_force_n": float(np.abs(lpf["force"] - plain["force"]).max()),
                      "rms_force_n": float("nan"), "rms_error_rad": float("nan")})
        paths += write_tables(extra, os.path.join(outdir, "lpf_noise"))
    return paths


def _fig6(results, outdir):
    groups = sorted({r["group"] for r in results})
    by = {g: [r for r in results if r["group"] == g] for g in groups}
    paths = []
    for reading in LEARNING_READINGS:
        tag = "" if reading == LEARNING_READINGS[0] else f"{reading}:"
        stem0 = "fig6" if not tag else f"fig6_{reading}"
        what = f"{reading} gains" + (" (default)" if not tag else "")
        both = by[tag + "paper"] + by[tag + "lagcomp"]
        for group, stem, title in (
                ("paper", stem0, f"Fig. 6: TDE with learning, {what}, tau_c = tau_l = 1/20, no noise"),
                ("lagcomp", stem0 + "_lagcomp", f"Fig. 6, {what}, deviation: lag-compensated velocity "
                                                "(backward diff. + (L/2) a), no noise")):
            paths += write_tables(metrics_rows(by[tag + group]), os.path.join(outdir, f"{stem}_metrics"),
                                  list(COLUMNS))
            # the title names the deviation and the reading; the legend keeps the short labels
            short = [{**r, "label": r["label"].replace(LAGCOMP_LABEL, "").replace(f", {reading} gains", "")}
                     for r in by[tag + group]]
            # one force scale for both sensors of a reading, so that they compare by eye
            paths.append(_panels(short, os.path.join(outdir, f"{stem}.png"), title, force_ylim_from=both))
    paths += write_tables(tde_error_split(by["tde-error"]), os.path.join(outdir, "fig6_tde_error"),
                          list(SPLIT_COLUMNS))
    return paths


def main_reproduce(which, outdir, workers=2, log=sys.stderr, rrd_dir=None):
    """Run ``which`` (a name in STUDIES or "all"); ``rrd_dir``: one Rerun recording per study
    that simulates, ``<rrd_dir>/<study>.rrd``."""
    if which != "all" and which not in STUDIES:
        raise ParameterError(f"unknown study {which!r}; choose from {', '.join(STUDIES)}, all")
    studies = STUDIES if which == "all" else (which,)
    # before any progress line: a bad directory is one line of error
    prepare_outdir(outdir)
    if rrd_dir is not None:
        prepare_outdir(rrd_dir, "Rerun recording directory")
        for s in studies:
            if study_runs(s):
                check_writable(rrd_path(rrd_dir, s))
    t0 = time.perf_counter()
    paths = []
    for s in studies:
        if log is not None:
            log.write(f"reproduce {s} ...\n")
            log.flush()
        paths += run_study(s, outdir, workers=workers, log=log, rrd_dir=rrd_dir)
        if rrd_dir is not None and study_runs(s):
            paths.append(rrd_path(rrd_dir, s))
    if log is not None:
        log.write(f"done in {time.perf_counter() - t0:.1f} s: {outdir}\n")
    return paths
