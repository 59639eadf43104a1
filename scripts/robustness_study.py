"""Robustness of TDE against the stable ESO under Table 1 uncertainty (docs/SWEEP.md).

Runs (unless ``--no-run``) the two sweeps of docs/sweeps/robustness_{tde,eso}.toml: the same
200 perturbed plants (same [perturb] section and seed), every gas and friction parameter
uniform within +-20 %. Then compares them: share of stable (completed) runs, the RMS-error
distribution, the same plants paired, and which drawn parameters separate failed from
completed runs. Writes docs/figures/sweep_robustness.png and sweep_robustness.md.

    python scripts/robustness_study.py --workdir out/robustness
"""

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CONTROLLERS = ("tde", "eso")
NAMES = {"tde": "TDE (beta_bar 250, tau_c 1/15)", "eso": "ESO (tau_o 1/400, b0 150)"}


def read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def summarise(rows):
    ok = [r for r in rows if r["status"] == "completed"]
    e = np.array([float(r["sea.rms_error_rad"]) for r in ok])
    f = np.array([float(r["sea.rms_force_n"]) for r in ok])
    return dict(n=len(rows), stable=len(ok), rms_error=e, rms_force=f)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", default=str(ROOT / "out" / "robustness"), help="sweep output folders")
    ap.add_argument("--figures", default=str(ROOT / "docs" / "figures"))
    ap.add_argument("--no-run", action="store_true", help="use existing runs.csv in --workdir")
    args = ap.parse_args(argv)
    work = Path(args.workdir)
    if not args.no_run:
        from pneuseal_mj.sweep import run_sweep
        for c in CONTROLLERS:
            run_sweep(ROOT / "docs" / "sweeps" / f"robustness_{c}.toml", work / c)
    rows = {c: read(work / c / "runs.csv") for c in CONTROLLERS}
    s = {c: summarise(rows[c]) for c in CONTROLLERS}
    params = [k for k in rows["tde"][0] if k.startswith("sea.") and not k.endswith(("_rad", "_n"))]
    for a, b in zip(rows["tde"], rows["eso"]):  # same plants, same order
        assert all(a[k] == b[k] for k in params), "the two sweeps did not draw the same plants"

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    allv = np.concatenate([s[c]["rms_error"] for c in CONTROLLERS])
    bins = np.geomspace(allv.min() * 0.9, allv.max() * 1.1, 40)
    for c in CONTROLLERS:
        ax1.hist(s[c]["rms_error"], bins=bins, histtype="step", linewidth=1.8,
                 label=f"{NAMES[c]}: {s[c]['stable']}/{s[c]['n']} stable")
    ax1.set_xscale("log")
    ax1.set_xlabel("RMS tracking error after 2 s [rad] (stable runs)")
    ax1.set_ylabel("perturbed plants")
    ax1.legend(fontsize=8)
    ax1.set_title("RMS error over 200 plants, Table 1 values +-20 % (uniform)")
    both = [(float(a["sea.rms_error_rad"]), float(b["sea.rms_error_rad"]))
            for a, b in zip(rows["tde"], rows["eso"]) if a["status"] == b["status"] == "completed"]
    if both:
        t, e = np.array(both).T
        ax2.loglog(t, e, ".", alpha=0.6)
        lim = [min(t.min(), e.min()) * 0.8, max(t.max(), e.max()) * 1.2]
        ax2.plot(lim, lim, "k--", lw=0.8, label="equal error")
        ax2.legend(fontsize=8)
    ax2.set_xlabel("TDE RMS error [rad]")
    ax2.set_ylabel("ESO RMS error [rad]")
    ax2.set_title(f"the same plant under both controllers ({len(both)} stable under both)")
    fig.tight_layout()
    Path(args.figures).mkdir(parents=True, exist_ok=True)
    fig.savefig(Path(args.figures) / "sweep_robustness.png", dpi=110)

    lines = ["| controller | stable runs | RMS error median [rad] | 10-90 % [rad] | max [rad] | RMS force median [N] |",
             "|---|---|---|---|---|---|"]
    for c in CONTROLLERS:
        e, f = s[c]["rms_error"], s[c]["rms_force"]
        q = np.percentile(e, [50, 10, 90])
        lines.append(f"| {NAMES[c]} | {s[c]['stable']}/{s[c]['n']} ({100 * s[c]['stable'] / s[c]['n']:.1f} %) "
                     f"| {q[0]:.3e} | {q[1]:.3e} - {q[2]:.3e} | {e.max():.3e} | {np.median(f):.0f} |")
    paired = sum(a["status"] == "completed" and b["status"] != "completed" for a, b in zip(rows["tde"], rows["eso"]))
    rpaired = sum(a["status"] != "completed" and b["status"] == "completed" for a, b in zip(rows["tde"], rows["eso"]))
    lines += ["", f"Plants stable under TDE only: {paired}; under ESO only: {rpaired}; stable under both: {len(both)}."]
    if both:
        lines.append(f"On the plants stable under both, the ESO's RMS error over TDE's: median "
                     f"{np.median(e / t):.1f}x (range {np.min(e / t):.1f}-{np.max(e / t):.1f}x).")
    lines += ["", "Drawn parameters of failed against stable runs (mean relative deviation from Table 1, "
              "and the standardised difference of the means; |d| > 0.5 marks a parameter that separates them):", ""]
    from pneuseal_mj.params import UnitParams
    nominal = {k: getattr(UnitParams(), k.split(".", 1)[1]) for k in params}
    for c in CONTROLLERS:
        failed = [r for r in rows[c] if r["status"] != "completed"]
        if not failed:
            lines.append(f"- {c}: no failed run")
            continue
        ok = [r for r in rows[c] if r["status"] == "completed"]
        parts = []
        for k in params:
            dv = lambda rs: np.array([float(r[k]) for r in rs])  # noqa: E731
            a, b = dv(failed), dv(ok)
            d = (a.mean() - b.mean()) / np.concatenate([a, b]).std()
            parts.append((abs(d), f"{k.split('.', 1)[1]} {100 * (a.mean() / nominal[k] - 1):+.0f} % (d = {d:+.2f})"))
        top = [t for _, t in sorted(parts, reverse=True)[:4]]
        collapsed = sum("collapsed" in r["status"] for r in failed)
        lines.append(f"- {c}: {len(failed)} failed ({collapsed} chamber collapses, {len(failed) - collapsed} "
                     f"divergences); strongest: " + "; ".join(top))
    (Path(args.figures) / "sweep_robustness.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
