"""The table of a sweep that compares controllers on the same perturbed plants (Markdown).

    python scripts/compare_controllers.py OUT_DIR [--unit sea]

Reads ``OUT_DIR/runs.csv`` and ``OUT_DIR/sweep.json`` of a sweep whose grid has a
``controller`` axis and a ``[perturb]`` section (e.g. examples/sliding_mode_vs_tde.toml). Run r
is perturbation sample ``r % samples`` (docs/SWEEP.md), so rows of different controllers with the
same sample are the same plant. Prints, per controller: runs, completed runs, the median, 90th
percentile and maximum of the RMS tracking error [rad] and the median RMS motor force [N] over
its completed runs; then, against the first controller, on how many of the plants both complete
each one tracks better.
"""

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np


def short(spec):
    """A controller spec as a table names it: the class of a file or module spec."""
    return spec.rsplit(":", 1)[-1] if ":" in spec else spec


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument(
        "--unit", default=None, help="the unit whose metrics to compare (default: the first)"
    )
    args = ap.parse_args(argv)
    with open(args.out / "runs.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    info = json.loads((args.out / "sweep.json").read_text())
    samples = int(info["resolved"]["perturb"]["samples"] or 1)
    unit = args.unit or info["resolved"]["unit_names"][0]
    by = {}
    for r in rows:
        by.setdefault(r["controller"], {})[int(r["run"]) % samples] = r
    if len(by) < 2:
        print(f"{args.out}: the sweep has one controller; nothing to compare", file=sys.stderr)
        return 2
    print(
        "| controller | runs | completed | RMS error median [rad] | 90th pct | max "
        "| RMS force median [N] |"
    )
    print("|---|---|---|---|---|---|---|")
    for spec, plants in by.items():
        ok = [r for r in plants.values() if r["status"] == "completed"]
        e = np.array([float(r[f"{unit}.rms_error_rad"]) for r in ok])
        f = np.array([float(r[f"{unit}.rms_force_n"]) for r in ok])
        stats = (
            f"{np.median(e):.3e} | {np.percentile(e, 90):.3e} | {e.max():.3e} | {np.median(f):.1f}"
            if ok
            else "- | - | - | -"
        )
        print(f"| {short(spec)} | {len(plants)} | {len(ok)} | {stats} |")
    first, *others = by
    print()
    for other in others:
        both = [
            s
            for s in by[first]
            if s in by[other] and by[first][s]["status"] == by[other][s]["status"] == "completed"
        ]
        better = sum(
            float(by[other][s][f"{unit}.rms_error_rad"])
            < float(by[first][s][f"{unit}.rms_error_rad"])
            for s in both
        )
        print(
            f"{short(other)} tracks better than {short(first)} on {better} of the "
            f"{len(both)} plants "
            "where both complete"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
