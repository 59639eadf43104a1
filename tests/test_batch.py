"""The batched engine: each simulation equals its single run; failures stay per simulation."""

import mujoco
import numpy as np
import pytest

from pneuseal_mj import batch, runner
from pneuseal_mj.errors import ChamberCollapseError, ModelError, ParameterError
from pneuseal_mj.model import PneumaticModel
from pneuseal_mj.simulation import Settings

S = dict(duration_s=0.8, settle_time_s=0.3)
JOBS = [
    batch.BatchJob(settings=Settings(**S)),
    batch.BatchJob(
        controller_options={"beta_bar": 300.0},
        settings=Settings(**S, noise=True, seed=1),
        overrides={"sea.air_mass_front_kg": 4.0e-4},
    ),
    batch.BatchJob(
        controller="tde-learning",
        settings=Settings(**S, noise=True, seed=2),
        overrides={"sea.area_back_m2": 0.00085, "sea.piston_mass_kg": 1.8},
    ),
    batch.BatchJob(
        controller="tde-lpf",
        settings=Settings(**S, friction=False),
        overrides={"sea.hinge_coulomb_nm": 0.05},
    ),
    batch.BatchJob(
        controller="eso", controller_options={"tau_o": 1 / 300}, settings=Settings(**S, seed=3)
    ),
    batch.BatchJob(
        controller="open-loop",
        controller_options={"amplitude_n": 1e4, "frequency_hz": 0.1},
        settings=Settings(**S, friction=False, disturbance=False),
        label="collapses",
    ),
    batch.BatchJob(
        controller_options={"tau_c": 0.05},
        references="cosine:0.3:2.0",
        settings=Settings(duration_s=0.5, settle_time_s=0.3, disturbance=False, noise=True, seed=4),
        overrides={"sea.link_inertia_kgm2": 0.05, "sea.mgh_nm": 1.5},
    ),
    batch.BatchJob(
        controller="tde-learning",
        controller_options={"gamma": 0.05},
        settings=Settings(**S, velocity_estimate="lag-compensated", sensor_startup="zero"),
        overrides={"sea.temperature_k": 310.0},
    ),
]


def single(job):
    s = job.settings
    try:
        return runner.run(
            controller=job.controller,
            controller_options=job.controller_options,
            references=job.references,
            settings=s,
            overrides=job.overrides,
        )
    except ChamberCollapseError as exc:
        return exc.result


@pytest.fixture(scope="module")
def outcomes():
    return batch.run_batch(None, JOBS, nthread=2, keep_series=True)


def test_each_simulation_equals_its_single_run(outcomes):
    assert len(outcomes) == len(JOBS)
    for job, o in zip(JOBS, outcomes, strict=False):
        r = single(job)
        assert o.status == r.status, job.label
        assert o.n_samples == r.n_samples
        assert np.abs(o.result.theta - r.theta).max() <= 1e-10
        for k in ("x", "theta_dot", "theta_ddot", "theta_meas", "force", "theta_ref"):
            np.testing.assert_allclose(
                o.result.series[k], r.series[k], rtol=1e-9, atol=1e-9, err_msg=k
            )
        for a, b in zip(o.metrics, r.metrics(), strict=False):
            for key in ("rms_error_rad", "max_abs_error_rad", "rms_force_n", "max_abs_force_n"):
                assert (a[key] is None) == (b[key] is None)
                if a[key] is not None:
                    assert a[key] == pytest.approx(b[key], rel=1e-9, abs=1e-12), key
            assert a["samples_after_settle"] == b["samples_after_settle"]


def test_the_collapsing_simulation_stops_alone(outcomes):
    o = outcomes[5]
    assert (
        o.error_type == "ChamberCollapseError" and "chamber 1 of pneumatic unit 'sea'" in o.status
    )
    assert 0 < o.n_samples < 800 and o.result.n_samples == o.n_samples
    assert all(x.status == "completed" for j, x in enumerate(outcomes) if j != 5)
    assert outcomes[6].n_samples == 500  # its own duration
    assert mujoco.get_mjcb_passive() is None


def test_without_series_the_metrics_are_the_same(outcomes):
    lean = batch.run_batch(None, JOBS, nthread=1)
    for a, b in zip(lean, outcomes, strict=False):
        assert a.result is None and a.status == b.status and a.n_samples == b.n_samples
        for ma, mb in zip(a.metrics, b.metrics, strict=False):
            assert {k: v for k, v in ma.items() if k != "controller_us_per_sample"} == {
                k: v for k, v in mb.items() if k != "controller_us_per_sample"
            }


def test_overrides_write_what_they_name(sea):
    names = batch.parameter_names(sea)
    assert "sea.air_mass_front_kg" in names and "sea.mgh_nm" in names
    pm = batch.apply_overrides(
        sea,
        {
            "sea.air_mass_front_kg": 4e-4,
            "sea.piston_mass_kg": 2.0,
            "sea.link_inertia_kgm2": 0.06,
            "sea.mgh_nm": 1.0,
        },
    )
    assert pm.units[0].params.air_mass_front_kg == 4e-4
    B, inertia, mgh = batch.unit_dynamics(pm.model, pm.units[0])
    assert (B, inertia, mgh) == pytest.approx((2.0, 0.06, 1.0), rel=1e-12)
    assert sea.units[0].params.air_mass_front_kg == 3.6123e-4  # the original is untouched
    with pytest.raises(ParameterError, match="sea.bogus"):
        batch.apply_overrides(sea, {"sea.bogus": 1.0})
    with pytest.raises(ModelError, match="volume_front_m3"):
        batch.apply_overrides(sea, {"sea.volume_front_m3": -1.0})
    with pytest.raises(ModelError, match="piston_mass_kg"):
        batch.apply_overrides(sea, {"sea.piston_mass_kg": 0.0})


def test_noise_drawn_per_chunk_does_not_depend_on_the_chunk():
    # The loops draw sensor noise a chunk at a time; the chunk (``chunk_samples``) changes no
    # sample, single run or batch, so a noisy run is the same whatever the chunk.
    runs = [Settings(duration_s=0.7, noise=True, seed=5, chunk_samples=c) for c in (250, 7, 700)]
    single = [runner.run(settings=s) for s in runs]
    outs = batch.run_batch(
        None, [batch.BatchJob(settings=s) for s in runs], nthread=1, keep_series=True
    )
    for r, o in zip(single, outs, strict=False):
        np.testing.assert_array_equal(r.theta, single[0].theta)
        np.testing.assert_array_equal(r.force, single[0].force)
        np.testing.assert_array_equal(o.result.force, single[0].force)
    # and the noise is there: without it the command differs
    quiet = runner.run(settings=Settings(duration_s=0.7))
    assert np.abs(quiet.force - single[0].force).max() > 1e-3


def test_batch_plant_interface(sea):
    plant = batch.BatchPlant(
        sea,
        3,
        nthread=1,
        friction=[True, False, "viscous"],
        overrides=[None, {"sea.air_mass_back_kg": 4e-4}, None],
        initial_theta=[0.1],
    )
    with plant:
        obs = plant.observe()
        assert obs.theta.shape == (3, 1) and np.all(obs.theta == 0.1)
        plant.set_command(np.full((3, 1), 5.0))
        plant.advance(10)
        plant.advance(10, ids=[0])
        assert plant.time.tolist() == pytest.approx([2e-3, 1e-3, 1e-3])
        assert not plant.failed()
        assert len({tuple(r) for r in plant.observe().x}) == 3
        plant.reset([0])
        assert plant.time[0] == 0.0 and plant.observe().theta[0, 0] == 0.1
    with pytest.raises(ParameterError, match="2 entries for 3"):
        batch.BatchPlant(sea, 3, friction=[True, False])


def test_bad_batches_raise_before_simulating():
    with pytest.raises(ParameterError, match="one control period"):
        batch.run_batch(
            None, [batch.BatchJob(), batch.BatchJob(settings=Settings(control_period_s=2e-3))]
        )
    with pytest.raises(ParameterError, match="unknown controller"):
        batch.run_batch(None, [batch.BatchJob(controller="pid")])


@pytest.mark.parametrize("stacked", [False, True])
def test_a_two_unit_arm_batch_equals_single_runs(stacked):
    from pneuseal_mj.model import model_path

    arm = PneumaticModel.load(model_path("arm2/arm2.xml"))
    names = arm.unit_names
    # stacked: one controller class per unit in every job, so each unit's controllers serve the
    # whole batch as one stack (the batch loop's whole-array paths, per unit); otherwise one
    # controller per simulation and unit
    # and each unit its own reference, so a unit given another's would show
    second = ["tde", "tde-learning"] if stacked else ["tde-lpf", "tde"]
    jobs = [
        batch.BatchJob(
            controller=["tde", "tde-learning"],
            references=["cosine:0.3:6.0", "cosine:0.1:2.0"] if stacked else None,
            settings=Settings(duration_s=0.3, noise=True, seed=9),
        ),
        batch.BatchJob(
            controller=second,
            controller_options=[{}, {"beta_bar": 300.0}] if not stacked else [{}, {"gamma": 0.02}],
            settings=Settings(duration_s=0.3),
            references=["cosine:0.3:6.0", "cosine:0.1:2.0"] if stacked else None,
            overrides={f"{names[0]}.air_mass_back_kg": 4e-4},
        ),
    ]
    outs = batch.run_batch(arm, jobs, keep_series=True)
    for job, o in zip(jobs, outs, strict=False):
        r = runner.run(
            arm,
            controller=job.controller,
            controller_options=job.controller_options,
            references=job.references,
            settings=job.settings,
            overrides=job.overrides,
        )
        assert o.status == r.status == "completed"
        assert np.abs(o.result.theta - r.theta).max() <= 1e-10
        assert o.result.theta.shape == (300, 2)


def test_cli_param_reruns_a_batch_simulation(tmp_path, capsys):
    from pneuseal_mj.cli import main
    from pneuseal_mj.results import load_npz

    job = batch.BatchJob(
        settings=Settings(duration_s=0.4, noise=True, seed=5),
        overrides={"sea.air_mass_front_kg": 3.9e-4, "sea.piston_mass_kg": 1.7},
    )
    o = batch.run_batch(None, [job], keep_series=True)[0]
    out = tmp_path / "r.npz"
    code = main(
        [
            "simulate",
            "--duration",
            "0.4",
            "--noise",
            "--seed",
            "5",
            "--quiet",
            "--out",
            str(out),
            *[f"--param={k}={v!r}" for k, v in job.overrides.items()],
        ]
    )
    assert code == 0
    z = load_npz(out)
    assert np.abs(z["theta"] - o.result.theta[:, 0]).max() <= 1e-10
    assert z["settings"]["overrides"] == job.overrides
    for bad, match in (
        (["--param", "sea.bogus=1"], "sea.bogus"),
        (["--param", "nonsense"], "UNIT.FIELD"),
        (["--param", "sea.air_mass_front_kg=abc"], "not a number"),
    ):
        assert main(["simulate", "--duration", "0.1", "--quiet", *bad]) == 2
        assert match in capsys.readouterr().err


def test_ctrl_c_raises_and_restores_the_slot():
    def interrupt(done, total):
        raise KeyboardInterrupt

    jobs = [batch.BatchJob(settings=Settings(duration_s=1.0, chunk_samples=50)) for _ in range(3)]
    with pytest.raises(KeyboardInterrupt):
        batch.run_batch(None, jobs, progress=interrupt)
    assert mujoco.get_mjcb_passive() is None


def test_progress_once_per_chunk():
    seen = []
    jobs = [
        batch.BatchJob(settings=Settings(duration_s=0.2, chunk_samples=50)),
        batch.BatchJob(settings=Settings(duration_s=0.1, chunk_samples=50)),
    ]
    batch.run_batch(None, jobs, progress=lambda d, t: seen.append((d, t)))
    assert seen == [(100, 300), (200, 300), (250, 300), (300, 300)]


def test_a_mujoco_reset_stops_only_its_simulation(sea):
    plant = batch.BatchPlant(sea, 3, nthread=2)
    with plant:
        plant.advance(10)
        plant.batch.bind("qfrc_applied")[1, sea.units[0].hinge_dof] = (
            1e200  # MuJoCo resets on huge qacc
        )
        plant.advance(10)
        failed = plant.failed()
        assert list(failed) == [1]
        assert "reset the simulation" in str(failed[1]) and "QACC" in str(failed[1])
        assert plant.time[[0, 2]].tolist() == pytest.approx([2e-3, 2e-3])
        plant.advance(10)
        assert plant.live().tolist() == [0, 2] and plant.time[0] == pytest.approx(3e-3)


# --- the model's actuator limits: the batch counts clamped samples as a single run does -----------

_MOTOR = '<motor name="piston_motor" joint="piston_slide" gear="1"/>'
_SLIDE = '<joint name="piston_slide" type="slide" axis="1 0 0"/>'


@pytest.mark.parametrize(
    "old,new",
    [
        (_MOTOR, _MOTOR.replace("/>", ' ctrlrange="-10 10"/>')),  # ctrl clamped
        (_MOTOR, _MOTOR.replace("/>", ' forcerange="-7 7"/>')),  # actuator force clamped
        (_MOTOR, _MOTOR.replace('gear="1"', 'gear="2"')),  # scaled, never clamped
        (_SLIDE, _SLIDE.replace("/>", ' actuatorfrcrange="-5 5"/>')),  # the joint's limit
    ],
    ids=["ctrlrange", "forcerange", "gear", "actuatorfrcrange"],
)
def test_clamped_samples_and_applied_force_equal_the_single_runs(old, new):
    from pneuseal_mj.model import model_path

    text = model_path().read_text()
    assert old in text
    pm = PneumaticModel.from_xml_string(text.replace(old, new))
    job = batch.BatchJob(
        controller="open-loop",
        controller_options={"amplitude_n": 20.0},
        settings=Settings(duration_s=0.3),
    )
    single = runner.run(
        pm, controller="open-loop", controller_options={"amplitude_n": 20.0}, settings=job.settings
    )
    (out,) = batch.run_batch(pm, [job], keep_series=True)
    expected = single.metrics()[0]["force_limited_samples"]
    # an independent count: samples where the applied force is not what the motor was told
    # (times the gear), for the three clamping limits
    geared = 'gear="2"' in new
    assert expected == int(
        np.sum(single.force[:, 0] != (2.0 if geared else 1.0) * single.command[:, 0])
    )
    assert (expected > 0) == (not geared)
    assert out.metrics[0]["force_limited_samples"] == expected
    np.testing.assert_array_equal(out.result.force, single.force)


def test_the_overlapped_pipeline_changes_no_number(outcomes):
    """Stepping one half of the batch while the other's controllers run (overlap) computes
    exactly what the batch computes without it, series and metrics alike, failures included."""
    assert len(JOBS) < batch.OVERLAP_MIN_SIMS  # the fixture ran without overlap
    piped = batch.run_batch(None, JOBS, nthread=2, keep_series=True, overlap=True)
    timing = {"controller_us_per_sample"}
    for a, b in zip(outcomes, piped, strict=False):
        assert (a.status, a.error_type, a.n_samples) == (b.status, b.error_type, b.n_samples)
        for k in a.result.series:
            assert np.array_equal(a.result.series[k], b.result.series[k], equal_nan=True), k
        assert [{k: v for k, v in m.items() if k not in timing} for m in a.metrics] == [
            {k: v for k, v in m.items() if k not in timing} for m in b.metrics
        ]
