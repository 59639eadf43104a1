"""`pneuseal fit` on several joints at once, the controller chosen by the check, the choice
stored in the model and run by default."""

import math
from dataclasses import replace

import mujoco
import numpy as np
import pytest

from pneuseal_mj import build, cli, equilibrium, fit, mjcf, runner
from pneuseal_mj import controllers as ctl
from pneuseal_mj.controllers.tunables import POSITIVE
from pneuseal_mj.errors import ModelError, ParameterError
from pneuseal_mj.linearize import closed_loop, linearize
from pneuseal_mj.model import PneumaticModel, model_path, models_dir
from pneuseal_mj.results import load_npz
from pneuseal_mj.simulation import Settings

DT = Settings().control_period_s
ARM2 = models_dir() / "arm2" / "arm2.xml"
# the CLI's conditions with fewer points and a shorter check (as tests/test_fit.py)
# schedule=False: these assertions are about constant gains (the schedule's are in
# tests/test_scheduled_gain.py)
FAST = dict(static_points=5, reference_points=16, check_duration_s=2.0, schedule=False)

# A planar two-link arm without gravity, damping or armature: its inverse dynamics is the
# textbook formula, which the coupled demand must reproduce.
TWO_LINK = """
<mujoco model="two_link">
  <compiler angle="radian"/>
  <option gravity="0 0 0"/>
  <worldbody>
    <body name="upper" pos="0 0 1">
      <joint name="shoulder" type="hinge" axis="0 1 0" range="-1 1"/>
      <inertial pos="0 0 -{c1}" mass="{m1}" diaginertia="{i1} {i1} 0.001"/>
      <body name="fore" pos="0 0 -{l1}">
        <joint name="elbow_joint" type="hinge" axis="0 1 0" range="-1 1"/>
        <inertial pos="0 0 -{c2}" mass="{m2}" diaginertia="{i2} {i2} 0.001"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
LINKS = dict(l1=0.3, c1=0.15, m1=2.0, i1=0.02, c2=0.12, m2=1.5, i2=0.012)


def planar_two_link_torques(q, qd, qdd, l1, c1, m1, i1, c2, m2, i2):
    """Textbook inverse dynamics of a planar two-link arm (relative angles, no gravity) [N m]."""
    h = m2 * l1 * c2 * math.sin(q[1])
    m22 = i2 + m2 * c2**2
    m12 = m22 + m2 * l1 * c2 * math.cos(q[1])
    m11 = i1 + m1 * c1**2 + i2 + m2 * (l1**2 + c2**2 + 2 * l1 * c2 * math.cos(q[1]))
    return np.array(
        [
            m11 * qdd[0] + m12 * qdd[1] - h * (2 * qd[0] * qd[1] + qd[1] ** 2),
            m12 * qdd[0] + m22 * qdd[1] + h * qd[0] ** 2,
        ]
    )


@pytest.fixture(scope="module")
def arm2_fit():
    """arm2, shoulder and elbow fitted together over 0..1 rad (both candidates)."""
    return fit.fit_joints(
        ARM2, ["shoulder", "elbow"], None, [(0.0, 1.0), (0.0, 1.0)], options=fit.FitOptions(**FAST)
    )


@pytest.fixture(scope="module")
def sea_fit():
    return fit.fit(model_path(), "link_hinge", "sea", (0.0, 1.0), options=fit.FitOptions(**FAST))


# --- the stored recommendation ---------------------------------------------------------------


def test_controller_text_round_trips_the_controller_name():
    text = mjcf.controller_text({"controller": "tde-learning", "beta_bar": 400.0, "tau_c": 0.05})
    assert text == "controller=tde-learning beta_bar=400.0 tau_c=0.05"
    assert mjcf.parse_controller_text(text, "t") == {
        "controller": "tde-learning",
        "beta_bar": 400.0,
        "tau_c": 0.05,
    }
    assert mjcf.parse_controller_text("beta_bar=400", "t") == {"beta_bar": 400.0}
    spec_text = "controller=my_ctl.py:Mine beta_bar=3"  # a PATH.py:CLASS spec is kept as text
    assert mjcf.parse_controller_text(spec_text, "t")["controller"] == "my_ctl.py:Mine"


@pytest.mark.parametrize(
    "text, needle",
    [
        ("controller= beta_bar=1", "names no controller"),
        ("controller=tde controller=eso", "given twice"),
        ("beta_bar=abc", "expected key=number"),
    ],
)
def test_bad_controller_text_is_a_model_error(text, needle):
    with pytest.raises(ModelError, match=needle):
        mjcf.parse_controller_text(text, "pneuseal:u:controller")


def test_a_controller_name_with_whitespace_is_refused_before_writing():
    spec = mujoco.MjSpec.from_string(TWO_LINK.format(**LINKS))
    with pytest.raises(ModelError, match="without whitespace"):
        build.add_pneumatic_unit(
            spec, "shoulder", "s", controller_defaults={"controller": "my ctl"}
        )
    assert not list(spec.texts)


def _one_unit_model(controller_defaults):
    spec = mujoco.MjSpec.from_string(TWO_LINK.format(**LINKS))
    build.use_paper_options(spec)
    build.add_pneumatic_unit(spec, "shoulder", "s", controller_defaults=controller_defaults)
    return PneumaticModel(spec.compile(), source="<test>")


def test_a_run_without_controller_uses_the_recommended_one_and_an_explicit_one_overrides():
    pm = _one_unit_model({"controller": "tde-learning", "beta_bar": 300.0, "gamma": 0.05})
    assert pm.units[0].controller_name == "tde-learning"
    assert pm.units[0].controller_defaults == {"beta_bar": 300.0, "gamma": 0.05}
    st = Settings(duration_s=0.02)
    res = runner.run(pm, references=["constant:0"], settings=st)
    c = res.settings["controllers"][0]
    assert c["type"] == "TDELearning" and c["beta_bar"] == 300.0 and c["gamma"] == 0.05
    res = runner.run(pm, controller="tde", references=["constant:0"], settings=st)
    assert res.settings["controllers"][0]["type"] == "TDE"
    assert res.settings["controllers"][0]["beta_bar"] == 300.0  # the settings TDE takes still apply
    plain = _one_unit_model({"beta_bar": 300.0})
    assert plain.units[0].controller_name is None
    assert (
        runner.run(plain, references=["constant:0"], settings=st).settings["controllers"][0]["type"]
        == "TDE"
    )


def test_bundled_models_keep_tde(sea):
    assert all(u.controller_name is None for u in sea.units)
    assert all(u.controller_name is None for u in PneumaticModel.load(ARM2).units)
    res = runner.run(sea, settings=Settings(duration_s=0.01))
    assert res.settings["controllers"][0]["type"] == "TDE"


# --- coupled demand --------------------------------------------------------------------------


def test_coupled_demand_is_the_two_link_inverse_dynamics_with_both_joints_moving(tmp_path):
    spec = mujoco.MjSpec.from_string(TWO_LINK.format(**LINKS))
    fit.prepare(spec, "shoulder", "s")
    _, pm = fit.with_units(spec, ["shoulder", "elbow_joint"], ["s", "e"], [1.0, 1.0])
    q, qd, qdd = np.array([0.3, 0.7]), np.array([1.2, -2.1]), np.array([4.0, -3.0])
    eq = equilibrium.solve(pm, q)
    got = fit.demands(pm, [0, 1], q, qd, qdd, eq.qpos)
    p = pm.units[0].params
    friction = p.hinge_viscous_nms_per_rad * qd + p.hinge_coulomb_nm * np.sign(qd)
    want = planar_two_link_torques(q, qd, qdd, **LINKS) + friction
    # rtol: MuJoCo's recursive Newton-Euler and the closed form agree to round-off (terms ~1 N m)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    # one joint at a time (the other held still) misses the Coriolis and coupled inertia terms
    alone = fit.demand(pm, 1, q[1], qd[1], qdd[1], eq.qpos)
    assert abs(alone - want[1]) > 0.1 * abs(want[1])


def test_unit_names_derive_from_the_joints():
    assert fit.unit_name_for("elbow_joint") == "elbow"
    assert fit.unit_name_for("joint2") == "joint2"
    assert fit.unit_name_for("a:b c") == "a_b_c"


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        (dict(joints=["shoulder", "elbow_joint"], names=["a"]), "--name: 1 given for 2 joints"),
        (
            dict(joints=["shoulder", "elbow_joint"], ranges=[(0, 1)]),
            "--range: 1 given for 2 joints",
        ),
        (dict(joints=["shoulder", "shoulder"]), "listed twice"),
        (dict(joints=["shoulder", "elbow_joint"], names=["a", "a"]), "share a name"),
        (dict(joints=["shoulder"], controllers=["nope"]), "unknown controller 'nope'"),
    ],
)
def test_bad_joint_lists_are_input_errors(tmp_path, kwargs, needle):
    path = tmp_path / "two.xml"
    path.write_text(TWO_LINK.format(**LINKS))
    with pytest.raises(ParameterError, match=needle):
        fit.fit_joints(path, **kwargs)


# --- arm2 fitted jointly ---------------------------------------------------------------------


def _loop(pm, angles):
    """The saved model's coupled loop at the static equilibrium, each unit under the controller
    its model text names, built here from the file (not from the fit's own objects)."""
    cs = [runner.make_controller(u.controller_name, DT, u.controller_defaults) for u in pm.units]
    return linearize(pm, angles), cs


def test_arm2_joint_fit_is_stable_where_the_hand_chosen_settings_are_not(arm2_fit, tmp_path):
    out, md, cv = fit.write(arm2_fit, tmp_path / "arm2_fit.xml")
    pm = PneumaticModel.load(out)
    assert [u.controller_name for u in pm.units] == [arm2_fit.controller] * 2
    assert [u.controller_defaults for u in pm.units] == [
        j.controller_settings for j in arm2_fit.joints
    ]
    # the hand-chosen settings (tests/test_multijoint.py: 400 / 800) are unstable with the
    # shoulder at 1 rad; the fitted ones are stable there with the gain margin on both inputs
    hand = PneumaticModel.load(ARM2)
    plant = linearize(hand, [1.0, 0.0])
    hand_cs = [runner.make_controller("tde", DT, u.controller_defaults) for u in hand.units]
    assert closed_loop(plant, hand_cs, DT).spectral_radius > 1
    gm = arm2_fit.options.gain_margin
    for angles in ([1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.0, 0.0]):
        plant, cs = _loop(pm, angles)
        assert closed_loop(plant, cs, DT).spectral_radius < 1
        for cols in ([0, 1], [0], [1]):  # each alone too: implied by both at once (fit._scalings)
            B = plant.B.copy()
            B[:, cols] *= gm
            assert closed_loop(replace(plant, B=B), cs, DT).spectral_radius < 1
    assert "## Coupling" in md.read_text() and "## Fit of unit `elbow`" in md.read_text()
    assert cv.read_text().splitlines()[0].startswith("unit,joint,kind")


def test_the_stored_recommendation_reruns_the_check_exactly(arm2_fit, tmp_path):
    out, _, _ = fit.write(arm2_fit, tmp_path / "arm2_fit.xml")
    pm = PneumaticModel.load(out)
    refs = [fit.Cosine(0.5, math.pi, 0.0)] * 2  # the default: 0.5 (1 - cos pi t) over 0..1 rad
    st = Settings(duration_s=arm2_fit.options.check_duration_s, settle_time_s=1.0)
    res = runner.run(pm, references=refs, settings=st, initial="equilibrium")  # no controller given
    assert (
        res.settings["controllers"][0]["type"]
        == type(runner.make_controller(arm2_fit.controller, DT, {})).__name__
    )
    for k, j in enumerate(arm2_fit.joints):
        # same model (to_xml keeps every number), same references, same start: same run
        assert res.metrics()[k]["rms_error_rad"] == pytest.approx(
            j.check["rms_error_rad"], rel=1e-9
        )


def test_candidates_are_all_reported_and_the_best_tracking_one_is_chosen(arm2_fit):
    names = [c.name for c in arm2_fit.candidates]
    assert names == ["tde", "tde-learning"]
    done = [c for c in arm2_fit.candidates if c.status == "completed"]
    assert arm2_fit.controller == min(done, key=lambda c: c.score_rad).name
    for c in done:
        assert c.score_rad == pytest.approx(math.sqrt(np.mean(np.square(c.rms_error_rad))))
        assert c.min_gain_margin_left >= 1.0  # every candidate within the same margins
    md = arm2_fit.to_markdown()
    for c in arm2_fit.candidates:
        assert f"| {c.name} |" in md or f"| **{c.name}** |" in md


def test_coupling_section_is_the_linearised_cross_gain(arm2_fit):
    """The reported cross-gain at the shoulder's 1 rad equilibrium, recomputed from a fresh
    linearisation of the fitted model."""
    row = next(r for r in arm2_fit.coupling if r["kind"] == "static" and r["angles"] == (1.0, 0.0))
    spec = fit.load_spec(ARM2)
    fit.prepare(spec, "shoulder", "shoulder")
    fit.prepare(spec, "elbow", "elbow")
    _, pm = fit.with_units(
        spec, ["shoulder", "elbow"], ["shoulder", "elbow"], [j.size_factor for j in arm2_fit.joints]
    )
    B = linearize(pm, [1.0, 0.0]).input_matrix()
    cross = max(abs(B[0, 1] / B[0, 0]), abs(B[1, 0] / B[1, 1]))
    # both are finite differences of the same model at the same equilibrium: 1e-6 steps give
    # ~1e-8 relative truncation error (linearize's docstring)
    assert row["cross_gain"] == pytest.approx(cross, rel=1e-6)
    assert cross > 0.5  # strongly coupled: not a rounding residue
    bb = np.array([j.beta_bar for j in arm2_fit.joints])
    rec = np.abs(np.linalg.eigvals(np.eye(2) - B / bb[:, None])).max()
    assert row["recursion_radius"] == pytest.approx(rec, rel=1e-6)
    # the coupling is what the decentralised prediction misses
    assert row["recursion_radius"] > row["decentralised_radius"] + 0.1


# --- the choice on one joint ------------------------------------------------------------------


def test_single_joint_fit_tries_learning_and_stores_the_better_tracking_one(sea_fit, tmp_path):
    arm = sea_fit.arm
    by = {c.name: c for c in arm.candidates}
    assert set(by) == {"tde", "tde-learning"}
    assert all(by[n].status == "completed" for n in by)
    best = min(by.values(), key=lambda c: c.score_rad)
    assert (
        sea_fit.controller == best.name and sea_fit.check["rms_error_rad"] == best.rms_error_rad[0]
    )
    out, md, _ = fit.write(sea_fit, tmp_path / "sea.xml")
    assert f"controller={best.name}" in out.read_text()
    assert "## Candidates" in md.read_text()


def test_cli_fits_two_joints_and_simulate_runs_the_recommendation(tmp_path, capsys):
    path = tmp_path / "two.xml"
    path.write_text(TWO_LINK.format(**LINKS))
    out = tmp_path / "fitted.xml"
    rc = cli.main(
        [
            "fit",
            str(path),
            "--joint",
            "shoulder",
            "--joint",
            "elbow_joint",
            "--range",
            "0",
            "0.5",
            "--range",
            "0",
            "0.8",
            "--check-duration",
            "1",
            # the linear margins at FAST's points, without the scheduled candidates (each adds a
            # fit of its own; test_scheduled_gain covers them): 2 s instead of 25-80 s
            "--static-points",
            str(FAST["static_points"]),
            "--reference-points",
            str(FAST["reference_points"]),
            "--no-schedule",
            "-o",
            str(out),
        ]
    )
    text = capsys.readouterr().out
    assert rc == 0 and "unit shoulder on shoulder" in text and "unit elbow on elbow_joint" in text
    assert "scheduled" not in text
    # the options reached the fit: the report's static points are 0.5 / 4 apart, not 0.5 / 8
    report = (tmp_path / "fitted.fit.md").read_text()
    assert "| static | - | (0.125, 0) |" in report and "(0.0625, 0)" not in report
    pm = PneumaticModel.load(out)
    assert [u.name for u in pm.units] == ["shoulder", "elbow"]
    chosen = pm.units[0].controller_name
    assert chosen in ("tde", "tde-learning") and f"controller {chosen}" in text
    # pneuseal simulate without --controller runs each unit's recommendation; --controller overrides
    expected = type(runner.make_controller(chosen, DT, {})).__name__
    for extra, types in (([], [expected] * 2), (["--controller", "open-loop"], ["OpenLoop"] * 2)):
        npz = tmp_path / f"run{len(extra)}.npz"
        assert (
            cli.main(
                [
                    "simulate",
                    "--model",
                    str(out),
                    "--reference",
                    "constant:0",
                    "--reference",
                    "constant:0",
                    "--duration",
                    "0.2",
                    "--initial",
                    "equilibrium",
                    "--quiet",
                    "--out",
                    str(npz),
                    *extra,
                ]
            )
            == 0
        )
        assert [c["type"] for c in load_npz(npz)["settings"]["controllers"]] == types
    capsys.readouterr()
    assert (
        cli.main(
            [
                "fit",
                str(path),
                "--joint",
                "shoulder",
                "--joint",
                "elbow_joint",
                "--range",
                "0",
                "0.5",
                "-o",
                str(tmp_path / "x.xml"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--range: 1 given for 2 joints" in err
    for option in ("--static-points", "--reference-points"):
        argv = ["fit", str(path), "--joint", "shoulder", option, "1", "-o", str(tmp_path / "y.xml")]
        with pytest.raises(SystemExit) as info:  # argparse rejects it before any fit
            cli.main(argv)
        err = capsys.readouterr().err
        assert info.value.code == 2 and err.count("\n") == 1 and option in err, err
        with pytest.raises(ParameterError, match=option[2:].replace("-", "_")):
            fit.FitOptions(**{option[2:].replace("-", "_"): 1}).validate()


class _Hold(ctl.Controller):
    """Holds the start command: no beta_bar, no linear model.

    Args:
        dt: sample period L [s]
    """

    def __init__(self, dt: POSITIVE):
        self.dt = dt
        self.reset()

    def reset(self):
        self.previous_command = 0.0

    def update(self, t, y, ref):
        return self.previous_command


@pytest.fixture
def hold_registered():
    runner.register("test-hold", _Hold)
    try:
        yield "test-hold"
    finally:
        runner.CONTROLLERS.pop("test-hold")


def test_a_candidate_without_a_linear_model_is_reported_and_never_recommended(hold_registered):
    r = fit.fit(
        model_path(),
        "link_hinge",
        "sea",
        (0.0, 1.0),
        controllers=[hold_registered],
        options=fit.FitOptions(**{**FAST, "controllers": ("tde",)}),
    )
    by = {c.name: c for c in r.arm.candidates}
    assert (
        by[hold_registered].status.startswith("no linear analysis")
        and by[hold_registered].settings is None
    )
    assert r.controller == "tde" and by["tde"].status == "completed"
