"""beta_bar scheduled on the measured angle (``beta_bar_schedule`` of the TDE family).

The table option's parsing and errors, its round trip through a model's controller text, the
flat table against the constant gain, batches that stack different tables, the linearised
slope term against finite differences of the sampled loop, and the fit's choice.
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from pneuseal_mj import cli, fit, mjcf, runner
from pneuseal_mj import controllers as ctl
from pneuseal_mj.batch import BatchJob, run_batch
from pneuseal_mj.controllers.base import Measurement
from pneuseal_mj.controllers.tunables import SCHEDULE, schedule_text
from pneuseal_mj.errors import ModelError
from pneuseal_mj.linearize import closed_loop, linearize
from pneuseal_mj.model import PneumaticModel, model_path
from pneuseal_mj.sensors import DifferentiatingSensor
from pneuseal_mj.simulation import Settings

DT = Settings().control_period_s
TABLE = ((0.0, 180.0), (0.4, 240.0), (1.0, 330.0))
FAMILY = [
    ("tde", ctl.TDE, {}),
    ("tde-learning", ctl.TDELearning, {"gamma": 0.05}),
    ("tde-lpf", ctl.TDELowPass, {"gamma": 0.02}),
]


# --- the option ----------------------------------------------------------------------------------


def test_table_text_parses_to_pairs_and_back():
    assert SCHEDULE.parse("0:180,0.4:240,1:330") == TABLE
    assert SCHEDULE.parse(schedule_text(TABLE)) == TABLE
    assert SCHEDULE.check("beta_bar_schedule", None) is None  # the default: no table
    assert SCHEDULE.check("beta_bar_schedule", [[0, 180], [1, 330]]) == ((0.0, 180.0), (1.0, 330.0))


@pytest.mark.parametrize(
    "text, needle",
    [
        ("0.5:200,0:300", "angles must increase strictly"),
        ("0:200,0:300", "angles must increase strictly"),
        ("0:200,1:0", "must be > 0"),
        ("0:200,1:-5", "must be > 0"),
        ("0:nan,1:300", "not finite"),
        ("0:200,inf:300", "not finite"),
        ("0:200", "at least two"),
        ("", "is empty"),
        ("0-200,1:300", "is not ANGLE:GAIN"),
        ("0:200,1:x", "is not ANGLE:GAIN"),
    ],
)
def test_bad_tables_are_refused_naming_why(text, needle):
    with pytest.raises(ValueError, match=needle):
        SCHEDULE.parse(text)
    with pytest.raises(ValueError, match=needle):
        ctl.TDE(DT, beta_bar_schedule=text)


def test_a_bad_table_on_the_command_line_is_one_line_exit_2(capsys, tmp_path):
    code = cli.main(
        [
            "simulate",
            "--duration",
            "0.1",
            "--quiet",
            "--out",
            str(tmp_path / "r.npz"),
            "--controller-option",
            "beta_bar_schedule=0.5:200,0:300",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and "angles must increase strictly" in err
    assert not (tmp_path / "r.npz").exists()


def test_the_default_is_the_constant_gain_and_its_settings_are_unchanged():
    for _, cls, _ in FAMILY:
        c = cls(DT)
        assert c.beta_bar_schedule is None and "beta_bar_schedule" not in c.settings()
        assert c.scheduled_beta_bar(0.7) == c.beta_bar
    c = ctl.TDELearning(DT, beta_bar_schedule=TABLE)
    assert c.settings()["beta_bar_schedule"] == TABLE


def test_the_gain_interpolates_and_is_clamped_at_the_ends():
    c = ctl.TDE(DT, beta_bar_schedule=TABLE)
    assert c.scheduled_beta_bar(-3.0) == 180.0 and c.scheduled_beta_bar(5.0) == 330.0
    assert c.scheduled_beta_bar(0.2) == pytest.approx(210.0, rel=1e-15)
    assert c.scheduled_beta_bar(0.7) == pytest.approx(285.0, rel=1e-15)


# --- in the model ------------------------------------------------------------------------------


def _model_with(tmp_path, settings):
    """The bundled model with its unit's controller text replaced by ``settings``."""
    spec = fit.load_spec(model_path())
    for t in list(spec.texts):
        if t.name == mjcf.controller_text_name("sea"):
            spec.delete(t)
    spec.add_text(name=mjcf.controller_text_name("sea"), data=mjcf.controller_text(settings))
    path = tmp_path / "m.xml"
    path.write_text(spec.to_xml())
    return path


def test_the_table_round_trips_through_the_model_text_exactly():
    table = ((0.0, 177.9), (0.0833333, 185.5), (1.0 / 3.0, 217.6), (1.0, 330.0))
    text = mjcf.controller_text(
        {"controller": "tde-learning", "beta_bar": 330.0, "beta_bar_schedule": table}
    )
    assert " " not in text.split("beta_bar_schedule=")[1]  # one token of the text
    back = mjcf.parse_controller_text(text, "pneuseal:sea:controller")
    assert back["beta_bar_schedule"] == table and back["controller"] == "tde-learning"


@pytest.mark.parametrize(
    "table, needle",
    [("0.5:200,0:300", "angles must increase"), ("0:200,1:0", "must be > 0"), ("", "is empty")],
)
def test_a_bad_table_in_a_model_is_a_one_line_model_error(table, needle):
    with pytest.raises(ModelError, match=needle) as info:
        mjcf.parse_controller_text(
            f"beta_bar=300 beta_bar_schedule={table}", "pneuseal:u:controller"
        )
    assert "pneuseal:u:controller" in str(info.value) and "\n" not in str(info.value)


def test_a_model_with_a_table_runs_it_without_options_and_a_beta_bar_given_replaces_it(tmp_path):
    path = _model_with(
        tmp_path, {"controller": "tde", "beta_bar": 330.0, "beta_bar_schedule": TABLE}
    )
    pm = PneumaticModel.load(path)
    assert pm.units[0].controller_defaults["beta_bar_schedule"] == TABLE
    st = Settings(duration_s=0.3)
    res = runner.run(pm, settings=st)
    saved = res.settings["controllers"][0]["beta_bar_schedule"]
    assert [tuple(p) for p in saved] == list(TABLE)
    (c,), _ = runner.build_loop(pm, None, {"beta_bar": 300.0})
    assert c.beta_bar_schedule is None and c.beta_bar == 300.0
    (c,), _ = runner.build_loop(pm, None, {"tau_c": 0.05})
    assert c.beta_bar_schedule == TABLE


# --- the law -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name, cls, opts", FAMILY)
def test_a_flat_table_equals_the_constant_gain(name, cls, opts):
    st = Settings(duration_s=1.0)
    const = runner.run(None, name, {"beta_bar": 300.0, **opts}, settings=st)
    flat = runner.run(
        None, name, {"beta_bar_schedule": ((-2.0, 300.0), (2.0, 300.0)), **opts}, settings=st
    )
    # np.interp of a flat table is 0 x (theta - a) + 300 = 300 exactly: the same arithmetic
    for key in ("theta", "force"):
        a, b = getattr(const, key), getattr(flat, key)
        assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(a)))
    # and a sloped table does change the run (the test can fail)
    sloped = runner.run(None, name, {"beta_bar_schedule": TABLE, **opts}, settings=st)
    assert np.max(np.abs(sloped.theta - const.theta)) > 1e-6


def test_a_batch_stacks_different_tables_and_constant_gains_like_single_runs():
    st = Settings(duration_s=1.0)
    opts = [
        {"beta_bar": 300.0},
        {"beta_bar_schedule": TABLE},
        {"beta_bar_schedule": ((0.1, 200.0), (0.9, 320.0))},  # another length
        {"beta_bar_schedule": TABLE, "gamma": 0.05},
    ]
    jobs = [BatchJob(controller="tde-learning", controller_options=o, settings=st) for o in opts]
    batch = [b.result for b in run_batch(None, jobs, keep_series=True)]
    for o, b in zip(opts, batch, strict=True):
        single = runner.run(None, "tde-learning", o, settings=st)
        # the batch's standard (module docstring of batch.py): each outcome equals its single run
        assert np.max(np.abs(b.theta - single.theta)) < 1e-10
    assert np.max(np.abs(batch[1].theta - batch[3].theta)) > 1e-6  # the runs do differ
    got = [b.settings["controllers"][0].get("beta_bar_schedule") for b in batch]
    assert got[0] is None and [tuple(p) for p in got[1]] == list(TABLE) and len(got[2]) == 2


def test_stacked_interpolation_matches_numpy_row_by_row():
    rng = np.random.default_rng(3)
    tables = [
        TABLE,
        ((0.1, 200.0), (0.9, 320.0)),
        ((-1.0, 50.0), (0.0, 60.0), (0.5, 40.0), (2.0, 90.0)),
    ]
    cs = [ctl.TDE(DT, beta_bar_schedule=t) for t in tables] + [ctl.TDE(DT, beta_bar=123.0)]
    s = ctl.TDE.stack(cs)
    for _ in range(50):
        theta = rng.uniform(-1.5, 2.5, len(cs))
        theta[0] = 0.4  # a knot
        got = s.scheduled_beta_bar(theta)
        want = [c.scheduled_beta_bar(t) for c, t in zip(cs, theta, strict=True)]
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=0)


# --- the linear analysis -----------------------------------------------------------------------


def _loop_map(plant, c, ref, dt):
    """The sampled loop's one-sample map z(k) -> z(k+1), z = (plant deviation, sensor memory,
    controller state), with the controller's own nonlinear ``update``; plant and sensor are
    their ZOH and state-space forms (each tested against its own update elsewhere)."""
    Ad, Bd = plant.discretise(dt)
    C_pos, C_acc = plant.output_matrices()
    As, Bs, Cs, Ds = DifferentiatingSensor(dt, "backward").state_space()
    theta0 = float(plant.x0[plant.hinge_rows[0]])
    nx = len(Ad)
    learning = isinstance(c, ctl.TDELearning) and c.gamma != 0.0

    def f(z):
        x, xs, xc = z[:nx], z[nx : nx + 3], z[nx + 3 :]
        Y = np.array([C_pos[0] @ x, C_acc[0] @ x])
        m = Cs @ xs + Ds @ Y
        c.reset()
        c.previous_command = xc[0]
        if learning:
            c.eps_hat = xc[1]
        y = Measurement(theta0 + m[0], m[1], m[2], m[3], m[4])
        u = c.update(0.0, y, ref)
        out = [Ad @ x + Bd[:, 0] * u, As @ xs + Bs @ Y, [u]]
        if learning:
            out.append([c.eps_hat])
        return np.concatenate(out)

    return f


@pytest.fixture(scope="module")
def plant_at_half():
    return linearize(None, [0.5])


@pytest.mark.parametrize("name, cls, opts", FAMILY)
def test_the_slope_term_matches_finite_differences_of_the_sampled_loop(
    plant_at_half, name, cls, opts
):
    plant = plant_at_half
    c = cls(DT, beta_bar_schedule=TABLE, **opts)
    # a reference whose snap the state does not follow: the command moves by dF0 per sample,
    # so the schedule's slope enters (at a static point, dF0 = 0, it would vanish)
    ref = (0.5, 0.0, 0.0, 0.0, 3.0e4)
    f = _loop_map(plant, c, ref, DT)
    nz = len(plant.A) + 3 + (2 if name != "tde" else 1)
    z0 = np.zeros(nz)
    dF0 = f(z0)[len(plant.A) + 3] - z0[len(plant.A) + 3]
    h = 1e-6
    J = np.column_stack([(f(z0 + h * e) - f(z0 - h * e)) / (2 * h) for e in np.eye(nz)])
    moving = replace(plant, u_rate=np.array([dF0 / DT]))
    M = closed_loop(moving, c, DT).matrix
    frozen = closed_loop(plant, c, DT).matrix  # u_rate None: the slope term left out
    # f is affine in every state but theta, where W / b(theta) is smooth inside a segment:
    # central differences are exact to truncation h^2 |f'''| ~ 1e-12 and round-off
    # eps |f| / h ~ 1e-16 x 1e3 / 1e-6 = 1e-7; 1e-6 of each entry's scale covers both
    scale = 1.0 + np.abs(M)
    err = np.max(np.abs(J - M) / scale)
    assert err < 1e-6
    k_theta = c.linear_gain(0.5, dF0)[1]
    assert k_theta == pytest.approx(-dF0 * (330.0 - 240.0) / 0.6 / c.scheduled_beta_bar(0.5))
    # without the term the loop matrix is off by far more than the differences' error (the
    # entry it changes also carries the backward differences' 1/L^k gains, hence ~5e-4 only)
    missed = np.max(np.abs(J - frozen) / scale)
    assert missed > 1e-4 and missed > 100 * err


def test_at_a_static_point_the_scheduled_loop_is_the_constant_loop_at_its_angle(plant_at_half):
    sched = ctl.TDELearning(DT, beta_bar_schedule=TABLE)
    const = ctl.TDELearning(DT, beta_bar=float(sched.scheduled_beta_bar(0.5)))
    a = closed_loop(plant_at_half, sched, DT).matrix
    b = closed_loop(plant_at_half, const, DT).matrix
    np.testing.assert_array_equal(a, b)


# --- the fit -----------------------------------------------------------------------------------


def test_the_verdict_needs_both_gains():
    const = fit.Candidate("tde", "completed", settings=[{}], score_rad=1e-3, max_rho_reference=0.99)
    better = dict(status="completed", settings=[{}], scheduled=True)
    both = fit.Candidate("tde", score_rad=5e-4, max_rho_reference=0.98, **better)
    assert fit.schedule_verdict(both, const)[0]
    only_rms = fit.Candidate("tde", score_rad=5e-4, max_rho_reference=0.995, **better)
    assert not fit.schedule_verdict(only_rms, const)[0]
    only_rho = fit.Candidate("tde", score_rad=2e-3, max_rho_reference=0.98, **better)
    kept, why = fit.schedule_verdict(only_rho, const)
    assert not kept and why.startswith("not kept") and "not lower" in why
    none = fit.Candidate("tde", "no gains within the margins", scheduled=True)
    assert fit.schedule_verdict(none, const) == (False, "no scheduled gains within the margins")
    no_const = fit.Candidate("tde", "no gains within the margins")
    assert fit.schedule_verdict(both, no_const)[0]


@pytest.fixture(scope="module")
def sea_scheduled_fit():
    opts = fit.FitOptions(
        static_points=5, reference_points=16, check_duration_s=2.0, controllers=("tde",)
    )
    return fit.fit(model_path(), "link_hinge", "sea", (0.0, 1.0), options=opts)


@pytest.mark.slow
def test_the_fit_picks_the_schedule_where_it_helps_and_the_model_runs_it(
    sea_scheduled_fit, tmp_path
):
    """The bundled joint: beta grows about 2x over 0..1 rad (its chambers compress), so beta_bar
    following it tracks better within the same margins."""
    r = sea_scheduled_fit
    by = {c.label: c for c in r.arm.candidates}
    const, sched = by["tde"], by["tde, scheduled beta_bar"]
    assert const.status == sched.status == "completed"
    assert sched.kept and r.arm.controller_label == sched.label
    assert sched.score_rad < const.score_rad and sched.max_rho_reference < const.max_rho_reference
    table = r.controller_settings["beta_bar_schedule"]
    angles, gains = zip(*table, strict=True)
    assert angles[0] == pytest.approx(0.0, abs=1e-9) and angles[-1] == pytest.approx(1.0)
    assert gains[-1] == r.beta_bar and gains[0] < 0.7 * gains[-1]  # follows beta, ~2x over range
    out, md, _ = fit.write(r, tmp_path / "sea.xml")
    text = md.read_text()
    assert "tde, scheduled beta_bar" in text and "kept:" in text
    assert f"{const.score_rad:.4g}" in text and f"{sched.score_rad:.4g}" in text  # both reported
    pm = PneumaticModel.load(out)
    assert pm.units[0].controller_defaults["beta_bar_schedule"] == table
    st = Settings(duration_s=r.options.check_duration_s, settle_time_s=1.0)
    res = runner.run(
        pm, references=[fit.Cosine(0.5, math.pi, 0.0)], settings=st, initial="equilibrium"
    )
    # the model alone, no options: the check's run again
    assert res.metrics()[0]["rms_error_rad"] == pytest.approx(r.check["rms_error_rad"], rel=1e-9)


def test_a_sweep_file_takes_tables_as_text_on_a_grid_axis(tmp_path):
    from pneuseal_mj.sweep import spec as sweep_plan

    spec = tmp_path / "spec.toml"
    spec.write_text(
        '[base]\ncontroller = "tde-learning"\nduration = 0.5\n'
        '[grid]\nbeta_bar_schedule = ["0:180,0.4:240,1:330", "0:300,1:300"]\n'
    )
    p = sweep_plan.plan(spec)
    jobs = [sweep_plan.run_of(p, r).job() for r in range(p.n_runs)]
    tables = [j.controller_options["beta_bar_schedule"] for j in jobs]
    assert tables == [TABLE, ((0.0, 300.0), (1.0, 300.0))]
    out = [b.result for b in run_batch(None, jobs, keep_series=True)]
    for j, b in zip(jobs, out, strict=True):
        single = runner.run(None, "tde-learning", j.controller_options, settings=j.settings)
        assert np.max(np.abs(b.theta - single.theta)) < 1e-10


def test_a_bad_table_in_a_sweep_file_is_refused_before_any_run(tmp_path):
    from pneuseal_mj.errors import PneusealError
    from pneuseal_mj.sweep import spec as sweep_plan

    spec = tmp_path / "spec.toml"
    spec.write_text('[base]\nbeta_bar_schedule = "0:300,1:-1"\n')
    with pytest.raises(PneusealError, match="must be > 0"):
        sweep_plan.plan(spec)
