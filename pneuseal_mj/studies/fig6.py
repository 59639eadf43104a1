"""Fig. 6: TDE with learning against the learning gain gamma, and where the residual TDE error
comes from.

Runs the learning sweep for every named reading of eq. (30)'s gains (``fig6`` and
``fig6_lagcomp`` are the default reading, ``fig6_<reading>`` and ``fig6_<reading>_lagcomp`` the
others), with the paper's sensor and, as a deviation, with the lag-compensated velocity; and
splits the plain TDE residual into its velocity-lag part and the rest for several sample
periods (``fig6_tde_error``).
"""

import os

import numpy as np

from . import paper
from .plots import panels
from .runs import Run
from .tables import write_metrics, write_tables

LAGCOMP = "lag-compensated"
LAGCOMP_LABEL = " (deviation: lag-compensated velocity)"
# sample periods of the TDE-error split [s]: the paper's 1 ms, twice it and two shorter ones
SPLIT_PERIODS_S = (2e-3, 1e-3, 5e-4, 2e-4)
SPLIT_COLUMNS = (
    "period_ms",
    "uncertainties",
    "status",
    "rms_error_backward_rad",
    "rms_error_lag_compensated_rad",
    "rms_velocity_lag_part_rad",
    "corr_lag_part_vs_rest",
    "rms_reduction_by_compensation",
    "rms_error_backward_per_L_rad_per_s",
    "rms_error_lag_compensated_per_L_rad_per_s",
)


def runs():
    runs_ = []
    for reading in paper.LEARNING_READINGS:
        tag = "" if reading == paper.LEARNING_READINGS[0] else f"{reading}:"
        learn = [
            Run(
                f"TDE + learning, gamma {g:g}" + (f", {reading} gains" if tag else ""),
                "tde-learning",
                {"gamma": g, **paper.TDE_LEARNING, "learning_gains": reading},
                group=tag + "paper",
            )
            for g in paper.LEARNING_GAMMAS
        ]
        lagcomp = [
            Run(
                r.label + LAGCOMP_LABEL,
                r.controller,
                r.options,
                settings={"velocity_estimate": LAGCOMP},
                group=tag + "lagcomp",
            )
            for r in learn
        ]
        runs_ += learn + lagcomp
    return runs_ + tde_error_runs()


def tde_error_runs():
    """Plain TDE (Fig. 4 gains) with both velocity estimates: at the paper's L with all
    uncertainties, and over ``SPLIT_PERIODS_S`` without friction and disturbances, where the
    residual is the discretisation error alone."""
    runs_ = []
    cases = [(paper.PERIOD_S, True)] + [(L, False) for L in SPLIT_PERIODS_S]
    for L, unc in cases:
        for vel in ("backward", LAGCOMP):
            runs_.append(
                Run(
                    f"TDE L {L * 1e3:g} ms, uncertainties {'on' if unc else 'off'}, {vel} velocity",
                    "tde",
                    dict(paper.TDE),
                    group="tde-error",
                    settings={
                        "velocity_estimate": vel,
                        "control_period_s": L,
                        "friction": unc,
                        "disturbance": unc,
                    },
                )
            )
    return runs_


def tde_error_split(results, settle_time_s=2.0):
    """Per (L, uncertainties): the backward-velocity error e_b, the lag-compensated one e_c and
    their difference e_b - e_c, the part due to the velocity lag. e_c and the difference are
    nearly uncorrelated, so their RMS add in quadrature and removing the lag lowers the total
    RMS far less than the size of its part suggests."""
    rows = []
    for b, c in zip(results[0::2], results[1::2], strict=False):
        L = b["settings"]["control_period_s"]
        base = {"period_ms": L * 1e3, "uncertainties": "on" if b["settings"]["friction"] else "off"}
        if not (b["status"] == c["status"] == "completed"):
            rows.append({**base, "status": f"stopped: {b['status']}, {c['status']}"})
            continue
        w = b["t"] >= settle_time_s
        eb = (b["theta_ref"] - b["theta"])[w]
        ec = (c["theta_ref"] - c["theta"])[w]
        lag = eb - ec
        rms_b, rms_c, rms_lag = (float(np.sqrt(np.mean(e**2))) for e in (eb, ec, lag))
        rows.append(
            {
                **base,
                "status": "completed",
                "rms_error_backward_rad": rms_b,
                "rms_error_lag_compensated_rad": rms_c,
                "rms_velocity_lag_part_rad": rms_lag,
                "corr_lag_part_vs_rest": float(np.corrcoef(lag, ec)[0, 1]),
                "rms_reduction_by_compensation": 1.0 - rms_c / rms_b,
                "rms_error_backward_per_L_rad_per_s": rms_b / L,
                "rms_error_lag_compensated_per_L_rad_per_s": rms_c / L,
            }
        )
    return rows


def write(results, outdir, duration_s):
    groups = sorted({r["group"] for r in results})
    by = {g: [r for r in results if r["group"] == g] for g in groups}
    paths = []
    for reading in paper.LEARNING_READINGS:
        tag = "" if reading == paper.LEARNING_READINGS[0] else f"{reading}:"
        stem0 = "fig6" if not tag else f"fig6_{reading}"
        what = f"{reading} gains" + (" (default)" if not tag else "")
        both = by[tag + "paper"] + by[tag + "lagcomp"]
        for group, stem, title in (
            ("paper", stem0, f"Fig. 6: TDE with learning, {what}, tau_c = tau_l = 1/20, no noise"),
            (
                "lagcomp",
                stem0 + "_lagcomp",
                f"Fig. 6, {what}, deviation: lag-compensated velocity "
                "(backward diff. + (L/2) a), no noise",
            ),
        ):
            paths += write_metrics(by[tag + group], outdir, stem)
            # the title names the deviation and the reading; the legend keeps the short labels
            short = [
                {
                    **r,
                    "label": r["label"]
                    .replace(LAGCOMP_LABEL, "")
                    .replace(f", {reading} gains", ""),
                }
                for r in by[tag + group]
            ]
            # one force scale for both sensors of a reading, so that they compare by eye
            paths.append(
                panels(short, os.path.join(outdir, f"{stem}.png"), title, force_ylim_from=both)
            )
    paths += write_tables(
        tde_error_split(by["tde-error"]),
        os.path.join(outdir, "fig6_tde_error"),
        list(SPLIT_COLUMNS),
    )
    return paths
