"""The Gymnasium environments: API conformance, equality with `pneuseal simulate`, bad input."""

import math
import re
import warnings
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from pneuseal_mj import envs, perturb
from pneuseal_mj.cli import main
from pneuseal_mj.errors import ModelError, ParameterError
from pneuseal_mj.model import PneumaticModel, bundled_models, model_path
from pneuseal_mj.results import load_npz

SEA_ID = "pneuseal/PneumaticSEA-v0"


def rollout(env, policy, seed):
    """Run one episode; returns (times, errors (n, units), thetas, forces, last info)."""
    obs, info = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset()
    t, err, theta, force = [], [], [], []
    rollout.pressures = []
    while True:
        t.append(info["time_s"])
        err.append(info["error_rad"])
        theta.append(info["theta_rad"])
        rollout.pressures.append((info["pressure_front_pa"], info["pressure_back_pa"]))
        action = policy(obs, info)
        obs, reward, terminated, truncated, info = env.step(action)
        force.append(info["force_n"])
        if terminated or truncated:
            return np.array(t), np.array(err), np.array(theta), np.array(force), info


def test_one_id_per_bundled_model_is_registered():
    ids = envs.registered_ids()
    assert SEA_ID in ids and "pneuseal/Arm2-v0" in ids
    assert len(ids) == len(bundled_models())
    assert all(i in gym.registry for i in ids)
    arm = gym.make("pneuseal/Arm2-v0")
    assert arm.action_space.shape == (2,) and arm.observation_space.shape == (20,)
    assert arm.unwrapped.unit_names == ["shoulder", "elbow"]


# check_env's recommendations that do not apply: the action is a force in newtons (rescale it
# with gymnasium.wrappers.RescaleAction if your agent wants [-1, 1]), and differentiated sensor
# signals have no finite bound. Any other warning of the checker fails the test.
EXPECTED_CHECKER_ADVICE = (
    "symmetric and normalized space",
    "minimum value is -infinity",
    "maximum value is infinity",
)


def checked(env):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # render modes: tests/test_video.py (rgb_array) and tests/test_live_view.py ("human"
        # needs a display: under Xvfb)
        check_env(env.unwrapped, skip_render_check=True)
    unexpected = [
        str(w.message)
        for w in caught
        if not any(a in str(w.message) for a in EXPECTED_CHECKER_ADVICE)
    ]
    assert not unexpected


@pytest.mark.parametrize("env_id", sorted(envs.registered_ids()))
def test_check_env_passes_for_every_registered_id(env_id):
    env = gym.make(env_id, duration_s=0.05, noise=True)
    checked(env)
    env.close()


@pytest.mark.parametrize(
    "extra",
    [{"extra_observations": True}, {"perturb": {"sea.air_mass_front_kg": {"relative": 0.1}}}],
)
def test_check_env_passes_with_the_options(extra):
    checked(gym.make(SEA_ID, duration_s=0.05, noise=True, **extra))


@pytest.mark.parametrize(
    "model,noise,sensor",
    [
        (None, True, {}),
        ("arm2/arm2.xml", True, {}),
        (None, False, {}),
        (None, True, {"velocity_estimate": "lag-compensated", "sensor_startup": "zero"}),
    ],
)
def test_tde_through_the_env_equals_pneuseal_simulate(tmp_path, capsys, model, noise, sensor):
    path = model_path(model) if model else model_path()
    # 0.6 s: every sample is compared, and the 300 from the 0.3 s settle time for the metrics
    argv = [
        "simulate",
        "--duration",
        "0.6",
        "--settle-time",
        "0.3",
        "--seed",
        "7",
        "--model",
        str(path),
        "--out",
        str(tmp_path / "r.npz"),
        "--quiet",
    ] + (["--noise"] if noise else [])
    argv += [f"--{k.replace('_', '-')}={v}" for k, v in sensor.items()]
    assert main(argv) == 0, capsys.readouterr().err
    z = load_npz(tmp_path / "r.npz")
    env = envs.PneumaticSEAEnv(model=path, duration_s=0.6, noise=noise, **sensor)
    t, err, theta, force, info = rollout(env, envs.ControllerPolicy(env), seed=7)
    assert info["status"] == "completed"
    n_units = len(env.unit_names)
    ref_theta = z["theta"].reshape(len(z["t"]), n_units)
    assert np.array_equal(t, z["t"])
    # the same arithmetic in the same order: equal, not merely close
    assert np.abs(theta - ref_theta).max() <= 1e-12
    assert np.abs(force - z["force"].reshape(theta.shape)).max() <= 1e-9
    p = np.array(rollout.pressures)  # (n, 2, units)
    for j, key in enumerate(("p1", "p2")):
        assert p[:, j] == pytest.approx(z[key].reshape(theta.shape), rel=1e-12)
    keep = t >= 0.3
    for i, m in enumerate(z["metrics"]):
        assert m["samples_after_settle"] == keep.sum() == 300
        rms = math.sqrt(np.mean(err[keep, i] ** 2))
        assert abs(rms - m["rms_error_rad"]) <= 1e-9, (m["unit"], rms, m["rms_error_rad"])


def test_reward_is_minus_weighted_squared_error_and_force():
    env = envs.PneumaticSEAEnv(duration_s=0.02, error_weight=3.0, force_weight=2e-3)
    obs, info = env.reset(seed=0)
    for a in (10.0, -40.0, 25.0):
        obs, reward, _, _, info = env.step([a])
        e = info["theta_ref_rad"] - info["theta_rad"]
        assert e == pytest.approx(info["error_rad"])
        assert reward == pytest.approx(-3.0 * float(e @ e) - 2e-3 * a * a, rel=1e-12)
        assert obs[5] == info["theta_ref_rad"][0]


def test_observation_layout_is_the_sensor_and_the_reference():
    env = envs.PneumaticSEAEnv(duration_s=0.01, noise=False, reference="cosine:0.3:2.0")
    obs, info = env.reset(seed=0)
    obs, *_, info = env.step([50.0])
    obs, *_, info = env.step([50.0])
    L = 1e-3
    assert obs[0] == info["theta_rad"][0]  # measured = true without noise
    assert obs[2] == info["theta_ddot_rad_s2"][0]
    assert obs[5:10] == pytest.approx(env.references[0].derivatives(2 * L), rel=1e-15)
    assert len(envs.OBSERVATION_FIELDS) == envs.OBS_PER_UNIT


def test_truncation_at_the_episode_duration():
    env = envs.PneumaticSEAEnv(duration_s=0.01)
    env.reset(seed=1)
    for k in range(10):
        _, _, terminated, truncated, info = env.step([0.0])
        assert not terminated and truncated == (k == 9)
    assert info["status"] == "completed" and info["time_s"] == pytest.approx(0.01)
    with pytest.raises(ParameterError, match="reset"):
        env.step([0.0])


def test_chamber_collapse_terminates_with_its_status():
    env = envs.PneumaticSEAEnv(duration_s=5.0, termination_penalty=77.0, max_force_n=5000.0)
    obs, info = env.reset(seed=0)
    for _ in range(5000):
        previous = obs
        obs, reward, terminated, truncated, info = env.step([5000.0])
        if terminated:
            break
    assert terminated and not truncated
    assert "collapsed" in info["status"]
    assert np.array_equal(obs, previous) and np.isfinite(obs).all()  # the last valid sample
    assert reward == pytest.approx(-1e-6 * 5000.0**2 - 77.0)
    with pytest.raises(ParameterError):
        env.step([0.0])
    assert not env._plant.forces.active  # the callback slot was given back


def test_angle_limit_terminates_as_a_divergence():
    env = envs.PneumaticSEAEnv(duration_s=2.0, max_abs_angle_rad=0.05)
    t, err, theta, force, info = rollout(env, envs.ControllerPolicy(env), seed=0)
    assert "diverged" in info["status"] and np.abs(theta).max() <= 0.05
    assert t[-1] < 2.0


def test_nan_action_is_refused_before_anything_is_integrated():
    env = envs.PneumaticSEAEnv(duration_s=0.1)
    ref = envs.PneumaticSEAEnv(duration_s=0.1)
    env.reset(seed=3)
    ref.reset(seed=3)
    for bad in ([np.nan], [np.inf], [-np.inf]):
        with pytest.raises(ParameterError, match="finite"):
            env.step(bad)
    with pytest.raises(ParameterError, match="one force"):
        env.step([1.0, 2.0])
    a, b = env.step([30.0]), ref.step([30.0])
    assert np.array_equal(a[0], b[0]) and a[4]["time_s"] == b[4]["time_s"] == pytest.approx(1e-3)


def test_out_of_bounds_action_is_clipped():
    env = envs.PneumaticSEAEnv(duration_s=0.1, max_force_n=100.0)
    ref = envs.PneumaticSEAEnv(duration_s=0.1, max_force_n=100.0)
    env.reset(seed=0)
    ref.reset(seed=0)
    for a in (250.0, -1e9):
        got, want = env.step([a]), ref.step([math.copysign(100.0, a)])
        assert got[4]["action_clipped"] and not want[4]["action_clipped"]
        assert got[4]["force_n"][0] == math.copysign(100.0, a)
        assert np.array_equal(got[0], want[0]) and got[1] == want[1]
    assert env.action_space.high[0] == 100.0


def test_reset_seed_determines_the_noise():
    env = envs.PneumaticSEAEnv(duration_s=0.05, noise=True)
    policy = envs.ControllerPolicy(env)  # acts on the noisy measurements: the noise moves the plant
    run = lambda seed: rollout(env, policy, seed)  # noqa: E731
    first, again, other = run(5), run(5), run(6)
    obs5 = env.reset(seed=5)[0]
    assert np.array_equal(first[1], again[1]) and not np.array_equal(first[1], other[1])
    assert not np.array_equal(env.reset(seed=6)[0], obs5)
    env.reset(seed=11)
    _, info = env.reset()  # unseeded: drawn from the seeded generator, reported in info
    replay = rollout(env, policy, info["seed"])
    env.reset(seed=11)
    assert rollout(env, policy, None)[1].tolist() == replay[1].tolist()


def test_other_models_between_steps_do_not_break_the_episode(sea):
    env = envs.PneumaticSEAEnv(duration_s=0.05)
    ref = envs.PneumaticSEAEnv(duration_s=0.05)
    env.reset(seed=0)
    ref.reset(seed=0)
    other = mujoco.MjModel.from_xml_string(  # a model without pneumatic units, say another env's
        "<mujoco><worldbody><body><joint type='slide'/><geom size='.1'/></body></worldbody>"
        "</mujoco>"
    )
    other_data = mujoco.MjData(other)
    for k in range(20):
        if k % 5 == 0:
            PneumaticModel.load()  # compiling runs MuJoCo's passive stage for the new model
        mujoco.mj_step(other, other_data)  # the callback is called for it, and leaves it alone
        a, b = env.step([40.0]), ref.step([40.0])
        assert np.array_equal(a[0], b[0])
    env.close()
    env.close()
    ref.close()
    assert mujoco.get_mjcb_passive() is None


def test_envs_made_from_one_model_object_run_side_by_side(sea):
    a, b = (
        envs.PneumaticSEAEnv(model=sea, duration_s=0.01),
        envs.PneumaticSEAEnv(model=sea, duration_s=0.01),
    )
    vec = envs.PneumaticSEAVectorEnv(2, model=sea, duration_s=0.01)
    a.reset(seed=0), b.reset(seed=0), vec.reset(seed=0)
    got = a.step([10.0]), b.step([10.0]), vec.step(np.full((2, 1), 10.0))
    assert np.array_equal(got[0][0], got[1][0]) and np.array_equal(got[2][0][0], got[0][0])
    a.close(), b.close(), vec.close()


def test_perturbation_draws_table1_values_at_reset():
    spec = {
        "sea.air_mass_front_kg": {"relative": 0.2, "distribution": "uniform"},
        "sea.piston_disturbance_n": {"relative": 0.5, "distribution": "normal"},
    }
    env = envs.PneumaticSEAEnv(duration_s=0.01, perturb=spec, friction=True)
    _, info = env.reset(seed=4)
    drawn = info["parameters"]
    assert list(drawn) == list(spec)
    assert abs(drawn["sea.air_mass_front_kg"] / 3.6123e-4 - 1) <= 0.2
    # the same draw as perturb.draw with the env's documented stream
    rng = np.random.default_rng(np.random.SeedSequence(4).spawn(3)[2])
    assert drawn == perturb.draw(
        perturb.parse_spec(spec),
        {"sea.air_mass_front_kg": 3.6123e-4, "sea.piston_disturbance_n": 1.0},
        rng,
    )
    # the plant uses it: P1 at rest is the drawn m1 R T / V10
    assert info["pressure_front_pa"][0] == pytest.approx(
        drawn["sea.air_mass_front_kg"] * 287 * 293 / 3e-4
    )
    assert env.reset(seed=4)[1]["parameters"] == drawn
    assert env.reset(seed=5)[1]["parameters"] != drawn
    assert (
        env.pmodel.units[0].params.air_mass_front_kg == 3.6123e-4
    )  # the nominal model is untouched


def test_perturbing_the_dynamics_changes_the_mass_matrix():
    from pneuseal_mj.batch import unit_dynamics

    env = envs.PneumaticSEAEnv(
        duration_s=0.01,
        perturb={
            "sea.piston_mass_kg": {"relative": 0.3},
            "sea.link_inertia_kgm2": {"relative": 0.3},
        },
    )
    nominal = unit_dynamics(env.pmodel.model, env.pmodel.units[0])
    _, info = env.reset(seed=2)
    drawn = info["parameters"]
    assert (
        abs(drawn["sea.piston_mass_kg"] / nominal[0] - 1) <= 0.3
        and drawn["sea.piston_mass_kg"] != nominal[0]
    )
    got = unit_dynamics(env._plant.model, env._plant.pmodel.units[0])
    assert got[0] == pytest.approx(drawn["sea.piston_mass_kg"], rel=1e-12)
    assert got[1] == pytest.approx(drawn["sea.link_inertia_kgm2"], rel=1e-12)


def test_extra_observations_are_the_true_pressures_and_piston_state():
    env = envs.PneumaticSEAEnv(
        model=model_path("arm2/arm2.xml"), duration_s=0.01, extra_observations=True
    )
    obs, info = env.reset(seed=0)
    obs, *_, info = env.step([30.0, -30.0])
    assert env.observation_space.contains(obs)
    assert obs["pressure_pa"][0::2] == pytest.approx(info["pressure_front_pa"])
    assert obs["pressure_pa"][1::2] == pytest.approx(info["pressure_back_pa"])
    assert np.array_equal(obs["piston"][0::2], info["x_m"])
    assert np.array_equal(obs["piston"][1::2], info["x_dot_m_s"])


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"control_period_s": 0.0}, "control period"),
        ({"control_period_s": 1.5e-4}, "whole number"),
        ({"duration_s": -1.0}, "duration"),
        ({"max_force_n": 0.0}, "max_force_n"),
        ({"max_force_n": float("nan")}, "max_force_n"),
        ({"error_weight": -1.0}, "error_weight"),
        ({"force_weight": "x"}, "force_weight"),
        ({"termination_penalty": float("inf")}, "termination_penalty"),
        ({"noise": "yes"}, "noise"),
        ({"friction": "sticky"}, "friction"),
        ({"velocity_estimate": "forward"}, "velocity estimate"),
        ({"reference": "sine:1"}, "trajectory"),
        ({"reference": ["constant:0", "constant:1"]}, "reference"),
        ({"initial_theta": [0.1, 0.2]}, "initial_theta"),
        ({"initial_x": "left"}, "initial_x"),
        ({"max_abs_angle_rad": 0.0}, "max_abs_angle_rad"),
        ({"perturb": {"sea.nope": {"relative": 0.1}}}, "nope"),
        ({"perturb": {"knee.air_mass_front_kg": {"relative": 0.1}}}, "knee"),
        ({"perturb": {"air_mass_front_kg": {"relative": 0.1}}}, "UNIT.FIELD"),
        ({"perturb": {"sea.air_mass_front_kg": {"relative": -0.1}}}, "relative"),
        (
            {"perturb": {"sea.air_mass_front_kg": {"relative": 0.1, "distribution": "cauchy"}}},
            "distribution",
        ),
        ({"perturb": {"sea.air_mass_front_kg": {"relative": 0.1, "sigma": 1}}}, "sigma"),
        ({"perturb": {"samples": 10}}, "UNIT.FIELD"),
        ({"render_mode": "depth"}, "render_mode"),
    ],
)
def test_bad_constructor_arguments_are_one_line_errors(kwargs, match):
    with pytest.raises(ParameterError, match=match) as exc:
        envs.PneumaticSEAEnv(**kwargs)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("seed", [-1, 1.5, "7"])
def test_bad_seed_is_a_parameter_error(seed):
    with pytest.raises(ParameterError, match="seed"):
        envs.PneumaticSEAEnv(duration_s=0.01).reset(seed=seed)
    with pytest.raises(ParameterError, match="seed"):
        envs.PneumaticSEAVectorEnv(2, duration_s=0.01).reset(seed=seed if seed != -1 else [0, -1])


def test_bad_model_is_a_model_error(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        envs.PneumaticSEAEnv(model=tmp_path / "missing.xml")


@pytest.mark.parametrize(
    "spec",
    [
        {"sea.volume_front_m3": {"relative": 50.0, "distribution": "normal"}},
        {"sea.piston_coulomb_n": {"relative": 0.5, "distribution": "normal"}},
        {"sea.volume_front_m3": {"relative": 1.0}},
        {"sea.vane_outer_radius_m": {"relative": 0.6}},
        {"sea.hinge_disturbance_phase_rad": {"relative": 0.1}},  # nominal 0
        {"sea.air_mass_front_kg": {"relative": 0.0}},
    ],
)
def test_a_spec_that_could_draw_an_unphysical_plant_is_refused_before_any_reset(spec):
    # the sweep's checks (perturb.parse_spec, nominal_values): refused at construction, not at
    # the unlucky reset
    with pytest.raises(ParameterError, match=next(iter(spec)).split(".")[1]) as exc:
        envs.PneumaticSEAEnv(duration_s=0.01, perturb=spec)
    assert "\n" not in str(exc.value)


DOC = Path(__file__).resolve().parents[1] / "docs" / "ENVS.md"


def test_the_docs_examples_run_and_print_what_they_say(capsys):
    runnable = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)
    assert len(runnable) == 5
    namespace = {}
    for block in runnable:
        exec(compile(block, str(DOC), "exec"), namespace)  # noqa: S102  the documented examples
    for value in namespace.values():  # the examples that do not end their episodes
        if isinstance(value, (gym.Env, gym.vector.VectorEnv)):
            value.close()
    out = capsys.readouterr().out
    # the printed output is the comment line right after each print
    expected = [
        line[2:].split("...")[0].rstrip(", ")
        for b in runnable
        for before, line in zip(b.splitlines(), b.splitlines()[1:], strict=False)
        if before.startswith("print(") and line.startswith("# ")
    ]
    assert len(expected) == 5 and all(e in out for e in expected), (expected, out)
    # ... and the TDE number is the one `pneuseal simulate` prints for the same settings
    assert main(["simulate", "--duration", "4", "--noise", "--seed", "0"]) == 0
    assert "RMS error 6.404e-04 rad" in capsys.readouterr().out
    assert "RMS error after 2 s: 6.403990e-04 rad" in out


def test_gymnasium_sync_vectorisation_autoresets_in_the_next_step():
    vec = gym.make_vec(SEA_ID, num_envs=3, vectorization_mode="sync", duration_s=0.005, noise=True)
    single = envs.PneumaticSEAEnv(duration_s=0.005, noise=True)
    obs, info = vec.reset(seed=10)
    assert np.array_equal(obs[1], single.reset(seed=11)[0])  # int seed s: env i gets s + i
    for _ in range(5):
        obs, reward, terminated, truncated, info = vec.step(np.full((3, 1), 25.0))
        assert np.array_equal(obs[1], single.step([25.0])[0])
    assert truncated.all() and not terminated.any() and (info["status"] == "completed").all()
    obs, reward, terminated, truncated, info = vec.step(np.full((3, 1), 25.0))  # the reset step
    assert (info["time_s"] == 0.0).all() and (reward == 0.0).all()
    vec.close()


# --- the vector environment ------------------------------------------------------------------


def assert_same(got, want, what):
    """Equal structure; numbers equal to 1e-10 (absolute), everything else exactly."""
    if isinstance(want, dict):
        assert set(got) == set(want), (what, sorted(set(got) ^ set(want)))
        for k in want:
            assert_same(got[k], want[k], f"{what}[{k!r}]")
        return
    if isinstance(want, tuple):
        assert isinstance(got, tuple) and len(got) == len(want), what
        for i, (g, w) in enumerate(zip(got, want, strict=False)):
            assert_same(g, w, f"{what}[{i}]")
        return
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape, (what, got.shape, want.shape)
    if want.dtype.kind == "f":
        assert got.dtype.kind == "f" and np.abs(got - want).max(initial=0.0) <= 1e-10, (
            what,
            got,
            want,
        )
    else:
        assert got.tolist() == want.tolist(), (what, got, want)


def compare_vector_with_single_envs(kwargs, actions_of, n_envs, n_steps, seed):
    """Step PneumaticSEAVectorEnv and Gymnasium's SyncVectorEnv of PneumaticSEAEnv side by side."""
    vec = envs.PneumaticSEAVectorEnv(n_envs, nthread=2, **kwargs)
    ref = gym.vector.SyncVectorEnv([lambda: envs.PneumaticSEAEnv(**kwargs) for _ in range(n_envs)])
    assert vec.metadata["autoreset_mode"] == ref.metadata["autoreset_mode"]
    assert vec.observation_space == ref.observation_space and vec.action_space == ref.action_space
    got, want = vec.reset(seed=seed), ref.reset(seed=seed)
    assert_same(got, want, "reset")
    ended = np.zeros(n_envs, dtype=int)
    statuses = set()
    for k in range(n_steps):
        a = actions_of(k)
        got, want = vec.step(a), ref.step(a)
        for name, g, w in zip(
            ("obs", "reward", "terminated", "truncated", "info"), got, want, strict=True
        ):
            assert_same(g, w, f"step {k} {name}")
        ended += got[2] | got[3]
        statuses.update(
            s.split(" ")[0] for s, t in zip(got[4]["status"], got[2], strict=False) if t
        )
    vec.close()
    ref.close()
    return ended, statuses


def test_vector_env_equals_single_envs_through_resets_collapses_and_divergences():
    kwargs = dict(
        duration_s=0.06,
        noise=True,
        max_abs_angle_rad=0.05,
        perturb={
            "sea.air_mass_front_kg": {"relative": 0.1},
            "sea.piston_disturbance_n": {"relative": 0.3, "distribution": "normal"},
        },
    )
    rng = np.random.default_rng(1)

    def actions(k):
        a = rng.uniform(-30.0, 30.0, (4, 1))
        a[2] = 5000.0  # crushes chamber 1 within 13 steps
        a[3] = 600.0  # drives the angle past 0.05 rad in about 41 steps
        return a

    ended, statuses = compare_vector_with_single_envs(kwargs, actions, 4, 200, seed=5)
    # every path was taken: truncations (envs 0, 1), collapses (2), divergences (3), resets
    assert ended[0] == ended[1] == 3 and ended[2] >= 10 and ended[3] >= 4
    assert statuses == {"chamber", "unit"}


def test_vector_env_equals_single_envs_on_the_arm():
    kwargs = dict(
        model=model_path("arm2/arm2.xml"), duration_s=0.03, noise=True, extra_observations=True
    )
    rng = np.random.default_rng(2)

    def actions(k):
        a = rng.uniform(-50.0, 50.0, (3, 2))
        a[1] = (-5000.0, 5000.0)
        return a

    ended, statuses = compare_vector_with_single_envs(kwargs, actions, 3, 70, seed=[3, 9, 4])
    assert ended[0] == 2 and ended[1] >= 4 and statuses == {"chamber"}


def test_vector_env_is_made_by_make_vec_and_resets_by_mask():
    vec = gym.make_vec(SEA_ID, num_envs=3, duration_s=0.01)
    assert isinstance(vec.unwrapped, envs.PneumaticSEAVectorEnv) and vec.num_envs == 3
    obs, info = vec.reset(seed=0)
    for _ in range(4):
        obs, *_ = vec.step(np.full((3, 1), 40.0))
    mask = np.array([False, True, False])
    obs2, info2 = vec.reset(options={"reset_mask": mask})
    assert (info2["time_s"] == [0.004, 0.0, 0.004]).all() and info2[
        "_time_s"
    ].tolist() == mask.tolist()
    assert np.array_equal(obs2[0], obs[0]) and not np.array_equal(obs2[1], obs[1])
    vec.close()
    assert mujoco.get_mjcb_passive() is None
    with pytest.raises(ParameterError, match="closed"):
        vec.reset(seed=0)


def test_vector_env_refuses_bad_input():
    with pytest.raises(ParameterError, match="num_envs"):
        envs.PneumaticSEAVectorEnv(0)
    with pytest.raises(ParameterError, match="max_force_n"):
        envs.PneumaticSEAVectorEnv(2, max_force_n=-1.0)
    with pytest.raises(ParameterError, match="mass matrix"):
        envs.PneumaticSEAVectorEnv(2, perturb={"sea.piston_mass_kg": {"relative": 0.1}})
    vec = envs.PneumaticSEAVectorEnv(2, duration_s=0.01)
    with pytest.raises(ParameterError, match="reset"):
        vec.step(np.zeros((2, 1)))
    with pytest.raises(ParameterError, match="first reset"):
        vec.reset(options={"reset_mask": np.array([True, False])})
    vec.reset(seed=0)
    with pytest.raises(ParameterError, match="environment 1, unit 'sea'.*finite"):
        vec.step(np.array([[1.0], [np.nan]]))
    with pytest.raises(ParameterError, match="per environment"):
        vec.step(np.zeros(3))
    with pytest.raises(ParameterError, match="seeds for 2"):
        vec.reset(seed=[1, 2, 3])
    obs, reward, *_, info = vec.step(np.array([[1e6], [10.0]]))  # clipped, as in the single env
    assert info["action_clipped"].tolist() == [True, False] and info["force_n"][0, 0] == 5000.0
    vec.close()


def test_bench_envs_prints_its_keys(capsys):
    """The benchmark script runs (tiny sizes; the numbers themselves are not judged here)."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "scripts" / "bench_envs.py"
    spec = importlib.util.spec_from_file_location("bench_envs", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    bench.main(["--duration", "0.05", "--repeats", "1", "--num-envs", "3", "--vector-steps", "5"])
    out = capsys.readouterr().out
    for key in (
        "env_steps_per_s",
        "env_step_to_simulate_sample_ratio",
        "vector_env_steps_per_s",
        "vector_to_single_speedup",
    ):
        assert re.search(rf"^{key} [0-9.]+", out, re.M), (key, out)
