"""Two-joint arm: coupled dynamics, per-unit forces, energy, decentralised TDE, per-joint CLI."""

import argparse
import math

import mujoco
import numpy as np
import pytest

from pneuseal_mj import build, cli, gas, run_options, runner
from pneuseal_mj.callback import PneumaticForces
from pneuseal_mj.errors import ChamberCollapseError, DivergenceError, PneusealError
from pneuseal_mj.model import PneumaticModel, model_path
from pneuseal_mj.results import load_npz
from pneuseal_mj.simulation import Settings

ARM_XML = model_path("arm2/arm2.xml")
EPS = np.finfo(float).eps


@pytest.fixture(scope="module")
def arm():
    return PneumaticModel.load(ARM_XML)


@pytest.fixture(scope="module")
def links():
    return build.read_parameters(model_path("arm2/arm2.toml"))[0]["link"]


def full_mass_matrix(m, d):
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return M


@pytest.mark.parametrize("elbow", [0.0, 1.0, -0.7])
def test_mass_matrix_couples_the_joints_as_a_planar_two_link_arm(arm, links, elbow):
    m, d = arm.model, arm.make_data()
    arm.set_state(d, theta=[0.4, elbow])
    mujoco.mj_forward(m, d)
    M = full_mass_matrix(m, d)
    s, e = (arm.unit(n) for n in ("shoulder", "elbow"))
    up, fo = links
    l1, m1, c1, I1 = up["length_m"], up["mass_kg"], up["com_m"], up["inertia_kgm2"]
    m2, c2, I2 = fo["mass_kg"], fo["com_m"], fo["inertia_kgm2"]
    # Textbook planar two-link inertia with relative angles; independent of MuJoCo's CRB.
    M22 = I2 + m2 * c2**2
    M12 = M22 + m2 * l1 * c2 * math.cos(elbow)
    M11 = I1 + m1 * c1**2 + I2 + m2 * (l1**2 + c2**2 + 2 * l1 * c2 * math.cos(elbow))
    np.testing.assert_allclose(
        [M[s.hinge_dof, s.hinge_dof], M[s.hinge_dof, e.hinge_dof], M[e.hinge_dof, e.hinge_dof]],
        [M11, M12, M22],
        rtol=1e-12,
    )
    assert abs(M12) > 0.1 * math.sqrt(M11 * M22)  # strongly coupled, not a rounding residue
    for u in arm.units:  # pistons: mass B, no inertial coupling
        row = M[u.slide_dof].copy()
        assert row[u.slide_dof] == 1.5
        row[u.slide_dof] = 0.0
        assert not row.any()


def test_gravity_couples_the_joints(arm, links):
    m, d = arm.model, arm.make_data()
    arm.set_state(d, theta=[0.0, 0.8])  # only the elbow is bent
    mujoco.mj_forward(m, d)
    s = arm.unit("shoulder")
    fo = links[1]
    # qfrc_bias at rest is the gravity torque: the shoulder feels the bent forearm's weight.
    expected = fo["mass_kg"] * 9.81 * fo["com_m"] * math.sin(0.8)
    assert d.qfrc_bias[s.hinge_dof] == pytest.approx(expected, rel=1e-12)


def test_each_unit_acts_only_on_its_own_slide_and_hinge(arm):
    m, d = arm.model, arm.make_data()
    arm.set_state(d, x=[0.01, -0.004], theta=[0.3, -0.2], qvel=np.array([0.1, -0.3, 0.02, 0.05]))
    d.time = 0.123
    own = {i: {u.slide_dof, u.hinge_dof} for i, u in enumerate(arm.units)}
    with PneumaticForces(arm) as forces:
        forces.prepare(d)
        mujoco.mj_forward(m, d)
        before = d.qfrc_passive.copy()
        for i, u in enumerate(arm.units):
            d.qpos[u.slide_qpos] += 1e-3
            mujoco.mj_forward(m, d)
            after = d.qfrc_passive.copy()
            d.qpos[u.slide_qpos] -= 1e-3
            others = [k for k in range(m.nv) if k not in own[i]]
            # Bitwise unchanged elsewhere: other units' terms are recomputed from identical inputs.
            assert np.array_equal(after[others], before[others])
            g = u.params.geometry()
            x, th = d.qpos[u.slide_qpos], d.qpos[u.hinge_qpos]
            f0, t0, _, _ = gas.coupling(x, th, *g, u.params.ambient_pressure_pa)
            f1, t1, _, _ = gas.coupling(x + 1e-3, th, *g, u.params.ambient_pressure_pa)
            # Same formula, compiled vs numpy: differences of O(100 N) values agree to round-off.
            scale = max(abs(f0), abs(t0), 1.0)
            assert after[u.slide_dof] - before[u.slide_dof] == pytest.approx(
                f1 - f0, abs=64 * EPS * scale
            )
            assert after[u.hinge_dof] - before[u.hinge_dof] == pytest.approx(
                t1 - t0, abs=64 * EPS * scale
            )
            assert abs(t1 - t0) > 1e-3 and abs(f1 - f0) > 1e-1
        forces.check(d)


def energy_drift(arm, h, seconds=1.0):
    """Max |E(t) - E(0)| [J] and |E| scale with actuation, friction and disturbances off."""
    m = arm.model
    saved = m.opt.timestep
    m.opt.timestep = h
    d = arm.make_data()
    arm.set_state(d, x=[0.01, -0.005], theta=[0.3, -0.4])
    for u, w in zip(arm.units, (1.0, -2.0), strict=False):
        d.qvel[u.hinge_dof] = w
    M = np.zeros((m.nv, m.nv))

    def energy():
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, M)
        terms = [0.5 * d.qvel @ M @ d.qvel, -np.sum(m.body_mass[:, None] * m.opt.gravity * d.xipos)]
        terms += [
            gas.potential_energy(
                d.qpos[u.slide_qpos],
                d.qpos[u.hinge_qpos],
                *u.params.geometry(),
                u.params.ambient_pressure_pa,
            )
            for u in arm.units
        ]
        return sum(terms), sum(abs(t) for t in terms)

    try:
        with PneumaticForces(arm, friction=False, disturbance=False) as forces:
            forces.prepare(d)
            e0, scale = energy()
            drift = 0.0
            swing = 0.0
            for _ in range(int(round(seconds / h / 100))):
                mujoco.mj_step(m, d, 100)
                e, _ = energy()
                drift = max(drift, abs(e - e0))
                swing = max(swing, abs(d.qpos[arm.units[1].hinge_qpos] + 0.4))
            forces.check(d)
    finally:
        m.opt.timestep = saved
    return drift, scale, swing


def test_coupled_arm_conserves_energy(arm):
    d1, scale, swing = energy_drift(arm, 1e-4)
    d2, _, _ = energy_drift(arm, 2e-4)
    assert swing > 0.3  # the arm really moves (elbow swings > 0.3 rad)
    # A wrong sign or a force on the wrong dof would change E by O(1) J; an RK4 error of the
    # right physics shrinks at least as h^4 (Richardson from the 2h run), plus the round-off of
    # summing energy terms of size `scale` (~4e3 J: gas potentials) a few times: 16 eps scale.
    assert d2 < 1e-8 * scale
    assert d1 <= 2 * d2 / 2**4 + 16 * EPS * scale


def input_matrix(arm):
    """d theta_i''''/dF_j at rest at theta = 0: M_arm^-1 diag(dtau/dx) / B (linearised)."""
    m, d = arm.model, arm.make_data()
    mujoco.mj_forward(m, d)
    M = full_mass_matrix(m, d)
    hd = [u.hinge_dof for u in arm.units]
    kc = np.array([gas.stiffness_cross(0.0, 0.0, *u.params.geometry()) for u in arm.units])
    B = np.array([M[u.slide_dof, u.slide_dof] for u in arm.units])
    return np.linalg.inv(M[np.ix_(hd, hd)]) * (kc / B)


def tde_mode(beta, beta_bar):
    """Largest |eigenvalue| of the decentralised TDE command recursion.

    F(k) = (I - Bbar^-1 beta) F(k-1) + ...
    """
    return np.abs(
        np.linalg.eigvals(np.eye(len(beta)) - np.diag(1.0 / np.asarray(beta_bar)) @ beta)
    ).max()


def test_decentralised_tde_tracks_with_per_joint_gains_and_fails_with_the_paper_gain(arm):
    beta = input_matrix(arm)
    assert tde_mode(beta, [250, 250]) > 1.0 > tde_mode(beta, [400, 800])
    # predicted unstable: the paper's beta_bar on both joints blows up within a fraction of a second
    with pytest.raises((DivergenceError, ChamberCollapseError)) as exc:
        runner.run(arm, controller_options={"beta_bar": 250.0}, settings=Settings(duration_s=0.5))
    assert exc.value.result.n_samples < 300
    r = runner.run(
        arm,
        controller_options=[{"beta_bar": 400.0}, {"beta_bar": 800.0}],
        settings=Settings(duration_s=2.5),
    )
    assert r.status == "completed"
    assert np.ptp(r.theta, axis=0).min() > 0.9  # both joints move (default Cosine swing 1 rad)
    # After the start-up transient (about 3 tau_c = 0.2 s, allow 1 s) each joint tracks within
    # 1 % of its 1 rad swing.
    assert max(m["max_abs_error_rad"] for m in r.metrics(settle_time_s=1.0)) < 0.01
    assert [c["beta_bar"] for c in r.settings["controllers"]] == [400.0, 800.0]


def test_cli_per_joint_references_and_options(tmp_path, capsys):
    out = tmp_path / "arm.npz"
    rc = cli.main(
        [
            "simulate",
            "--model",
            str(ARM_XML),
            "--duration",
            "0.3",
            "--quiet",
            "--reference",
            "cosine:0.2",
            "--reference",
            "constant:0.1",
            "--joint-option",
            "shoulder:beta_bar=400",
            "--joint-option",
            "1:beta-bar=800",
            "--out",
            str(out),
        ]
    )
    assert rc == 0, capsys.readouterr().err
    r = load_npz(out)
    assert [c["beta_bar"] for c in r["settings"]["controllers"]] == [400.0, 800.0]
    assert [ref["kind"] for ref in r["settings"]["references"]] == ["cosine", "constant"]
    assert r["theta_ref"][-1, 1] == 0.1


@pytest.mark.parametrize(
    "item, match",
    [
        ("wrist:beta_bar=1", "no unit 'wrist'"),
        ("5:beta_bar=1", "no unit '5'"),
        ("elbow-beta_bar=1", "expected UNIT:KEY=VALUE"),
        ("elbow:beta_bar=big", "'big' is not a number"),
    ],
)
def test_joint_option_errors(item, match):
    args = argparse.Namespace(joint_option=[item])
    with pytest.raises(PneusealError, match=match):
        run_options.joint_options(args, {}, ["shoulder", "elbow"])


def test_joint_options_override_the_all_unit_options():
    names = ["shoulder", "elbow"]
    args = argparse.Namespace(joint_option=["elbow:tau-c=0.05"])
    assert run_options.joint_options(args, {"tau_c": 0.1}, names) == [
        {"tau_c": 0.1},
        {"tau_c": 0.05},
    ]
    args.joint_option = None
    assert run_options.joint_options(args, {"tau_c": 0.1}, names) == {"tau_c": 0.1}


def test_model_recommended_controller_settings_apply_unless_overridden():
    from pneuseal_mj import runner
    from pneuseal_mj.model import PneumaticModel, model_path
    from pneuseal_mj.simulation import Settings

    arm = PneumaticModel.load(model_path("arm2/arm2.xml"))
    assert [u.controller_defaults for u in arm.units] == [{"beta_bar": 400.0}, {"beta_bar": 800.0}]
    s = Settings(duration_s=0.3)
    r = runner.run(arm, settings=s)
    assert [c["beta_bar"] for c in r.settings["controllers"]] == [400.0, 800.0]
    r = runner.run(arm, controller_options=[{}, {"beta_bar": 900.0}], settings=s)
    assert [c["beta_bar"] for c in r.settings["controllers"]] == [400.0, 900.0]
    # a controller that takes no beta_bar ignores the recommendation
    r = runner.run(arm, controller="open-loop", settings=s)
    assert r.status == "completed"


@pytest.mark.parametrize(
    "data,error", [("beta_bar=fast", "key=number"), ("beta_bra=400", "unknown controller setting")]
)
def test_bad_controller_recommendation_is_named(data, error):
    from pneuseal_mj import runner
    from pneuseal_mj.errors import ModelError, ParameterError
    from pneuseal_mj.model import PneumaticModel, model_path

    xml = (
        model_path()
        .read_text()
        .replace("<custom>", f'<custom><text name="pneuseal:sea:controller" data="{data}"/>')
    )
    with pytest.raises((ModelError, ParameterError), match=error):
        runner.run(PneumaticModel.from_xml_string(xml), settings=None)
