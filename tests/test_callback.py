"""The process-global passive callback: correct forces, one owner, restored on every exit path."""

import math

import mujoco
import numpy as np
import pytest

from pneuseal_mj import gas, runner
from pneuseal_mj.callback import PneumaticForces
from pneuseal_mj.errors import CallbackSlotError, ChamberCollapseError
from pneuseal_mj.model import PneumaticModel, model_path
from pneuseal_mj.simulation import Settings


def expected_passive(p, t, x, th, xd, thd):
    F, tau, _, _ = gas.coupling(x, th, *p.geometry(), p.ambient_pressure_pa)
    f_piston = (F + gas.friction(xd, p.piston_viscous_ns_per_m, p.piston_coulomb_n)
                + gas.disturbance(t, p.piston_disturbance_n, p.piston_disturbance_omega_rad_s,
                                  p.piston_disturbance_phase_rad))
    t_hinge = (tau + gas.friction(thd, p.hinge_viscous_nms_per_rad, p.hinge_coulomb_nm)
               + gas.disturbance(t, p.hinge_disturbance_nm, p.hinge_disturbance_omega_rad_s,
                                 p.hinge_disturbance_phase_rad))
    return f_piston, t_hinge


def test_compiled_forces_equal_the_pure_functions(sea):
    m, d = sea.model, sea.make_data()
    u = sea.units[0]
    rng = np.random.default_rng(1)
    with PneumaticForces(sea):
        for _ in range(20):
            t, x, th, xd, thd = rng.uniform([0, -0.05, -1, -1, -3], [5, 0.05, 1, 1, 3])
            d.time, d.qpos[[0, 1]], d.qvel[[0, 1]] = t, (x, th), (xd, thd)
            mujoco.mj_forward(m, d)
            fp, th_ = expected_passive(u.params, t, x, th, xd, thd)
            # same arithmetic compiled by numba: agreement to a few ulps (fused multiply-add)
            assert d.qfrc_passive[u.slide_dof] == pytest.approx(fp, rel=1e-13, abs=1e-12)
            assert d.qfrc_passive[u.hinge_dof] == pytest.approx(th_, rel=1e-13, abs=1e-12)
    assert mujoco.get_mjcb_passive() is None


def test_slot_restored_after_exception(sea):
    with pytest.raises(RuntimeError):
        with PneumaticForces(sea):
            assert mujoco.get_mjcb_passive() is not None
            raise RuntimeError("boom")
    assert mujoco.get_mjcb_passive() is None


def test_foreign_callback_is_not_overwritten(sea):
    def foreign(m, d):
        pass
    mujoco.set_mjcb_passive(foreign)
    try:
        with pytest.raises(CallbackSlotError, match="taken"):
            with PneumaticForces(sea):
                pass
        assert mujoco.get_mjcb_passive() is foreign
    finally:
        mujoco.set_mjcb_passive(None)


def test_same_model_twice_is_refused(sea):
    with PneumaticForces(sea):
        with pytest.raises(CallbackSlotError, match="already active"):
            with PneumaticForces(sea):
                pass
        assert mujoco.get_mjcb_passive() is not None  # the outer one still holds the slot
    assert mujoco.get_mjcb_passive() is None


def test_two_models_each_get_their_own_parameters(sea):
    # model B: twice the air in circuit 1 -> a different force at the same state
    xml = model_path().read_text().replace("3.6123e-4 3.6123e-4", "7.2246e-4 3.6123e-4")
    other = PneumaticModel(mujoco.MjModel.from_xml_string(xml), source="B")
    da, db = sea.make_data(), other.make_data()
    with PneumaticForces(sea, friction=False, disturbance=False), \
            PneumaticForces(other, friction=False, disturbance=False):
        for pm, d in ((sea, da), (other, db)):
            d.qpos[:] = (0.01, 0.2)
            mujoco.mj_forward(pm.model, d)
            p = pm.units[0].params
            F, tau, _, _ = gas.coupling(0.01, 0.2, *p.geometry(), p.ambient_pressure_pa)
            assert d.qfrc_passive[0] == pytest.approx(F, rel=1e-13)
            assert d.qfrc_passive[1] == pytest.approx(tau, rel=1e-13)
        assert da.qfrc_passive[0] != pytest.approx(db.qfrc_passive[0], rel=1e-3)
    assert mujoco.get_mjcb_passive() is None


def test_stepping_an_unregistered_model_is_detected(sea):
    stray = PneumaticModel(mujoco.MjModel.from_xml_path(str(model_path())), source="stray")
    d = sea.make_data()
    ds = stray.make_data()
    with PneumaticForces(sea) as forces:
        mujoco.mj_step(sea.model, d)
        forces.check(d)
        mujoco.mj_step(stray.model, ds)   # served by nobody: must not pass silently
        with pytest.raises(CallbackSlotError, match="without active PneumaticForces"):
            forces.check(d)
        assert np.all(ds.qfrc_passive == 0.0)


def test_chamber_collapse_is_named_and_keeps_the_samples():
    # 10 kN on the piston crushes chamber 1 faster than the link can turn away (~0.4 s)
    settings = Settings(duration_s=3.0, friction=False, disturbance=False)
    with pytest.raises(ChamberCollapseError) as info:
        runner.run(controller="open-loop",
                   controller_options={"amplitude_n": 1e4, "frequency_hz": 0.1}, settings=settings)
    err = info.value
    assert err.unit == "sea" and err.chamber == 1
    assert err.piston_position_m > 0.2 and err.volume_m3 <= 0
    assert "chamber 1 of pneumatic unit 'sea'" in str(err) and "t = " in str(err)
    r = err.result
    assert 0 < r.n_samples < 3000
    assert r.t[-1] < err.time_s <= r.t[-1] + 1e-3 + 1e-12
    for arr in r.series.values():
        assert np.isfinite(arr).all()
    assert r.status == str(err)
    assert mujoco.get_mjcb_passive() is None
    # the last kept sample is still physical: both volumes positive
    p = PneumaticModel.load().units[0].params
    V1, V2 = gas.volumes(r.x[-1, 0], r.theta[-1, 0], *p.geometry()[:4], p.geometry()[6])
    assert V1 > 0 and V2 > 0
    assert math.isfinite(r.p1[-1, 0])


def test_exit_leaves_a_callback_installed_meanwhile_by_someone_else(sea):
    def other(m, d):
        pass
    try:
        with PneumaticForces(sea):
            mujoco.set_mjcb_passive(other)
        assert mujoco.get_mjcb_passive() is other
    finally:
        mujoco.set_mjcb_passive(None)
