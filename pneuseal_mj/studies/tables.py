"""The studies' tables: each written as CSV and as Markdown, and the metrics row of a run."""

import csv
import math
import os

COLUMNS = (
    "run",
    "noise",
    "status",
    "window",
    "rms_error_rad",
    "max_abs_error_rad",
    "rms_force_n",
    "max_abs_force_n",
    "controller_us_per_sample",
    "samples_after_settle",
)


def metrics_rows(results):
    rows = []
    for r in results:
        m = r["metrics"]
        rows.append(
            {
                "run": r["label"],
                "noise": "yes" if r["noise"] else "no",
                "status": "completed"
                if r["status"] == "completed"
                else f"stopped at t = {r['t'][-1] if len(r['t']) else 0:.3f} s",
                "window": "t >= 2 s" if r["status"] == "completed" else "whole run",
                **{k: m[k] for k in COLUMNS[4:]},
            }
        )
    return rows


def write_tables(rows, stem, columns=None):
    """``stem``.csv and ``stem``.md; returns both paths."""
    columns = columns or list(rows[0])
    with open(stem + ".csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in columns})
    with open(stem + ".md", "w") as f:
        f.write("| " + " | ".join(columns) + " |\n|" + "---|" * len(columns) + "\n")
        for r in rows:
            f.write("| " + " | ".join(fmt(r.get(k, "")) for k in columns) + " |\n")
    return [stem + ".csv", stem + ".md"]


def write_metrics(results, outdir, name):
    """The metrics table of ``results``: ``outdir/<name>_metrics`` .csv and .md."""
    return write_tables(
        metrics_rows(results), os.path.join(outdir, f"{name}_metrics"), list(COLUMNS)
    )


def fmt(v):
    if isinstance(v, float):
        if not math.isfinite(v):
            return "n/a"
        return f"{v:.3g}" if abs(v) >= 1e-2 or v == 0 else f"{v:.3e}"
    return str(v)
