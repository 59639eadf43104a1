"""Isothermal ideal-gas coupling of one pneumatic unit (paper Section 2, eqs. 1-15).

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
"""

import numpy as np


def swept_volume_per_radian(vane_thickness_m, vane_outer_radius_m, vane_inner_radius_m):
    """C = 3 delta (ro^2 - ri^2) / 2 [m^3/rad], three vane chambers per circuit (eqs. 8-9)."""
    return 1.5 * vane_thickness_m * (vane_outer_radius_m**2 - vane_inner_radius_m**2)


def volumes(x, theta, A1, A2, V10, V20, C):
    """Chamber volumes (V1, V2) [m^3] at piston position x [m] and hinge angle theta [rad]."""
    return V10 - A1 * x + C * theta, V20 + A2 * x - C * theta


def coupling(x, theta, A1, A2, V10, V20, m1RT, m2RT, C, P_atm):
    """Exact gas coupling of one unit.

    ``m1RT``, ``m2RT`` are the products m_i R T [J] of each circuit. Returns
    ``(F_piston [N], tau_hinge [N m], V1 [m^3], V2 [m^3])``. Volumes are returned so the caller
    can detect a crushed chamber: for ``V <= 0`` the forces are meaningless.
    """
    V1 = V10 - A1 * x + C * theta
    V2 = V20 + A2 * x - C * theta
    P1 = m1RT / V1
    P2 = m2RT / V2
    return -P1 * A1 + P2 * A2 + P_atm * (A1 - A2), C * (P1 - P2), V1, V2


def pressures(x, theta, A1, A2, V10, V20, m1RT, m2RT, C):
    """Absolute chamber pressures (P1, P2) [Pa], P_i = m_i R T / V_i."""
    V1, V2 = volumes(x, theta, A1, A2, V10, V20, C)
    return m1RT / V1, m2RT / V2


def potential_energy(x, theta, A1, A2, V10, V20, m1RT, m2RT, C, P_atm):
    """Gas potential -sum m_i R T ln V_i minus the ambient work P_atm (A1 - A2) x [J].

    Defined up to a constant; its negative gradient is exactly ``coupling``'s forces.
    """
    V1, V2 = volumes(x, theta, A1, A2, V10, V20, C)
    return -m1RT * np.log(V1) - m2RT * np.log(V2) - P_atm * (A1 - A2) * x


def stiffness_x(x, theta, A1, A2, V10, V20, m1RT, m2RT, C):
    """Translational stiffness k_x = -dF_piston/dx [N/m] (eq. 10)."""
    V1, V2 = volumes(x, theta, A1, A2, V10, V20, C)
    return m1RT * A1**2 / V1**2 + m2RT * A2**2 / V2**2


def stiffness_theta(x, theta, A1, A2, V10, V20, m1RT, m2RT, C):
    """Rotational stiffness k_theta = -dtau_hinge/dtheta [N m/rad] (eqs. 12-13)."""
    V1, V2 = volumes(x, theta, A1, A2, V10, V20, C)
    return C**2 * (m1RT / V1**2 + m2RT / V2**2)


def stiffness_cross(x, theta, A1, A2, V10, V20, m1RT, m2RT, C):
    """Cross stiffness dtau_hinge/dx = dF_piston/dtheta [N/rad]: how the piston drives the hinge."""
    V1, V2 = volumes(x, theta, A1, A2, V10, V20, C)
    return C * (m1RT * A1 / V1**2 + m2RT * A2 / V2**2)


def transmission_ratio(A1, C):
    """r = dx/dtheta = C / A1 [m/rad] (eq. 15): the paper's lumped ratio."""
    return C / A1


def cylinder_stiffness(x, air_mass_kg, gas_constant, temperature_k, length_m):
    """Stiffness of one sealed cylinder of length l [m], k = m R T / (l + x)^2 [N/m] (eq. 5).

    With V = A (l + x) the area cancels: k = -A dP/dx. The piston is pushed in for x < 0,
    where the stiffness grows without bound (Fig. 1(b)).
    """
    return air_mass_kg * gas_constant * temperature_k / (length_m + x) ** 2


def friction(velocity, viscous, coulomb):
    """Viscous plus Coulomb friction opposing motion: -(c_v v + c_c sgn v) (Section 4).

    The paper adds F_f with a plus sign in eq. (6); physically friction opposes motion, so it is
    applied with a minus sign here. sgn(0) = 0.
    """
    return -(viscous * velocity + coulomb * np.sign(velocity))


def disturbance(t, amplitude, omega, phase):
    """Sinusoidal disturbance a sin(omega t + phase). D1 = 0.61 sin(60 t), D2 = cos(60 t)."""
    return amplitude * np.sin(omega * t + phase)
