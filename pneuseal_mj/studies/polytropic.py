"""Beyond the paper: a polytropic gas.

The paper's gas is isothermal (n = 1); fast strokes of a sealed air spring are closer to
adiabatic (n = 1.4 for air). This study reruns Fig. 4 and Fig. 6's default sweep on the adiabatic
plant beside the isothermal one, the controllers unchanged at the paper's settings, and
linearises both (``polytropic_claims``, ``polytropic_beta``, ``polytropic_metrics``,
``polytropic.png``).
"""

import functools
import os

import numpy as np

from . import paper
from .fig4 import paper_runs
from .fig6 import runs as fig6_runs
from .plots import pyplot
from .runs import Run
from .tables import COLUMNS, fmt, metrics_rows, write_tables

POLYTROPIC_N = (1.0, 1.4)
POLYTROPIC_FIELD = "sea.polytropic_exponent"
HOLD_THETA_RAD = 1.0
SMOOTH_SAMPLES = 21  # running median of the force: its smooth part, the rest is the spikes


def _n_overrides(n):
    # n = 1 is the bundled model as it is: its rows are Fig. 4's and Fig. 6's, to the bit
    return {} if n == 1.0 else {POLYTROPIC_FIELD: n}


def polytropic_models():
    """{n: PneumaticModel} of the bundled model with each exponent of ``POLYTROPIC_N``."""
    from ..model import PneumaticModel
    from ..overrides import apply_overrides

    iso = PneumaticModel.load()
    return {n: apply_overrides(iso, _n_overrides(n)) for n in POLYTROPIC_N}


def runs():
    """Fig. 4's TDE and ESOs and Fig. 6's learning sweep (default gains, paper's sensor), on the
    isothermal and the adiabatic plant; the controllers unchanged."""
    paper4 = paper_runs()
    paper6 = [r for r in fig6_runs() if r.group == "paper"]
    # the stable ESO held at 1 rad from its equilibrium: the nonlinear check of the linear verdict
    hold = [
        Run(
            f"{paper4[2].label} holding {HOLD_THETA_RAD:g} rad",
            "eso",
            paper4[2].options,
            reference=f"constant:{HOLD_THETA_RAD:g}",
            initial="equilibrium",
        )
    ]
    return [
        Run(
            f"{r.label}, n = {n:g}",
            r.controller,
            r.options,
            r.noise,
            r.settings,
            group=f"{kind}:n={n:g}",
            overrides=_n_overrides(n),
            reference=r.reference,
            initial=r.initial,
        )
        for n in POLYTROPIC_N
        for kind, runs_ in (("fig4", paper4), ("fig6", paper6), ("hold", hold))
        for r in runs_
    ]


@functools.lru_cache(maxsize=1)
def polytropic_linear(dt=paper.PERIOD_S):
    """Per exponent, at the static operating points ``paper.MAP_THETA``: beta, the spectral
    radius of the Fig. 4 TDE and of the stable ESO (tau_o 1/400, foh), the largest stable tau_o,
    and the ESO's spectral radius over the map's ``paper.MAP_INV_TAU_O`` ("rho_map")."""
    from .. import controllers as ctl
    from .. import linearize as lz

    out = {}
    for n, pm in polytropic_models().items():
        rows = []
        for th in paper.MAP_THETA:
            P = lz.linearize(pm, theta=th)
            lim = lz.largest_stable(
                lambda t: ctl.ESO(dt, **{**paper.ESO, "tau_o": t}), P, dt, 1 / 600, 1 / 10
            )
            rows.append(
                {
                    "beta": float(P.beta()[0]),
                    "rho_map": [
                        lz.closed_loop(
                            P, ctl.ESO(dt, **{**paper.ESO, "tau_o": 1 / inv}), dt
                        ).spectral_radius
                        for inv in paper.MAP_INV_TAU_O
                    ],
                    "rho_tde": lz.closed_loop(P, ctl.TDE(dt, **paper.TDE), dt).spectral_radius,
                    "rho_eso": lz.closed_loop(
                        P, ctl.ESO(dt, **{**paper.ESO, "tau_o": paper.ESO_STABLE_TAU_O}), dt
                    ).spectral_radius,
                    "largest_stable_tau_o_s": lim if lim is not None else float("nan"),
                }
            )
        out[n] = rows
    return out


def polytropic_beta_rows():
    lin = polytropic_linear()
    rows = []
    for i, th in enumerate(paper.MAP_THETA):
        row = {"theta_rad": th}
        for key, col in (
            ("beta", "beta"),
            ("rho_tde", "rho_tde_250"),
            ("rho_eso", "rho_eso_400"),
            ("largest_stable_tau_o_s", "largest_stable_tau_o_s"),
        ):
            for n in POLYTROPIC_N:
                v = lin[n][i][key]
                row[f"{col}_n{n:g}"] = f"{v:.5f}" if key.startswith("rho") else v
        row["beta_ratio"] = lin[1.4][i]["beta"] / lin[1.0][i]["beta"]
        row["beta_over_beta_bar_n1.4"] = lin[1.4][i]["beta"] / paper.TDE["beta_bar"]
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
    w = r["t"][h : len(f) - h] >= settle_time_s
    if not w.any():
        return float("nan"), float("nan")
    rest = f[h : len(f) - h] - smooth
    return float(np.sqrt(np.mean(smooth[w] ** 2))), float(np.sqrt(np.mean(rest[w] ** 2)))


def polytropic_claims(results):
    """The paper's comparative claims per exponent: Fig. 4 (TDE vs stable ESO), Fig. 6's trend."""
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
        ok = [inv for inv, w in zip(paper.MAP_INV_TAU_O, worst, strict=False) if w < 1.0]
        return f"{min(ok):g} ... {max(ok):g}" if ok else "none"

    add("linear: max beta over 0 ... 1 rad [rad/s^4/N]", lambda n: max(r["beta"] for r in lin[n]))
    add(
        "linear: max rho TDE 250 over 0 ... 1 rad",
        lambda n: f"{max(r['rho_tde'] for r in lin[n]):.5f}",
    )
    add(
        "linear: max rho ESO 1/400 over 0 ... 1 rad",
        lambda n: f"{max(r['rho_eso'] for r in lin[n]):.5f}",
    )
    add("linear: ESO 1/tau_o stable at every angle (grid 30 ... 1000)", whole_band)
    add("Fig. 4 TDE status", lambda n: fmt_status(fig4(n, 0)))
    add("Fig. 4 paper ESO (tau_o 1/30) status", lambda n: fmt_status(fig4(n, 1)))
    add("Fig. 4 stable ESO (tau_o 1/400) status", lambda n: fmt_status(fig4(n, 2)))
    add("TDE RMS error [rad]", lambda n: _rms(fig4(n, 0), "rms_error_rad"))
    add("ESO 1/400 RMS error [rad]", lambda n: _rms(fig4(n, 2), "rms_error_rad"))
    add(
        "ESO / TDE RMS error",
        lambda n: _rms(fig4(n, 2), "rms_error_rad") / _rms(fig4(n, 0), "rms_error_rad"),
    )
    add("TDE RMS force [N]", lambda n: _rms(fig4(n, 0), "rms_force_n"))
    add("ESO 1/400 RMS force [N]", lambda n: _rms(fig4(n, 2), "rms_force_n"))
    add(
        "TDE / ESO RMS force",
        lambda n: _rms(fig4(n, 0), "rms_force_n") / _rms(fig4(n, 2), "rms_force_n"),
    )
    for i, who in ((0, "TDE"), (2, "ESO 1/400")):
        add(
            f"{who} RMS force, running median of {SMOOTH_SAMPLES} samples [N]",
            lambda n, i=i: _force_parts(fig4(n, i))[0],
        )
        add(
            f"{who} RMS force minus that median (spikes) [N]",
            lambda n, i=i: _force_parts(fig4(n, i))[1],
        )
    add(
        f"ESO 1/400 holding {HOLD_THETA_RAD:g} rad from its equilibrium",
        lambda n: fmt_status(by[f"hold:n={n:g}"][0]),
    )
    for key, what in (("rms_error_rad", "RMS error [rad]"), ("rms_force_n", "RMS force [N]")):
        add(
            f"Fig. 6 {what}, gamma " + ", ".join(f"{g:g}" for g in paper.LEARNING_GAMMAS),
            lambda n, key=key: ", ".join(fmt(_rms(r, key)) for r in by[f"fig6:n={n:g}"]),
        )
    add(
        "Fig. 6 error monotone in gamma",
        lambda n: str(
            bool(np.all(np.diff([_rms(r, "rms_error_rad") for r in by[f"fig6:n={n:g}"]]) < 0))
        ),
    )
    add(
        "Fig. 6 RMS error gamma 0.1 / gamma 0",
        lambda n: (
            _rms(by[f"fig6:n={n:g}"][-1], "rms_error_rad")
            / _rms(by[f"fig6:n={n:g}"][0], "rms_error_rad")
        ),
    )
    add(
        "Fig. 6 RMS force gamma 0.1 / gamma 0",
        lambda n: (
            _rms(by[f"fig6:n={n:g}"][-1], "rms_force_n")
            / _rms(by[f"fig6:n={n:g}"][0], "rms_force_n")
        ),
    )
    return rows


def write(results, outdir, duration_s):
    rows = []
    for r, m in zip(results, metrics_rows(results), strict=False):
        rows.append({**m, "polytropic_exponent": r["overrides"].get(POLYTROPIC_FIELD, 1.0)})
    paths = write_tables(
        rows, os.path.join(outdir, "polytropic_metrics"), ["polytropic_exponent", *COLUMNS]
    )
    beta = polytropic_beta_rows()
    paths += write_tables(beta, os.path.join(outdir, "polytropic_beta"))
    paths += write_tables(polytropic_claims(results), os.path.join(outdir, "polytropic_claims"))
    paths.append(_figure(results, os.path.join(outdir, "polytropic.png")))
    return paths


def _figure(results, path):
    plt = pyplot()
    lin = polytropic_linear()
    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    style = {1.0: ("tab:blue", "-"), 1.4: ("tab:red", "--")}
    for n in POLYTROPIC_N:
        c, ls = style[n]
        tag = f"n = {n:g}" + (" (isothermal, paper)" if n == 1.0 else " (adiabatic)")
        ax[0, 0].plot(
            paper.MAP_THETA,
            [r["beta"] for r in lin[n]],
            color=c,
            ls=ls,
            marker="o",
            ms=3,
            label=tag,
        )
        ax[0, 1].plot(
            paper.MAP_THETA,
            [r["rho_tde"] for r in lin[n]],
            color=c,
            ls=ls,
            marker="o",
            ms=3,
            label=f"TDE 250, {tag}",
        )
        ax[0, 1].plot(
            paper.MAP_THETA,
            [r["rho_eso"] for r in lin[n]],
            color=c,
            ls=ls,
            marker="s",
            ms=3,
            alpha=0.6,
            label=f"ESO 1/400, {tag}",
        )
        fig4 = [r for r in results if r["group"] == f"fig4:n={n:g}"]
        eso_colour = {1.0: "tab:cyan", 1.4: "tab:orange"}[n]
        for r, lw, rc in ((fig4[2], 0.6, eso_colour), (fig4[0], 0.9, c)):
            ax[1, 0].plot(
                r["t"],
                1e3 * (r["theta_ref"] - r["theta"]),
                color=rc,
                ls=ls,
                lw=lw,
                label=r["label"]
                .replace(" (beta_bar 250, tau_c 1/15)", "")
                .replace("(deviation: tau_o 1/400)", "1/400")
                + ("" if r["status"] == "completed" else " (stopped)"),
            )
        fig6 = [r for r in results if r["group"] == f"fig6:n={n:g}"]
        ax[1, 1].plot(
            paper.LEARNING_GAMMAS,
            [1e3 * _rms(r, "rms_error_rad") for r in fig6],
            color=c,
            ls=ls,
            marker="o",
            label=f"RMS error, {tag}",
        )
        if n == POLYTROPIC_N[0]:
            tw = ax[1, 1].twinx()
        tw.plot(
            paper.LEARNING_GAMMAS,
            [_rms(r, "rms_force_n") for r in fig6],
            color=c,
            ls=ls,
            marker="x",
            alpha=0.5,
        )
    ax[0, 0].axhline(2 * paper.TDE["beta_bar"], color="gray", lw=0.8, ls=":")
    ax[0, 0].text(
        0.02,
        2 * paper.TDE["beta_bar"] * 0.97,
        "2 beta_bar (TDE limit, beta_bar 250)",
        fontsize=7,
        va="top",
    )
    ax[0, 0].axhline(paper.ESO["b0"], color="gray", lw=0.8, ls="-.")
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
    ax[1, 0].set_title(
        "Fig. 4 runs: TDE (|error| ~1 mrad) and ESO tau_o 1/400 (~10 mrad)", fontsize=9
    )
    ax[1, 1].set_xlabel("learning gain gamma")
    ax[1, 1].set_ylabel("RMS error t >= 2 s [mrad] (o)")
    tw.set_ylabel("RMS force t >= 2 s [N] (x)")
    ax[1, 1].set_title("Fig. 6 trend (unit-lead gains, paper's sensor)", fontsize=9)
    for a in ax.flat:
        a.grid(alpha=0.3)
        a.legend(fontsize=6)
    fig.suptitle(
        "Isothermal (paper) vs adiabatic gas, controllers at the paper's settings", fontsize=10
    )
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)
    return path
