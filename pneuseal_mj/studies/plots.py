"""The studies' figures: headless matplotlib and the three-panel run plot (position, error,
control input) that Figs. 4 and 6 share."""

import numpy as np

COLORS = ("tab:red", "black", "tab:blue", "tab:green", "tab:purple", "tab:orange")


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def panels(results, path, title, force_ylim_from=None):
    plt = pyplot()
    fig, ax = plt.subplots(3, 1, figsize=(7.5, 7), sharex=True)
    ref = results[0]
    ax[0].plot(ref["t"], ref["theta_ref"], color="magenta", lw=2.5, label="desired")
    for c, r in zip(COLORS, results, strict=False):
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
