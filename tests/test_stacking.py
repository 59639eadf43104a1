"""One implementation per algorithm: a stack of controllers/sensors equals the single objects."""

import numpy as np
import pytest

from pneuseal_mj import controllers as ctl
from pneuseal_mj.controllers.base import Measurement
from pneuseal_mj.errors import ParameterError
from pneuseal_mj.sensors import DifferentiatingSensor
from pneuseal_mj.simulation import Settings

DT = Settings().control_period_s  # the loop's sample period: controllers are given it

MAKERS = {
    "tde": lambda i: ctl.TDE(DT, beta_bar=200.0 + 50 * i, tau_c=1 / (12 + i)),
    "tde-learning": lambda i: ctl.TDELearning(DT, gamma=0.02 * i, tau_l=1 / (15 + 2 * i)),
    "tde-lpf": lambda i: ctl.TDELowPass(
        DT, lpf_cutoff_rad_s=1000.0 + 200 * i, gamma=0.01 * (i % 2)
    ),
    "eso": lambda i: ctl.ESO(DT, b0=140.0 + 5 * i, tau_o=1 / (100 + 50 * i)),
    "open-loop": lambda i: ctl.OpenLoop(DT, amplitude_n=5.0 + i, frequency_hz=0.5 * i),
    # constructor-time options: whatever they compute is stacked as computed
    "eso-mixed-discretisations": lambda i: ctl.ESO(
        DT, tau_o=1 / (100 + 50 * i), discretization=("foh", "zoh", "euler")[i % 3]
    ),
    "tde-learning-readings": lambda i: ctl.TDELearning(
        DT, gamma=0.03, learning_gains=("normalized", "all-monic")[i % 2]
    ),
}


@pytest.mark.parametrize("name", sorted(MAKERS))
def test_a_stack_equals_each_controller_alone(name):
    n, steps = 5, 120
    rng = np.random.default_rng(7)
    ms = rng.normal(size=(steps, n, 5)) * np.array([1e-2, 1e-1, 1.0, 10.0, 100.0])
    refs = rng.normal(size=(steps, n, 5))
    singles = [MAKERS[name](i) for i in range(n)]
    stacked = type(singles[0]).stack([MAKERS[name](i) for i in range(n)])
    for c in singles:
        c.reset()
    for k in range(steps):
        t = 1e-3 * k
        alone = [
            c.update(t, Measurement(*ms[k, i]), tuple(refs[k, i])) for i, c in enumerate(singles)
        ]
        together = stacked.update(t, Measurement(*ms[k].T), tuple(refs[k].T))
        # same operations in the same order; the ESO's matrix product may round differently
        np.testing.assert_allclose(np.broadcast_to(together, (n,)), alone, rtol=1e-13, atol=1e-12)
        for j, v in enumerate(stacked.signal_values()):
            np.testing.assert_allclose(
                np.broadcast_to(v, (n,)),
                [c.signal_values()[j] for c in singles],
                rtol=1e-13,
                atol=1e-12,
            )


def test_a_stack_does_not_share_state_with_its_first_controller():
    a, b = ctl.ESO(DT), ctl.ESO(DT, tau_o=1 / 80)
    s = ctl.ESO.stack([a, b])
    a.reset()
    y = Measurement(0.1, 0, 0, 0, 0)
    s.update(0.0, Measurement(*(np.array([0.3, 0.4]),) * 5), ((0.0,) * 5))
    a.update(0.0, y, (0.0,) * 5)
    assert a.signal_values()[0] == 0.1 and s.signal_values()[0].tolist() == [0.3, 0.4]


def test_stacking_needs_one_class_and_one_period():
    with pytest.raises(ValueError, match="TDE instances only"):
        ctl.TDE.stack([ctl.TDE(DT), ctl.ESO(DT)])
    with pytest.raises(ValueError, match="one sampling period"):
        ctl.TDE.stack([ctl.TDE(dt=1e-3), ctl.TDE(dt=2e-3)])


@pytest.mark.parametrize("startup", ["difference", "zero"])
def test_stacked_sensors_equal_single_sensors(startup):
    kinds = ["backward", "lag-compensated", "backward"]
    singles = [DifferentiatingSensor(1e-3, k, startup) for k in kinds]
    stacked = DifferentiatingSensor.stack([DifferentiatingSensor(1e-3, k, startup) for k in kinds])
    rng = np.random.default_rng(3)
    for k in range(6):
        pos, acc = rng.normal(size=(2, 3))
        alone = np.array([s.measure(p, a) for s, p, a in zip(singles, pos, acc, strict=False)])
        together = np.array([np.broadcast_to(v, (3,)) for v in stacked.measure(pos, acc)]).T
        assert np.array_equal(alone, together)
        if startup == "zero" and k == 0:
            assert np.all(together[:, 1:2] == 0) and np.all(together[:, 3:] == 0)
        if startup == "zero" and k == 1:
            assert np.all(together[:, 4] == 0) and np.all(together[:, 3] != 0)


def test_zero_startup_semantics():
    s = DifferentiatingSensor(0.5, "lag-compensated", "zero")
    m0 = s.measure(1.0, 2.0)
    assert (m0.velocity, m0.jerk, m0.snap) == (0.0, 0.0, 0.0)
    m1 = s.measure(2.0, 4.0)
    assert m1.velocity == (2.0 - 1.0) / 0.5 + 0.25 * 4.0 and m1.jerk == 4.0 and m1.snap == 0.0
    m2 = s.measure(2.0, 4.0)
    assert m2.jerk == 0.0 and m2.snap == (0.0 - 4.0) / 0.5
    d = DifferentiatingSensor(0.5, "lag-compensated")
    assert d.measure(1.0, 2.0).velocity == 0.25 * 2.0  # "difference": lead * acceleration
    with pytest.raises(ParameterError, match="start-up"):
        DifferentiatingSensor(0.5, startup="guess")
