"""Static equilibrium of a pneumatic model with its units' hinges at given angles.

At rest (all velocities zero) the unknowns are every joint position except the units' hinge
angles (those are prescribed), plus each unit's motor force; the equations are that every
generalised acceleration vanishes. Joints that are not pneumatic settle where their own
actuators (at the held ``ctrl``), springs, limits and gravity put them, so a position servo
sags under its load exactly as in the simulation. Solved by Newton's method on central
finite differences of ``mj_forward`` with the compiled gas callback active, with a
backtracking line search that never lets a trial step crush a chamber.

Friction does not act at rest (viscous: zero velocity; Coulomb: sgn(0) = 0) and the
disturbances are time signals, so both are off here.
"""

from dataclasses import dataclass

import mujoco
import numpy as np

from . import gas
from .callback import PneumaticForces
from .errors import ChamberCollapseError, ParameterError
from .model import PneumaticModel


@dataclass
class Equilibrium:
    """A static equilibrium: full ``qpos`` and ``ctrl`` of the model, and per unit ``theta`` [rad],
    piston position ``x`` [m] and the motor force ``force`` [N] that holds it."""

    qpos: np.ndarray
    ctrl: np.ndarray
    theta: np.ndarray
    x: np.ndarray
    force: np.ndarray
    residual: float  # max |qacc| at the solution [rad/s^2 or m/s^2]


def piston_for_torque(params, theta, torque, x_lo, x_hi):
    """Piston position [m] in [x_lo, x_hi] where the gas torque on the hinge equals ``torque``
    [N m] at angle ``theta`` (the torque grows monotonically with x: bisection)."""
    g = params.geometry()
    lo, hi = x_lo, x_hi
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if gas.coupling(mid, theta, *g, params.ambient_pressure_pa)[1] < torque:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _piston_guess(pmodel, qpos, floor=1e-3):
    """Each unit's piston where the gas alone carries its hinge's static load at ``qpos``.

    Newton from x = 0 stalls when the load needs a deep compression (a small unit on a heavy
    joint); the exact gas law gives this start in one bisection per unit.
    """
    m = pmodel.model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_inverse(m, d)  # at rest, qacc = 0; called outside the gas callback
    q = qpos.copy()
    for u in pmodel.units:
        A1, A2, V10, V20, _, _, C = u.params.geometry()
        th = qpos[u.hinge_qpos]
        x_lo, x_hi = (C * th - (1 - floor) * V20) / A2, ((1 - floor) * V10 + C * th) / A1
        if x_lo < x_hi:
            q[u.slide_qpos] = piston_for_torque(
                u.params, th, d.qfrc_inverse[u.hinge_dof], x_lo, x_hi
            )
    return q


def _qacc(m, d, forces, qpos, ctrl):
    d.qpos[:] = qpos
    d.qvel[:] = 0.0
    d.ctrl[:] = ctrl
    mujoco.mj_forward(m, d)
    forces.check(d)
    return d.qacc.copy()


def solve(model, theta=None, ctrl=None, qpos=None, tol=1e-10, max_iter=50, step=1e-6):
    """Static equilibrium with the units' hinges at ``theta`` [rad] (one per unit; default 0).

    ``ctrl``: the held commands of the model's other actuators (default: all zero); the units'
    motor entries are solved for. ``qpos``: initial guess of the full configuration (default
    ``qpos0``). Raises ``ParameterError`` if the model has ball/free joints, if some joint has
    nothing holding it (singular Jacobian) or if Newton does not converge.
    """
    pmodel = model if isinstance(model, PneumaticModel) else PneumaticModel.load(model)
    m = pmodel.model
    if m.nq != m.nv:
        raise ParameterError(
            f"{pmodel.source}: static equilibria need hinge/slide joints only "
            "(nq == nv); the model has a ball or free joint"
        )
    nv, n = m.nv, len(pmodel.units)
    sq, sd, hq, hd, act = pmodel.index_arrays()
    theta = np.zeros(n) if theta is None else np.broadcast_to(np.asarray(theta, float), (n,)).copy()
    q = (m.qpos0 if qpos is None else np.asarray(qpos, float)).copy()
    q[hq] = theta
    if qpos is None:
        q = _piston_guess(pmodel, q)
    u = np.zeros(m.nu) if ctrl is None else np.asarray(ctrl, float).copy()
    # unknowns: qpos of every dof but the units' hinges, then the units' motor forces
    free = np.array([j for j in range(nv) if j not in set(hq.tolist())], dtype=np.intp)
    d = mujoco.MjData(m)
    forces = PneumaticForces(pmodel, friction=False, disturbance=False)
    forces.prepare(d)

    def residual(z):
        qq, uu = q.copy(), u.copy()
        qq[free] = z[: len(free)]
        uu[act] = z[len(free) :]
        return _qacc(m, d, forces, qq, uu)

    def trial(z):
        try:
            return residual(z)
        except ChamberCollapseError:
            return None

    z = np.concatenate((q[free], u[act]))
    scale = np.concatenate((np.ones(len(free)), np.full(n, 1e3)))  # forces are O(1e2) N
    with forces:
        r = residual(z)
        for _ in range(max_iter):
            if np.abs(r).max() < tol:
                break
            J = np.zeros((nv, len(z)))
            for j in range(len(z)):
                e = np.zeros(len(z))
                e[j] = step * scale[j]
                rp, rm = trial(z + e), trial(z - e)
                if rp is None or rm is None:
                    raise ParameterError(
                        f"no static equilibrium at theta = {theta} rad: a chamber "
                        "is crushed near the solution"
                    )
                J[:, j] = (rp - rm) / (2 * e[j])
            if np.linalg.cond(J) > 1e13:
                dead = [
                    mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, int(m.dof_jntid[free[j]]))
                    for j in range(len(free))
                    if np.abs(J[:, j]).max() < 1e-9
                ]
                raise ParameterError(
                    f"no static equilibrium at theta = {theta} rad: nothing holds "
                    f"joint(s) {dead or 'of the model'} at rest (no actuator, spring or load)"
                )
            dz = np.linalg.solve(J, -r)
            norm0, alpha = np.abs(r).max(), 1.0
            while alpha > 1e-6:
                rn = trial(z + alpha * dz)
                if rn is not None and np.abs(rn).max() < norm0:
                    break
                alpha *= 0.5
            else:
                raise ParameterError(
                    f"no static equilibrium found at theta = {theta} rad "
                    f"(Newton stalled at max |qacc| = {norm0:.3g})"
                )
            z, r = z + alpha * dz, rn
        else:
            raise ParameterError(
                f"no static equilibrium found at theta = {theta} rad "
                f"(max |qacc| = {np.abs(r).max():.3g} after {max_iter} steps)"
            )
    q[free] = z[: len(free)]
    u[act] = z[len(free) :]
    return Equilibrium(q, u, theta, q[sq].copy(), u[act].copy(), float(np.abs(r).max()))
