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
One exception: a beta_bar scheduled on the measured angle (``beta_bar_schedule`` of the TDE
family) makes the command law bilinear in the increment and 1/beta_bar(theta). Where the command
moves (along a trajectory: ``LinearPlant.u_rate``) that adds a term on the measured angle
(``controllers.tde.TDE.linear_gain`` derives it); at a static point it vanishes.
"""

from dataclasses import dataclass

import mujoco
import numpy as np

from . import equilibrium
from .callback import PneumaticForces
from .controllers import linsys
from .errors import ParameterError
from .model import PneumaticModel
from .sensors import DifferentiatingSensor
from .simulation import check_periods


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
    # nominal rate of each unit's command at the operating point [N/s]; None: 0 (a static point).
    # Only a scheduled beta_bar reads it (the linear plant does not depend on it).
    u_rate: np.ndarray = None

    def input_matrix(self):
        """d theta_i''''/dF_j [rad/s^4/N], (n_units, n_units): C_acc A B. Diagonal on one joint."""
        return self.A[self.acc_rows] @ self.A @ self.B

    def beta(self):
        """beta = d theta''''/dF_m per unit [rad/s^4/N] (eq. 20, linearised): the diagonal."""
        return np.diag(self.input_matrix()).copy()

    def output_matrices(self):
        """(C_pos, C_acc): hinge angles and accelerations as linear maps of x, (n_units, nx)."""
        nx = len(self.A)
        C_pos = np.zeros((len(self.hinge_rows), nx))
        C_pos[np.arange(len(self.hinge_rows)), self.hinge_rows] = 1.0
        return C_pos, self.A[self.acc_rows].copy()

    def discretise(self, dt):
        """(Ad, Bd) of the zero-order-hold sampled plant over dt [s] (copies)."""
        # A stability map closes many loops around one plant: the exponential is kept, under
        # a key of the matrices' bytes, so a plant whose A or B was changed is discretised anew
        key = (float(dt), self.A.tobytes(), self.B.tobytes())
        kept = getattr(self, "_discrete", None)
        if kept is None or kept[0] != key:
            kept = self._discrete = (key, linsys.discretise(self.A, self.B, dt))
        Ad, Bd = kept[1]
        return Ad.copy(), Bd.copy()


def _qacc(m, d, qpos, qvel, ctrl):
    d.qpos[:] = qpos
    d.qvel[:] = qvel
    d.ctrl[:] = ctrl
    mujoco.mj_forward(m, d)
    return d.qacc.copy()


def linearize(model=None, theta=None, viscous=True, rel_step=1e-6, ctrl=None):
    """Linearise the model about static equilibrium at hinge angles ``theta`` [rad] (default 0).

    The equilibrium (piston positions, motor forces, and the positions of every other joint
    under its own actuator at the held ``ctrl``, default zero) is ``equilibrium.solve``'s.
    Central differences with step ``rel_step`` times a state scale (1e-6 of 1 rad, 1 m,
    1 rad/s ...) keep the truncation error of the stiff gas terms below 1e-8
    relative. Returns a ``LinearPlant``.
    """
    pmodel = model if isinstance(model, PneumaticModel) else PneumaticModel.load(model)
    eq = equilibrium.solve(pmodel, theta, ctrl=ctrl)
    return linearize_at(pmodel, eq.qpos, ctrl=eq.ctrl, viscous=viscous, rel_step=rel_step)


def linearize_at(model, qpos, qvel=None, ctrl=None, viscous=True, rel_step=1e-6):
    """Linearise the model about any state (``qpos``, ``qvel`` default 0, ``ctrl`` default 0).

    Not necessarily an equilibrium: along a trajectory the piston sits where the gas torque
    carries the dynamic load as well as the static one, and the stiffnesses (hence beta) are
    those of that compression. Returns a ``LinearPlant`` whose ``x0``/``u0`` are that state.
    """
    pmodel = model if isinstance(model, PneumaticModel) else PneumaticModel.load(model)
    m = pmodel.model
    if m.nq != m.nv:
        raise ParameterError("linearize supports models with hinge/slide joints only (nq == nv)")
    nv, nu = m.nv, m.nu
    sq, sd, hq, hd, act = pmodel.index_arrays()
    qpos = np.asarray(qpos, float).copy()
    qvel = np.zeros(nv) if qvel is None else np.asarray(qvel, float).copy()
    ctrl = np.zeros(nu) if ctrl is None else np.asarray(ctrl, float).copy()
    d = mujoco.MjData(m)
    # sgn(v) has no derivative at rest: linearise with viscous friction only (or none)
    forces = PneumaticForces(pmodel, friction="viscous" if viscous else False, disturbance=False)
    forces.prepare(d)
    h = rel_step
    with forces:
        A = np.zeros((2 * nv, 2 * nv))
        A[:nv, nv:] = np.eye(nv)
        for j in range(nv):
            e = np.zeros(nv)
            e[j] = h
            A[nv:, j] = (_qacc(m, d, qpos + e, qvel, ctrl) - _qacc(m, d, qpos - e, qvel, ctrl)) / (
                2 * h
            )
            A[nv:, nv + j] = (
                _qacc(m, d, qpos, qvel + e, ctrl) - _qacc(m, d, qpos, qvel - e, ctrl)
            ) / (2 * h)
        B = np.zeros((2 * nv, nu))
        for j in range(nu):
            e = np.zeros(nu)
            e[j] = h * 1e3  # forces are O(1e2) N: a 1e-3 N step
            B[nv:, j] = (_qacc(m, d, qpos, qvel, ctrl + e) - _qacc(m, d, qpos, qvel, ctrl - e)) / (
                2 * h * 1e3
            )
        forces.check(d)
    B = B[:, act]
    return LinearPlant(
        A, B, np.concatenate((qpos, qvel)), ctrl[act].copy(), hq.copy(), nv + hd, pmodel.unit_names
    )


# --- sensors and controllers as discrete LTI systems -----------------------------------
# Measurement vector m = (position, velocity, acceleration, jerk, snap); sensor input (pos, acc).
# Each controller and the sensor give their own form (``state_space()``), next to the update
# it linearises; ``tests/test_linearize.py`` checks each against its update sample by sample.


@dataclass
class LoopAnalysis:
    matrix: np.ndarray  # closed-loop transition matrix over one sample
    eigenvalues: np.ndarray  # discrete-time, |lambda| < 1 stable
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
        with np.errstate(divide="ignore", invalid="ignore"):  # deadbeat sensor states: lambda = 0
            s = np.log(self.eigenvalues.astype(complex)) / self.dt
        return s[np.argsort(-s.real)]


def closed_loop(plant, controllers, dt, velocity_estimate="backward"):
    """Closed-loop transition matrix of plant + sensors + one controller per unit.

    ``plant`` is a ``LinearPlant``; ``controllers`` a list of controller objects (one per unit,
    or one for all), each built for the sample period ``dt`` [s] (checked as ``simulate``
    checks it). Loop order per sample as in ``simulation.simulate``: measure at t_k,
    command u(k), hold it to t_{k+1}.
    """
    n = len(plant.unit_names)
    cs = controllers if isinstance(controllers, (list, tuple)) else [controllers] * n
    if len(cs) != n:
        raise ParameterError(f"need {n} controllers, got {len(cs)}")
    check_periods(cs, dt)
    Ad, Bd = plant.discretise(dt)
    C_pos, C_acc = plant.output_matrices()
    nx = len(Ad)
    As, Bs, Cs, Ds = DifferentiatingSensor(dt, velocity_estimate).state_space()
    blocks = []
    rates = np.zeros(n) if plant.u_rate is None else np.asarray(plant.u_rate, float)
    for i, c in enumerate(cs):
        if not hasattr(c, "state_space"):
            raise ParameterError(f"no linear model for controller {type(c).__name__}")
        if getattr(c, "beta_bar_schedule", None) is not None:
            # linearised at the unit's angle, with the command step of one sample there
            theta0 = float(plant.x0[plant.hinge_rows[i]])
            blocks.append(c.state_space(theta0, rates[i] * dt))
        else:
            blocks.append(c.state_space())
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
        Y = np.vstack((C_pos[i], C_acc[i]))  # (2, nx)
        # measurement m = Cs xs + Ds Y x
        m_x = Ds @ Y  # (5, nx)
        m_s = Cs  # (5, 3)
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
