"""Plants the sampled-data loop can drive: the MuJoCo model and the independent numpy reference.

Both expose the same small interface, so every controller runs unchanged on either:

    plant.time                    current time [s]
    plant.physics_dt              integration step [s]
    plant.unit_names
    with plant:                   acquire resources (the MuJoCo callback slot)
    plant.observe() -> Observation of the true state at plant.time (arrays, one entry per unit)
    plant.set_command(force_n)    motor forces [N], held until the next call
    plant.advance(n)              n integration steps; raises ChamberCollapseError/DivergenceError
"""

from typing import NamedTuple

import mujoco
import numpy as np

from .callback import PneumaticForces
from .errors import DivergenceError
from .reference_plant import ReferencePlant


class Observation(NamedTuple):
    """True state of every unit at one instant; arrays of shape (n_units,)."""

    theta: np.ndarray        # hinge angle [rad]
    theta_dot: np.ndarray    # [rad/s]
    theta_ddot: np.ndarray   # [rad/s^2]
    x: np.ndarray            # piston position [m]
    x_dot: np.ndarray        # [m/s]


class MuJoCoPlant:
    """A ``PneumaticModel`` stepped by MuJoCo, with the gas coupling applied by the callback."""

    def __init__(self, pmodel, friction=True, disturbance=True, initial_theta=None, initial_x=None,
                 initial_qpos=None):
        """``initial_qpos``: the full configuration to start from (e.g. ``equilibrium.solve``'s,
        which also places the joints that are not pneumatic); applied before the units' values."""
        self.pmodel = pmodel
        self.model = pmodel.model
        self.data = pmodel.make_data()
        self.unit_names = pmodel.unit_names
        self.physics_dt = pmodel.timestep
        self.forces = PneumaticForces(pmodel, friction=friction, disturbance=disturbance)
        self._sq, self._sd, self._hq, self._hd, self._act = pmodel.index_arrays()
        pmodel.set_state(self.data, x=initial_x, theta=initial_theta, qpos=initial_qpos)
        self.forces.prepare(self.data)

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
        self.data.ctrl[self._act] = force_n

    def advance(self, nsteps):
        d = self.data
        t_end = d.time + nsteps * self.physics_dt
        mujoco.mj_step(self.model, d, nsteps)
        # On a non-finite or huge acceleration/state MuJoCo resets the data (time back to 0,
        # userdata zeroed: checked before the callback's status) and only warns; the clock not
        # arriving where it should is the cheap way to notice.
        if not abs(d.time - t_end) <= 1e-9 * max(1.0, t_end):
            bad = [w.name[7:] for w in (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQPOS,
                                        mujoco.mjtWarning.mjWARN_BADQVEL) if d.warning[int(w)].number]
            raise DivergenceError(f"MuJoCo reset the simulation ({', '.join(bad) or 'unknown cause'}) "
                                  f"before t = {t_end:.4f} s: the state blew up")
        self.forces.check(d)


# The independent reference (its own MJCF reading and equations), under its historical name.
NumpyPlant = ReferencePlant
