"""Robustness of TDE against the stable ESO under Table 1 uncertainty (docs/SWEEP.md).

Runs (unless ``--no-run``) the two sweeps of docs/sweeps/robustness_{tde,eso}.toml: the same
200 perturbed plants (same [perturb] section and seed), every gas and friction parameter
uniform within +-20 %. Then compares them: share of stable (completed) runs, the RMS-error
distribution, the same plants paired, which drawn parameters separate failed from completed
runs, and the failures against each plant's linearised input gain beta. Writes
docs/figures/sweep_robustness.png and sweep_robustness.md.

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
GAINS = {"tde": ("beta_bar", 250.0), "eso": ("b0", 150.0)}
THETAS = (0.0, 0.5, 1.0)  # the reference 0.5 (1 - cos(pi t)) spans 0 .. 1 rad


def read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def summarise(rows):
    ok = [r for r in rows if r["status"] == "completed"]
    e = np.array([float(r["sea.rms_error_rad"]) for r in ok])
    f = np.array([float(r["sea.rms_force_n"]) for r in ok])
    return dict(n=len(rows), stable=len(ok), rms_error=e, rms_force=f)


def plant_betas(rows, params):
    """Per perturbed plant, the largest linearised beta = d theta''''/dF_m [rad/s^4/N] over THETAS."""
    from pneuseal_mj.batch import apply_overrides
    from pneuseal_mj.linearize import linearize
    from pneuseal_mj.model import PneumaticModel
    base = PneumaticModel.load()
    from pneuseal_mj.errors import PneusealError
    out = []
    for r in rows:
        pm = apply_overrides(base, {k: float(r[k]) for k in params})
        betas = []
        for th in THETAS:
            try:
                betas.append(linearize(pm, theta=th).beta()[0])
            except PneusealError:  # no static equilibrium found (Newton left the chambers)
                pass
        out.append(max(betas) if betas else np.nan)
    return np.array(out)


def figure(rows, s, beta, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(17, 4.8))
    allv = np.concatenate([s[c]["rms_error"] for c in CONTROLLERS])
    bins = np.geomspace(allv.min() * 0.9, allv.max() * 1.1, 40)
    for c in CONTROLLERS:
        ax1.hist(s[c]["rms_error"], bins=bins, histtype="step", linewidth=1.8,
                 label=f"{NAMES[c]}: {s[c]['stable']}/{s[c]['n']} stable")
    ax1.set_xscale("log")
    ax1.set_xlabel("RMS tracking error after 2 s [rad] (stable runs)")
    ax1.set_ylabel("perturbed plants")
    ax1.legend(fontsize=8)
    ax1.set_title("RMS error, Table 1 values +-20 % (uniform)")
    both = paired_errors(rows)
    if len(both):
        t, e = both.T
        ax2.loglog(t, e, ".", alpha=0.6)
        lim = [min(t.min(), e.min()) * 0.8, max(t.max(), e.max()) * 1.2]
        ax2.plot(lim, lim, "k--", lw=0.8, label="equal error")
        ax2.legend(fontsize=8)
    ax2.set_xlabel("TDE RMS error [rad]")
    ax2.set_ylabel("ESO RMS error [rad]")
    ax2.set_title(f"the same plant under both ({len(both)} stable under both)")
    for i, c in enumerate(CONTROLLERS):
        failed = np.array([r["status"] != "completed" for r in rows[c]])
        jitter = i + np.linspace(-0.25, 0.25, len(beta))
        ax3.plot(beta[~failed], jitter[~failed], "o", ms=3, color="tab:green", label="stable" if i == 0 else None)
        ax3.plot(beta[failed], jitter[failed], "x", ms=5, color="tab:red", label="failed" if i == 0 else None)
    ax3.axvline(353, color="k", lw=0.8, ls=":", label="Table 1 plant (353 at 1 rad)")
    ax3.set_yticks(range(len(CONTROLLERS)), [c.upper() for c in CONTROLLERS])
    ax3.set_xlabel("plant beta [rad/s^4/N], largest over theta = 0, 0.5, 1 rad")
    ax3.set_title("stable and failed plants against their beta")
    ax3.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def paired_errors(rows):
    return np.array([(float(a["sea.rms_error_rad"]), float(b["sea.rms_error_rad"]))
                     for a, b in zip(rows["tde"], rows["eso"]) if a["status"] == b["status"] == "completed"])


def report(rows, s, beta, params):
    from pneuseal_mj.params import UnitParams
    lines = ["| controller | stable runs | RMS error median [rad] | 10-90 % [rad] | max [rad] | RMS force median [N] |",
             "|---|---|---|---|---|---|"]
    for c in CONTROLLERS:
        e, f = s[c]["rms_error"], s[c]["rms_force"]
        q = np.percentile(e, [50, 10, 90])
        lines.append(f"| {NAMES[c]} | {s[c]['stable']}/{s[c]['n']} ({100 * s[c]['stable'] / s[c]['n']:.1f} %) "
                     f"| {q[0]:.3e} | {q[1]:.3e} - {q[2]:.3e} | {e.max():.3e} | {np.median(f):.0f} |")
    status = [(a["status"] == "completed", b["status"] == "completed") for a, b in zip(rows["tde"], rows["eso"])]
    both = paired_errors(rows)
    lines += ["", f"Plants stable under TDE only: {status.count((True, False))}; under ESO only: "
              f"{status.count((False, True))}; under both: {len(both)}; under neither: {status.count((False, False))}."]
    if len(both):
        ratio = both[:, 1] / both[:, 0]
        lines.append(f"On the plants stable under both, the ESO's RMS error over TDE's: median {np.median(ratio):.1f}x "
                     f"(range {ratio.min():.1f}-{ratio.max():.1f}x).")
    lines += ["", "Failures against the plant's linearised input gain beta (largest over theta = 0, 0.5, 1 rad; "
              f"Table 1 plant: 152 at 0 rad, 353 at 1 rad; over the 200 plants {beta.min():.0f}-{beta.max():.0f}):", ""]
    for c in CONTROLLERS:
        failed = np.array([r["status"] != "completed" for r in rows[c]])
        name, value = GAINS[c]
        if not failed.any():
            lines.append(f"- {c}: no failed run; stable beta up to {beta.max():.0f}")
            continue
        lo = beta[failed].min()
        lines.append(f"- {c}: failed plants have beta {lo:.0f}-{beta[failed].max():.0f} (beta/{name} "
                     f"{lo / value:.2f}-{beta[failed].max() / value:.2f}); stable ones {beta[~failed].min():.0f}-"
                     f"{beta[~failed].max():.0f}; {int(((beta >= lo) & ~failed).sum())} stable plant(s) at or "
                     f"above the smallest failing beta")
    lines += ["", "Drawn parameters of failed against stable runs: mean deviation of the failed runs from Table 1 "
              "and the standardised difference of the means d (|d| > 0.5: the parameter separates them):", ""]
    for c in CONTROLLERS:
        failed = [r for r in rows[c] if r["status"] != "completed"]
        ok = [r for r in rows[c] if r["status"] == "completed"]
        if not failed:
            continue
        parts = []
        for k in params:
            a, b = (np.array([float(r[k]) for r in rs]) for rs in (failed, ok))
            d = (a.mean() - b.mean()) / np.concatenate([a, b]).std()
            nominal = getattr(UnitParams(), k.split(".", 1)[1])
            parts.append((abs(d), f"{k.split('.', 1)[1]} {100 * (a.mean() / nominal - 1):+.0f} % (d = {d:+.2f})"))
        collapsed = sum("collapsed" in r["status"] for r in failed)
        lines.append(f"- {c}: {len(failed)} failed ({collapsed} chamber collapses, {len(failed) - collapsed} "
                     f"divergences); strongest: " + "; ".join(t for _, t in sorted(parts, reverse=True)[:4]))
    return lines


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
    from pneuseal_mj.sweep import METRICS
    params = [k for k in rows["tde"][0] if k.startswith("sea.") and k.split(".", 1)[1] not in METRICS]
    for a, b in zip(rows["tde"], rows["eso"]):
        assert all(a[k] == b[k] for k in params), "the two sweeps did not draw the same plants"
    beta = plant_betas(rows["tde"], params)
    Path(args.figures).mkdir(parents=True, exist_ok=True)
    figure(rows, s, beta, Path(args.figures) / "sweep_robustness.png")
    lines = report(rows, s, beta, params)
    (Path(args.figures) / "sweep_robustness.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
