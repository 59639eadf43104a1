"""Fig. 1(b): the stiffness of a column of air against the piston position (eq. 5); no simulation.

Writes ``fig1b.png`` and ``fig1b_points`` (.csv, .md).
"""

import os

import numpy as np

from .. import gas
from .plots import pyplot
from .tables import write_tables

# Fig. 1: air mass [kg], R [J/(kg K)], T [K], cylinder length l [m] (0.001 m^3 at A = 0.0025 m^2)
FIG1_AIR = (0.0012, 287.0, 293.0, 0.4)


def runs():
    return []


def write(results, outdir, duration_s):
    """Eq. (5): stiffness of 0.001 m^3 of air (A = 0.0025 m^2, l = 0.4 m, 0.0012 kg, 293 K)."""
    plt = pyplot()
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
    rows = [
        {"x_m": xi, "stiffness_n_per_m": float(gas.cylinder_stiffness(xi, *FIG1_AIR))}
        for xi in (-0.3, -0.2, -0.1, 0.0, 0.2, 0.4)
    ]
    return [path] + write_tables(rows, os.path.join(outdir, "fig1b_points"))
