"""Plants the sampled-data loop can drive: the MuJoCo model and an independent numpy RK4 model.

Both expose the same small interface, so every controller runs unchanged on either:

    plant.time                    current time [s]
    plant.physics_dt              integration step [s]
    plant.unit_names
    with plant:                   acquire resources (the MuJoCo callback slot)
    plant.observe() -> Observation of the true state at plant.time (arrays, one entry per unit)
    plant.set_command(force_n)    motor forces [N], held until the next call; afterwards
    plant.applied_force_n         the force each motor applies to its piston [N] (what the
                                  model's limits and gear let through) and
    plant.force_limited           whether the model's limits clamped it (bool per unit)
    plant.advance(n)              n integration steps; raises ChamberCollapseError/DivergenceError
"""

from typing import NamedTuple

import mujoco
import numpy as np

from . import gas
from .callback import PneumaticForces
from .errors import ChamberCollapseError, DivergenceError, ParameterError


class Observation(NamedTuple):
    """True state of every unit at one instant; arrays of shape (n_units,)."""

    theta: np.ndarray        # hinge angle [rad]
    theta_dot: np.ndarray    # [rad/s]
    theta_ddot: np.ndarray   # [rad/s^2]
    x: np.ndarray            # piston position [m]
    x_dot: np.ndarray        # [m/s]


class MuJoCoPlant:
    """A ``PneumaticModel`` stepped by MuJoCo, with the gas coupling applied by the callback."""

    def __init__(self, pmodel, friction=True, disturbance=True, initial_theta=None, initial_x=None):
        self.pmodel = pmodel
        self.model = pmodel.model
        self.data = pmodel.make_data()
        self.unit_names = pmodel.unit_names
        self.physics_dt = pmodel.timestep
        self.forces = PneumaticForces(pmodel, friction=friction, disturbance=disturbance)
        self._sq, self._sd, self._hq, self._hd, self._act = pmodel.index_arrays()
        m, act = self.model, self._act
        clamp_ctrl = not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL
        self._ctrl_limited = m.actuator_ctrllimited[act].astype(bool) & clamp_ctrl
        self._ctrl_range = m.actuator_ctrlrange[act].T
        self._force_limited = m.actuator_forcelimited[act].astype(bool)
        self._force_range = m.actuator_forcerange[act].T
        joints = m.actuator_trnid[act, 0]
        self._joint_limited = m.jnt_actfrclimited[joints].astype(bool)
        self._joint_range = m.jnt_actfrcrange[joints].T
        self._limits = bool(self._ctrl_limited.any() or self._force_limited.any() or self._joint_limited.any())
        self.applied_force_n = np.zeros(len(act))
        self.force_limited = np.zeros(len(act), dtype=bool)
        pmodel.set_state(self.data, x=initial_x, theta=initial_theta)

    def __enter__(self):
        self.forces.__enter__()
        return self

    def __exit__(self, *exc):
        return self.forces.__exit__(*exc)

    @property
    def time(self):
        return self.data.time

    def observe(self):
        # After an RK4 step qacc is the stage-weighted average; mj_forward gives the exact
        # acceleration of the current state, which is what an accelerometer reads at t_k.
        d = self.data
        mujoco.mj_forward(self.model, d)
        self.forces.check(d)
        return Observation(d.qpos[self._hq], d.qvel[self._hd], d.qacc[self._hd],
                           d.qpos[self._sq], d.qvel[self._sd])

    def set_command(self, force_n):
        d, u = self.data, np.asarray(force_n, dtype=float)
        d.ctrl[self._act] = u
        # The actuation stage alone, on the state observe() computed, gives what mj_step will
        # apply over the hold: ctrl clamped to ctrlrange, gain, forcerange, gear, actfrcrange.
        mujoco.mj_fwdActuation(self.model, d)
        self.applied_force_n = d.qfrc_actuator[self._sd]  # fancy indexing: a copy
        if not self._limits:  # most models: skip the comparisons (a few us per sample)
            return
        (clo, chi), (flo, fhi), (jlo, jhi) = self._ctrl_range, self._force_range, self._joint_range
        af = d.actuator_force[self._act]
        # a clamped value equals its bound exactly
        self.force_limited = ((self._ctrl_limited & ((u < clo) | (u > chi)))
                              | (self._force_limited & ((af <= flo) | (af >= fhi)))
                              | (self._joint_limited & ((self.applied_force_n <= jlo)
                                                        | (self.applied_force_n >= jhi))))

    def advance(self, nsteps):
        d = self.data
        t_end = d.time + nsteps * self.physics_dt
        mujoco.mj_step(self.model, d, nsteps)
        self.forces.check(d)
        # On a non-finite or huge acceleration/state MuJoCo resets the data (time back to 0) and
        # only warns; the clock not arriving where it should is the cheap way to notice.
        if not abs(d.time - t_end) <= 1e-9 * max(1.0, t_end):
            bad = [w.name[7:] for w in (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQPOS,
                                        mujoco.mjtWarning.mjWARN_BADQVEL) if d.warning[int(w)].number]
            raise DivergenceError(f"MuJoCo reset the simulation ({', '.join(bad) or 'unknown cause'}) "
                                  f"before t = {t_end:.4f} s: the state blew up")


class NumpyPlant:
    """Independent reference: the same plant integrated by a plain numpy RK4, no MuJoCo.

    Units are independent single joints: piston inertia ``B`` [kg], link inertia about the
    hinge ``I`` [kg m^2], gravity torque ``-mgh sin(theta)`` [N m]. Friction and disturbances
    are evaluated at every RK4 stage, as in the MuJoCo callback.
    """

    def __init__(self, unit_params, piston_mass_kg=1.5, link_inertia_kgm2=0.04, mgh_nm=2.0,
                 physics_dt=1e-4, friction=True, disturbance=True, initial_theta=None,
                 initial_x=None, unit_names=None):
        n = len(unit_params)
        if not physics_dt > 0:
            raise ParameterError(f"physics_dt must be > 0, got {physics_dt}")
        ps = [p.with_friction(friction) for p in unit_params]
        ps = [p if disturbance else p.without_disturbance() for p in ps]
        col = lambda f: np.array([f(p) for p in ps], dtype=float)  # noqa: E731
        self.geom = tuple(col(lambda p, i=i: p.geometry()[i]) for i in range(7))
        self.p_atm = col(lambda p: p.ambient_pressure_pa)
        self.fric_h = (col(lambda p: p.hinge_viscous_nms_per_rad), col(lambda p: p.hinge_coulomb_nm))
        self.fric_p = (col(lambda p: p.piston_viscous_ns_per_m), col(lambda p: p.piston_coulomb_n))
        self.dist_h = tuple(col(lambda p, f=f: getattr(p, f)) for f in (
            "hinge_disturbance_nm", "hinge_disturbance_omega_rad_s", "hinge_disturbance_phase_rad"))
        self.dist_p = tuple(col(lambda p, f=f: getattr(p, f)) for f in (
            "piston_disturbance_n", "piston_disturbance_omega_rad_s", "piston_disturbance_phase_rad"))
        self.B = np.broadcast_to(np.asarray(piston_mass_kg, float), (n,)).copy()
        self.I = np.broadcast_to(np.asarray(link_inertia_kgm2, float), (n,)).copy()
        self.mgh = np.broadcast_to(np.asarray(mgh_nm, float), (n,)).copy()
        self.physics_dt = float(physics_dt)
        self.unit_names = list(unit_names or [f"unit{i}" for i in range(n)])
        # state rows: x, theta, x_dot, theta_dot
        self.state = np.zeros((4, n))
        if initial_x is not None:
            self.state[0] = initial_x
        if initial_theta is not None:
            self.state[1] = initial_theta
        self.time = 0.0
        self.command = np.zeros(n)
        self.applied_force_n = self.command
        self.force_limited = np.zeros(n, dtype=bool)  # no actuator limits in this model

    @classmethod
    def from_model(cls, pmodel, **kwargs):
        """The numpy twin of a MuJoCo model whose units are independent single joints.

        B, I and mgh are read from the model (mass matrix, gravity torque at theta = pi/2); a
        model with inertial or gravity coupling between joints (an arm), or anything else the
        numpy plant does not model, raises ``ParameterError``.
        """
        m = pmodel.model
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        dofs = [(u.slide_dof, u.hinge_dof) for u in pmodel.units]
        if m.nv != 2 * len(dofs) or not np.allclose(M, np.diag(np.diag(M)), rtol=0, atol=1e-12):
            raise ParameterError(f"{pmodel.source}: the numpy plant models independent single "
                                 "joints only; this model couples its joints (use the MuJoCo plant)")
        mgh = []
        for u in pmodel.units:
            mujoco.mj_resetData(m, d)
            d.qpos[u.hinge_qpos] = np.pi / 2
            mujoco.mj_forward(m, d)
            mgh.append(d.qfrc_bias[u.hinge_dof])
            if abs(d.qfrc_bias[u.slide_dof]) > 1e-12:
                raise ParameterError(f"{pmodel.source}: gravity acts on slide {u.params.slide_joint!r}; "
                                     "the numpy plant does not model that")
        return cls([u.params for u in pmodel.units], piston_mass_kg=[M[s, s] for s, _ in dofs],
                   link_inertia_kgm2=[M[h, h] for _, h in dofs], mgh_nm=mgh,
                   physics_dt=pmodel.timestep, unit_names=pmodel.unit_names, **kwargs)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def accelerations(self, t, s):
        """(x_ddot [m/s^2], theta_ddot [rad/s^2]) at time t and state s, with the held command."""
        x, th, xd, thd = s
        F, tau, V1, V2 = gas.coupling(x, th, *self.geom, self.p_atm)
        bad = (V1 <= 0) | (V2 <= 0)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            chamber, volume = (1, V1[i]) if V1[i] <= 0 else (2, V2[i])
            raise ChamberCollapseError(self.unit_names[i], chamber, t, float(x[i]), float(volume))
        f_piston = F + gas.friction(xd, *self.fric_p) + gas.disturbance(t, *self.dist_p) + self.command
        t_hinge = (tau + gas.friction(thd, *self.fric_h) + gas.disturbance(t, *self.dist_h)
                   - self.mgh * np.sin(th))
        return f_piston / self.B, t_hinge / self.I

    def _deriv(self, t, s):
        xdd, thdd = self.accelerations(t, s)
        return np.stack((s[2], s[3], xdd, thdd))

    def observe(self):
        x, th, xd, thd = self.state
        _, thdd = self.accelerations(self.time, self.state)
        return Observation(th.copy(), thd.copy(), thdd, x.copy(), xd.copy())

    def set_command(self, force_n):
        self.command = self.applied_force_n = np.array(force_n, dtype=float)

    def advance(self, nsteps):
        h = self.physics_dt
        for _ in range(nsteps):
            t, s = self.time, self.state
            k1 = self._deriv(t, s)
            k2 = self._deriv(t + h / 2, s + h / 2 * k1)
            k3 = self._deriv(t + h / 2, s + h / 2 * k2)
            k4 = self._deriv(t + h, s + h * k3)
            self.state = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            self.time = t + h
        if not np.isfinite(self.state).all():
            raise DivergenceError(f"non-finite state at t = {self.time:.4f} s")
