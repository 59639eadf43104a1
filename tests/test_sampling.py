"""Sampled-data loop: zero-order hold, causality, sensors, noise, references."""

import math

import numpy as np
import pytest

import controllers
from controllers.base import Controller, poly_gains, repeated_pole_gains
from pneuseal_mj import runner
from pneuseal_mj.errors import DivergenceError, ParameterError
from pneuseal_mj.model import model_path
from pneuseal_mj.plants import NumpyPlant
from pneuseal_mj.sensors import DifferentiatingSensor
from pneuseal_mj.simulation import Settings, simulate
from pneuseal_mj.trajectories import Constant, Cosine, MinimumSnap, from_spec

DT = Settings().control_period_s  # the loop's sample period: controllers are given it


class Recorder(Controller):
    """Records what it is given; commands a step at sample 5."""

    signals = ("seen_position",)

    def __init__(self, dt=1e-3):
        self.dt = dt
        self.seen = []

    def reset(self):
        self.seen = []

    def update(self, t, y, ref):
        self.seen.append((t, y))
        return 10.0 if len(self.seen) > 5 else 0.0

    def signal_values(self):
        return (self.seen[-1][1].position,)


def test_zero_order_hold_and_causality(table1):
    rec = Recorder()
    r = simulate(
        NumpyPlant(str(model_path()), friction=False, disturbance=False),
        [rec],
        [Constant()],
        [table1],
        Settings(duration_s=0.02),
    )
    assert r.n_samples == 20 and r.t[1] == pytest.approx(1e-3)
    # command computed at t_k is row k; it acts only from t_k on: the piston accelerates after
    # sample 5 and samples 0..5 are unaffected (the plant is at rest with a 0.014 N residual)
    assert r.force[5, 0] == 10.0 and r.force[4, 0] == 0.0
    assert abs(r.x_dot[5, 0]) < 1e-4
    # over one held sample 10 N gives the 1.5 kg piston 10 / 1.5 * 1e-3 m/s; the spring
    # (k_x ~ 680 N/m, x ~ 1e-6 m) changes that by far less than 1 %
    assert r.x_dot[6, 0] - r.x_dot[5, 0] == pytest.approx(10.0 / 1.5 * 1e-3, rel=0.01)
    # the controller saw the state of row k at t_k
    assert [t for t, _ in rec.seen] == pytest.approx(list(r.t))
    assert np.array_equal(r.signals[0]["seen_position"], r.theta[:, 0])


def test_sensor_differences_of_a_polynomial():
    # exact for a cubic: backward differences of p(t) = t^3 and a(t) = 6 t
    s = DifferentiatingSensor(0.01)
    for k in range(5):
        t = 0.01 * k
        y = s.measure(t**3, 6 * t)
    t = 0.04
    assert y.velocity == pytest.approx((t**3 - (t - 0.01) ** 3) / 0.01)
    assert y.jerk == pytest.approx(6.0) and y.snap == pytest.approx(0.0, abs=1e-9)


def test_noise_is_seeded_and_has_the_paper_sigma():
    s = Settings(duration_s=2.0, noise=True, seed=3)
    a = runner.run(controller="tde", settings=s)
    b = runner.run(controller="tde", settings=s)
    c = runner.run(controller="tde", settings=Settings(duration_s=2.0, noise=True, seed=4))
    assert np.array_equal(a.force, b.force) and not np.array_equal(a.force, c.force)
    n = a.theta_meas - a.theta
    # std of 2000 samples estimates sigma within ~3 / sqrt(2 * 2000) = 5 % (3 sigma)
    assert n.std() == pytest.approx(0.005**2, rel=0.05)


def test_references_have_consistent_derivatives():
    for ref in (Cosine(), MinimumSnap(0.0, 1.0, 2.0, 0.5), from_spec("cosine:0.3:2:0.1")):
        for t in (0.3, 0.9, 1.7):
            h = 1e-5
            d0 = np.array(ref.derivatives(t))
            dp, dm = np.array(ref.derivatives(t + h)), np.array(ref.derivatives(t - h))
            # central differences, error ~ h^2 |q^(5)| / 6 ~ 1e-9 for these amplitudes
            assert (dp[:4] - dm[:4]) / (2 * h) == pytest.approx(d0[1:], rel=1e-6, abs=1e-6)
    assert Cosine().derivatives(0.0)[:2] == (0.0, 0.0)
    ms = MinimumSnap(0.0, 1.0, 2.0)
    assert ms.derivatives(0.0) == (0.0, 0.0, 0.0, 0.0, 0.0)
    assert ms.derivatives(2.0)[0] == pytest.approx(1.0) and ms.derivatives(3.0)[1:] == (0.0,) * 4
    with pytest.raises(ParameterError):
        from_spec("spiral:1")


def test_pole_placement_gains():
    assert repeated_pole_gains(1 / 15, 4) == pytest.approx((60, 1350, 13500, 50625))
    # any pole polynomial, highest power first: (1 + s/15)^4 expanded, not monic
    tau = 1 / 15
    assert poly_gains([tau**4, 4 * tau**3, 6 * tau**2, 4 * tau, 1]) == pytest.approx(
        repeated_pole_gains(tau, 4), rel=1e-12
    )
    assert poly_gains([1, 3, 2]) == (3, 2)  # poles at -1, -2
    with pytest.raises(ValueError):
        repeated_pole_gains(1e-90, 5)  # gains overflow: a named error, not inf
    g = repeated_pole_gains(0.05, 5)
    roots = np.roots([1, *g])
    assert np.allclose(roots, -20.0, rtol=1e-2)  # five-fold root: numerically spread ~ eps^(1/5)


def test_diverging_controller_stops_with_partial_results(table1):
    # beta_bar far below beta / 2 makes the TDE loop's discrete gain |1 - beta/beta_bar| > 1
    c = controllers.TDE(DT, beta_bar=40.0)
    with pytest.raises(DivergenceError) as info:
        simulate(
            NumpyPlant(str(model_path())),
            [c],
            [Cosine()],
            [table1],
            Settings(duration_s=2.0, max_abs_force_n=1e5),
        )
    r = info.value.result
    assert 2 < r.n_samples < 2000
    assert np.isfinite(r.force).all() and np.abs(r.force).max() <= 1e5
    assert "diverged" in str(info.value)


@pytest.mark.parametrize("mode", [True, False, "viscous"])
def test_friction_modes_are_accepted(mode):
    assert Settings(friction=mode).validate().friction is mode


@pytest.mark.parametrize("value", [1, 0, 1.0, 0.0, "coulomb", None])
def test_friction_is_a_mode_not_a_number(value):
    """1 == True and 0.0 == False: a membership test let them through to the plant."""
    with pytest.raises(ParameterError, match="friction must be True, False or 'viscous'"):
        Settings(friction=value).validate()


def test_settings_validation():
    with pytest.raises(ParameterError):
        Settings(duration_s=-1).validate()
    with pytest.raises(ParameterError, match="whole number"):
        runner.run(settings=Settings(duration_s=0.1, control_period_s=1.5e-4))
    with pytest.raises(ParameterError, match="unknown controller"):
        runner.make_controller("pid", 1e-3)
    with pytest.raises(ParameterError, match="takes no option"):
        runner.make_controller("tde", 1e-3, {"gain": 1})
    assert math.isfinite(runner.make_controller("tde", 1e-3).gains[0])


def test_lag_compensated_velocity_is_second_order():
    # theta = sin(w t): the backward difference lags by (L/2) a; adding (L/2) a leaves O(L^2)
    w, L = 3.0, 1e-3
    errs = {}
    for kind in ("backward", "lag-compensated"):
        s = DifferentiatingSensor(L, kind)
        for k in range(50):
            t = k * L
            y = s.measure(math.sin(w * t), -w * w * math.sin(w * t))
        errs[kind] = abs(y.velocity - w * math.cos(w * t))
    a = w * w * abs(math.sin(w * t))
    assert errs["backward"] == pytest.approx(L / 2 * a, rel=0.01)
    assert errs["lag-compensated"] < L**2 * w**3  # the O(L^2) remainder, here ~ L^2 w^3 / 6
    with pytest.raises(ParameterError):
        DifferentiatingSensor(L, "central")


def test_controllers_package_imports_without_mujoco():
    import subprocess
    import sys

    code = (
        "import sys, controllers, controllers.eso, controllers.tde_learning, controllers.tde_lpf; "
        "bad = [m for m in sys.modules "
        "if m.split('.')[0] in ('mujoco', 'pneuseal_mj', 'numba', 'rerun')]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def test_mujoco_autoreset_is_a_divergence(sea):
    from pneuseal_mj.plants import MuJoCoPlant

    plant = MuJoCoPlant(sea)
    with plant:
        plant.advance(10)
        plant.data.qfrc_applied[sea.units[0].hinge_dof] = 1e200  # MuJoCo resets on huge qacc
        with pytest.raises(DivergenceError, match="reset the simulation.*QACC"):
            plant.advance(10)


class FailingAt(Controller):
    def __init__(self, dt=1e-3, sample=300):
        self.dt, self.sample = dt, sample

    def reset(self):
        self.k = 0

    def update(self, t, y, ref):
        self.k += 1
        if self.k > self.sample:
            raise RuntimeError("controller bug")
        return 1.0


class EndRecorder:
    record_body_poses = False

    def begin(self, result):
        pass

    def chunk(self, result, start, stop):
        pass

    def end(self, result):
        self.final = result


def test_a_raising_controller_stops_the_run_and_reaches_the_logger_with_its_reason(sea, table1):
    from pneuseal_mj.errors import ControllerError
    from pneuseal_mj.plants import MuJoCoPlant

    log = EndRecorder()
    with pytest.raises(ControllerError) as info:
        simulate(
            MuJoCoPlant(sea),
            [FailingAt()],
            [Constant()],
            [table1],
            Settings(duration_s=1.0),
            logger=log,
        )
    r = log.final
    assert r is info.value.result
    # the class, the exception's type and message and the sample time, in one line
    assert r.n_samples == 300 and r.status == (
        "controller FailingAt (unit 'sea') raised RuntimeError: controller bug at t = 0.3000 s"
    )
    assert np.all(r.p1 > 5e4)  # derived series filled for the rows after the last chunk too


def test_controller_settings_are_constructor_arguments():
    c = controllers.TDE(DT, beta_bar=300.0)
    c.update(0.0, controllers.Measurement(0, 0, 0, 0, 1e3), (0.1, 0, 0, 0, 0))
    assert c.settings() == {"beta_bar": 300.0, "tau_c": 1 / 15}


def test_noise_prefix_does_not_depend_on_the_duration():
    a = runner.run(settings=Settings(duration_s=0.5, noise=True, seed=7))
    b = runner.run(settings=Settings(duration_s=1.0, noise=True, seed=7))
    assert np.array_equal(a.force, b.force[:500]) and np.array_equal(
        a.theta_meas, b.theta_meas[:500]
    )


def test_sensor_startup_conventions():
    L = 1e-3
    acc = [0.0, 2.0, 5.0, 9.0]
    pos = [0.0, 1e-6, 4e-6, 9e-6]
    d, z = DifferentiatingSensor(L), DifferentiatingSensor(L, startup="zero")
    md = [d.measure(p, a) for p, a in zip(pos, acc, strict=False)]
    mz = [z.measure(p, a) for p, a in zip(pos, acc, strict=False)]
    # difference: snap(1) = (a1 - a0) / L^2 from the zero jerk assumed before sample 0
    assert md[1].snap == pytest.approx((acc[1] - acc[0]) / L**2)
    # zero: nothing derived at sample 0, no snap at sample 1, identical from sample 2 on
    assert mz[0].velocity == mz[0].jerk == mz[0].snap == 0.0
    assert mz[1].snap == 0.0 and mz[1].jerk == pytest.approx((acc[1] - acc[0]) / L)
    assert mz[1].velocity == md[1].velocity
    assert mz[2:] == md[2:]
    lag = DifferentiatingSensor(L, "lag-compensated", startup="zero").measure(0.0, 3.0)
    assert lag.velocity == 0.0  # even the (L/2) a lead waits for a position difference
    with pytest.raises(ParameterError):
        DifferentiatingSensor(L, startup="none")
    with pytest.raises(ParameterError):
        Settings(sensor_startup="none").validate()
    r = runner.run(settings=Settings(duration_s=0.01, sensor_startup="zero"))
    assert r.settings["sensor_startup"] == "zero"
