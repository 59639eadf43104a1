"""The MuJoCo model against the independent numpy RK4 model of the same plant."""

import numpy as np
import pytest

from pneuseal_mj import runner
from pneuseal_mj.model import PneumaticModel
from pneuseal_mj.simulation import Settings


@pytest.mark.parametrize("uncertain", [True, False], ids=["friction+disturbance", "ideal"])
def test_open_loop_matches_numpy_rk4_for_3_s(uncertain):
    s = Settings(duration_s=3.0, friction=uncertain, disturbance=uncertain)
    a = runner.run(controller="open-loop", settings=s, plant="mujoco")
    b = runner.run(controller="open-loop", settings=s, plant="numpy")
    assert a.n_samples == b.n_samples == 3000
    # the plant really moves: 20 N at 1 Hz swings the link by more than 0.5 rad
    assert np.abs(a.theta).max() > 0.5
    # the same classical RK4 on the same equations: differences are round-off, far below 1e-8
    assert np.abs(a.theta - b.theta).max() <= 1e-8
    assert np.abs(a.x - b.x).max() <= 1e-8
    assert np.abs(a.theta_ddot - b.theta_ddot).max() <= 1e-6  # [rad/s^2], O(10) in size


def test_numpy_plant_detects_a_different_model():
    # the cross-check is sensitive: 1 % more air in circuit 1 is visible within 3 s
    pm = PneumaticModel.load()
    s = Settings(duration_s=3.0)
    a = runner.run(pm, controller="open-loop", settings=s, plant="mujoco")
    from dataclasses import replace
    from pneuseal_mj.plants import NumpyPlant
    from pneuseal_mj.simulation import simulate
    from pneuseal_mj.trajectories import Cosine
    import controllers
    p = replace(pm.units[0].params, air_mass_front_kg=pm.units[0].params.air_mass_front_kg * 1.01)
    b = simulate(NumpyPlant([p]), [controllers.OpenLoop()], [Cosine()], [p], s)
    assert np.abs(a.theta - b.theta).max() > 1e-4


def test_numpy_plant_takes_its_inertias_from_the_model_and_refuses_coupled_ones():
    from pneuseal_mj.errors import ParameterError
    from pneuseal_mj.model import model_path
    from pneuseal_mj.plants import NumpyPlant
    p = NumpyPlant.from_model(PneumaticModel.load())
    assert p.B == pytest.approx([1.5], abs=1e-12) and p.I == pytest.approx([0.04], abs=1e-12)
    assert p.mgh == pytest.approx([2.0], abs=1e-12)
    with pytest.raises(ParameterError, match="couples its joints"):
        runner.run(str(model_path("arm2/arm2.xml")), plant="numpy", settings=Settings(duration_s=0.01))
