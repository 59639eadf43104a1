"""Reproduction of the paper's Section 4: Figs. 1(b), 4, 5, 6, metrics tables, linear analysis.

``pneuseal reproduce {fig1b,fig4,fig5,fig6,lpf,linear,all} --outdir DIR`` (or
``scripts/reproduce.py``) writes PNG figures and, per study, ``<study>_metrics.csv`` and
``.md``. Runs use ``runner.run`` on the bundled MuJoCo model with the default trajectory
``theta_d = 0.5 (1 - cos(pi t))`` rad (the paper's own was in its lost figures), 10 s, all
uncertainties on. Independent runs go to a small process pool (2 workers by default).

``fig6`` also runs, as a deviation from the paper, the learning sweep with the lag-compensated
velocity estimate (``fig6_lagcomp.png``, ``fig6_lagcomp_metrics``), and splits the plain TDE
residual into its velocity-lag part and the rest for several sample periods
(``fig6_tde_error``): the outcome of Fig. 6 depends on that split.
"""

import csv
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field

import numpy as np

from . import gas
from .errors import ParameterError, SimulationError
from .results import check_writable

DURATION_S = 10.0
# Deviation from the paper, chosen by the linear analysis (``linear`` study): the largest round
# observer time constant that is stable at every static operating point of the trajectory.
ESO_STABLE_TAU_O = 1.0 / 400.0
TRAJECTORY = "cosine:0.5:3.141592653589793"
STUDIES = ("fig1b", "fig4", "fig5", "fig6", "lpf", "linear")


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


def study_runs(study):
    tde = Run("TDE (beta_bar 250, tau_c 1/15)", "tde", {"beta_bar": 250.0, "tau_c": 1 / 15})
    eso = Run("ESO (paper: tau_o 1/30)", "eso", {"b0": 150.0, "tau_c": 1 / 15, "tau_o": 1 / 30})
    eso_s = Run("ESO (deviation: tau_o 1/400)", "eso", {"b0": 150.0, "tau_c": 1 / 15, "tau_o": ESO_STABLE_TAU_O})
    if study == "fig4":
        return [tde, eso, eso_s]
    if study == "fig5":
        return [Run(r.label, r.controller, r.options, True) for r in (tde, eso, eso_s)]
    if study == "fig6":
        learn = [Run(f"TDE + learning, gamma {g:g}", "tde-learning",
                     {"gamma": g, "tau_c": 1 / 20, "tau_l": 1 / 20, "beta_bar": 250.0}, group="paper")
                 for g in (0.0, 0.01, 0.05, 0.1)]
        lagcomp = [Run(r.label + LAGCOMP_LABEL, r.controller, r.options,
                       settings={"velocity_estimate": LAGCOMP}, group="lagcomp") for r in learn]
        return learn + lagcomp + tde_error_runs()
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
                       references=TRAJECTORY, settings=settings)
    except SimulationError as exc:
        r = exc.result
    # a run stopped before the settle time has no samples after it: report its whole span
    m = r.metrics()[0] if r.status == "completed" else r.metrics(settle_time_s=0.0)[0]
    return {"label": run.label, "controller": run.controller, "options": run.options,
            "noise": run.noise, "settings": run.settings, "group": run.group, "status": r.status,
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
        with ProcessPoolExecutor(max_workers=workers) as pool:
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
    columns = columns or list(rows[0])
    with open(stem + ".csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in columns})
    with open(stem + ".md", "w") as f:
        f.write("| " + " | ".join(columns) + " |\n|" + "---|" * len(columns) + "\n")
        for r in rows:
            f.write("| " + " | ".join(_fmt(r[k]) for k in columns) + " |\n")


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


def _panels(results, path, title, error_ylim_from=None):
    plt = _plt()
    fig, ax = plt.subplots(3, 1, figsize=(7.5, 7), sharex=True)
    ref = results[0]
    ax[0].plot(ref["t"], ref["theta_ref"], color="magenta", lw=2.5, label="desired")
    for c, r in zip(COLORS, results):
        lab = r["label"] + ("" if r["status"] == "completed" else " (stopped)")
        ax[0].plot(r["t"], r["theta"], color=c, lw=1, label=lab)
        ax[1].plot(r["t"], 1e3 * (r["theta_ref"] - r["theta"]), color=c, lw=0.8, label=lab)
        ax[2].plot(r["t"], r["force"], color=c, lw=0.6, label=lab)
    finished = [r for r in (error_ylim_from or results) if r["status"] == "completed"]
    if finished:
        # scale the error panel to the steady part (t >= 2 s, as the metrics); the start
        # transient is clipped
        lim = max(np.abs((r["theta_ref"] - r["theta"])[r["t"] >= 2.0]).max() for r in finished) * 1.5e3
        ax[1].set_ylim(-lim, lim)
        flim = max(np.abs(r["force"]).max() for r in finished) * 1.1
        ax[2].set_ylim(-flim, flim)
    ax[0].set_ylim(-0.2, 1.3)
    ax[0].set_ylabel("position theta [rad]")
    ax[1].set_ylabel("error theta_d - theta [mrad]\n(clipped to t >= 2 s range)", fontsize=8)
    ax[2].set_ylabel("control input F_m [N]")
    ax[2].set_xlabel("time [s]")
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=7, loc="upper right")
    ax[0].set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)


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
    write_tables(rows, os.path.join(outdir, "fig1b_points"))
    return [path]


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
             ("TDE + learning gamma 0.1, tau_c = tau_l = 1/20", lambda: ctl.TDELearning(dt, gamma=0.1)),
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
    write_tables(rows, os.path.join(outdir, "linear_spectral_radius"))
    write_tables(limits, os.path.join(outdir, "linear_eso_tau_o_limit"))
    with open(os.path.join(outdir, "linear_summary.md"), "w") as f:
        f.write(f"Paper ESO (tau_o 1/30, b0 150) at theta = 0: least stable rate "
                f"{paper.real:+.3f} {paper.imag:+.2f}j 1/s\n")
    return rows, limits, paper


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
    """One study's figures and tables in ``outdir``; with ``rrd_dir``, a study that
    simulates also writes ``<rrd_dir>/<study>.rrd`` comparing its runs."""
    prepare_outdir(outdir)
    if study == "fig1b":
        return fig1b(outdir)
    if study == "linear":
        linear_study(outdir)
        return [os.path.join(outdir, "linear_spectral_radius.md")]
    results = simulate_runs(study_runs(study), duration_s, workers, log, rrd=rrd_path(rrd_dir, study))
    if study == "fig6":
        return _fig6(results, outdir)
    rows = metrics_rows(results)
    write_tables(rows, os.path.join(outdir, f"{study}_metrics"), list(COLUMNS))
    paths = [os.path.join(outdir, f"{study}_metrics.md")]
    if study == "fig4":
        p = os.path.join(outdir, "fig4.png")
        _panels(results, p, "Fig. 4: TDE vs ESO, no measurement noise, all uncertainties",
                error_ylim_from=[results[0]])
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
        write_tables(extra, os.path.join(outdir, "lpf_noise"))
    return paths


def _fig6(results, outdir):
    by = {g: [r for r in results if r["group"] == g] for g in ("paper", "lagcomp", "tde-error")}
    paths = []
    for group, stem, title in (
            ("paper", "fig6", "Fig. 6: TDE with learning, tau_c = tau_l = 1/20, no noise"),
            ("lagcomp", "fig6_lagcomp", "Fig. 6, deviation: lag-compensated velocity (backward diff. "
                                        "+ (L/2) a), tau_c = tau_l = 1/20, no noise")):
        write_tables(metrics_rows(by[group]), os.path.join(outdir, f"{stem}_metrics"), list(COLUMNS))
        p = os.path.join(outdir, f"{stem}.png")
        # the title names the deviation; the legend keeps the short labels
        short = [{**r, "label": r["label"].replace(LAGCOMP_LABEL, "")} for r in by[group]]
        # one error and force scale for both figures, so that they compare by eye
        _panels(short, p, title, error_ylim_from=by["paper"] + by["lagcomp"])
        paths += [os.path.join(outdir, f"{stem}_metrics.md"), p]
    stem = os.path.join(outdir, "fig6_tde_error")
    write_tables(tde_error_split(by["tde-error"]), stem, list(SPLIT_COLUMNS))
    return paths + [stem + ".md"]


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
