"""The process-global passive callback: correct forces, one owner, restored on every exit path."""

import math

import mujoco
import numpy as np
import pytest

from pneuseal_mj import gas, mjcf, runner
from pneuseal_mj.callback import PneumaticForces, userdata_size
from pneuseal_mj.errors import CallbackSlotError, ChamberCollapseError
from pneuseal_mj.model import PneumaticModel, model_path
from pneuseal_mj.simulation import Settings


def gas_forces(p, x, th, n=None):
    """(F_piston [N], tau_hinge [N m], scale [N]) of the gas, written here from the physics and
    not from ``gas.py`` (which the callback compiles): the generalised forces are minus the
    gradient of the gas energy plus the ambient work on the rod, taken by complex step (exact to
    round-off, no truncation error for h = 1e-30). ``scale``: the largest term, for tolerances."""
    n = p.polytropic_exponent if n is None else n
    C = 3 * p.vane_thickness_m * (p.vane_outer_radius_m**2 - p.vane_inner_radius_m**2) / 2
    mrt = [
        p.air_mass_front_kg * p.gas_constant_j_per_kg_k * p.temperature_k,
        p.air_mass_back_kg * p.gas_constant_j_per_kg_k * p.temperature_k,
    ]

    def energy(x, th):  # front chamber shrinks as the piston advances, the hinge opens it
        V = [
            p.volume_front_m3 - p.area_front_m2 * x + C * th,
            p.volume_back_m3 + p.area_back_m2 * x - C * th,
        ]
        V0 = [p.volume_front_m3, p.volume_back_m3]
        # isothermal: -mRT ln V; polytropic P V^n = P0 V0^n: mRT (V0/V)^(n-1) / (n-1)
        gas_u = sum(
            -m * np.log(v) if n == 1.0 else m * (v0 / v) ** (n - 1) / (n - 1)
            for m, v, v0 in zip(mrt, V, V0, strict=False)
        )
        return gas_u - p.ambient_pressure_pa * (p.area_front_m2 - p.area_back_m2) * x

    h = 1e-30
    F = -energy(x + 1j * h, th).imag / h
    tau = -energy(x, th + 1j * h).imag / h
    P1 = mrt[0] / (p.volume_front_m3 - p.area_front_m2 * x + C * th)
    return F, tau, max(P1 * p.area_front_m2, p.ambient_pressure_pa * p.area_front_m2, abs(F))


def expected_passive(p, t, x, th, xd, thd):
    """Gas (``gas_forces``), friction -(c_v v + c_c sgn v) and disturbance a sin(w t + phase),
    each written here; returns (piston force [N], hinge torque [N m], scale [N])."""
    F, tau, scale = gas_forces(p, x, th)
    f_piston = (
        F
        - p.piston_viscous_ns_per_m * xd
        - p.piston_coulomb_n * np.sign(xd)
        + p.piston_disturbance_n
        * math.sin(p.piston_disturbance_omega_rad_s * t + p.piston_disturbance_phase_rad)
    )
    t_hinge = (
        tau
        - p.hinge_viscous_nms_per_rad * thd
        - p.hinge_coulomb_nm * np.sign(thd)
        + p.hinge_disturbance_nm
        * math.sin(p.hinge_disturbance_omega_rad_s * t + p.hinge_disturbance_phase_rad)
    )
    return f_piston, t_hinge, scale


def test_compiled_forces_equal_the_pure_functions(sea):
    m, d = sea.model, sea.make_data()
    u = sea.units[0]
    rng = np.random.default_rng(1)
    with PneumaticForces(sea) as forces:
        forces.prepare(d)
        for _ in range(20):
            t, x, th, xd, thd = rng.uniform([0, -0.05, -1, -1, -3], [5, 0.05, 1, 1, 3])
            d.time, d.qpos[[0, 1]], d.qvel[[0, 1]] = t, (x, th), (xd, thd)
            mujoco.mj_forward(m, d)
            fp, th_, scale = expected_passive(u.params, t, x, th, xd, thd)
            # two evaluations of one law in double precision: the forces are differences of
            # terms up to ``scale`` (~400 N), so they agree to ~10 ulps of it (1e-12 relative)
            assert d.qfrc_passive[u.slide_dof] == pytest.approx(fp, abs=1e-12 * scale)
            assert d.qfrc_passive[u.hinge_dof] == pytest.approx(th_, abs=1e-12 * scale)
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
    other = PneumaticModel.from_xml_string(xml, source="B")
    da, db = sea.make_data(), other.make_data()
    with (
        PneumaticForces(sea, friction=False, disturbance=False) as fa,
        PneumaticForces(other, friction=False, disturbance=False) as fb,
    ):
        fa.prepare(da)
        fb.prepare(db)
        for pm, d in ((sea, da), (other, db)):
            d.qpos[:] = (0.01, 0.2)
            mujoco.mj_forward(pm.model, d)
            p = pm.units[0].params
            F, tau, scale = gas_forces(p, 0.01, 0.2)
            assert d.qfrc_passive[0] == pytest.approx(F, abs=1e-12 * scale)
            assert d.qfrc_passive[1] == pytest.approx(tau, abs=1e-12 * scale)
        assert da.qfrc_passive[0] != pytest.approx(db.qfrc_passive[0], rel=1e-3)
    assert mujoco.get_mjcb_passive() is None


@pytest.mark.parametrize("stray_kind", ["other structure", "no userdata block", "unprepared data"])
def test_stepping_an_unregistered_model_is_detected(sea, stray_kind):
    if stray_kind == "other structure":  # another signature: a model with one more body
        xml = (
            model_path()
            .read_text()
            .replace("</worldbody>", "<body><geom size='.1'/></body></worldbody>")
        )
        stray = PneumaticModel.from_xml_string(xml).model
    elif stray_kind == "no userdata block":  # same structure, loaded without the userdata block
        stray = mujoco.MjModel.from_xml_path(str(model_path()))
        assert stray.signature == sea.model.signature
    else:
        stray = sea.model
    d = sea.make_data()
    ds = mujoco.MjData(stray)
    with PneumaticForces(sea) as forces:
        forces.prepare(d)
        mujoco.mj_step(sea.model, d)
        forces.check(d)
        mujoco.mj_step(stray, ds)  # served by nobody: must not pass silently
        with pytest.raises(CallbackSlotError, match="without active PneumaticForces"):
            forces.check(d)
        assert np.all(ds.qfrc_passive == 0.0)


@pytest.mark.parametrize(
    "custom",
    [
        "",  # no numerics at all
        # none named pneuseal:...
        "<custom><numeric name='gain' data='1 2'/><numeric name='pneuseal' data='3'/>"
        "<numeric name='pneuseal_x:gas' data='4'/><text name='pneuseal:u' data='x'/></custom>",
    ],
)
def test_stepping_a_model_without_pneumatic_parameters_is_not_a_stray_call(sea, custom):
    # another environment's model stepped between two steps of a pneumatic run needs no forces
    other = mujoco.MjModel.from_xml_string(
        f"<mujoco>{custom}<worldbody><body><joint type='slide'/><geom size='.1'/></body>"
        "</worldbody></mujoco>"
    )
    d, do = sea.make_data(), mujoco.MjData(other)
    with PneumaticForces(sea) as forces:
        forces.prepare(d)
        for _ in range(3):
            mujoco.mj_step(sea.model, d)
            mujoco.mj_step(other, do)
        assert forces.stray_calls() == 0
        forces.check(d)
        assert np.all(do.qfrc_passive == 0.0)


def test_an_unprepared_data_is_named(sea):
    d = sea.make_data()
    with PneumaticForces(sea) as forces:
        with pytest.raises(CallbackSlotError, match="not prepared"):
            forces.check(d)


def test_same_structure_other_layout_gets_its_own_layout(sea):
    # the friction numeric declared last: same mjModel.signature, other numeric addresses; each
    # data carries its model's layout, so both are served at once, each with its own values
    xml = model_path().read_text()
    fr = '    <numeric name="pneuseal:sea:friction" data="0.02 0.02 2 2"/>\n'
    other = PneumaticModel.from_xml_string(
        xml.replace(fr, "").replace("  </custom>", fr + "  </custom>")
    )
    assert other.model.signature == sea.model.signature
    assert list(other.model.numeric_adr) != list(sea.model.numeric_adr)
    u = sea.units[0]
    state = (0.3, 0.01, 0.2, 0.4, -1.5)  # t, x, theta, x_dot, theta_dot
    with PneumaticForces(sea) as fa, PneumaticForces(other) as fb:
        da, db = sea.make_data(), other.make_data()
        fa.prepare(da)
        fb.prepare(db)
        for pm, d in ((sea, da), (other, db)):
            d.time, d.qpos[:], d.qvel[:] = state[0], state[1:3], state[3:]
            mujoco.mj_forward(pm.model, d)
            fp, th, scale = expected_passive(pm.units[0].params, *state)
            # as in test_compiled_forces_equal_the_pure_functions: ~10 ulps of the largest term
            assert d.qfrc_passive[u.slide_dof] == pytest.approx(fp, abs=1e-12 * scale)
            assert d.qfrc_passive[u.hinge_dof] == pytest.approx(th, abs=1e-12 * scale)
        # a data prepared for one layout, stepped with the other: refused (a stray), not misread
        mujoco.mj_forward(other.model, da)
        assert np.all(da.qfrc_passive == 0.0)
        assert fa.stray_calls() > 0
    assert mujoco.get_mjcb_passive() is None


def test_chamber_collapse_is_named_and_keeps_the_samples():
    # 10 kN on the piston crushes chamber 1 faster than the link can turn away (~0.4 s)
    settings = Settings(duration_s=3.0, friction=False, disturbance=False)
    with pytest.raises(ChamberCollapseError) as info:
        runner.run(
            controller="open-loop",
            controller_options={"amplitude_n": 1e4, "frequency_hz": 0.1},
            settings=settings,
        )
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


# --- per simulation: threads, other models meanwhile, Batch model copies -------------------


def test_two_runs_in_two_threads_equal_the_same_runs_in_sequence():
    import threading

    jobs = [
        dict(settings=Settings(duration_s=0.6, noise=True, seed=3)),
        dict(controller="tde-learning", settings=Settings(duration_s=0.6, friction=False)),
    ]
    sequential = [runner.run(**j) for j in jobs]
    out = [None, None]

    def work(i):
        out[i] = runner.run(**jobs[i])

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for a, b in zip(sequential, out, strict=False):
        assert b is not None and b.status == "completed"
        for k in a.series:
            assert np.array_equal(a.series[k], b.series[k]), k
    assert mujoco.get_mjcb_passive() is None


def test_loading_and_stepping_other_models_during_a_run_does_not_break_it():
    import threading

    reference = runner.run(settings=Settings(duration_s=0.5))
    stop = threading.Event()

    def churn():
        xml = (
            model_path()
            .read_text()
            .replace("</worldbody>", "<body><geom size='.1'/></body></worldbody>")
        )
        while not stop.is_set():
            pm = PneumaticModel.from_xml_string(xml)  # another structure, compiled meanwhile
            with PneumaticForces(pm) as forces:
                d = pm.make_data()
                forces.prepare(d)
                mujoco.mj_step(pm.model, d, 20)
                forces.check(d)

    t = threading.Thread(target=churn)
    t.start()
    try:
        during = runner.run(settings=Settings(duration_s=0.5))
    finally:
        stop.set()
        t.join()
    assert np.array_equal(reference.theta, during.theta)


def test_batch_model_copies_read_their_own_table1_values(sea):
    """Batch.expand('numeric_data'): each simulation runs with its own values, as alone."""
    from mujoco import batch as mjbatch

    from pneuseal_mj import mjcf

    m = sea.model
    m1 = mjcf.value_index(m, "sea", "air_mass_front_kg")
    scales = [1.0, 1.2, 0.8, 1.5]
    with PneumaticForces(sea, disturbance=False) as forces:
        b = mjbatch.Batch(m, len(scales), nthread=2)
        numeric = b.expand("numeric_data")
        numeric[:, m1] *= scales
        ud = b.bind("userdata")
        for i in range(len(scales)):
            forces.prepare(_DataView(ud[i]))
        b.bind("ctrl")[:] = 30.0
        b.step(nstep=500)
        qpos = b.bind("qpos").copy()
        ud_after = b.bind("userdata").copy()
        assert forces.stray_calls() == 0
        for i, s in enumerate(scales):
            alone = PneumaticModel.from_xml_string(model_path().read_text()).model
            alone.numeric_data[m1] *= s
            with PneumaticForces(PneumaticModel(alone), disturbance=False) as f1:
                d = mujoco.MjData(alone)
                f1.prepare(d)
                d.ctrl[:] = 30.0
                mujoco.mj_step(alone, d, 500)
                f1.check(d)
            assert np.array_equal(qpos[i], d.qpos), i
        assert np.array_equal(
            ud_after[:, forces.block], np.repeat(ud_after[:1, forces.block], 4, 0)
        )
    assert len({tuple(q) for q in qpos}) == len(scales)  # the values made a difference


class _DataView:
    """Just enough of an MjData for PneumaticForces.prepare: a userdata row of a batch."""

    def __init__(self, row):
        self.userdata = row


def test_the_callback_reads_the_polytropic_exponent():
    xml = model_path().read_text().replace('0.03 0.02 0.01 101325"', '0.03 0.02 0.01 101325 1.4"')
    pm = PneumaticModel.from_xml_string(xml, source="adiabatic")
    p = pm.units[0].params
    assert p.polytropic_exponent == 1.4
    d = pm.make_data()
    with PneumaticForces(pm, friction=False, disturbance=False) as forces:
        forces.prepare(d)
        d.qpos[:] = (0.03, -0.4)
        mujoco.mj_forward(pm.model, d)
        F, tau, scale = gas_forces(p, 0.03, -0.4)
        F1, _, _ = gas_forces(p, 0.03, -0.4, n=1.0)
        assert d.qfrc_passive[0] == pytest.approx(F, abs=1e-12 * scale)
        assert d.qfrc_passive[1] == pytest.approx(tau, abs=1e-12 * scale)
        assert abs(F - F1) > 1.0  # the exponent matters at this state
    from pneuseal_mj import batch

    assert "sea.polytropic_exponent" in batch.parameter_names(pm)
    assert (
        batch.apply_overrides(pm, {"sea.polytropic_exponent": 1.2})
        .units[0]
        .params.polytropic_exponent
        == 1.2
    )


def test_loading_reserves_the_polytropic_slot():
    # a file without the 13th value loads with n = 1 stored, so the exponent can be overridden
    # (pneuseal simulate --param sea.polytropic_exponent=1.4); a raw MjModel keeps its layout
    from pneuseal_mj import batch

    iso = PneumaticModel.load()
    assert "sea.polytropic_exponent" in batch.parameter_names(iso)
    assert iso.units[0].params.polytropic_exponent == 1.0
    assert list(iso.model.numeric_size) == [13, 4, 6]
    raw = mujoco.MjModel.from_xml_string(
        model_path()
        .read_text()
        .replace("<custom>", f'<size nuserdata="{userdata_size(1)}"/><custom>')
    )
    assert "sea.polytropic_exponent" not in batch.parameter_names(PneumaticModel(raw))
    adiabatic = batch.apply_overrides(iso, {"sea.polytropic_exponent": 1.4})
    assert adiabatic.units[0].params.polytropic_exponent == 1.4
    d = adiabatic.make_data()
    with PneumaticForces(adiabatic, friction=False, disturbance=False) as forces:
        forces.prepare(d)
        d.qpos[:] = (0.03, -0.4)
        mujoco.mj_forward(adiabatic.model, d)
    F, _, scale = gas_forces(iso.units[0].params, 0.03, -0.4, n=1.4)
    assert d.qfrc_passive[0] == pytest.approx(F, abs=1e-12 * scale)


@pytest.mark.parametrize("k", range(6))
def test_a_disturbance_parameter_changed_at_one_time_reaches_the_forces(k):
    # The callback keeps the disturbance it last evaluated (time and parameters) in the data; a
    # parameter changed in place between two calls at the same time must not be served from
    # that memo. Against a data prepared anew (an empty memo) at the same state.
    pm = PneumaticModel.load()  # its own copy: its numerics are changed below
    m, u = pm.model, pm.units[0]
    adr = int(m.numeric_adr[mjcf.numeric_id(m, u.name, "disturbance")])
    with PneumaticForces(pm) as forces:
        d = pm.make_data()
        forces.prepare(d)
        d.time, d.qpos[[u.slide_qpos, u.hinge_qpos]] = 0.7, (0.01, 0.3)
        mujoco.mj_forward(m, d)
        before = d.qfrc_passive.copy()
        m.numeric_data[adr + k] += 0.25  # amplitude, omega or phase of the hinge or the piston
        mujoco.mj_forward(m, d)
        fresh = pm.make_data()
        forces.prepare(fresh)
        fresh.time, fresh.qpos[:] = d.time, d.qpos
        mujoco.mj_forward(m, fresh)
        assert not np.array_equal(d.qfrc_passive, before)
        assert np.array_equal(d.qfrc_passive, fresh.qfrc_passive)
