"""Robustness of TDE against the stable ESO under Table 1 uncertainty (docs/SWEEP.md).

The two sweeps of docs/sweeps/robustness_{tde,eso}.toml run the same 200 perturbed plants (same
[perturb] section and seed), every gas and friction parameter uniform within +-20 %. This module
compares them: share of stable (completed) runs, the RMS-error distribution, the same plants
paired, which drawn parameters separate failed from completed runs, and the failures against how
far each plant's front chamber is compressed at rest at the top of the reference. It writes
``sweep_robustness.png`` and ``sweep_robustness.md``; ``scripts/robustness_study.py`` runs it.
"""

import csv
from pathlib import Path

import numpy as np

from ..errors import ParameterError
from .plots import pyplot

CONTROLLERS = ("tde", "eso")
NAMES = {"tde": "TDE (beta_bar 250, tau_c 1/15)", "eso": "ESO (tau_o 1/400, b0 150)"}
THETA_TOP = 1.0  # [rad] the top of the reference 0.5 (1 - cos(pi t))


def read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def summarise(rows):
    ok = [r for r in rows if r["status"] == "completed"]
    e = np.array([float(r["sea.rms_error_rad"]) for r in ok])
    f = np.array([float(r["sea.rms_force_n"]) for r in ok])
    return dict(n=len(rows), stable=len(ok), rms_error=e, rms_force=f)


def static_front_volume(row, params, theta=THETA_TOP, mgh_nm=2.0):
    """V1 / V10 of a perturbed plant held at rest at ``theta`` [rad]: the piston position where
    the gas torque C (P1 - P2) carries the gravity torque mgh sin(theta), by bisection (the
    torque grows monotonically with x between the two collapsed-chamber limits)."""
    from dataclasses import replace

    from .. import gas
    from ..params import UnitParams

    p = replace(UnitParams(), **{k.split(".", 1)[1]: float(row[k]) for k in params})
    A1, A2, V10, V20, m1RT, m2RT, C = p.geometry()
    lo, hi = (C * theta - V20) / A2, (V10 + C * theta) / A1
    for _ in range(200):
        x = 0.5 * (lo + hi)
        tau = gas.coupling(x, theta, A1, A2, V10, V20, m1RT, m2RT, C, p.ambient_pressure_pa)[1]
        lo, hi = (x, hi) if tau < mgh_nm * np.sin(theta) else (lo, x)
    return (V10 - A1 * x + C * theta) / V10


def figure(rows, s, path):
    from ..params import UnitParams

    plt = pyplot()
    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(17, 4.8))
    allv = np.concatenate([s[c]["rms_error"] for c in CONTROLLERS])
    bins = np.geomspace(allv.min() * 0.9, allv.max() * 1.1, 40)
    for c in CONTROLLERS:
        ax1.hist(
            s[c]["rms_error"],
            bins=bins,
            histtype="step",
            linewidth=1.8,
            label=f"{NAMES[c]}: {s[c]['stable']}/{s[c]['n']} stable",
        )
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

    def dev(k):  # [%] from the nominal parameter
        nominal = getattr(UnitParams(), k.split(".", 1)[1])
        return np.array([100 * (float(r[k]) / nominal - 1) for r in rows["tde"]])

    x, y = dev("sea.area_front_m2"), dev("sea.air_mass_front_kg")
    fails = {c: np.array([r["status"] != "completed" for r in rows[c]]) for c in CONTROLLERS}
    ok = ~(fails["tde"] | fails["eso"])
    ax3.plot(x[ok], y[ok], ".", color="0.6", label="stable under both")
    ax3.plot(x[fails["eso"]], y[fails["eso"]], "+", ms=8, color="tab:blue", label="ESO failed")
    ax3.plot(x[fails["tde"]], y[fails["tde"]], "x", ms=6, color="tab:red", label="TDE failed")
    ax3.set_xlabel("front piston area A1: deviation from Table 1 [%]")
    ax3.set_ylabel("front air mass m1: deviation [%]")
    ax3.set_title("failures in the two most separating parameters")
    ax3.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def paired_errors(rows):
    return np.array(
        [
            (float(a["sea.rms_error_rad"]), float(b["sea.rms_error_rad"]))
            for a, b in zip(rows["tde"], rows["eso"], strict=False)
            if a["status"] == b["status"] == "completed"
        ]
    )


def report(rows, s, v1, params):
    from ..params import UnitParams

    lines = [
        "| controller | stable runs | RMS error median [rad] | 10-90 % [rad] | max [rad] "
        "| RMS force median [N] |",
        "|---|---|---|---|---|---|",
    ]
    for c in CONTROLLERS:
        e, f = s[c]["rms_error"], s[c]["rms_force"]
        q = np.percentile(e, [50, 10, 90])
        lines.append(
            f"| {NAMES[c]} | {s[c]['stable']}/{s[c]['n']} "
            f"({100 * s[c]['stable'] / s[c]['n']:.1f} %) "
            f"| {q[0]:.3e} | {q[1]:.3e} - {q[2]:.3e} | {e.max():.3e} | {np.median(f):.0f} |"
        )
    status = [
        (a["status"] == "completed", b["status"] == "completed")
        for a, b in zip(rows["tde"], rows["eso"], strict=False)
    ]
    both = paired_errors(rows)
    lines += [
        "",
        f"Plants stable under TDE only: {status.count((True, False))}; under ESO only: "
        f"{status.count((False, True))}; under both: {len(both)}; "
        f"under neither: {status.count((False, False))}.",
    ]
    if len(both):
        ratio = both[:, 1] / both[:, 0]
        lines.append(
            "On the plants stable under both, the ESO's RMS error over TDE's: "
            f"median {np.median(ratio):.1f}x "
            f"(range {ratio.min():.1f}-{ratio.max():.1f}x)."
        )
    lines += [
        "",
        "Failures against the front chamber's static volume at the top of the reference, "
        "V1/V10 at rest at theta = 1 rad "
        f"(Table 1 plant: {static_front_volume({}, []):.3f}; over the 200 plants "
        f"{v1.min():.3f}-{v1.max():.3f}):",
        "",
    ]
    for c in CONTROLLERS:
        failed = np.array([r["status"] != "completed" for r in rows[c]])
        if not failed.any():
            lines.append(f"- {c}: no failed run")
            continue
        top = v1[failed].max()
        lines.append(
            f"- {c}: failed plants have V1/V10 {v1[failed].min():.3f}-{top:.3f}, stable ones "
            f"{v1[~failed].min():.3f}-{v1[~failed].max():.3f}; "
            f"{int((v1 <= top).sum())} plants at or below "
            f"{top:.3f}, of which {int(((v1 <= top) & failed).sum())} failed"
        )
    lines += [
        "",
        "Drawn parameters of failed against stable runs: mean deviation of the failed runs "
        "from Table 1 and the standardised difference of the means d "
        "(|d| > 0.5: the parameter separates them):",
        "",
    ]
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
            parts.append(
                (
                    abs(d),
                    f"{k.split('.', 1)[1]} {100 * (a.mean() / nominal - 1):+.0f} % (d = {d:+.2f})",
                )
            )
        collapsed = sum("collapsed" in r["status"] for r in failed)
        lines.append(
            f"- {c}: {len(failed)} failed ({collapsed} chamber collapses, "
            f"{len(failed) - collapsed} divergences); strongest: "
            + "; ".join(t for _, t in sorted(parts, reverse=True)[:4])
        )
    return lines


def run_sweeps(spec_dir, workdir):
    """Run ``robustness_<controller>.toml`` of ``spec_dir`` into ``workdir/<controller>``."""
    from ..sweep.execute import run_sweep

    for c in CONTROLLERS:
        run_sweep(Path(spec_dir) / f"robustness_{c}.toml", Path(workdir) / c)


def analyse(workdir, figures):
    """Compare the sweeps' ``workdir/<controller>/runs.csv``; writes ``figures/sweep_robustness``
    .png and .md and returns the report's lines."""
    from ..sweep.spec import METRICS

    work = Path(workdir)
    rows = {c: read(work / c / "runs.csv") for c in CONTROLLERS}
    s = {c: summarise(rows[c]) for c in CONTROLLERS}
    params = [
        k for k in rows["tde"][0] if k.startswith("sea.") and k.split(".", 1)[1] not in METRICS
    ]
    for a, b in zip(rows["tde"], rows["eso"], strict=False):
        if any(a[k] != b[k] for k in params):
            raise ParameterError(
                f"the two sweeps in {workdir} did not draw the same plants (run {a['run']})"
            )
    v1 = np.array([static_front_volume(r, params) for r in rows["tde"]])
    Path(figures).mkdir(parents=True, exist_ok=True)
    figure(rows, s, Path(figures) / "sweep_robustness.png")
    lines = report(rows, s, v1, params)
    (Path(figures) / "sweep_robustness.md").write_text("\n".join(lines) + "\n")
    return lines
