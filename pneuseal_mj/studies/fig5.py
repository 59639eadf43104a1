"""Fig. 5: the runs of Fig. 4 with measurement noise (``fig5_metrics``, ``fig5.png``)."""

import os

from .fig4 import paper_runs
from .plots import pyplot
from .runs import Run
from .tables import write_metrics


def runs():
    return [Run(r.label, r.controller, r.options, True) for r in paper_runs()]


def write(results, outdir, duration_s):
    paths = write_metrics(results, outdir, "fig5")
    p = os.path.join(outdir, "fig5.png")
    _figure(results, p)
    return paths + [p]


def _figure(results, path):
    plt = pyplot()
    cols = [results[0], results[2]]  # TDE and the stable ESO, as the paper's two columns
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
