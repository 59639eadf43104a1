"""The MuJoCo model against the independent reference plant, and both against hand values."""

import math

import mujoco
import numpy as np
import pytest

from pneuseal_mj import controllers, gas, runner
from pneuseal_mj.callback import PneumaticForces
from pneuseal_mj.errors import ParameterError
from pneuseal_mj.model import PneumaticModel, model_path
from pneuseal_mj.plants import NumpyPlant
from pneuseal_mj.reference_plant import ReferencePlant
from pneuseal_mj.simulation import Settings, simulate
from pneuseal_mj.trajectories import Cosine

DT = Settings().control_period_s  # the loop's sample period: controllers are given it

# Table 1 as written in models/pneumatic_sea/pneumatic_sea.xml, copied here by hand
A1, A2, V0, M_AIR, R, T, PATM = 0.0011, 0.0009, 0.0003, 3.6123e-4, 287.0, 293.0, 101325.0
C = 3 * 0.03 * (0.02**2 - 0.01**2) / 2  # three vane chambers, delta (r_out^2 - r_in^2) / 2
STATES = [(0.0, 0.0), (0.01, 0.2), (-0.02, 0.5), (0.03, -0.4)]  # (x [m], theta [rad])


def boyle(x, theta, n=1.0):
    """Pressures, piston force and hinge torque from P V^n = const with the initial air masses."""
    V1, V2 = V0 - A1 * x + C * theta, V0 + A2 * x - C * theta
    P0 = M_AIR * R * T / V0  # both circuits start at V0 with the same mass
    P1, P2 = P0 * (V0 / V1) ** n, P0 * (V0 / V2) ** n
    # circuit 1 pushes the piston's front face back, circuit 2 its back face forward, the
    # atmosphere the rod's cross-section A1 - A2 forward; the vanes see P1 - P2 over C per rad
    return P1, P2, -P1 * A1 + P2 * A2 + PATM * (A1 - A2), C * (P1 - P2)


def test_hand_values_at_rest():
    P1, P2, F, tau = boyle(0.0, 0.0)
    # m R T = 3.6123e-4 * 287 * 293 = 30.3762 J over 3e-4 m^3: 101254 Pa, just below ambient,
    # so the atmosphere pushes the rod in with (101325 - 101254) Pa * 2e-4 m^2 = 0.0142 N
    assert P1 == P2 == pytest.approx(101253.97, abs=0.01)
    assert F == pytest.approx(0.014205, abs=1e-6) and tau == 0.0


TABLE1_GAS = "0.0011 0.0009 0.0003 0.0003 3.6123e-4 3.6123e-4 287 293 0.03 0.02 0.01 101325"


def adiabatic_text():
    """The bundled model's MJCF with n = 1.4 as the 13th gas value."""
    text = open(model_path()).read().replace(f'data="{TABLE1_GAS}"', f'data="{TABLE1_GAS} 1.4"')
    assert f'{TABLE1_GAS} 1.4"' in text
    return text


@pytest.fixture(scope="module")
def adiabatic():
    return PneumaticModel.from_xml_string(adiabatic_text(), source="adiabatic")


@pytest.mark.parametrize("n", [1.0, 1.4])
@pytest.mark.parametrize("x,theta", STATES)
def test_both_paths_match_boyles_law(x, theta, n, sea, adiabatic):
    """Reference plant, gas.pressures and the compiled callback (MuJoCo's qfrc_passive) against
    P V^n = const by hand, isothermal (Boyle) and adiabatic."""
    P1, P2, F, tau = boyle(x, theta, n)
    pm = sea if n == 1.0 else adiabatic
    assert pm.units[0].params.polytropic_exponent == n
    ref = ReferencePlant(
        str(model_path()) if n == 1.0 else adiabatic_text(), friction=False, disturbance=False
    )
    rP1, rP2 = ref.pressures(np.array([x]), np.array([theta]))
    rF, rtau = ref.gas_forces(np.array([x]), np.array([theta]))
    p = pm.units[0].params
    cP1, cP2 = gas.pressures(x, theta, *p.geometry(), p.polytropic_exponent)
    m = pm.model
    d = mujoco.MjData(m)
    u = pm.units[0]
    d.qpos[u.slide_qpos], d.qpos[u.hinge_qpos] = x, theta
    with PneumaticForces(pm, friction=False, disturbance=False) as forces:
        forces.prepare(d)
        mujoco.mj_forward(m, d)
        forces.check(d)
    # the same arithmetic in another order: agreement to rounding of 1e5 Pa terms
    for got in (rP1[0], cP1):
        assert got == pytest.approx(P1, rel=1e-12)
    for got in (rP2[0], cP2):
        assert got == pytest.approx(P2, rel=1e-12)
    # F is a difference of ~100 N terms (P A): 1e-9 N absolute is far below any modelling error
    for got in (rF[0], d.qfrc_passive[u.slide_dof]):
        assert got == pytest.approx(F, abs=1e-9)
    for got in (rtau[0], d.qfrc_passive[u.hinge_dof]):
        assert got == pytest.approx(tau, abs=1e-9)


def test_polytropic_pressure_by_hand_from_pv_n_constant(adiabatic):
    """P V^n = const with literal numbers, independent of every formula in the code: circuit 1
    compressed by 10 % (x = 0.1 V0 / A1 at theta = 0) from P0 = 101253.97 Pa at rest."""
    x = 0.1 * V0 / A1
    V1 = 0.9 * V0
    P0 = 101253.97  # m R T / V0, test_hand_values_at_rest
    # adiabatic: (1 / 0.9)^1.4 = exp(1.4 * 0.1053605) = 1.158933, P1 = 117347.2 Pa
    # (Boyle: 101253.97 / 0.9 = 112504.4 Pa)
    expect = 117347.2
    assert P0 * V0**1.4 == pytest.approx(expect * V1**1.4, rel=1e-5)
    ref = ReferencePlant(adiabatic_text())
    p = adiabatic.units[0].params
    got = [
        ref.pressures(np.array([x]), np.array([0.0]))[0][0],
        gas.pressures(x, 0.0, *p.geometry(), p.polytropic_exponent)[0],
    ]
    d = adiabatic.make_data()
    with PneumaticForces(adiabatic, friction=False, disturbance=False) as forces:
        forces.prepare(d)
        d.qpos[:] = (x, 0.0)
        mujoco.mj_forward(adiabatic.model, d)
        forces.check(d)
    # the callback's piston force: -P1 A1 + P2 A2 + P_atm (A1 - A2) with circuit 2 expanded to
    # V2 = V0 (1 + 0.1 A2 / A1) = 1.0818182 V0: (1 / 1.0818182)^1.4 = exp(-1.4 * 0.0786456)
    # = 0.895743, P2 = 90697.7 Pa
    P2 = 90697.7
    assert d.qfrc_passive[0] == pytest.approx(-expect * A1 + P2 * A2 + PATM * (A1 - A2), rel=1e-5)
    for P1 in got:
        assert P1 == pytest.approx(expect, rel=1e-6)  # 7 digits written above
    assert gas.pressures(x, 0.0, *p.geometry())[0] == pytest.approx(112504.4, rel=1e-5)


# 2 s of the open-loop run: two periods of its 20 N, 1 Hz force, both signs of every velocity,
# and the link past 0.5 rad (measured 0.64 rad with friction and disturbance, 0.97 rad without;
# 0.52 and 0.81 rad by 1.5 s and 3 s).
OPEN_LOOP_S = 2.0


@pytest.mark.parametrize("uncertain", [True, False], ids=["friction+disturbance", "ideal"])
@pytest.mark.slow
def test_open_loop_matches_numpy_rk4_for_2_s(uncertain):
    s = Settings(duration_s=OPEN_LOOP_S, friction=uncertain, disturbance=uncertain)
    a = runner.run(controller="open-loop", settings=s, plant="mujoco")
    b = runner.run(controller="open-loop", settings=s, plant="numpy")
    assert a.n_samples == b.n_samples == 2000
    # the plant really moves: 20 N at 1 Hz swings the link by more than 0.5 rad
    assert np.abs(a.theta).max() > 0.5
    # the same classical RK4 on the same equations: differences are round-off, far below 1e-8
    assert np.abs(a.theta - b.theta).max() <= 1e-8
    assert np.abs(a.x - b.x).max() <= 1e-8
    assert np.abs(a.theta_ddot - b.theta_ddot).max() <= 1e-6  # [rad/s^2], O(10) in size


@pytest.mark.slow
@pytest.mark.parametrize("uncertain", [True, False], ids=["friction+disturbance", "ideal"])
def test_open_loop_matches_at_n_1p4_for_2_s(uncertain, adiabatic):
    """The adiabatic plant: MuJoCo with the callback against the reference plant's own code."""
    from pneuseal_mj.plants import MuJoCoPlant

    s = Settings(duration_s=OPEN_LOOP_S, friction=uncertain, disturbance=uncertain)

    def run(plant):
        return simulate(
            plant, [controllers.OpenLoop(DT)], [Cosine()], [adiabatic.units[0].params], s
        )

    a = run(MuJoCoPlant(adiabatic, uncertain, uncertain))
    b = run(ReferencePlant(adiabatic_text(), friction=uncertain, disturbance=uncertain))
    iso = runner.run(controller="open-loop", settings=s)
    assert a.n_samples == b.n_samples == 2000
    assert np.abs(a.theta).max() > 0.5
    # the exponent matters on this run (so the comparison below tests it)
    assert np.abs(a.theta - iso.theta).max() > 1e-3
    # as at n = 1: the same RK4 on the same equations, round-off only
    assert np.abs(a.theta - b.theta).max() <= 1e-8
    assert np.abs(a.x - b.x).max() <= 1e-8
    assert np.abs(a.theta_ddot - b.theta_ddot).max() <= 1e-6


@pytest.mark.slow
def test_numpy_plant_detects_a_different_model():
    # the cross-check is sensitive: 1 % more air in circuit 1 (in the reference's MJCF text
    # only) is visible within 0.5 s (measured on two MuJoCo runs: max |d theta| 3.1e-3 rad by
    # 0.5 s, 3.2e-3 rad by 3 s, 30 x the bound; round-off agreement is 1e-8 rad)
    s = Settings(duration_s=0.5)
    a = runner.run(controller="open-loop", settings=s, plant="mujoco")
    text = (
        open(model_path()).read().replace("3.6123e-4 3.6123e-4", f"{3.6123e-4 * 1.01!r} 3.6123e-4")
    )
    b = simulate(
        ReferencePlant(text),
        [controllers.OpenLoop(DT)],
        [Cosine()],
        [PneumaticModel.load().units[0].params],
        s,
    )
    assert np.abs(a.theta - b.theta).max() > 1e-4


def test_numpy_plant_reads_its_inertias_from_the_mjcf_and_refuses_coupled_ones():
    p = NumpyPlant.from_model(PneumaticModel.load())
    assert p.p["B"] == pytest.approx([1.5], abs=1e-12) and p.p["I"] == pytest.approx(
        [0.04], abs=1e-12
    )
    # torque -mgh sin(theta), mgh = 2.0387 kg * 9.81 m/s^2 * 0.1 m = 2 N m
    assert p.p["g_sin"] == pytest.approx([-2.0], abs=1e-12) and p.p["g_cos"] == pytest.approx(
        [0.0], abs=1e-15
    )
    assert p.physics_dt == 1e-4 and p.unit_names == ["sea"]
    with pytest.raises(ParameterError, match="couples its joints"):
        runner.run(
            str(model_path("arm2/arm2.xml")), plant="numpy", settings=Settings(duration_s=0.01)
        )
    with pytest.raises(ParameterError, match="values, expected 12 or 13"):
        ReferencePlant(open(model_path()).read().replace(' 101325"', '"'))


def test_reference_plant_gravity_torque_of_a_tilted_arm():
    # COM 0.1 m along +x of the hinge (arm horizontal at theta = 0), axis +y, gravity -z:
    # r x m g = (0.1, 0, 0) x (0, 0, -9.81 m) = (0, 0.981 m, 0), torque m g h cos(theta)
    # (checked against MuJoCo's qfrc_bias: 2.0 N m at 0, 1.5297 N m at 0.7 rad)
    text = open(model_path()).read().replace('<inertial pos="0 0 -0.1"', '<inertial pos="0.1 0 0"')
    p = ReferencePlant(text)
    m = 2.038735983690112
    assert p.p["g_cos"][0] == pytest.approx(m * 9.81 * 0.1, rel=1e-12)
    assert abs(p.p["g_sin"][0]) < 1e-15
    assert math.isclose(p.p["I"][0], 0.04, rel_tol=1e-12)


@pytest.mark.slow
def test_open_loop_matches_with_every_parameter_distinct():
    """Table 1 repeats values (V10 = V20, m1 = m2, equal friction pairs, equal frequencies), so a
    swap of two such slots is invisible on the bundled model; here every value differs."""
    from pneuseal_mj.plants import MuJoCoPlant

    text = (
        open(model_path())
        .read()
        .replace(
            "0.0011 0.0009 0.0003 0.0003 3.6123e-4 3.6123e-4 287 293 0.03 0.02 0.01 101325",
            "0.0011 0.0009 0.00031 0.00029 3.7e-4 3.5e-4 288 292 0.031 0.021 0.009 101000",
        )
        .replace('data="0.02 0.02 2 2"', 'data="0.021 0.018 2.2 1.7"')
        .replace('data="0.61 60 0 1 60 1.5707963267948966"', 'data="0.61 61 0.3 1.1 57 1.4"')
    )
    pm = PneumaticModel.from_xml_string(text)
    s = Settings(duration_s=2.0)

    def run(plant):
        return simulate(plant, [controllers.OpenLoop(DT)], [Cosine()], [pm.units[0].params], s)

    a, b = run(MuJoCoPlant(pm)), run(ReferencePlant(text))
    assert np.abs(a.theta).max() > 0.3
    # as in the 2 s comparison above: the same RK4 on the same equations, round-off only
    assert np.abs(a.theta - b.theta).max() <= 1e-8 and np.abs(a.x - b.x).max() <= 1e-8
