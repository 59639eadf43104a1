"""Summary figures of a finished sweep, drawn from DIR/runs.csv (matplotlib, Agg).

- ``metrics_vs_<axis>.png`` per grid axis: the four metrics of every unit against the axis, the
  median over the runs at each value (perturbation samples, and the other axes unless there
  are few of their combinations, which then get a line each) with the 10-90 % band.
- ``rms_error_distribution.png``: the distribution of each unit's RMS error over the
  perturbed runs, one histogram per grid point (pooled when there are many).
- ``failed_share.png``: the share of runs per grid point that did not complete.
Only completed runs enter the metric figures.
"""

import itertools
from pathlib import Path

import numpy as np

from .spec import METRICS, cell, read_rows

MAX_LINES = 6
LABELS = {
    "rms_error_rad": "RMS error [rad]",
    "max_abs_error_rad": "max |error| [rad]",
    "rms_force_n": "RMS |F_m| [N]",
    "max_abs_force_n": "max |F_m| [N]",
}


def _number(text):
    return float(text) if text != "" else np.nan


def _label(values):
    return ", ".join(f"{k}={v}" for k, v in values.items()) or "base"


def _axis_positions(values):
    """x positions: the values themselves when all are numbers, else 0..n-1 with labels."""
    try:
        return [float(v) for v in values], None
    except (TypeError, ValueError):
        return list(range(len(values))), [str(v) for v in values]


def _scale(ax, data):
    data = data[np.isfinite(data)]
    if data.size and data.min() > 0 and data.max() > 10 * data.min():
        ax.set_yscale("log")


def write_figures(outdir, plan):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    outdir = Path(outdir)
    rows = read_rows(outdir / "runs.csv")
    ok = [r for r in rows if r["status"] == "completed"]
    axes = [(k, [cell(v) for v in vals]) for k, vals in plan.axes]  # as written in runs.csv
    paths = []

    for axis, values in axes:
        others = [(k, v) for k, v in axes if k != axis]
        combos = list(itertools.product(*(v for _, v in others))) if others else [()]
        groups = combos if len(combos) <= MAX_LINES else [None]
        x, ticks = _axis_positions(values)
        fig, subs = plt.subplots(2, 2, figsize=(10, 7), squeeze=False)
        for ax, metric in zip(subs.flat, METRICS, strict=False):
            pooled = []
            for unit in plan.unit_names:
                col = f"{unit}.{metric}"
                for combo in groups:
                    sel = [
                        r
                        for r in ok
                        if combo is None
                        or all(r[k] == c for (k, _), c in zip(others, combo, strict=False))
                    ]
                    med, lo, hi = [], [], []
                    for v in values:
                        d = np.array([_number(r[col]) for r in sel if r[axis] == v])
                        d = d[np.isfinite(d)]
                        pooled.extend(d)
                        q = np.percentile(d, [50, 10, 90]) if d.size else [np.nan] * 3
                        med.append(q[0]), lo.append(q[1]), hi.append(q[2])
                    name = (
                        unit
                        if combo is None or not others
                        else f"{unit}, "
                        + _label(dict(zip((k for k, _ in others), combo, strict=False)))
                    )
                    (line,) = ax.plot(x, med, "o-", label=name)
                    ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2)
            _scale(ax, np.array(pooled))
            ax.set_xlabel(axis)
            ax.set_ylabel(LABELS[metric])
            if ticks:
                ax.set_xticks(x, ticks)
            ax.grid(True, alpha=0.3)
        subs[0, 0].legend(fontsize=7)
        fig.suptitle(
            f"median and 10-90 % over {plan.samples} perturbed sample(s) per point "
            f"({len(ok)} of {len(rows)} runs completed)"
        )
        fig.tight_layout()
        path = outdir / f"metrics_vs_{axis}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)

    points = list(itertools.product(*(v for _, v in axes))) if axes else [()]
    keys = [k for k, _ in axes]
    fig, subs = plt.subplots(
        1, len(plan.unit_names), figsize=(6 * len(plan.unit_names), 4), squeeze=False
    )
    for ax, unit in zip(subs.flat, plan.unit_names, strict=False):
        col = f"{unit}.rms_error_rad"
        allv = np.array([_number(r[col]) for r in ok])
        allv = allv[np.isfinite(allv) & (allv > 0)]
        if not allv.size:
            ax.text(0.5, 0.5, "no completed run", ha="center", transform=ax.transAxes)
            continue
        bins = np.geomspace(allv.min(), allv.max(), 30) if allv.max() > allv.min() else 10
        for point in points if len(points) <= MAX_LINES else [None]:
            sel = [
                r
                for r in ok
                if point is None or all(r[k] == v for k, v in zip(keys, point, strict=False))
            ]
            d = np.array([_number(r[col]) for r in sel])
            d = d[np.isfinite(d) & (d > 0)]
            label = "all runs" if point is None else _label(dict(zip(keys, point, strict=False)))
            ax.hist(d, bins=bins, histtype="step", linewidth=1.5, label=f"{label} ({d.size})")
        if np.ndim(bins):
            ax.set_xscale("log")
        ax.set_xlabel(f"{unit}: RMS error after the settle time [rad]")
        ax.set_ylabel("runs")
        ax.legend(fontsize=7)
    fig.suptitle("RMS tracking error under the perturbations (completed runs)")
    fig.tight_layout()
    path = outdir / "rms_error_distribution.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    paths.append(path)

    fig, ax = plt.subplots(figsize=(max(5, 0.6 * len(points) + 2), 4))
    shares, labels = [], []
    for point in points:
        sel = [r for r in rows if all(r[k] == v for k, v in zip(keys, point, strict=False))]
        shares.append(sum(r["status"] != "completed" for r in sel) / len(sel) if sel else np.nan)
        labels.append(_label(dict(zip(keys, point, strict=False))))
    ax.bar(range(len(points)), shares, color="tab:red")
    ax.set_xticks(
        range(len(points)),
        labels,
        rotation=60 if len(points) > 3 else 0,
        ha="right" if len(points) > 3 else "center",
        fontsize=7,
    )
    ax.set_ylim(0, 1)
    ax.set_ylabel("share of failed runs")
    ax.set_title(f"runs that diverged or collapsed, per grid point ({plan.samples} each)")
    fig.tight_layout()
    path = outdir / "failed_share.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    paths.append(path)
    return paths
