"""The TDE low-pass form (eq. 28) and beta_bar acting as a low-pass filter on sensor noise.

Writes ``lpf_metrics`` and ``lpf_noise`` (.csv, .md): the RMS force each beta_bar's noise induces,
and the largest difference between the low-pass form and the plain TDE it equals.
"""

import os

import numpy as np

from . import paper
from .runs import Run
from .tables import write_metrics, write_tables


def runs():
    runs_ = [Run("TDE-LPF (beta_bar 150, lambda 1500 rad/s)", "tde-lpf", dict(paper.TDE_LPF))]
    for bb in (250.0, 400.0, 600.0):
        for noise in (False, True):
            runs_.append(Run(f"TDE beta_bar {bb:g}", "tde", {"beta_bar": bb}, noise))
    return runs_


def write(results, outdir, duration_s):
    paths = write_metrics(results, outdir, "lpf")
    clean = {r["label"]: r for r in results if not r["noise"]}
    extra = []
    for r in results:
        if r["noise"]:
            base = clean[r["label"]]
            extra.append(
                {
                    "run": r["label"] + " + noise",
                    "rms_noise_induced_force_n": float(
                        np.sqrt(np.mean((r["force"] - base["force"]) ** 2))
                    ),
                    "rms_force_n": r["metrics"]["rms_force_n"],
                    "rms_error_rad": r["metrics"]["rms_error_rad"],
                }
            )
    lpf, plain = results[0], clean["TDE beta_bar 250"]
    extra.append(
        {
            "run": "max |F(TDE-LPF 150, 1500 rad/s) - F(TDE 250)| [N]",
            "rms_noise_induced_force_n": float(np.abs(lpf["force"] - plain["force"]).max()),
            "rms_force_n": float("nan"),
            "rms_error_rad": float("nan"),
        }
    )
    return paths + write_tables(extra, os.path.join(outdir, "lpf_noise"))
