"""Energy conservation of the MuJoCo model with the gas callback.

Friction, disturbances and actuation are off.
"""

import mujoco
import numpy as np

from pneuseal_mj import gas, mjcf
from pneuseal_mj.callback import PneumaticForces

EPS = np.finfo(float).eps


def energies(pm, d):
    """(kinetic, gravity + gas + ambient potential) [J]."""
    m = pm.model
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    mujoco.mj_energyPos(m, d)
    pe = d.energy[0]
    for u in pm.units:
        p = u.params
        pe += gas.potential_energy(
            d.qpos[u.slide_qpos],
            d.qpos[u.hinge_qpos],
            *p.geometry(),
            p.ambient_pressure_pa,
            p.polytropic_exponent,
        )
    return 0.5 * d.qvel @ M @ d.qvel, pe


def fastest_mode_rad_s(p, x, theta, B=1.5, inertia=0.04, mgh=2.0):
    g, n = p.geometry(), p.polytropic_exponent
    K = np.array(
        [
            [gas.stiffness_x(x, theta, *g, n), -gas.stiffness_cross(x, theta, *g, n)],
            [
                -gas.stiffness_cross(x, theta, *g, n),
                gas.stiffness_theta(x, theta, *g, n) + mgh * np.cos(theta),
            ],
        ]
    )
    Minv = np.diag([1 / B, 1 / inertia])
    return float(np.sqrt(np.max(np.abs(np.linalg.eigvals(Minv @ K)))))


def drift_and_bound(pm, duration_s, force_scale=1.0):
    """Max |E(t) - E(0)| [J] and its derived bound, stepping with the callback's m1RT scaled."""
    m = pm.model
    d = pm.make_data()
    d.qpos[:] = (0.02, 0.6)
    h = m.opt.timestep
    n_blocks = 200
    steps = int(round(duration_s / h)) // n_blocks
    E, xs, ths, kes = [], [], [], []
    # m1 scaled in the model the callback reads: physics the energy (from pm.units) does not know of
    adr = mjcf.value_index(m, pm.units[0].name, "air_mass_front_kg")
    saved = m.numeric_data[adr]
    m.numeric_data[adr] = saved * force_scale
    try:
        with PneumaticForces(pm, friction=False, disturbance=False) as forces:
            forces.prepare(d)
            for _ in range(n_blocks + 1):
                mujoco.mj_forward(m, d)
                ke, pe = energies(pm, d)
                E.append(ke + pe)
                kes.append(ke)
                xs.append(d.qpos[0])
                ths.append(d.qpos[1])
                mujoco.mj_step(m, d, steps)
            forces.check(d)
    finally:
        m.numeric_data[adr] = saved
    E = np.array(E)
    exchanged = max(kes)  # energy that actually sloshes between kinetic and potential
    assert exchanged > 0.1  # the test moves: 0.6 rad of swing against gravity
    p = pm.units[0].params
    w = max(fastest_mode_rad_s(p, x, t) for x, t in zip(xs, ths, strict=False))
    N = n_blocks * steps
    # RK4 on an oscillator loses a relative (w h)^6 / 72 of its energy per step; over N steps
    # that bounds the truncation drift. Round-off: each energy evaluation carries a few eps of
    # the potential's magnitude (its arbitrary constant is ~500 J), and the state accumulates a
    # random walk of ~ sqrt(N) eps relative error. Factor 10 of margin on the round-off terms.
    truncation = N * (w * h) ** 6 / 72 * exchanged
    roundoff = 10 * (4 * EPS * np.abs(E).max() + np.sqrt(N) * EPS * exchanged)
    return np.abs(E - E[0]).max(), truncation + roundoff


def test_energy_is_conserved_over_10_s(sea):
    drift, bound = drift_and_bound(sea, 10.0)
    assert drift <= bound, (drift, bound)


def adiabatic_sea():
    """The bundled model with n = 1.4 stored as the 13th gas value."""
    from pneuseal_mj.model import PneumaticModel, model_path

    xml = model_path().read_text().replace('0.03 0.02 0.01 101325"', '0.03 0.02 0.01 101325 1.4"')
    pm = PneumaticModel.from_xml_string(xml, source="adiabatic")
    assert pm.units[0].params.polytropic_exponent == 1.4
    return pm


def test_polytropic_energy_is_conserved_over_10_s():
    # same bound: the polytropic spring is conservative too (its potential: gas.potential_energy)
    drift, bound = drift_and_bound(adiabatic_sea(), 10.0)
    assert drift <= bound, (drift, bound)


def test_polytropic_energy_check_detects_the_isothermal_law():
    # the callback's n (1.4) against an energy that assumes another n: a model error shows
    pm = adiabatic_sea()
    from dataclasses import replace

    pm.units[0] = replace(pm.units[0], params=replace(pm.units[0].params, polytropic_exponent=1.3))
    drift, bound = drift_and_bound(pm, 2.0)
    assert drift > 100 * bound, (drift, bound)


def test_energy_check_detects_a_0p1_percent_force_error(sea):
    drift, bound = drift_and_bound(sea, 2.0, force_scale=1.001)
    assert drift > 100 * bound, (drift, bound)
