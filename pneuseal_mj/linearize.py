"""Linear analysis of the sampled-data loops: plant linearised from the MuJoCo model.

The plant is linearised numerically from the MuJoCo model itself: central finite differences
of ``mj_forward`` (with ``PneumaticForces`` active, so the gas coupling is the compiled callback's)
give the continuous-time Jacobians of qacc with respect to qpos, qvel and the motor command at
a static operating point. Disturbances are off (they do not depend on the state) and the
Coulomb part of the friction is dropped (it has no derivative at rest; it acts as a bounded
disturbance); viscous friction is kept unless ``viscous=False``.

Between samples the force is held, so the exact sampled plant is the zero-order-hold
discretisation. The sensors (backward differences, ``sensors.DifferentiatingSensor``) and each
controller are linear time-invariant maps too; stacking plant, sensor memory and controller
states gives one matrix whose eigenvalues decide stability: |lambda| < 1. For reading they are
also given as equivalent continuous rates s = ln(lambda) / L [1/s].

References and disturbances do not move eigenvalues, so the loop is assembled with them at zero.
"""

from dataclasses import dataclass

import mujoco
import numpy as np

import controllers as ctl
from controllers.linsys import zoh_discretise

from .callback import PneumaticForces
from .errors import ParameterError
from .model import PneumaticModel
from .sensors import VELOCITY_ESTIMATES


@dataclass
class LinearPlant:
    """x' = A (x - x0) + B (u - u0) with x = (qpos, qvel) and u = motor commands [N].

    ``hinge_rows`` index the units' hinge angles in x; ``acc_rows`` the rows of A giving the hinge
    accelerations (as rows of the full state derivative, i.e. nv + hinge dof).
    """

    A: np.ndarray
    B: np.ndarray
    x0: np.ndarray
    u0: np.ndarray
    hinge_rows: np.ndarray
    acc_rows: np.ndarray
    unit_names: list

    def input_matrix(self):
        """d theta_i''''/dF_j [rad/s^4/N], (n_units, n_units): C_acc A B. Diagonal on one joint."""
        return self.A[self.acc_rows] @ self.A @ self.B

    def beta(self):
        """beta = d theta''''/dF_m per unit [rad/s^4/N] (eq. 20, linearised): the diagonal."""
        return np.diag(self.input_matrix()).copy()

    def output_matrices(self):
        """(C_pos, C_acc): hinge angles and hinge accelerations as linear maps of x, shape (n_units, nx)."""
        nx = len(self.A)
        C_pos = np.zeros((len(self.hinge_rows), nx))
        C_pos[np.arange(len(self.hinge_rows)), self.hinge_rows] = 1.0
        return C_pos, self.A[self.acc_rows].copy()

    def discretise(self, dt):
        """(Ad, Bd) of the zero-order-hold sampled plant over dt [s]."""
        Phi, Gu, _, _ = zoh_discretise(self.A, self.B, np.zeros((len(self.A), 0)), dt)
        return Phi, Gu


def _qacc(m, d, qpos, qvel, ctrl):
    d.qpos[:] = qpos
    d.qvel[:] = qvel
    d.ctrl[:] = ctrl
    mujoco.mj_forward(m, d)
    return d.qacc.copy()


def linearize(model=None, theta=None, viscous=True, rel_step=1e-6):
    """Linearise the model about static equilibrium at hinge angles ``theta`` [rad] (default 0).

    The piston positions and motor forces of the equilibrium are solved for (Newton on the
    finite-difference Jacobian). Central differences with step ``rel_step`` times a state scale
    (1e-6 of 1 rad, 1 m, 1 rad/s ...) keep the truncation error of the stiff gas terms below 1e-8
    relative. Returns a ``LinearPlant``.
    """
    pmodel = model if isinstance(model, PneumaticModel) else PneumaticModel.load(model)
    m = pmodel.model
    if m.nq != m.nv:
        raise ParameterError("linearize supports models with hinge/slide joints only (nq == nv)")
    nv, nu = m.nv, m.nu
    sq, sd, hq, hd, act = pmodel.index_arrays()
    n = len(pmodel.units)
    theta = np.zeros(n) if theta is None else np.broadcast_to(np.asarray(theta, float), (n,)).copy()
    d = mujoco.MjData(m)
    qpos = m.qpos0.copy()
    qpos[hq] = theta
    qvel = np.zeros(nv)
    ctrl = np.zeros(nu)
    # sgn(v) has no derivative at rest: linearise with viscous friction only (or none)
    forces = PneumaticForces(pmodel, friction="viscous" if viscous else False, disturbance=False)
    h = rel_step
    with forces:
        # equilibrium: hinge and piston accelerations zero with theta fixed; unknowns x, F
        for _ in range(20):
            a = _qacc(m, d, qpos, qvel, ctrl)
            forces.check(d)
            res = np.concatenate((a[hd], a[sd]))
            if np.abs(res).max() < 1e-10:
                break
            J = np.zeros((2 * n, 2 * n))
            for j in range(n):
                dq = np.zeros(nv)
                dq[sq[j]] = h
                da = (_qacc(m, d, qpos + dq, qvel, ctrl) - _qacc(m, d, qpos - dq, qvel, ctrl)) / (2 * h)
                J[:, j] = np.concatenate((da[hd], da[sd]))
                du = np.zeros(nu)
                du[act[j]] = h * 1e3
                da = (_qacc(m, d, qpos, qvel, ctrl + du) - _qacc(m, d, qpos, qvel, ctrl - du)) / (2 * h * 1e3)
                J[:, n + j] = np.concatenate((da[hd], da[sd]))
            step = np.linalg.solve(J, -res)
            qpos[sq] += step[:n]
            ctrl[act] += step[n:]
        else:
            raise ParameterError(f"no static equilibrium found at theta = {theta} rad")
        A = np.zeros((2 * nv, 2 * nv))
        A[:nv, nv:] = np.eye(nv)
        for j in range(nv):
            e = np.zeros(nv)
            e[j] = h
            A[nv:, j] = (_qacc(m, d, qpos + e, qvel, ctrl) - _qacc(m, d, qpos - e, qvel, ctrl)) / (2 * h)
            A[nv:, nv + j] = (_qacc(m, d, qpos, qvel + e, ctrl) - _qacc(m, d, qpos, qvel - e, ctrl)) / (2 * h)
        B = np.zeros((2 * nv, nu))
        for j in range(nu):
            e = np.zeros(nu)
            e[j] = h * 1e3   # forces are O(1e2) N: a 1e-3 N step
            B[nv:, j] = (_qacc(m, d, qpos, qvel, ctrl + e) - _qacc(m, d, qpos, qvel, ctrl - e)) / (2 * h * 1e3)
        forces.check(d)
    B = B[:, act]
    return LinearPlant(A, B, np.concatenate((qpos, qvel)), ctrl[act].copy(), hq.copy(), nv + hd,
                       pmodel.unit_names)


# --- sensors and controllers as discrete LTI systems -----------------------------------
# Measurement vector m = (position, velocity, acceleration, jerk, snap); sensor input (pos, acc).

def sensor_state_space(dt, velocity_estimate="backward"):
    """DifferentiatingSensor as x_s(k+1) = As x_s + Bs (pos, acc), m = Cs x_s + Ds (pos, acc).

    x_s = (previous position, previous acceleration, previous jerk). ``velocity_estimate`` as in
    ``sensors.VELOCITY_ESTIMATES``: "lag-compensated" adds (dt/2) acc to the velocity.
    """
    if velocity_estimate not in VELOCITY_ESTIMATES:
        raise ParameterError(f"velocity estimate must be one of {VELOCITY_ESTIMATES}, got {velocity_estimate!r}")
    inv = 1.0 / dt
    As = np.array([[0, 0, 0], [0, 0, 0], [0, -inv, 0]], float)
    Bs = np.array([[1, 0], [0, 1], [0, inv]], float)
    Cs = np.array([[0, 0, 0], [-inv, 0, 0], [0, 0, 0], [0, -inv, 0], [0, -inv * inv, -inv]], float)
    Ds = np.array([[1, 0], [inv, 0], [0, 1], [0, inv], [0, inv * inv]], float)
    if velocity_estimate == "lag-compensated":
        Ds[1, 1] = dt / 2
    return As, Bs, Cs, Ds


def controller_state_space(c):
    """(Ac, Bc, Cc, Dc) of a controller with zero reference: x_c(k+1) = Ac x_c + Bc m, u = Cc x_c + Dc m.

    Built from the controller's own gains; ``tests/test_linearize.py`` checks it against
    ``update()`` sample by sample. Supported: TDE, TDELearning, TDELowPass, ESO.
    """
    if isinstance(c, ctl.ESO):
        Phi, Gu, G0, G1 = c.observer_matrices()
        k = np.array(c.gains)
        # u(k) = -(zh5 + k1 zh4 + k2 zh3 + k3 zh2 + k4 zh1) / b0 = K zh(k)
        K = -np.array([k[3], k[2], k[1], k[0], 1.0]) / c.b0
        # state (zh(k-1), y(k-1), u(k-1)); zh(k) = Phi zh + Gu u + G0 y_prev + G1 y
        Ac = np.zeros((7, 7))
        Bc = np.zeros((7, 5))
        Ac[:5, :5] = Phi
        Ac[:5, 5] = G0
        Ac[:5, 6] = Gu
        Bc[:5, 0] = G1
        Bc[5, 0] = 1.0
        # u(k) = K zh(k) -> next u-state
        Ac[6] = K @ Ac[:5]
        Bc[6] = K @ Bc[:5]
        Cc = Ac[6:7].copy()
        Dc = Bc[6:7].copy()
        return Ac, Bc, Cc, Dc
    if isinstance(c, ctl.TDE):
        c1, c2, c3, c4 = c.gains
        # v - snap with zero reference: -(c4 pos + c3 vel + c2 acc + c1 jerk) - snap
        w = -np.array([c4, c3, c2, c1, 1.0])
        if isinstance(c, ctl.TDELearning):
            k1, k2, k3, k4, k5 = c.learning_gains
            xi = -np.array([k5, k4, k3, k2, k1])
            g = c.gamma
            # state (F_prev, eps_hat_prev); eps_hat = eps_prev + g xi; F = F_prev + (w + eps_hat)/bb
            a = c._a if isinstance(c, ctl.TDELowPass) else 1.0
            bb = c.beta_bar
            if g == 0.0:   # eps_hat stays 0: drop its (uncoupled, lambda = 1) state
                Ac = np.array([[1.0]])
                Bc = (a * w / bb)[None, :]
                return Ac, Bc, Ac.copy(), Bc.copy()
            Ac = np.array([[1.0, a / bb], [0.0, 1.0]])
            Bc = np.vstack((a * (w + g * xi) / bb, g * xi))
            return Ac, Bc, Ac[:1].copy(), Bc[:1].copy()
        Ac = np.array([[1.0]])
        Bc = (w / c.beta_bar)[None, :]
        return Ac, Bc, Ac.copy(), Bc.copy()
    raise ParameterError(f"no linear model for controller {type(c).__name__}")


@dataclass
class LoopAnalysis:
    matrix: np.ndarray          # closed-loop transition matrix over one sample
    eigenvalues: np.ndarray     # discrete-time, |lambda| < 1 stable
    dt: float

    @property
    def spectral_radius(self):
        return float(np.abs(self.eigenvalues).max())

    @property
    def stable(self):
        return self.spectral_radius < 1.0

    @property
    def continuous_rates(self):
        """ln(lambda) / L [1/s], sorted by real part, largest (least stable) first."""
        with np.errstate(divide="ignore", invalid="ignore"):   # deadbeat sensor states: lambda = 0
            s = np.log(self.eigenvalues.astype(complex)) / self.dt
        return s[np.argsort(-s.real)]


def closed_loop(plant, controllers, dt, velocity_estimate="backward"):
    """Closed-loop transition matrix of plant + sensors + one controller per unit.

    ``plant`` is a ``LinearPlant``; ``controllers`` a list of controller objects (one per unit,
    or one for all). Loop order per sample as in ``simulation.simulate``: measure at t_k,
    command u(k), hold it to t_{k+1}.
    """
    n = len(plant.unit_names)
    cs = controllers if isinstance(controllers, (list, tuple)) else [controllers] * n
    if len(cs) != n:
        raise ParameterError(f"need {n} controllers, got {len(cs)}")
    Ad, Bd = plant.discretise(dt)
    C_pos, C_acc = plant.output_matrices()
    nx = len(Ad)
    As, Bs, Cs, Ds = sensor_state_space(dt, velocity_estimate)
    blocks = [controller_state_space(c) for c in cs]
    nc = [len(b[0]) for b in blocks]
    N = nx + 3 * n + sum(nc)
    M = np.zeros((N, N))
    M[:nx, :nx] = Ad
    off_s = nx
    off_c = nx + 3 * n
    for i, (Ac, Bc, Cc, Dc) in enumerate(blocks):
        si = slice(off_s + 3 * i, off_s + 3 * i + 3)
        ci = slice(off_c, off_c + nc[i])
        # sensor input (pos, acc) as rows over the plant state
        Y = np.vstack((C_pos[i], C_acc[i]))               # (2, nx)
        # measurement m = Cs xs + Ds Y x
        m_x = Ds @ Y                                       # (5, nx)
        m_s = Cs                                           # (5, 3)
        # command u_i = Cc xc + Dc m
        u_x, u_s, u_c = Dc @ m_x, Dc @ m_s, Cc
        M[:nx, :nx] += np.outer(Bd[:, i], u_x[0])
        M[:nx, si] += np.outer(Bd[:, i], u_s[0])
        M[:nx, ci] += np.outer(Bd[:, i], u_c[0])
        M[si, :nx] = Bs @ Y
        M[si, si] = As
        M[ci, :nx] = Bc @ m_x
        M[ci, si] = Bc @ m_s
        M[ci, ci] = Ac
        off_c += nc[i]
    return LoopAnalysis(M, np.linalg.eigvals(M), dt)


def largest_stable(make_controller, plant, dt, lo, hi, tol=1e-4):
    """Largest parameter p in [lo, hi] with a stable loop for ``make_controller(p)``, by bisection.

    Assumes the loop is stable at ``lo`` and becomes unstable once, somewhere below ``hi``
    (the caller checks monotonicity on a grid; see docs/REPRODUCTION.md). Returns None if
    unstable at ``lo``, ``hi`` if stable there.
    """
    def ok(p):
        return closed_loop(plant, make_controller(p), dt).stable
    if not ok(lo):
        return None
    if ok(hi):
        return hi
    while hi - lo > tol * lo:
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo
