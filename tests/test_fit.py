"""`pneuseal fit`, static equilibria and the start at equilibrium."""

import math

import numpy as np
import pytest

from pneuseal_mj import cli, equilibrium, fit, runner
from pneuseal_mj import controllers as ctl
from pneuseal_mj.errors import FitError
from pneuseal_mj.linearize import closed_loop, linearize
from pneuseal_mj.model import PneumaticModel, model_path
from pneuseal_mj.simulation import Settings

DT = Settings().control_period_s  # the loop's sample period: controllers are given it

# Fewer operating points and a shorter check than the CLI's defaults keep the tests fast; the
# conditions are the same. TDE is the only candidate here (the TDE-specific assertions below);
# the choice among candidates is tested in tests/test_fit_joints.py.
# schedule=False: these assertions are about constant gains (the schedule's are in
# tests/test_scheduled_gain.py)
FAST = dict(
    static_points=5,
    reference_points=16,
    check_duration_s=2.0,
    controllers=("tde",),
    schedule=False,
)

# A user's model: a forearm (1.5 kg, COM 0.15 m) on a shoulder held by a position servo, so the
# elbow's static load and the shoulder's sag depend on each other through gravity and inertia.
ARM = """
<mujoco model="servo_arm">
  <compiler angle="radian"/>
  <worldbody>
    <body name="upper" pos="0 0 1">
      <joint name="shoulder" type="hinge" axis="0 1 0" damping="5" armature="0.02"/>
      <inertial pos="0 0 -0.15" mass="2.0" diaginertia="0.02 0.02 0.004"/>
      <body name="fore" pos="0 0 -0.3">
        <joint name="elbow" type="hinge" axis="0 1 0" range="0 1.2" damping="{damping}"/>
        <inertial pos="0 0 -0.15" mass="1.5" diaginertia="0.012 0.012 0.002"/>
      </body>
    </body>
    <body name="slider" pos="1 0 1">
      <joint name="rail" type="slide" axis="1 0 0" damping="{rail_damping}"/>
      <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
    </body>
  </worldbody>
  <actuator>
    <position name="shoulder_servo" joint="shoulder" kp="400"/>
    <position name="rail_servo" joint="rail" kp="100"/>
    <position name="elbow_servo" joint="elbow" kp="50"/>
  </actuator>
</mujoco>
"""


@pytest.fixture
def arm(tmp_path):
    path = tmp_path / "servo_arm.xml"
    path.write_text(ARM.format(damping=0.1, rail_damping=20.0))
    return path


@pytest.fixture(scope="module")
def sea_fit():
    """The bundled joint refitted over 0..1 rad (the paper's default reference)."""
    return fit.fit(model_path(), "link_hinge", "sea", (0.0, 1.0), options=fit.FitOptions(**FAST))


def test_fit_of_the_paper_joint_gives_1_1_x_table1_and_beta_bar_290(sea_fit):
    r = sea_fit
    # The reference loads the joint like the paper's own: 1.68 N m of gravity at 1 rad plus D1
    # (0.61 N m), 25 % margin, chambers >= 40 %: Table 1's unit, 10 % larger (measured 1.1;
    # the factor is rounded up to two digits, so one rounding step of the need is 1.0 .. 1.1).
    assert r.size_factor == pytest.approx(1.1)
    # beta grows to ~355 at 1 rad; the 1.5 gain margin keeps beta/beta_bar below 2/1.5 there.
    # Measured 290 (rounded up to two digits): one rounding step either side, 280 .. 300.
    assert r.beta_bar in (280.0, 290.0, 300.0)
    assert r.tau_c_s == pytest.approx(1 / 15)
    assert r.check["status"] == "completed"
    assert max(p.beta for p in r.points) / r.beta_bar < 2 / r.options.gain_margin + 0.05
    assert all(p.spectral_radius < math.exp(-r.options.min_decay_rate_1_s * 1e-3) for p in r.points)
    assert min(p.v1_ratio for p in r.points) >= r.options.volume_floor - 1e-9
    assert "replaced the model's unit 'sea'" in r.notes[0]


def test_fit_then_simulate_runs_with_the_predicted_stability(sea_fit, tmp_path):
    out, md, cv = fit.write(sea_fit, tmp_path / "fitted.xml")
    assert "spectral_radius" in cv.read_text().splitlines()[0] and "| static |" in md.read_text()
    pm = PneumaticModel.load(out)
    assert pm.units[0].controller_defaults == {
        "beta_bar": sea_fit.beta_bar,
        "tau_c": sea_fit.tau_c_s,
    }
    settings = Settings(duration_s=2.0, settle_time_s=1.0)
    res = runner.run(
        pm, references=["cosine:0.5:3.14159"], settings=settings, initial="equilibrium"
    )
    assert res.status == "completed"
    assert res.metrics()[0]["rms_error_rad"] < 2e-3
    # The other side of the prediction: below beta_max / 2 the TDE recursion has no margin left
    # at the loaded end of the range; the linear loop there is unstable and so is the run.
    beta_max = max(p.beta for p in sea_fit.points)
    low = beta_max / 2.4
    plant = linearize(pm, [1.0])
    assert closed_loop(plant, ctl.TDE(DT, beta_bar=low), 1e-3).spectral_radius > 1
    with pytest.raises(Exception) as exc:
        runner.run(
            pm,
            controller_options={"beta_bar": low},
            references=["cosine:0.5:3.14159"],
            settings=settings,
            initial="equilibrium",
        )
    assert "diverged" in str(exc.value) or "collapsed" in str(exc.value)


def test_fit_on_a_servo_held_arm(arm):
    r = fit.fit(arm, "elbow", "elbow", options=fit.FitOptions(**FAST))
    assert r.range_rad == (0.0, 1.2)
    assert any("removed actuator 'elbow_servo'" in n for n in r.notes)
    assert r.check["status"] == "completed"
    # forearm gravity 1.5 * 9.81 * 0.15 sin(1.2) = 2.06 N m at the top of the range
    static_top = [p for p in r.points if p.kind == "static"][-1]
    assert static_top.torque_nm == pytest.approx(1.5 * 9.81 * 0.15 * math.sin(1.2), rel=0.05)


def test_equilibrium_holds_the_other_joints_where_their_servos_do(arm):
    import mujoco

    spec = fit.load_spec(arm)
    fit.prepare(spec, "elbow", "elbow")
    _, pm = fit.with_unit(spec, "elbow", "elbow", 2.0)
    eq = equilibrium.solve(pm, [0.8])
    assert eq.residual < 1e-9
    m = pm.model
    jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "shoulder")
    d = mujoco.MjData(m)
    d.qpos[:] = eq.qpos
    mujoco.mj_forward(m, d)
    # at rest the servo (kp = 400, target 0) alone balances the arm's gravity on the shoulder:
    # kp (0 - q) = qfrc_bias, so it sags by qfrc_bias / kp
    q = eq.qpos[m.jnt_qposadr[jid]]
    assert abs(q) > 1e-3
    assert q == pytest.approx(-d.qfrc_bias[m.jnt_dofadr[jid]] / 400.0, rel=1e-6)


def test_unmeetable_range_is_refused_naming_the_condition(tmp_path, capsys):
    heavy = tmp_path / "heavy.xml"
    heavy.write_text(
        ARM.format(damping=500.0, rail_damping=20.0)
    )  # 500 N m s/rad: ~800 N m at 1.9 rad/s
    out = tmp_path / "o.xml"
    rc = cli.main(["fit", str(heavy), "--joint", "elbow", "--name", "e", "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and not out.exists()
    assert err.count("\n") == 1 and "fit: size:" in err and "limit 100x" in err


def test_static_load_beyond_any_size_is_a_size_refusal(tmp_path):
    heavy = tmp_path / "heavy.xml"  # a 300 kg forearm: ~440 N m of gravity at 1.2 rad
    heavy.write_text(ARM.format(damping=0.1, rail_damping=20.0).replace('mass="1.5"', 'mass="300"'))
    with pytest.raises(FitError) as exc:
        fit.fit(heavy, "elbow", "elbow", options=fit.FitOptions(**FAST))
    assert exc.value.condition == "size" and "static +" in str(exc.value)


def test_gain_that_cannot_be_met_is_refused(arm):
    opts = fit.FitOptions(**{**FAST, "min_decay_rate_1_s": 200.0, "tau_c_candidates_s": (1 / 15,)})
    with pytest.raises(FitError) as exc:
        fit.fit(arm, "elbow", "elbow", options=opts)
    assert (
        exc.value.condition == "gain"
        and "slowest mode" in str(exc.value)
        and "short by" in str(exc.value)
    )


def test_a_joint_nothing_damps_is_named(tmp_path):
    path = tmp_path / "undamped.xml"
    path.write_text(ARM.format(damping=0.1, rail_damping=0.0))  # the rail servo rings forever
    with pytest.raises(FitError) as exc:
        fit.fit(
            path,
            "elbow",
            "elbow",
            options=fit.FitOptions(**{**FAST, "tau_c_candidates_s": (1 / 15,)}),
        )
    assert exc.value.condition == "gain" and "mostly joint 'rail'" in str(exc.value)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--joint", "rail"], "is a slide joint, not a hinge"),
        (["--joint", "nope"], "no joint named 'nope'"),
        (
            ["--joint", "elbow", "--range", "-0.5", "1"],
            "outside joint 'elbow''s limits 0 to 1.2 rad",
        ),
        (["--joint", "shoulder"], "has no limits: give the range"),
        (["--joint", "elbow", "--reference", "cosine:1:3.14159"], "outside the range"),
    ],
)
def test_bad_joint_or_range_is_one_line(arm, tmp_path, capsys, args, needle):
    out = tmp_path / "o.xml"
    rc = cli.main(["fit", str(arm), "--name", "u", "-o", str(out), *args])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and needle in err and not out.exists()


@pytest.mark.parametrize(
    "text, needle",
    [
        (None, "Error opening file"),
        ("<mujoco><worldbody><body>", "the model does not load: XML parse error"),
        (
            "<mujoco><worldbody><geom type='sphere' size='-1'/></worldbody></mujoco>",
            "does not load",
        ),
    ],
)
def test_model_that_does_not_load_is_one_line(tmp_path, capsys, text, needle):
    path = tmp_path / "m.xml"
    if text is not None:
        path.write_text(text)
    rc = cli.main(["fit", str(path), "--joint", "j", "--name", "u", "-o", str(tmp_path / "o.xml")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and needle in err


@pytest.mark.parametrize("controller", ["tde", "tde-learning", "tde-lpf", "eso"])
def test_start_at_equilibrium_has_no_initial_transient(sea, controller):
    """From the equilibrium at 0.5 rad the first held command is the holding force and the hinge
    stays put: its acceleration is the equilibrium residual, not a start-up kick."""
    settings = Settings(duration_s=0.02, friction=False, disturbance=False)
    eq = equilibrium.solve(sea, [0.5])
    opts = {"tau_o": 1 / 400} if controller == "eso" else {}
    res = runner.run(sea, controller, opts, ["constant:0.5"], settings, initial="equilibrium")
    assert res.theta[0, 0] == 0.5 and res.x[0, 0] == pytest.approx(eq.x[0], abs=1e-12)
    # constant reference, zero error, zero measured derivatives: the command is the held force
    assert res.force[0, 0] == pytest.approx(eq.force[0], rel=1e-9)
    # the residual 1e-10 rad/s^2 grows at most by the disturbance-free dynamics over 20 ms
    assert np.abs(res.theta_ddot[:, 0]).max() < 1e-6
    rest = runner.run(sea, controller, opts, ["constant:0.5"], settings, initial_theta=[0.5])
    assert np.abs(rest.theta_ddot[:5, 0]).max() > 1.0  # the same start "at rest" falls


def test_initial_option_on_the_cli(capsys):
    rc = cli.main(
        [
            "simulate",
            "--duration",
            "0.05",
            "--reference",
            "constant:0.4",
            "--no-friction",
            "--no-disturbance",
            "--initial",
            "equilibrium",
            "--quiet",
        ]
    )
    assert rc == 0 and "status: completed" in capsys.readouterr().out


def test_initial_equilibrium_rejects_explicit_initial_state(sea):
    from pneuseal_mj.errors import ParameterError

    with pytest.raises(ParameterError, match="do not give initial_theta"):
        runner.run(
            sea, settings=Settings(duration_s=0.01), initial="equilibrium", initial_theta=[0.1]
        )
    with pytest.raises(ParameterError, match="unknown initial state"):
        runner.run(sea, settings=Settings(duration_s=0.01), initial="standing")


def test_sequential_fits_keep_the_first_units_range_stable(tmp_path):
    """Fitting the elbow of arm2 after its shoulder checks the shoulder's recorded range too:
    without that, the elbow's settings left the shoulder's loop unstable at 1 rad (radius 1.16)."""
    from pneuseal_mj.model import models_dir

    opts = fit.FitOptions(**{**FAST, "check_duration_s": 1.0})
    first = fit.fit(
        models_dir() / "arm2" / "arm2.xml", "shoulder", "shoulder", (0.0, 1.0), options=opts
    )
    path, _, _ = fit.write(first, tmp_path / "s.xml")
    second = fit.fit(path, "elbow", "elbow", (0.0, 1.0), options=opts)
    assert any(p.kind == "static, shoulder at 1 rad" for p in second.points)
    pm = PneumaticModel.load(fit.write(second, tmp_path / "se.xml")[0])
    cs = [runner.make_controller("tde", 1e-3, u.controller_defaults) for u in pm.units]
    for angles in ([1.0, 0.0], [0.0, 1.0], [0.0, 0.0]):
        assert closed_loop(linearize(pm, angles), cs, 1e-3).spectral_radius < 1


def test_a_cosine_is_sampled_over_its_whole_period_even_with_a_short_check():
    times = fit._sample_times(fit.Cosine(0.5, math.pi), fit.FitOptions(check_duration_s=1.0))
    assert times.max() > 1.9  # the way back (t in 1..2 s) loads the joint the other way


def test_report_names_the_joint_damping_when_it_sets_the_size(tmp_path):
    damped = tmp_path / "damped.xml"
    damped.write_text(ARM.format(damping=20.0, rail_damping=20.0))  # 20 N m s/rad x 1.9 rad/s
    r = fit.fit(damped, "elbow", "elbow", options=fit.FitOptions(**FAST))
    assert "set by the velocity (damping, friction) torque" in r.size_diagnosis
    assert "damping is 20 N m s/rad" in r.size_diagnosis and r.size_diagnosis in r.to_markdown()
