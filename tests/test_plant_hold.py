"""The MuJoCo plant's per-sample hold reuses the forward pass of its observation: the same numbers
as plain ``mujoco.mj_step``, bit for bit.

``MuJoCoPlant.hold`` steps the first physics step of a hold from the actuation stage on
(``mj_forwardSkip`` at mjSTAGE_VEL) when ``observe_state`` has just computed the state's
position and velocity stages. The reference here is the sampled-data loop written with MuJoCo's
own calls only (``mj_forward`` to observe, the command into ``ctrl``, ``mj_step`` for the hold),
sharing no code with the plant; both see the same commands, which depend on the observed
acceleration, so any difference in a step would feed back into every later sample.
"""

import math

import mujoco
import numpy as np
import pytest

from pneuseal_mj import runner
from pneuseal_mj.callback import PneumaticForces
from pneuseal_mj.errors import DivergenceError, MuJoCoError
from pneuseal_mj.model import PneumaticModel, model_path
from pneuseal_mj.plants import MuJoCoPlant
from pneuseal_mj.simulation import Settings

MOTOR = '<motor name="piston_motor" joint="piston_slide" gear="1"/>'
ARM2 = model_path("arm2/arm2.xml")


def command(k, acc):
    """A command [N] per unit that depends on the sample and on the observed accelerations."""
    return [40.0 * math.sin(0.01 * k + u) - 1e-3 * a for u, a in enumerate(acc)]


def reference_run(pm, n, nsub):
    """(qpos, qvel, qacc observed, time) per sample, with MuJoCo's calls only."""
    m, d = pm.model, pm.make_data()
    forces = PneumaticForces(pm)
    forces.prepare(d)
    units = pm.units
    out = []
    with forces:
        for k in range(n):
            mujoco.mj_forward(m, d)
            acc = [float(d.qacc[u.hinge_dof]) for u in units]
            out.append((d.qpos.copy(), d.qvel.copy(), d.qacc.copy(), d.time))
            for u, f in zip(units, command(k, acc), strict=True):
                d.ctrl[u.actuator] = f
            mujoco.mj_step(m, d, nsub)
    return out


def plant_run(pm, n, nsub):
    plant = MuJoCoPlant(pm)
    nu = len(pm.units)
    out = []
    with plant:
        for k in range(n):
            state = plant.observe_state()
            d = plant.data
            out.append((d.qpos.copy(), d.qvel.copy(), d.qacc.copy(), d.time))
            plant.hold(command(k, state[2 * nu : 3 * nu]), nsub)
    return out


@pytest.mark.parametrize(
    "model",
    [
        "bundled",
        "ctrlrange",  # the command is clamped: set_command asks MuJoCo for the applied force
        "arm2",  # two units and joints the units do not drive
    ],
)
def test_hold_steps_as_mj_step_does(model, tmp_path):
    if model == "bundled":
        pm = PneumaticModel.load()
    elif model == "arm2":
        pm = PneumaticModel.load(ARM2)
    else:
        text = model_path().read_text()
        assert MOTOR in text
        for other in model_path().parent.iterdir():  # the scene and what it includes
            if other.is_file() and other.name != model_path().name:
                (tmp_path / other.name).write_bytes(other.read_bytes())
        path = tmp_path / model_path().name
        path.write_text(text.replace(MOTOR, MOTOR.replace("/>", ' ctrlrange="-10 10"/>')))
        pm = PneumaticModel.load(path)
    n, nsub = 400, 10
    ref, got = reference_run(pm, n, nsub), plant_run(pm, n, nsub)
    for k, (a, b) in enumerate(zip(ref, got, strict=True)):
        for x, y in zip(a[:3], b[:3], strict=True):
            assert np.array_equal(x, y), f"sample {k} differs"  # bit for bit: no tolerance
        assert a[3] == b[3]
    assert not np.array_equal(ref[0][0], ref[-1][0])  # the state did move


def test_a_reset_on_the_first_step_is_still_reported(sea):
    """A non-finite velocity makes MuJoCo's check reset the data on the hold's first step: the
    reused forward pass is then discarded, and the reset is a DivergenceError naming it."""
    plant = MuJoCoPlant(sea)
    with plant:
        plant.advance(10)  # off t = 0, where the clock cannot tell a reset
        plant.observe_state()
        plant.data.qvel[sea.units[0].slide_dof] = np.nan
        with pytest.raises(DivergenceError, match="reset the simulation.*QVEL"):
            plant.hold([0.0], 10)


def test_a_hold_without_a_fresh_observation_steps_in_full(sea):
    """The forward pass is reused once: a second hold without an observation in between (the
    state has moved) steps as plain mj_step."""
    m, d = sea.model, sea.make_data()
    forces = PneumaticForces(sea)
    forces.prepare(d)
    with forces:
        mujoco.mj_forward(m, d)
        for f in (30.0, -20.0, 10.0):
            d.ctrl[sea.units[0].actuator] = f
            mujoco.mj_step(m, d, 10)
        want = d.qpos.copy(), d.qvel.copy()
    plant = MuJoCoPlant(sea)
    with plant:
        plant.observe_state()
        for f in (30.0, -20.0, 10.0):
            plant.hold([f], 10)
        assert np.array_equal(plant.data.qpos, want[0])
        assert np.array_equal(plant.data.qvel, want[1])


def test_the_observation_is_the_picked_state():
    """``observe_state`` (the native forward pass and copy) gives theta, theta_dot,
    theta_ddot, x, x_dot of every unit as MuJoCo's arrays hold them after ``mj_forward``."""
    pm = PneumaticModel.load(ARM2)
    plant = MuJoCoPlant(pm)
    with plant:
        plant.hold([25.0, -15.0], 37)
        state = plant.observe_state()
        d = plant.data
        want = [d.qpos[u.hinge_qpos] for u in pm.units]
        want += [d.qvel[u.hinge_dof] for u in pm.units] + [d.qacc[u.hinge_dof] for u in pm.units]
        want += [d.qpos[u.slide_qpos] for u in pm.units] + [d.qvel[u.slide_dof] for u in pm.units]
        assert state == tuple(float(v) for v in want)
        mujoco.mj_forward(pm.model, d)  # the bindings' forward pass: the same acceleration
        assert state[4:6] == tuple(float(d.qacc[u.hinge_dof]) for u in pm.units)


def test_mujocos_errors_raise_as_through_the_bindings_and_the_process_goes_on(sea):
    """An ``mju_error`` inside the native hold (here: an integrator MuJoCo does not know) is a
    ``MuJoCoError`` with the bindings' message, not MuJoCo's default of printing and exiting;
    afterwards both the plant's and the bindings' calls work and report errors."""
    m = sea.model
    d = sea.make_data()
    with pytest.raises(mujoco.FatalError) as bindings:
        m.opt.integrator = 99
        try:
            mujoco.mj_step(m, d)
        finally:
            m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    assert str(bindings.value) == "mj_step: invalid integrator"
    plant = MuJoCoPlant(sea)
    with plant:
        plant.observe_state()
        plant.hold([5.0], 10)
        m.opt.integrator = 99
        try:
            with pytest.raises(MuJoCoError) as native:
                plant.hold([5.0], 10)  # its first step is RK4's own call; the rest mj_step's
        finally:
            m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
        assert str(native.value) == (
            "MuJoCo stopped the steps to t = 0.0020 s with an error: mj_step: invalid integrator"
        )
        t = plant.time
        plant.observe_state()
        plant.hold([5.0], 10)
        assert plant.time == pytest.approx(t + 10 * sea.timestep)
    with pytest.raises(mujoco.FatalError, match="supported RK orders"):
        mujoco.mj_RungeKutta(m, d, 3)  # the bindings' own interception still in place


def test_a_mujoco_error_stops_a_single_run_with_its_samples_kept(sea):
    """A run whose model MuJoCo refuses to step on (the integrator made invalid after sample
    10) stops with ``MuJoCoError``; its rows up to the failing hold are kept (that hold's row
    holds the state at t_11 and its command) and the status names MuJoCo's message."""

    def spoil(k, plant):
        if k == 10:
            plant.model.opt.integrator = 99

    try:
        with pytest.raises(MuJoCoError) as stop:
            runner.run(sea, settings=Settings(duration_s=0.1), on_sample=spoil)
    finally:
        sea.model.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    result = stop.value.result
    assert result.n_samples == 12
    assert np.isfinite(result.series["theta"]).all()
    assert "mj_step: invalid integrator" in result.status


def test_warnings_inside_the_native_hold_reach_the_warning_handler(sea):
    """MuJoCo's warnings pass on to the handler that was active (here ``mju_user_warning``),
    as they do through the bindings."""
    got = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(got.append)
    try:
        plant = MuJoCoPlant(sea)
        with plant:
            plant.advance(10)
            plant.data.qvel[sea.units[0].slide_dof] = np.nan
            with pytest.raises(DivergenceError):
                plant.hold([0.0], 10)
    finally:
        mujoco.set_mju_user_warning(previous)
    assert len(got) == 1 and got[0].startswith("Nan, Inf or huge value in QVEL")


def test_two_plants_in_one_process_step_their_own_data(sea):
    """Each plant's native calls are bound to its own model and data: two plants held
    alternately end where each ends alone."""
    alone = []
    for f in (30.0, -30.0):
        plant = MuJoCoPlant(sea)
        with plant:
            for _ in range(50):
                plant.observe_state()
                plant.hold([f], 10)
            alone.append(plant.data.qpos.copy())
    a, b = MuJoCoPlant(sea), MuJoCoPlant(PneumaticModel.load())
    with a, b:
        for _ in range(50):
            a.observe_state()
            b.observe_state()
            a.hold([30.0], 10)
            b.hold([-30.0], 10)
    assert np.array_equal(a.data.qpos, alone[0]) and np.array_equal(b.data.qpos, alone[1])
    assert not np.array_equal(alone[0], alone[1])
