"""The linear analysis: closed-loop spectral radii at static operating points; no simulation.

Writes ``linear_spectral_radius`` and ``linear_eso_tau_o_limit`` (.csv, .md) and
``linear_summary.md``; the spectral radius of each reading of eq. (30)'s learning gains against
gamma (``linear_learning_gains``); and the ESO stability map over tau_o and the operating angle
for each discretisation (``eso_stability_map`` .csv/.md/.png, ``eso_stability_grid.csv``).
"""

import csv
import functools
import os

import numpy as np

from . import paper
from .plots import pyplot
from .tables import write_tables

THETA_GRID = (0.0, 0.25, 0.5, 0.75, 1.0)  # static operating points covering the trajectory [rad]
LEARNING_MAP_GAMMAS = (0.0, 0.001, 0.01, 0.05, 0.1, 0.2, 0.5)


def runs():
    return []


def write(results, outdir, duration_s):
    from .. import controllers as ctl
    from .. import linearize as lz

    dt = paper.PERIOD_S
    plants = {th: lz.linearize(theta=th) for th in THETA_GRID}
    rows = []

    def radius(c, th):
        return lz.closed_loop(plants[th], c, dt).spectral_radius

    cases = [
        ("TDE beta_bar 250, tau_c 1/15", lambda: ctl.TDE(dt, **paper.TDE)),
        (
            "TDE + learning gamma 0.1, tau_c = tau_l = 1/20 (unit-lead gains)",
            lambda: ctl.TDELearning(dt, gamma=0.1, **paper.TDE_LEARNING),
        ),
        ("TDE-LPF beta_bar 150, lambda 1500 rad/s", lambda: ctl.TDELowPass(dt, **paper.TDE_LPF)),
        ("ESO b0 150, tau_o 1/30 (paper)", lambda: ctl.ESO(dt, **paper.ESO)),
        ("ESO b0 150, tau_o 1/100", lambda: ctl.ESO(dt, **{**paper.ESO, "tau_o": 1 / 100})),
        (
            "ESO b0 150, tau_o 1/400 (deviation used)",
            lambda: ctl.ESO(dt, **{**paper.ESO, "tau_o": paper.ESO_STABLE_TAU_O}),
        ),
        ("ESO b0 150, tau_o 1/1000", lambda: ctl.ESO(dt, **{**paper.ESO, "tau_o": 1 / 1000})),
    ]
    for name, make in cases:
        row = {"loop": name, "beta_at_theta0": float(plants[0.0].beta()[0])}
        for th in THETA_GRID:
            row[f"rho(theta={th:g})"] = f"{radius(make(), th):.5f}"
        rows.append(row)
    paper_rate = lz.closed_loop(plants[0.0], ctl.ESO(dt, **paper.ESO), dt).continuous_rates[0]
    limits = []
    for th in THETA_GRID:
        lim = lz.largest_stable(
            lambda t: ctl.ESO(dt, **{**paper.ESO, "tau_o": t}), plants[th], dt, 1 / 600, 1 / 10
        )
        limits.append(
            {
                "theta_rad": th,
                "beta": float(plants[th].beta()[0]),
                "largest_stable_tau_o_s": lim if lim is not None else float("nan"),
                "as_1_over": 1 / lim if lim else float("nan"),
            }
        )
    paths = write_tables(rows, os.path.join(outdir, "linear_spectral_radius"))
    paths += write_tables(limits, os.path.join(outdir, "linear_eso_tau_o_limit"))
    summary = os.path.join(outdir, "linear_summary.md")
    with open(summary, "w") as f:
        f.write(
            f"Paper ESO (tau_o 1/30, b0 150) at theta = 0: least stable rate "
            f"{paper_rate.real:+.3f} {paper_rate.imag:+.2f}j 1/s\n"
        )
    paths.append(summary)
    paths += learning_gains_study(plants, dt, outdir)
    paths += eso_map_study(outdir)
    return paths


def learning_gains_study(plants, dt, outdir):
    """Spectral radius of TDE + learning (tau_c = tau_l = 1/20) per gains reading against gamma,
    worst over the operating angles of ``THETA_GRID``."""
    from .. import controllers as ctl
    from .. import linearize as lz

    rows = []
    for reading in paper.LEARNING_READINGS:
        gains = ctl.TDELearning(dt, **paper.TDE_LEARNING, learning_gains=reading).learning_gains
        row = {"reading": reading, "k1..k5": " ".join(f"{k:.4g}" for k in gains)}
        for g in LEARNING_MAP_GAMMAS:
            c = ctl.TDELearning(dt, **paper.TDE_LEARNING, gamma=g, learning_gains=reading)
            row[f"rho(gamma={g:g})"] = (
                f"{max(lz.closed_loop(P, c, dt).spectral_radius for P in plants.values()):.5f}"
            )
        rows.append(row)
    return write_tables(rows, os.path.join(outdir, "linear_learning_gains"))


@functools.lru_cache(maxsize=1)
def eso_stability_map(dt=paper.PERIOD_S):
    """{scheme: spectral radius, shape (len(paper.MAP_THETA), len(paper.MAP_INV_TAU_O))} of the
    ESO loop (b0 150, tau_c 1/15) linearised at each operating angle."""
    from .. import controllers as ctl
    from .. import linearize as lz
    from ..controllers.linsys import OBSERVER_DISCRETISATIONS

    plants = [lz.linearize(theta=th) for th in paper.MAP_THETA]
    out = {}
    for scheme in OBSERVER_DISCRETISATIONS:
        # the observer does not depend on the angle: one ESO (one discretisation) per tau_o
        esos = [
            ctl.ESO(dt, **{**paper.ESO, "tau_o": 1 / inv}, discretization=scheme)
            for inv in paper.MAP_INV_TAU_O
        ]
        out[scheme] = np.array(
            [[lz.closed_loop(P, c, dt).spectral_radius for c in esos] for P in plants]
        )
    return out


def whole_trajectory_tau_o():
    """{scheme: tau_o [s] or None}: the map's tau_o stable at every operating angle with the
    smallest worst-case spectral radius (foh: the round 1/400 s that Fig. 4 uses)."""
    out = {}
    for scheme, rho in eso_stability_map().items():
        worst = rho.max(axis=0)
        ok = np.flatnonzero(worst < 1.0)
        if scheme == "foh" and ok.size:
            out[scheme] = paper.ESO_STABLE_TAU_O
        else:
            out[scheme] = 1.0 / paper.MAP_INV_TAU_O[ok[np.argmin(worst[ok])]] if ok.size else None
    return out


def eso_map_study(outdir):
    rho_map = eso_stability_map()
    rows = []
    for scheme, rho in rho_map.items():
        for i, th in enumerate(paper.MAP_THETA):
            stable = [inv for inv, r in zip(paper.MAP_INV_TAU_O, rho[i], strict=False) if r < 1.0]
            rows.append(
                {
                    "scheme": scheme,
                    "theta_rad": th,
                    "stable_1_over_tau_o": f"{min(stable):g} ... {max(stable):g}"
                    if stable
                    else "none",
                    "n_stable_of_grid": f"{len(stable)}/{len(paper.MAP_INV_TAU_O)}",
                    "min_rho": float(rho[i].min()),
                    "best_1_over_tau_o": paper.MAP_INV_TAU_O[int(np.argmin(rho[i]))],
                }
            )
        worst = rho.max(axis=0)
        stable = [inv for inv, r in zip(paper.MAP_INV_TAU_O, worst, strict=False) if r < 1.0]
        rows.append(
            {
                "scheme": scheme,
                "theta_rad": "all 0 ... 1",
                "stable_1_over_tau_o": f"{min(stable):g} ... {max(stable):g}" if stable else "none",
                "n_stable_of_grid": f"{len(stable)}/{len(paper.MAP_INV_TAU_O)}",
                "min_rho": float(worst.min()),
                "best_1_over_tau_o": paper.MAP_INV_TAU_O[int(np.argmin(worst))],
            }
        )
    paths = write_tables(rows, os.path.join(outdir, "eso_stability_map"))
    grid = os.path.join(outdir, "eso_stability_grid.csv")
    with open(grid, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["scheme", "theta_rad", "one_over_tau_o", "spectral_radius"])
        for scheme, rho in rho_map.items():
            for i, th in enumerate(paper.MAP_THETA):
                for j, inv in enumerate(paper.MAP_INV_TAU_O):
                    w.writerow([scheme, th, inv, f"{rho[i, j]:.6f}"])
    plt = pyplot()
    fig, ax = plt.subplots(1, len(rho_map), figsize=(11, 4), sharey=True)
    for a, (scheme, rho) in zip(ax, rho_map.items(), strict=False):
        im = a.pcolormesh(
            paper.MAP_INV_TAU_O,
            paper.MAP_THETA,
            np.log10(rho),
            cmap="RdBu_r",
            vmin=-0.004,
            vmax=0.004,
            shading="nearest",
        )
        a.contour(
            paper.MAP_INV_TAU_O, paper.MAP_THETA, rho, levels=[1.0], colors="k", linewidths=1.2
        )
        a.set_xscale("log")
        a.set_title(f"ESO discretised by {scheme}", fontsize=9)
        a.set_xlabel("1 / tau_o [1/s]")
    ax[0].set_ylabel("operating angle theta0 [rad]")
    fig.suptitle(
        "ESO (b0 150, tau_c 1/15) loop stability, L = 1 ms: blue stable, red unstable, "
        "black line rho = 1",
        fontsize=9,
    )
    fig.colorbar(im, ax=ax, label="log10 spectral radius (clipped)")
    p = os.path.join(outdir, "eso_stability_map.png")
    fig.savefig(p, dpi=72)
    plt.close(fig)
    return paths + [grid, p]
