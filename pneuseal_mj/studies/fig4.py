"""Fig. 4: TDE against the ESO, no measurement noise, all uncertainties.

Besides the paper's three runs (``fig4_metrics``, ``fig4.png``), runs the comparison for every
ESO discretisation that has an observer time constant stable along the whole trajectory
(``fig4_<scheme>``), and the two sensor start-up conventions (``fig4_startup``).
"""

import os

import numpy as np

from . import paper
from .linear import whole_trajectory_tau_o
from .plots import COLORS, panels, pyplot
from .runs import Run
from .tables import write_metrics, write_tables

STARTUP_WINDOW_S = 0.05
STARTUP_COLUMNS = (
    "run",
    "startup",
    "force_at_sample_1_n",
    "max_abs_force_first_50ms_n",
    "max_abs_error_first_50ms_rad",
    "rms_error_rad",
    "max_abs_error_rad",
    "rms_force_n",
    "max_abs_force_n",
)


def paper_runs():
    """The paper's TDE, its ESO (tau_o 1/30) and the stable ESO used instead (tau_o 1/400)."""
    tde = Run("TDE (beta_bar 250, tau_c 1/15)", "tde", dict(paper.TDE))
    eso = Run("ESO (paper: tau_o 1/30)", "eso", dict(paper.ESO))
    eso_s = Run(
        "ESO (deviation: tau_o 1/400)", "eso", {**paper.ESO, "tau_o": paper.ESO_STABLE_TAU_O}
    )
    return [tde, eso, eso_s]


def runs():
    runs_ = paper_runs()
    tde, eso, eso_s = runs_
    for scheme, tau_o in whole_trajectory_tau_o().items():
        if scheme != "foh" and tau_o is not None:
            runs_.append(
                Run(
                    f"ESO {scheme} (tau_o 1/{1 / tau_o:.3g})",
                    "eso",
                    {**eso.options, "tau_o": tau_o, "discretization": scheme},
                    group=f"scheme-{scheme}",
                )
            )
    for r in (tde, eso_s):
        runs_.append(
            Run(
                r.label + ", start-up zero",
                r.controller,
                r.options,
                settings={"sensor_startup": "zero"},
                group="startup",
            )
        )
    return runs_


def write(results, outdir, duration_s):
    main = [r for r in results if not r["group"]]
    paths = write_metrics(main, outdir, "fig4")
    paths.append(
        panels(
            main,
            os.path.join(outdir, "fig4.png"),
            "Fig. 4: TDE vs ESO (foh), no measurement noise, all uncertainties",
            force_ylim_from=[main[0]],
        )
    )
    for scheme in sorted({r["group"][7:] for r in results if r["group"].startswith("scheme-")}):
        runs_ = [main[0]] + [r for r in results if r["group"] == f"scheme-{scheme}"]
        paths += write_metrics(runs_, outdir, f"fig4_{scheme}")
        paths.append(
            panels(
                runs_,
                os.path.join(outdir, f"fig4_{scheme}.png"),
                f"Fig. 4 with the ESO discretised by {scheme}",
                force_ylim_from=[main[0]],
            )
        )
    startup = [
        main[0],
        *[r for r in results if r["group"] == "startup"][:1],
        main[2],
        *[r for r in results if r["group"] == "startup"][1:],
    ]
    p = os.path.join(outdir, "fig4_startup.png")
    paths += write_tables(
        _startup(startup, p), os.path.join(outdir, "fig4_startup"), list(STARTUP_COLUMNS)
    )
    paths.append(p)
    return paths


def _startup(results, path):
    """First STARTUP_WINDOW_S of force and error, both sensor start-ups; returns the table rows."""
    plt = pyplot()
    fig, ax = plt.subplots(2, 1, figsize=(7.5, 5), sharex=True)
    rows = []
    for c, r in zip(COLORS, results, strict=False):
        w = r["t"] < STARTUP_WINDOW_S
        ax[0].plot(
            1e3 * r["t"][w], r["force"][w], color=c, lw=1, marker=".", ms=3, label=r["label"]
        )
        ax[1].plot(
            1e3 * r["t"][w], 1e3 * (r["theta_ref"] - r["theta"])[w], color=c, lw=1, label=r["label"]
        )
        m = r["metrics"]
        rows.append(
            {
                "run": r["label"],
                "startup": r["settings"].get("sensor_startup", "difference"),
                "force_at_sample_1_n": float(r["force"][1]),
                "max_abs_force_first_50ms_n": float(np.abs(r["force"][w]).max()),
                "max_abs_error_first_50ms_rad": float(
                    np.abs((r["theta_ref"] - r["theta"])[w]).max()
                ),
                "rms_error_rad": m["rms_error_rad"],
                "max_abs_error_rad": m["max_abs_error_rad"],
                "rms_force_n": m["rms_force_n"],
                "max_abs_force_n": m["max_abs_force_n"],
            }
        )
    ax[0].set_ylabel("F_m [N]")
    ax[1].set_ylabel("error [mrad]")
    ax[1].set_xlabel("time [ms]")
    ax[0].set_yscale("symlog", linthresh=10.0)
    ax[0].legend(fontsize=7)
    ax[0].set_title(
        "Fig. 4, first 50 ms: sensor start-up 'difference' (default) vs 'zero'", fontsize=9
    )
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)
    return rows
