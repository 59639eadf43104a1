"""A failure inside an environment names the time of the sample whose hold failed, as the same
failure in ``simulate`` does: the single environment's sample index, and in the vector
environment each environment's own (they reset one by one)."""

import numpy as np
import pytest

from pneuseal_mj import envs
from pneuseal_mj.model import model_path

MOTOR = '<motor name="piston_motor" joint="piston_slide" gear="1"/>'
PISTON = '<inertial pos="0 0 0" mass="1.5" diaginertia="1e-3 1e-3 1e-3"/>'
PUSH_N = 150.0  # times the gear of 1e4: 1.5e6 N applied, above the loop's 1e6 N bound


@pytest.fixture(scope="module")
def geared_model(tmp_path_factory):
    """The bundled SEA with a gear of 1e4 on its motor (so an allowed action gives an applied
    force above the loop's bound) and a 1e7 kg piston (so that force does not collapse a
    chamber within the hold, which would be reported first)."""
    text = model_path().read_text()
    assert MOTOR in text and PISTON in text
    text = text.replace(MOTOR, MOTOR.replace('gear="1"', 'gear="1e4"'))
    text = text.replace(PISTON, PISTON.replace('mass="1.5"', 'mass="1e7"'))
    folder = tmp_path_factory.mktemp("geared")
    for other in model_path().parent.iterdir():  # the scene and anything it includes
        if other.is_file() and other.name != model_path().name:
            (folder / other.name).write_bytes(other.read_bytes())
    path = folder / model_path().name
    path.write_text(text)
    return path


def _message(k):
    return (
        f"unit 'sea': applied motor force 1.5e+06 N at t = {k * 1e-3:.4f} s exceeds 1e+06 N "
        "(check the actuator's gear)"
    )


def test_the_single_environment_names_the_failing_sample(geared_model):
    env = envs.PneumaticSEAEnv(model=geared_model, max_force_n=1000.0)
    env.reset(seed=0)
    for _ in range(5):  # samples 0..4 hold zero force
        _, _, terminated, _, _ = env.step(np.zeros(1))
        assert not terminated
    _, _, terminated, _, info = env.step(np.array([PUSH_N]))  # sample 5
    assert terminated
    assert info["status"] == _message(5)  # was t = 0.0000 s: the loop's index never moved
    env.close()


def test_each_vector_environment_names_its_own_sample(geared_model):
    venv = envs.PneumaticSEAVectorEnv(3, model=geared_model, max_force_n=1000.0, nthread=1)
    venv.reset(seed=0)
    zero = np.zeros((3, 1))
    for _ in range(3):
        venv.step(zero)
    venv.reset(options={"reset_mask": np.array([False, True, False])})  # env 1 back to k = 0
    for _ in range(2):
        venv.step(zero)
    # env 0 and env 2 are at sample 5, env 1 at sample 2
    push = np.array([[0.0], [PUSH_N], [PUSH_N]])
    _, _, terminated, _, info = venv.step(push)
    assert list(terminated) == [False, True, True]
    assert list(info["status"]) == ["running", _message(2), _message(5)]
    venv.close()
