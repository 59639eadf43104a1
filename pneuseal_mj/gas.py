"""Ideal-gas coupling of one pneumatic unit, isothermal or polytropic (paper Section 2, eqs. 1-15).

Every function here is pure arithmetic on floats or numpy arrays, so tests and analysis can
call it without MuJoCo, and the compiled MuJoCo callback (``callback.py``) compiles the very
same source with numba: the physics is written once.

Geometry of a unit. The driving piston (slide coordinate ``x`` [m]) separates circuit 1 (front
face, area ``A1``) from circuit 2 (back face, area ``A2 < A1``: the rod takes the difference).
Each circuit ends in three vane chambers of the rotary transmission on the exoskeleton hinge
(angle ``theta`` [rad]); the swept volume per radian is ``C = 3 delta (ro^2 - ri^2) / 2``
[m^3/rad] with vane thickness ``delta`` and outer/inner vane radii ``ro``, ``ri`` (eqs. 8-9)::

    V1 = V10 - A1 x + C theta        V2 = V20 + A2 x - C theta

The generalised forces follow from the gas potential ``U = -sum_i m_i R T ln V_i`` plus the work
of the ambient pressure on the rod cross-section ``A1 - A2``::

    F_piston = -P1 A1 + P2 A2 + P_atm (A1 - A2)   [N]       tau_hinge = C (P1 - P2)   [N m]

(eq. 11 prints ``P1 + P2``; only the difference is consistent with its own derivative, eq. 12).

Beyond the paper, each circuit may be polytropic with exponent ``n`` (1 = isothermal, the
paper's gas and the default; 1.4 = adiabatic air): ``P_i = (m_i R T / V_i0) (V_i0 / V_i)^n``,
i.e. ``P_i V_i = m_i R T (V_i0 / V_i)^(n - 1)`` (``gas_product``). For n = 1 the factor is
exactly 1.0, so every value is bit-identical to the isothermal formulas.
"""

import numpy as np


def swept_volume_per_radian(vane_thickness_m, vane_outer_radius_m, vane_inner_radius_m):
    """C = 3 delta (ro^2 - ri^2) / 2 [m^3/rad], three vane chambers per circuit (eqs. 8-9)."""
    return 1.5 * vane_thickness_m * (vane_outer_radius_m**2 - vane_inner_radius_m**2)


def volumes(x, theta, A1, A2, V10, V20, C):
    """Chamber volumes (V1, V2) [m^3] at piston position x [m] and hinge angle theta [rad]."""
    return V10 - A1 * x + C * theta, V20 + A2 * x - C * theta


def gas_product(mRT, V0, V, n=1.0):
    """P V [J] of a polytropic circuit: m R T (V0 / V)^(n - 1); m R T for n = 1."""
    return mRT * (V0 / V) ** (n - 1.0)


def coupling(x, theta, A1, A2, V10, V20, m1RT, m2RT, C, P_atm, n=1.0):
    """Exact gas coupling of one unit.

    ``m1RT``, ``m2RT`` are the products m_i R T [J] of each circuit at the reference volumes
    V10, V20; ``n`` the polytropic exponent. Returns
    ``(F_piston [N], tau_hinge [N m], V1 [m^3], V2 [m^3])``. Volumes are returned so the caller
    can detect a crushed chamber: for ``V <= 0`` the forces are meaningless.
    """
    V1 = V10 - A1 * x + C * theta
    V2 = V20 + A2 * x - C * theta
    if n == 1.0:
        # (V0 / V)^0 is exactly 1 for every V (IEEE pow, NaN and inf included), so these are
        # the same numbers without the two powers: a third of the compiled callback's time
        P1 = m1RT / V1
        P2 = m2RT / V2
    else:
        P1 = m1RT * (V10 / V1) ** (n - 1.0) / V1
        P2 = m2RT * (V20 / V2) ** (n - 1.0) / V2
    return -P1 * A1 + P2 * A2 + P_atm * (A1 - A2), C * (P1 - P2), V1, V2


def pressures(x, theta, A1, A2, V10, V20, m1RT, m2RT, C, n=1.0):
    """Absolute chamber pressures (P1, P2) [Pa], P_i = m_i R T (V_i0 / V_i)^(n - 1) / V_i."""
    V1, V2 = volumes(x, theta, A1, A2, V10, V20, C)
    return gas_product(m1RT, V10, V1, n) / V1, gas_product(m2RT, V20, V2, n) / V2


def potential_energy(x, theta, A1, A2, V10, V20, m1RT, m2RT, C, P_atm, n=1.0):
    """Gas potential minus the ambient work P_atm (A1 - A2) x [J], defined up to a constant.

    Isothermal (n = 1): -sum m_i R T ln V_i. Polytropic: sum m_i R T (V_i0 / V_i)^(n-1) / (n - 1).
    Its negative gradient is exactly ``coupling``'s forces.
    """
    V1, V2 = volumes(x, theta, A1, A2, V10, V20, C)
    if np.all(np.asarray(n) == 1.0):
        gas_part = -m1RT * np.log(V1) - m2RT * np.log(V2)
    else:
        gas_part = (gas_product(m1RT, V10, V1, n) + gas_product(m2RT, V20, V2, n)) / (n - 1.0)
    return gas_part - P_atm * (A1 - A2) * x


def stiffness_x(x, theta, A1, A2, V10, V20, m1RT, m2RT, C, n=1.0):
    """Translational stiffness k_x = -dF_piston/dx [N/m] (eq. 10; n P_i A_i^2 / V_i summed)."""
    V1, V2 = volumes(x, theta, A1, A2, V10, V20, C)
    return (
        n * gas_product(m1RT, V10, V1, n) * A1**2 / V1**2
        + n * gas_product(m2RT, V20, V2, n) * A2**2 / V2**2
    )


def stiffness_theta(x, theta, A1, A2, V10, V20, m1RT, m2RT, C, n=1.0):
    """Rotational stiffness k_theta = -dtau_hinge/dtheta [N m/rad] (eqs. 12-13)."""
    V1, V2 = volumes(x, theta, A1, A2, V10, V20, C)
    return C**2 * (
        n * gas_product(m1RT, V10, V1, n) / V1**2 + n * gas_product(m2RT, V20, V2, n) / V2**2
    )


def stiffness_cross(x, theta, A1, A2, V10, V20, m1RT, m2RT, C, n=1.0):
    """Cross stiffness dtau_hinge/dx = dF_piston/dtheta [N/rad]: how the piston drives the hinge."""
    V1, V2 = volumes(x, theta, A1, A2, V10, V20, C)
    return C * (
        n * gas_product(m1RT, V10, V1, n) * A1 / V1**2
        + n * gas_product(m2RT, V20, V2, n) * A2 / V2**2
    )


def transmission_ratio(A1, C):
    """r = dx/dtheta = C / A1 [m/rad] (eq. 15): the paper's lumped ratio."""
    return C / A1


def cylinder_stiffness(x, air_mass_kg, gas_constant, temperature_k, length_m):
    """Stiffness of one sealed cylinder of length l [m], k = m R T / (l + x)^2 [N/m] (eq. 5).

    With V = A (l + x) the area cancels: k = -A dP/dx. The piston is pushed in for x < 0,
    where the stiffness grows without bound (Fig. 1(b)).
    """
    return air_mass_kg * gas_constant * temperature_k / (length_m + x) ** 2
