"""Pure gas physics, no MuJoCo: forces, stiffnesses and potential agree with each other."""

import numpy as np
import pytest

from pneuseal_mj import gas

# Operating points across the stroke: origin, piston pushed in, link rotated, both.
POINTS = [(0.0, 0.0), (0.03, 0.0), (0.0, 0.8), (-0.04, -0.5), (0.05, 1.2)]


def central_diff(f, z, h):
    return (f(z + h) - f(z - h)) / (2 * h)


@pytest.mark.parametrize("n", [1.0, 1.4])
@pytest.mark.parametrize("x,theta", POINTS)
def test_stiffnesses_are_minus_the_force_gradient(table1, x, theta, n):
    g = table1.geometry()
    patm = table1.ambient_pressure_pa
    Fx = lambda xx: gas.coupling(xx, theta, *g, patm, n)[0]  # noqa: E731
    Tth = lambda tt: gas.coupling(x, tt, *g, patm, n)[1]  # noqa: E731
    Tx = lambda xx: gas.coupling(xx, theta, *g, patm, n)[1]  # noqa: E731
    # Central differences have error ~ h^2 f'''/6; with h = 1e-5 m (1e-5 rad) and the stroke scale
    # V/A ~ 0.3 m that is ~1e-9 relative, and round-off ~ eps |F| / h ~ 1e-11 relative: 1e-6 is
    # a thousand-fold margin over both.
    kx = gas.stiffness_x(x, theta, *g, n)
    kt = gas.stiffness_theta(x, theta, *g, n)
    kc = gas.stiffness_cross(x, theta, *g, n)
    assert kx == pytest.approx(-central_diff(Fx, x, 1e-5), rel=1e-6)
    assert kt == pytest.approx(-central_diff(Tth, theta, 1e-5), rel=1e-6)
    assert kc == pytest.approx(central_diff(Tx, x, 1e-5), rel=1e-6)


@pytest.mark.parametrize("n", [1.0, 1.4])
@pytest.mark.parametrize("x,theta", POINTS)
def test_forces_are_minus_the_potential_gradient(table1, x, theta, n):
    g = table1.geometry()
    patm = table1.ambient_pressure_pa
    U = lambda xx, tt: gas.potential_energy(xx, tt, *g, patm, n)  # noqa: E731
    F, tau, _, _ = gas.coupling(x, theta, *g, patm, n)
    # U ~ 2 m R T ln V ~ 1e2 J: round-off eps*U/h ~ 2e-9 N against forces of tens of N.
    assert F == pytest.approx(-central_diff(lambda xx: U(xx, theta), x, 1e-5), rel=1e-6, abs=1e-6)
    assert tau == pytest.approx(-central_diff(lambda tt: U(x, tt), theta, 1e-5), rel=1e-6, abs=1e-6)


def test_table1_equilibrium_and_ambient_term(table1):
    g = table1.geometry()
    P1, P2 = gas.pressures(0.0, 0.0, *g)
    assert P1 == pytest.approx(3.6123e-4 * 287 * 293 / 3e-4)  # 101254 Pa, just under ambient
    F, tau, _, _ = gas.coupling(0.0, 0.0, *g, table1.ambient_pressure_pa)
    assert tau == 0.0
    # (P_atm - P0)(A1 - A2): the rod area at ambient leaves only ~0.014 N at the origin
    assert F == pytest.approx((101325 - P1) * 0.0002, rel=1e-12)
    assert abs(F) < 0.02
    F_no_atm = gas.coupling(0.0, 0.0, *g, 0.0)[0]
    assert F_no_atm == pytest.approx(-P1 * 0.0002)  # about -20 N without the ambient term


def test_lumped_ratio_and_swept_volume(table1):
    C = table1.swept_volume_m3_per_rad
    assert C == pytest.approx(1.5 * 0.03 * (0.02**2 - 0.01**2))
    assert gas.transmission_ratio(table1.area_front_m2, C) == pytest.approx(C / 0.0011)


def test_cylinder_stiffness_eq5_matches_exact_derivative():
    # Fig. 1: 0.001 m^3 of air, A = 0.0025 m^2, l = 0.4 m, m = 0.0012 kg, 293 K
    m, R, T, A, length = 0.0012, 287.0, 293.0, 0.0025, 0.4

    def force(x):  # P A
        return m * R * T / (A * (length + x)) * A

    for x in (-0.3, -0.1, 0.0, 0.2):
        k = gas.cylinder_stiffness(x, m, R, T, length)
        assert k == pytest.approx(-central_diff(force, x, 1e-6), rel=1e-6)
    assert gas.cylinder_stiffness(-0.3, m, R, T, length) > gas.cylinder_stiffness(
        0.0, m, R, T, length
    )


def test_friction_opposes_motion_and_vanishes_at_rest():
    from pneuseal_mj.friction import viscous_coulomb

    assert viscous_coulomb(0.0, 2.0, 2.0) == 0.0
    assert viscous_coulomb(0.5, 2.0, 2.0) == pytest.approx(-3.0)
    assert viscous_coulomb(-0.5, 2.0, 2.0) == pytest.approx(3.0)


def test_vectorised_matches_scalar(table1):
    g = table1.geometry()
    xs = np.array([p[0] for p in POINTS])
    ts = np.array([p[1] for p in POINTS])
    vec = gas.coupling(xs, ts, *g, 101325.0)
    for i, (x, t) in enumerate(POINTS):
        sc = gas.coupling(x, t, *g, 101325.0)
        assert [v[i] for v in vec] == pytest.approx(list(sc), rel=1e-15)


def test_polytropic_pressure_law_and_isothermal_bits(table1):
    g = table1.geometry()
    A1, A2, V10, V20, m1RT, m2RT, C = g
    x, th = 0.02, 0.3
    V1, V2 = gas.volumes(x, th, A1, A2, V10, V20, C)
    P1, P2 = gas.pressures(x, th, *g, 1.4)
    assert P1 == pytest.approx(m1RT / V10 * (V10 / V1) ** 1.4, rel=1e-14)
    assert P2 == pytest.approx(m2RT / V20 * (V20 / V2) ** 1.4, rel=1e-14)
    # n = 1 is the isothermal formula to the bit (existing results unchanged)
    assert gas.pressures(x, th, *g) == (m1RT / V1, m2RT / V2)
    assert gas.stiffness_x(x, th, *g, 1.0) == m1RT * A1**2 / V1**2 + m2RT * A2**2 / V2**2
    # adiabatic air is stiffer at the same state: n P / V against P / V
    assert gas.stiffness_x(0.0, 0.0, *g, 1.4) == pytest.approx(
        1.4 * gas.stiffness_x(0.0, 0.0, *g), rel=1e-14
    )
