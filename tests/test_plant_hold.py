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

from pneuseal_mj.callback import PneumaticForces
from pneuseal_mj.errors import DivergenceError
from pneuseal_mj.model import PneumaticModel, model_path
from pneuseal_mj.plants import MuJoCoPlant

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
