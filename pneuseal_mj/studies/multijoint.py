"""Decentralised TDE on the two-joint arm (models/arm2) against the same controllers on single
joints (docs/MULTIJOINT.md).

Runs (10 s each, friction and both disturbances on every joint, no sensor noise):
  * the paper's single joint (models/pneumatic_sea),
  * each arm joint alone: the shoulder driving the straight arm as one rigid link, and the
    elbow driving the forearm with the upper arm held still (same units, same gains),
  * the coupled arm with both joints moving, and with the other joint told to hold 0,
for TDE and TDE with learning. Also the linear analysis at theta = 0: the coupled input matrix
d theta_i''''/dF_j and the closed-loop spectral radius for a few beta_bar choices.

``pneuseal reproduce multijoint`` writes the report (``multijoint.md``: the tables of
docs/MULTIJOINT.md) and ``multijoint.png``; ``python scripts/multijoint_study.py`` prints the
report and writes the figure. The runs are simulated one after the other in this process (their
models are built in memory), not in the studies' process pool.
"""

import os
from pathlib import Path

import numpy as np

from .. import build, linearize, runner
from ..errors import SimulationError
from ..model import PneumaticModel, model_path
from ..simulation import Settings
from ..trajectories import Constant, Cosine
from .plots import pyplot
from .runs import DURATION_S

ARM_TOML = "arm2/arm2.toml"
ARM_XML = "arm2/arm2.xml"
CONTROLLERS = {"tde": {}, "tde-learning": {"gamma": 0.1}}
PAPER_RATIO = 152.0 / 250.0  # beta / beta_bar of the paper's single joint


def runs():
    return []


def write(results, outdir, duration_s):
    lines, series, joints = study(duration_s)
    report = os.path.join(outdir, "multijoint.md")
    with open(report, "w") as f:
        f.write("\n".join(lines) + "\n")
    return [report, figure(series, joints, os.path.join(outdir, "multijoint.png"))]


def recommended_beta_bar(arm):
    """{joint: beta_bar} as the model recommends it per joint (arm2.toml [link.controller])."""
    return {u.name: u.controller_defaults["beta_bar"] for u in arm.units}


def lumped(links):
    """One rigid link equivalent to a straight serial group of links.

    Returns (mass, com, inertia about com).
    """
    mass = sum(lk["mass_kg"] for lk in links)
    starts = np.cumsum([0.0] + [lk["length_m"] for lk in links[:-1]])
    coms = [s + lk["com_m"] for s, lk in zip(starts, links, strict=False)]
    com = sum(lk["mass_kg"] * c for lk, c in zip(links, coms, strict=False)) / mass
    inertia = sum(
        lk["inertia_kgm2"] + lk["mass_kg"] * (c - com) ** 2
        for lk, c in zip(links, coms, strict=False)
    )
    return mass, com, inertia


def single_joint_models():
    """{joint: PneumaticModel} of each arm joint alone (the other joint rigid)."""
    table, _ = build.read_parameters(model_path(ARM_TOML))
    links = table["link"]
    mass, com, inertia = lumped(links)
    shoulder = dict(
        table,
        name="arm2_shoulder_alone",
        link=[
            dict(
                links[0],
                length_m=sum(lk["length_m"] for lk in links),
                mass_kg=mass,
                com_m=com,
                inertia_kgm2=inertia,
            )
        ],
    )
    elbow = dict(table, name="arm2_elbow_alone", link=[links[1]])
    return {
        "shoulder": PneumaticModel(build.planar_chain(shoulder).compile(), "shoulder alone"),
        "elbow": PneumaticModel(build.planar_chain(elbow).compile(), "elbow alone"),
    }


def options(name, joints, beta_bar):
    return [dict(CONTROLLERS[name], beta_bar=beta_bar[j]) for j in joints]


def run(model, name, opts, refs, duration):
    try:
        return runner.run(
            model,
            controller=name,
            controller_options=opts,
            references=refs,
            settings=Settings(duration_s=duration),
        )
    except SimulationError as exc:
        return exc.result


def linear_analysis(arm, beta_bar):
    """Input matrix at theta = 0 and closed-loop spectral radii for beta_bar choices."""
    plant = linearize.linearize(arm)
    beta = plant.input_matrix()  # d theta_i''''/dF_j [rad/s^4/N]
    rows = []
    for bb in (
        (250.0, 250.0),
        (500.0, 500.0),
        (beta_bar["shoulder"], beta_bar["elbow"]),
        (300.0, 600.0),
    ):
        cs = [
            runner.make_controller("tde", Settings().control_period_s, {"beta_bar": b}) for b in bb
        ]
        loop = linearize.closed_loop(plant, cs, Settings().control_period_s)
        tde_modes = np.linalg.eigvals(np.eye(2) - np.diag(1 / np.array(bb)) @ beta)
        rows.append((bb, loop.spectral_radius, np.abs(tde_modes).max()))
    return beta, rows


def frozen_tde_radius(arm, result, beta_bar, every=10):
    """max |eig(I - diag(1/beta_bar) beta(q, x))| along a run, and the fraction of samples above 1.

    beta(q, x) = M_arm(q)^-1 diag(dtau_i/dx_i) / B is the input matrix frozen at each recorded
    state: the decentralised TDE command recursion is stable only while this stays below 1.
    """
    import mujoco

    from .. import gas

    m, d = arm.model, arm.make_data()
    M = np.zeros((m.nv, m.nv))
    hd = [u.hinge_dof for u in arm.units]
    B = np.array([m.body_mass[m.jnt_bodyid[m.dof_jntid[u.slide_dof]]] for u in arm.units])
    rho = []
    for k in range(0, result.n_samples, every):
        arm.set_state(d, x=result.x[k], theta=result.theta[k])
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, M)
        kc = np.array(
            [
                gas.stiffness_cross(result.x[k, i], result.theta[k, i], *u.params.geometry())
                for i, u in enumerate(arm.units)
            ]
        )
        beta = np.linalg.inv(M[np.ix_(hd, hd)]) * (kc / B)
        rho.append(
            np.abs(
                np.linalg.eigvals(np.eye(len(hd)) - np.diag(1 / np.asarray(beta_bar)) @ beta)
            ).max()
        )
    rho = np.array(rho)
    return float(rho.max()), float((rho > 1).mean())


def study(duration_s=DURATION_S):
    """Every run and the linear analysis: (report lines, {case: SimulationResult}, joint names)."""
    arm = PneumaticModel.load(model_path(ARM_XML))
    beta_bar = recommended_beta_bar(arm)
    joints = arm.unit_names
    alone = single_joint_models()
    cos = Cosine()
    table, series = [], {}
    for name in CONTROLLERS:
        sea = run(None, name, [dict(CONTROLLERS[name])], [cos], duration_s)
        table.append((name, "single joint (paper)", "sea", sea.metrics()[0], sea.status))
        series[(name, "sea")] = sea
        for j in joints:
            r = run(alone[j], name, options(name, [j], beta_bar), [cos], duration_s)
            table.append((name, f"{j} alone, same beta_bar", j, r.metrics()[0], r.status))
            series[(name, j, "alone")] = r
            # The paper's ratio beta / beta_bar = 152 / 250, which the coupled arm cannot use.
            bb = float(linearize.linearize(alone[j]).beta()[0]) / PAPER_RATIO
            r = run(alone[j], name, [dict(CONTROLLERS[name], beta_bar=bb)], [cos], duration_s)
            table.append((name, f"{j} alone, beta_bar = {bb:.0f}", j, r.metrics()[0], r.status))
            series[(name, j, "alone-paper-ratio")] = r
        r = run(arm, name, options(name, joints, beta_bar), [cos, cos], duration_s)
        for i, j in enumerate(joints):
            table.append((name, "arm2, both moving", j, r.metrics()[i], r.status))
        series[(name, "both")] = r
        for i, j in enumerate(joints):
            refs = [cos if k == i else Constant(0.0) for k in range(len(joints))]
            r = run(arm, name, options(name, joints, beta_bar), refs, duration_s)
            table.append((name, "arm2, other joint holds 0", j, r.metrics()[i], r.status))
            series[(name, j, "other-still")] = r

    lines = [
        "| controller | case | joint | RMS error [rad] | max abs error [rad] | RMS F_m [N] "
        "| max abs F_m [N] | status |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, case, j, m, status in table:
        lines.append(
            f"| {name} | {case} | {j} | {m['rms_error_rad']:.2e} | {m['max_abs_error_rad']:.2e} | "
            f"{m['rms_force_n']:.0f} | {m['max_abs_force_n']:.0f} | {status} |"
        )
    lines.append("")
    for name in CONTROLLERS:
        both = series[(name, "both")].metrics()
        for i, j in enumerate(joints):
            solo = series[(name, j, "alone")].metrics()[0]["rms_error_rad"]
            best = series[(name, j, "alone-paper-ratio")].metrics()[0]["rms_error_rad"]
            lines.append(
                f"{name}: {j} RMS error coupled / alone (same beta_bar) = "
                f"{both[i]['rms_error_rad'] / solo:.2f}, "
                f"coupled / alone (paper ratio) = {both[i]['rms_error_rad'] / best:.2f}"
            )
    beta, rows = linear_analysis(arm, beta_bar)
    lines.append(
        "\ninput matrix d theta_i''''/dF_j at theta = 0 [rad/s^4/N] (rows: "
        + ", ".join(joints)
        + ")"
    )
    lines.append(np.array2string(beta, precision=1))
    lines.append(
        "| beta_bar (shoulder, elbow) | closed-loop spectral radius "
        "| max abs eig(I - diag(1/beta_bar) beta) |"
    )
    lines.append("|---|---|---|")
    for bb, rho, tde in rows:
        lines.append(f"| {bb[0]:.0f}, {bb[1]:.0f} | {rho:.4f} | {tde:.3f} |")
    lines.append("\nfrozen-state TDE recursion along the coupled TDE runs:")
    for bb in ((beta_bar["shoulder"], beta_bar["elbow"]), (300.0, 600.0)):
        r = run(arm, "tde", [{"beta_bar": b} for b in bb], [cos, cos], duration_s)
        rho, frac = frozen_tde_radius(arm, r, bb)
        lines.append(
            f"  beta_bar {bb}: max radius {rho:.3f}, fraction of samples > 1: {frac:.2f}, "
            f"{r.n_samples} samples, status: {r.status}"
        )
    return lines, series, joints


def figure(series, joints, path):
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(9, 5.5), sharex=True)
    for col, name in enumerate(CONTROLLERS):
        both = series[(name, "both")]
        sea = series[(name, "sea")]
        for row, j in enumerate(joints):
            ax = axes[row, col]
            alone = series[(name, j, "alone")]
            best = series[(name, j, "alone-paper-ratio")]
            ax.plot(sea.t, 1e3 * sea.error[:, 0], color="0.6", lw=0.8, label="paper single joint")
            ax.plot(best.t, 1e3 * best.error[:, 0], lw=0.8, label=f"{j} alone, paper beta/beta_bar")
            ax.plot(alone.t, 1e3 * alone.error[:, 0], lw=0.8, label=f"{j} alone, same beta_bar")
            ax.plot(both.t, 1e3 * both.error[:, row], lw=0.8, label="arm2, both moving")
            ax.set_ylim(-15, 15)
            ax.set_title(f"{name}: {j}", fontsize=9)
            ax.set_ylabel("error [mrad]")
            ax.grid(alpha=0.3)
            if row == 1:
                ax.set_xlabel("t [s]")
            if row == 0:
                ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
