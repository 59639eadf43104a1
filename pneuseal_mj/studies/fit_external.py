"""`pneuseal fit` on models nobody here wrote, and why TDE diverged on a UR5e elbow with a 9x
unit (docs/MULTIJOINT.md, "Models nobody here wrote").

Fits a unit to the bundled single joint and to both joints of the two-joint arm, and, given
their stripped copies (``scripts/external_models.py``), to MyoSuite's elbow and to the UR5e's
elbow, the latter also on a slow reference and in the diverging scenario. Writes each fit's report
(``fit_<case>.fit.md/.csv``); ``study`` yields the report's lines as they are computed, which
``scripts/fit_external.py`` prints. ``joint_study`` fits several joints at once with the
controller chosen by the check: arm2 (against its hand-chosen settings), the UR5e elbow and,
given its stripped copy, three hinges of the Franka Panda.
"""

import tempfile
from pathlib import Path

import numpy as np

from .. import build, equilibrium, fit, runner
from ..errors import PneusealError, SimulationError
from ..linearize import closed_loop, linearize
from ..model import PneumaticModel, model_path
from ..simulation import Settings

TDE_ONLY = fit.FitOptions(controllers=("tde",))  # the one-joint table: TDE, as first fitted


def fit_case(label, model, joint, name, rng, outdir, reference=None, options=None):
    """(the case's table row, its FitResult or None if the fit was refused); TDE only unless
    ``options`` say otherwise (``joint_study`` lets the check choose)."""
    try:
        r = fit.fit(model, joint, name, rng, reference, options or TDE_ONLY)
    except PneusealError as exc:
        return f"| {label} | refused: {exc} |", None
    out, md, cv = fit.write(r, Path(outdir) / f"fit_{label}.xml")
    out.unlink()  # the model is reproducible from the command; the reports are kept
    c = r.check
    return (
        f"| {label} | {joint} | {r.range_rad[0]:g} to {r.range_rad[1]:g} | {r.size_factor:g} | "
        f"{r.beta_bar:g} | 1/{1 / r.tau_c_s:.3g} | {max(p.beta for p in r.points):.4g} | "
        f"{c['status']} | {c.get('rms_error_rad', float('nan')):.3g} | "
        f"{c.get('rms_force_n', float('nan')):.4g} |"
    ), r


def diverging_scenario(path):
    """The diverging UR5e: a 9x unit on the elbow, beta_bar 250 / 1000, from rest and from
    equilibrium; yields the lines of its tables."""
    spec = fit.load_spec(path)
    fit.prepare(spec, "elbow_joint", "elbow")
    _, pm = fit.with_unit(spec, "elbow_joint", "elbow", 9.0)
    yield (
        "\n| start | beta_bar | reference | outcome | at "
        "| beta/beta_bar along the run (max) | smallest chamber |"
    )
    yield "|---|---|---|---|---|---|---|"
    for init in ("rest", "equilibrium"):
        for bb in (250.0, 1000.0):
            for ref in ("constant:0", "cosine:0.15:3.14159"):
                try:
                    res = runner.run(
                        pm,
                        controller_options={"beta_bar": bb},
                        references=[ref],
                        settings=Settings(duration_s=2.0),
                        initial=init,
                    )
                    outcome, at = (
                        f"completed, RMS error {res.metrics(0.5)[0]['rms_error_rad']:.3g} rad",
                        "-",
                    )
                except SimulationError as exc:
                    res = exc.result
                    outcome, at = (
                        "diverged",
                        f"{res.n_samples * res.settings['control_period_s']:.3f} s",
                    )
                cs = fit.loop_controllers(
                    pm, [0], "tde", [{"beta_bar": bb}], res.settings["control_period_s"]
                )
                rows = fit.along_run(pm, 0, res, cs, every_s=0.05 if res.n_samples > 100 else 0.002)
                bmax = max(r[5] for r in rows) / bb if rows else float("nan")
                vmin = min(min(r[3], r[4]) for r in rows) if rows else float("nan")
                yield f"| {init} | {bb:g} | {ref} | {outcome} | {at} | {bmax:.3g} | {vmin:.2f} |"
    # the demand the cosine puts on the elbow, against what a 9x unit reaches
    ref = fit.from_spec("cosine:0.15:3.14159")
    pm1 = fit.with_unit(spec, "elbow_joint", "elbow", 1.0)[1]
    p1 = pm1.units[0].params
    worst = max(
        ((t, *ref.derivatives(t)[:3]) for t in np.linspace(0, 2, 81)), key=lambda r: abs(r[2])
    )
    t, th, thd, thdd = worst
    eq = equilibrium.solve(pm1, [th])
    tau = fit.demand(pm1, 0, th, thd, thdd, eq.qpos)
    x_lo, x_hi = fit.stroke(p1, th, 0.4)
    yield (
        f"\nat t = {t:.3g} s (theta {th:.3g} rad, {thd:.3g} rad/s): demand {tau:.4g} N m = "
        + fit.breakdown(pm1, [0], 0, [th], [thd], [thdd], eq.qpos, 0.0)[0]
        + f"; a 9x unit reaches {9 * fit.gas_torque(p1, x_lo, th):.4g} to "
        f"{9 * fit.gas_torque(p1, x_hi, th):.4g} N m "
        f"with both chambers >= 40 %"
    )
    # from rest: the first state is not an equilibrium; beta there
    plant = fit.linearize_at(pm, pm.model.qpos0.copy())
    eq0 = equilibrium.solve(pm, [0.0])
    yield (
        f"at rest (x = 0, theta = 0, every joint at 0, no force): beta = {plant.beta()[0]:.4g}; "
        f"static equilibrium at theta = 0: x = {eq0.x[0]:.4g} m, F = {eq0.force[0]:.4g} N, "
        f"beta = {fit.linearize_at(pm, eq0.qpos, ctrl=eq0.ctrl).beta()[0]:.4g}"
    )


def study(outdir, ur5e=None, myoelbow=None):
    """Every fit into ``outdir``; ``ur5e``, ``myoelbow``: the stripped models, or None to skip
    them. Yields the report's lines."""
    Path(outdir).mkdir(parents=True, exist_ok=True)
    yield (
        "| case | joint | range [rad] | size | beta_bar | tau_c [s] | max beta | check "
        "| RMS error [rad] | RMS F_m [N] |"
    )
    yield "|---|---|---|---|---|---|---|---|---|---|"
    yield fit_case("sea", model_path(), "link_hinge", "sea", (0.0, 1.0), outdir)[0]
    row, r = fit_case(
        "arm2_shoulder", model_path("arm2/arm2.xml"), "shoulder", "shoulder", (0.0, 1.0), outdir
    )
    yield row
    if r is not None:  # then the elbow, with the fitted shoulder in the loop
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "arm2_shoulder.xml"
            path.write_text(build.to_xml(r.spec))
            yield fit_case("arm2_elbow", path, "elbow", "elbow", (0.0, 1.0), outdir)[0]
    if myoelbow:
        yield fit_case("myoelbow", myoelbow, "r_elbow_flex", "elbow", None, outdir)[0]
    if ur5e:
        yield fit_case("ur5e_elbow", ur5e, "elbow_joint", "elbow", (0.0, 0.3), outdir)[0]
        yield fit_case(
            "ur5e_elbow_slow",
            ur5e,
            "elbow_joint",
            "elbow",
            (0.0, 0.3),
            outdir,
            "cosine:0.15:0.314159",
            fit.FitOptions(check_duration_s=20.0, controllers=("tde",)),
        )[0]
        yield from diverging_scenario(ur5e)


def _rho_at(pm, angles, dt):
    """Spectral radius of a model's coupled loop at the static equilibrium at ``angles``, each
    unit under the controller its text recommends (else TDE) with its settings."""
    cs = [
        runner.make_controller(
            u.controller_name or "tde",
            dt,
            runner.with_model_defaults(u, u.controller_name or "tde", {}),
        )
        for u in pm.units
    ]
    return closed_loop(linearize(pm, angles), cs, dt).spectral_radius


def joint_case(label, model, joints, ranges, outdir, references=None, options=None):
    """(the case's table rows, its ArmFit or None if refused): every joint fitted together."""
    try:
        r = fit.fit_joints(model, joints, None, ranges, references, options)
    except PneusealError as exc:
        return [f"| {label} | refused: {exc} |"], None
    out, _, _ = fit.write(r, Path(outdir) / f"fit_{label}.xml")
    out.unlink()  # the model is reproducible from the command; the reports are kept
    rows = []
    for j in r.joints:
        c = j.check
        rows.append(
            f"| {label} | {j.joint} | {j.range_rad[0]:g} to {j.range_rad[1]:g} | "
            f"{j.size_factor:g} | "
            f"{j.controller} | {j.beta_bar:g} | 1/{1 / j.tau_c_s:.3g} | {c['status']} | "
            f"{c.get('rms_error_rad', float('nan')):.3g} |"
        )
    return rows, r


def candidates_table(r):
    """Every candidate's numbers of a fit."""
    yield "| controller | beta_bar | tau_c [s] | check | RMS error per joint [rad] |"
    yield "|---|---|---|---|---|"
    for c in r.candidates:
        bb = " / ".join(f"{b:g}" for b in c.beta_bars) if c.beta_bars else "-"
        errs = " / ".join(f"{e:.3g}" for e in c.rms_error_rad) if c.rms_error_rad else "-"
        status = c.status if len(c.status) < 60 else c.status[:57] + "..."
        tc = f"1/{1 / c.tau_c_s:.3g}" if c.tau_c_s == c.tau_c_s else "-"
        yield (
            f"| {c.name}{' (chosen)' if c.name == r.controller else ''} | {bb} | {tc} | "
            f"{status} | {errs} |"
        )


def arm2_against_hand_chosen(r, duration_s=6.0):
    """arm2 fitted jointly (``r``) against its hand-chosen settings: RMS per joint on the default
    cosine (both joints moving, from the equilibrium, after 2 s) and the loop's spectral radius
    at the static equilibrium with the shoulder at 1 rad."""
    dt = Settings().control_period_s
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "arm2_joint.xml"
        path.write_text(build.to_xml(r.spec))
        fitted = PneumaticModel.load(path)
    hand = PneumaticModel.load(model_path("arm2/arm2.xml"))
    yield (
        "| settings | controller | beta_bar | RMS error shoulder [rad] | RMS error elbow [rad] "
        "| spectral radius, shoulder at 1 rad |"
    )
    yield "|---|---|---|---|---|---|"
    for label, pm, ctl in (
        ("hand-chosen (9x / 2x)", hand, None),
        ("fitted jointly", fitted, None),
        ("fitted jointly, TDE", fitted, "tde"),
    ):
        if ctl == "tde" and r.controller == "tde":
            continue
        st = Settings(duration_s=duration_s)
        if ctl == "tde":
            tde = next(c for c in r.candidates if c.name == "tde")
            if not tde.settings:
                continue
            opts, names = tde.settings, "tde"
        else:
            opts, names = None, None
        try:
            res = runner.run(
                pm, controller=names, controller_options=opts, settings=st, initial="equilibrium"
            )
            met = res.metrics()
            errs = f"{met[0]['rms_error_rad']:.3g} | {met[1]['rms_error_rad']:.3g}"
        except SimulationError as exc:
            errs = f"stopped: {exc} | -"
        used = [o["beta_bar"] for o in (opts or [u.controller_defaults for u in pm.units])]
        kind = ctl or ", ".join(dict.fromkeys(u.controller_name or "tde" for u in pm.units))
        if ctl == "tde":
            rho = closed_loop(
                linearize(pm, [1.0, 0.0]), [runner.make_controller("tde", dt, o) for o in opts], dt
            ).spectral_radius
        else:
            rho = _rho_at(pm, [1.0, 0.0], dt)
        yield f"| {label} | {kind} | {' / '.join(f'{b:g}' for b in used)} | {errs} | {rho:.4f} |"


def joint_study(outdir, ur5e=None, panda=None):
    """The fits of several joints at once and of the controller chosen by the check; yields the
    report's lines. ``ur5e``: the stripped UR5e (elbow servo removed); ``panda``: the stripped
    Panda (servos of joint2, joint4, joint6 removed); None skips them."""
    Path(outdir).mkdir(parents=True, exist_ok=True)
    head = (
        "| case | joint | range [rad] | size | controller | beta_bar | tau_c [s] | check "
        "| RMS error [rad] |\n"
        "|---|---|---|---|---|---|---|---|---|"
    )
    yield head
    rows, arm2 = joint_case(
        "arm2_joint",
        model_path("arm2/arm2.xml"),
        ["shoulder", "elbow"],
        [(0.0, 1.0), (0.0, 1.0)],
        outdir,
    )
    yield from rows
    fits = [("arm2_joint", arm2)]
    if ur5e:
        rows, r = joint_case("ur5e_elbow_choice", ur5e, ["elbow_joint"], [(0.0, 0.6)], outdir)
        yield from rows
        fits.append(("ur5e_elbow_choice", r))
    if panda:
        rows, r = joint_case(
            "panda_3",
            panda,
            ["joint2", "joint4", "joint6"],
            [(0.0, 0.5), (-2.0, -1.5), (1.2, 1.7)],
            outdir,
        )
        yield from rows
        fits.append(("panda_3", r))
    for label, r in fits:
        if r is not None:
            yield f"\nCandidates, {label}:\n"
            yield from candidates_table(r)
            if len(r.joints) > 1:
                worst = max(r.coupling, key=lambda c: c["recursion_radius"])
                cross = max(c["cross_gain"] for c in r.coupling)
                yield (
                    f"\nCoupling, {label}: largest cross-gain |beta_ij/beta_ii| {cross:.3g}; "
                    f"TDE command recursion radius up to {worst['recursion_radius']:.3g} where the "
                    f"decentralised prediction is {worst['decentralised_radius']:.3g} "
                    f"({worst['kind']}, angles "
                    + ", ".join(f"{a:.3g}" for a in worst["angles"])
                    + " rad)"
                )
    if arm2 is not None:
        yield (
            "\narm2, fitted jointly against the hand-chosen settings (6 s, both joints on the "
            "default cosine, from the equilibrium):\n"
        )
        yield from arm2_against_hand_chosen(arm2)
