"""`pneuseal fit` on models nobody here wrote, and why the issue's UR5e elbow diverged
(docs/MULTIJOINT.md, "Models nobody here wrote").

Fits a unit to the bundled single joint and to both joints of the two-joint arm, and, given
their stripped copies (``scripts/external_models.py``), to MyoSuite's elbow and to the UR5e's
elbow, the latter also on a slow reference and in the issue's scenario. Writes each fit's report
(``fit_<case>.fit.md/.csv``); ``study`` yields the report's lines as they are computed, which
``scripts/fit_external.py`` prints.
"""

import tempfile
from pathlib import Path

import numpy as np

from .. import build, equilibrium, fit, runner
from ..errors import PneusealError, SimulationError
from ..model import model_path
from ..simulation import Settings


def fit_case(label, model, joint, name, rng, outdir, reference=None, options=None):
    """(the case's table row, its FitResult or None if the fit was refused)."""
    try:
        r = fit.fit(model, joint, name, rng, reference, options)
    except PneusealError as exc:
        return f"| {label} | refused: {exc} |", None
    out, md, cv = fit.write(r, Path(outdir) / f"fit_{label}.xml")
    out.unlink()   # the model is reproducible from the command; the reports are kept
    c = r.check
    return (f"| {label} | {joint} | {r.range_rad[0]:g} to {r.range_rad[1]:g} | {r.size_factor:g} | "
            f"{r.beta_bar:g} | 1/{1 / r.tau_c_s:.3g} | {max(p.beta for p in r.points):.4g} | "
            f"{c['status']} | {c.get('rms_error_rad', float('nan')):.3g} | {c.get('rms_force_n', float('nan')):.4g} |"), r


def issue_scenario(path):
    """The issue's UR5e: a 9x unit on the elbow, beta_bar 250 / 1000, from rest and from
    equilibrium; yields the lines of its tables."""
    spec = fit.load_spec(path)
    fit.prepare(spec, "elbow_joint", "elbow")
    _, pm = fit.with_unit(spec, "elbow_joint", "elbow", 9.0)
    yield "\n| start | beta_bar | reference | outcome | at | beta/beta_bar along the run (max) | smallest chamber |"
    yield "|---|---|---|---|---|---|---|"
    for init in ("rest", "equilibrium"):
        for bb in (250.0, 1000.0):
            for ref in ("constant:0", "cosine:0.15:3.14159"):
                try:
                    res = runner.run(pm, controller_options={"beta_bar": bb}, references=[ref],
                                     settings=Settings(duration_s=2.0), initial=init)
                    outcome, at = f"completed, RMS error {res.metrics(0.5)[0]['rms_error_rad']:.3g} rad", "-"
                except SimulationError as exc:
                    res = exc.result
                    outcome, at = "diverged", f"{res.n_samples * res.settings['control_period_s']:.3f} s"
                cs = fit.loop_controllers(pm, [0], "tde", [{"beta_bar": bb}], res.settings["control_period_s"])
                rows = fit.along_run(pm, 0, res, cs, every_s=0.05 if res.n_samples > 100 else 0.002)
                bmax = max(r[5] for r in rows) / bb if rows else float("nan")
                vmin = min(min(r[3], r[4]) for r in rows) if rows else float("nan")
                yield f"| {init} | {bb:g} | {ref} | {outcome} | {at} | {bmax:.3g} | {vmin:.2f} |"
    # the demand the cosine puts on the elbow, against what a 9x unit reaches
    ref = fit.from_spec("cosine:0.15:3.14159")
    pm1 = fit.with_unit(spec, "elbow_joint", "elbow", 1.0)[1]
    p1 = pm1.units[0].params
    worst = max(((t, *ref.derivatives(t)[:3]) for t in np.linspace(0, 2, 81)), key=lambda r: abs(r[2]))
    t, th, thd, thdd = worst
    eq = equilibrium.solve(pm1, [th])
    tau = fit.demand(pm1, 0, th, thd, thdd, eq.qpos)
    x_lo, x_hi = fit.stroke(p1, th, 0.4)
    yield (f"\nat t = {t:.3g} s (theta {th:.3g} rad, {thd:.3g} rad/s): demand {tau:.4g} N m = "
           + fit.breakdown(pm1, [0], 0, [th], [thd], [thdd], eq.qpos, 0.0)[0]
           + f"; a 9x unit reaches {9 * fit.gas_torque(p1, x_lo, th):.4g} to {9 * fit.gas_torque(p1, x_hi, th):.4g} N m "
           f"with both chambers >= 40 %")
    # from rest: the first state is not an equilibrium; beta there
    plant = fit.linearize_at(pm, pm.model.qpos0.copy())
    eq0 = equilibrium.solve(pm, [0.0])
    yield (f"at rest (x = 0, theta = 0, every joint at 0, no force): beta = {plant.beta()[0]:.4g}; "
           f"static equilibrium at theta = 0: x = {eq0.x[0]:.4g} m, F = {eq0.force[0]:.4g} N, "
           f"beta = {fit.linearize_at(pm, eq0.qpos, ctrl=eq0.ctrl).beta()[0]:.4g}")


def study(outdir, ur5e=None, myoelbow=None):
    """Every fit into ``outdir``; ``ur5e``, ``myoelbow``: the stripped models, or None to skip
    them. Yields the report's lines."""
    Path(outdir).mkdir(parents=True, exist_ok=True)
    yield "| case | joint | range [rad] | size | beta_bar | tau_c [s] | max beta | check | RMS error [rad] | RMS F_m [N] |"
    yield "|---|---|---|---|---|---|---|---|---|---|"
    yield fit_case("sea", model_path(), "link_hinge", "sea", (0.0, 1.0), outdir)[0]
    row, r = fit_case("arm2_shoulder", model_path("arm2/arm2.xml"), "shoulder", "shoulder", (0.0, 1.0), outdir)
    yield row
    if r is not None:   # then the elbow, with the fitted shoulder in the loop
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "arm2_shoulder.xml"
            path.write_text(build.to_xml(r.spec))
            yield fit_case("arm2_elbow", path, "elbow", "elbow", (0.0, 1.0), outdir)[0]
    if myoelbow:
        yield fit_case("myoelbow", myoelbow, "r_elbow_flex", "elbow", None, outdir)[0]
    if ur5e:
        yield fit_case("ur5e_elbow", ur5e, "elbow_joint", "elbow", (0.0, 0.3), outdir)[0]
        yield fit_case("ur5e_elbow_slow", ur5e, "elbow_joint", "elbow", (0.0, 0.3), outdir,
                       "cosine:0.15:0.314159", fit.FitOptions(check_duration_s=20.0))[0]
        yield from issue_scenario(ur5e)
