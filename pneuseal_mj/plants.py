"""Plants the sampled-data loop can drive: the MuJoCo model and the independent numpy reference.

Both expose the same small interface, so every controller runs unchanged on either:

    plant.time                    current time [s]
    plant.physics_dt              integration step [s]
    plant.unit_names
    with plant:                   acquire resources (the MuJoCo callback slot)
    plant.observe() -> Observation of the true state at plant.time (arrays, one entry per unit)
    plant.observe_values()        the same as five lists of floats (what a single run reads)
    plant.set_command(force_n)    motor forces [N], held until the next call; afterwards
    plant.applied_force_n         the force each motor applies to its piston [N] (one per unit:
                                  what the model's limits and gear let through) and
    plant.force_limited           whether the model's limits clamped it (bool per unit)
    plant.advance(n)              n integration steps; raises ChamberCollapseError/DivergenceError
                                  (MuJoCoError: MuJoCo stopped the step with its own error)
    plant.hold(force_n, n)        optional: set_command then advance in one call
"""

import mujoco
import numpy as np

from . import native_step
from .callback import PneumaticForces
from .errors import DivergenceError, MuJoCoError
from .observation import Observation, state_lists
from .reference_plant import ReferencePlant


class ActuatorLimits:
    """The limits a model puts on the units' motors: ctrlrange (unless the model disables
    clamping), the actuator's forcerange and the slide joint's actfrcrange.

    ``act``: the units' actuator ids. Shared by the single and the batched plant, so both
    count clamped samples alike; arrays may carry leading simulation axes.
    """

    def __init__(self, m, act):
        clamp_ctrl = not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL
        self.ctrl_limited = m.actuator_ctrllimited[act].astype(bool) & clamp_ctrl
        self.ctrl_range = m.actuator_ctrlrange[act].T
        self.force_limited = m.actuator_forcelimited[act].astype(bool)
        self.force_range = m.actuator_forcerange[act].T
        joints = m.actuator_trnid[act, 0]
        self.joint_limited = m.jnt_actfrclimited[joints].astype(bool)
        self.joint_range = m.jnt_actfrcrange[joints].T
        self._any_joint = bool(self.joint_limited.any())  # read per sample by the batch loop
        self.any = bool(self.ctrl_limited.any() or self.force_limited.any() or self._any_joint)

    def joint_force(self, force_n):
        """The force [N] the slide joint receives from its actuator's ``force_n`` (after gear)."""
        if not self._any_joint:
            return force_n
        return np.where(self.joint_limited, np.clip(force_n, *self.joint_range), force_n)

    def clamped(self, command_n, actuator_force, applied_force_n):
        """Per unit, whether a limit clamped ``command_n`` (a clamped value equals its bound)."""
        (clo, chi), (flo, fhi), (jlo, jhi) = self.ctrl_range, self.force_range, self.joint_range
        return (
            (self.ctrl_limited & ((command_n < clo) | (command_n > chi)))
            | (self.force_limited & ((actuator_force <= flo) | (actuator_force >= fhi)))
            | (self.joint_limited & ((applied_force_n <= jlo) | (applied_force_n >= jhi)))
        )


def direct_actuators(m, act):
    """Whether the actuators ``act`` apply their ctrl unchanged to their slide joints: plain
    motors (no dynamics, gain 1, no bias, gear 1, enabled), each alone on its joint. Then the
    applied force is the command exactly, and asking MuJoCo for it (``mj_fwdActuation``) can be
    skipped; limits are ``ActuatorLimits``' to judge."""
    if m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_ACTUATION:
        return False
    joints = m.actuator_trnid[act, 0]
    others = np.isin(m.actuator_trnid[:, 0], joints) & (
        m.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT
    )
    return bool(
        others.sum() == len(act)
        and (m.actuator_trntype[act] == mujoco.mjtTrn.mjTRN_JOINT).all()
        and (m.actuator_dyntype[act] == mujoco.mjtDyn.mjDYN_NONE).all()
        and (m.actuator_gaintype[act] == mujoco.mjtGain.mjGAIN_FIXED).all()
        and (m.actuator_gainprm[act, 0] == 1.0).all()
        and (m.actuator_biastype[act] == mujoco.mjtBias.mjBIAS_NONE).all()
        and (m.actuator_gear[act, 0] == 1.0).all()
        and not (m.opt.disableactuator & (1 << m.actuator_group[act].clip(0, 30))).any()
    )


class Failures:
    """Which simulations of a plant stopped, and why: ``live()`` ids, ``failed()`` {id: error},
    ``fail(id, error)`` (the first error of a simulation is kept). ``errors`` is that record
    itself, {id: error}, for a loop that looks at it every sample (``failed()`` copies it):
    read it, do not write it."""

    def _init_failures(self, nsim):
        self.errors = {}
        self._alive = np.ones(nsim, dtype=bool)

    def live(self):
        return np.flatnonzero(self._alive).astype(np.int32)

    def failed(self):
        return dict(self.errors)

    def fail(self, sim, error):
        self.errors.setdefault(int(sim), error)
        self._alive[sim] = False


class MuJoCoPlant:
    """A ``PneumaticModel`` stepped by MuJoCo, with the gas coupling applied by the callback."""

    def __init__(
        self,
        pmodel,
        friction=True,
        disturbance=True,
        initial_theta=None,
        initial_x=None,
        initial_qpos=None,
    ):
        """``initial_qpos``: the full configuration to start from (e.g. ``equilibrium.solve``'s,
        which also places the joints that are not pneumatic); applied before the units' values."""
        self.pmodel = pmodel
        self.model = pmodel.model
        self.data = pmodel.make_data()
        self.unit_names = pmodel.unit_names
        self.physics_dt = pmodel.timestep
        self.forces = PneumaticForces(pmodel, friction=friction, disturbance=disturbance)
        self._sq, self._sd, self._hq, self._hd, self._act = pmodel.index_arrays()
        # Per sample the loop reads five values per unit and writes one. ``data.qpos`` makes a
        # new array object at every access and a numpy element read or write costs about twice
        # a memoryview's, so the arrays are wrapped once; ``observe_state`` has the units'
        # values (the indexes ``picks`` of qpos + qvel + qacc) copied into one buffer.
        d = self.data
        self._userdata = memoryview(d.userdata)
        self._ctrl = memoryview(d.ctrl)
        nq, nv = self.model.nq, self.model.nv
        hq, hd, sq, sd = (a.tolist() for a in (self._hq, self._hd, self._sq, self._sd))
        picks = hq + [nq + i for i in hd] + [nq + nv + i for i in hd] + sq + [nq + i for i in sd]
        # the sample's calls into MuJoCo as two native builtins (native_step says why)
        self._native = native_step.Stepper(self.model, d, picks)
        self._values = memoryview(self._native.values)
        self._steps_set = None  # (nsteps, decomposed) the stepper holds
        self._act_list = self._act.tolist()
        self._ctrl_of = list(enumerate(self._act_list))  # (unit, actuator); a zip costs more
        self.limits = ActuatorLimits(self.model, self._act)
        self._direct = direct_actuators(self.model, self._act) and not self.limits.any
        # mj_step is mj_checkPos, mj_checkVel, mj_forward, mj_checkAcc and the integrator
        # (MuJoCo's documented decomposition). Right after observe_state's mj_forward the
        # position and velocity stages of the state are computed, and the command enters
        # only from the actuation stage on: the first step of a hold can recompute from there
        # (mj_forwardSkip at mjSTAGE_VEL) and give the same numbers, without a second full
        # forward pass per sample. For RK4 without the forward/inverse comparison.
        m = self.model
        self._reuse_forward = (
            m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
            and not m.opt.enableflags & mujoco.mjtEnableBit.mjENBL_FWDINV
        )
        self._forwarded = False  # the stages of the current state are computed (observe_state)
        self.applied_force_n = np.zeros(len(self._act))
        self.force_limited = np.zeros(len(self._act), dtype=bool)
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
        return Observation(*(np.array(v) for v in self.observe_values()))

    def observe_values(self):
        """``observe`` as five lists of floats (theta, theta_dot, theta_ddot, x, x_dot), one
        value per unit."""
        return state_lists(self.observe_state(), len(self._act_list))

    def observe_state(self):
        """The true state at the plant's time as one tuple of floats: theta, theta_dot,
        theta_ddot, x, x_dot, one value per unit each, in that order (``observation.STATE``):
        what the single-run loop works on (``sampling.SinglePlant``) and records."""
        # After an RK4 step qacc is the stage-weighted average; mj_forward gives the exact
        # acceleration of the current state, which is what an accelerometer reads at t_k.
        if self._native.observe():  # mj_forward, then the picked values into _values
            raise self._mujoco_error("forward pass")
        self._forwarded = True
        self.forces.check(self.data, self._userdata)
        return tuple(self._values.tolist())

    def _mujoco_error(self, what):
        message = self._native.error_message()
        if message is None:
            return DivergenceError(f"the simulation time became NaN in the {what}")
        return MuJoCoError(f"MuJoCo stopped the {what} with an error: {message}")

    def set_command(self, force_n):
        """Motor forces [N] (one per unit, array or sequence), held from now on."""
        self.hold(force_n, 0)

    def advance(self, nsteps):
        self.hold(None, nsteps)

    def hold(self, force_n, nsteps):
        """``set_command(force_n)`` (unless None), then ``advance(nsteps)`` (unless 0), in one
        call: the single-run loop's per-sample hold (``sampling.Loop.hold_one``)."""
        d = self.data
        if force_n is not None:
            if len(force_n) != len(self._ctrl_of):
                raise ValueError(
                    f"need one motor force per unit ({len(self._ctrl_of)}), got {len(force_n)}"
                )
            ctrl = self._ctrl
            for u, a in self._ctrl_of:
                ctrl[a] = force_n[u]
            if self._direct:  # force = 1 x ctrl x gear 1, exactly: no need to ask MuJoCo
                self.applied_force_n = list(force_n)
            else:
                # The actuation stage alone, on the state observe() computed, gives what
                # mj_step will apply over the hold: ctrl clamped to ctrlrange, gain,
                # forcerange, gear, actfrcrange.
                mujoco.mj_fwdActuation(self.model, d)
                self.applied_force_n = d.qfrc_actuator[self._sd]  # fancy indexing: a copy
                if self.limits.any:  # most models: skip the comparisons (a few us per sample)
                    self.force_limited = self.limits.clamped(
                        np.asarray(force_n, dtype=float),
                        d.actuator_force[self._act],
                        self.applied_force_n,
                    )
        if not nsteps:
            return
        t_end = d.time + nsteps * self.physics_dt
        # the first step as mj_step does it, from the actuation stage on, right after
        # observe_state's forward pass (__init__ says why)
        steps = (nsteps, self._forwarded and self._reuse_forward)
        self._forwarded = False
        if steps != self._steps_set:
            self._native.set_steps(*steps)
            self._steps_set = steps
        t = self._native.hold()  # the time after the steps [s]; NaN: MuJoCo raised an error
        if t != t:
            raise self._mujoco_error(f"steps to t = {t_end:.4f} s")
        # On a non-finite or huge acceleration/state MuJoCo resets the data (time back to 0,
        # userdata zeroed: checked before the callback's status) and only warns; the clock not
        # arriving where it should is the cheap way to notice.
        if not abs(t - t_end) <= 1e-9 * (t_end if t_end > 1.0 else 1.0):
            bad = [
                w.name[7:]
                for w in (
                    mujoco.mjtWarning.mjWARN_BADQACC,
                    mujoco.mjtWarning.mjWARN_BADQPOS,
                    mujoco.mjtWarning.mjWARN_BADQVEL,
                )
                if d.warning[int(w)].number
            ]
            raise DivergenceError(
                f"MuJoCo reset the simulation ({', '.join(bad) or 'unknown cause'}) "
                f"before t = {t_end:.4f} s: the state blew up"
            )
        self.forces.check(d, self._userdata)


# The independent reference (its own MJCF reading and equations), under its historical name.
NumpyPlant = ReferencePlant
