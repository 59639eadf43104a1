"""Many simulations at once: the sampled-data loop on ``mujoco.batch.Batch``.

``BatchPlant`` is the plant interface of ``plants.py`` over a leading simulation axis; the
physics runs on MuJoCo's batch thread pool with the compiled callback, which reads every
simulation's parameters from its own model copy and keeps its switches and collapse status in
its own ``userdata`` (``callback.py``). ``run_batch`` drives it with the same controllers and
sensors as ``simulation.simulate`` -- stacked, one object per unit and controller class, whose
``update`` is the single-run arithmetic on (nsim,) arrays -- and the same causality and row
convention: row k is the state at t_k and the command computed at t_k, held over the next
L / h substeps. Each outcome equals the single ``runner.run`` of the same job (tested to 1e-10 rad).

Failures are per simulation: a collapsed chamber, a diverged controller or state, MuJoCo's
automatic reset, or an error MuJoCo raises stop that simulation alone, with its partial rows.
With ``keep_series=False`` nothing of size (n_samples x nsim) is held: the metrics are
accumulated sample by sample (``SimulationResult.metrics``'s values) and noise is drawn per chunk.
"""

import copy
import math
import os
import time as _time
from dataclasses import asdict, dataclass

import mujoco
import numpy as np
from mujoco import batch as mjbatch

from . import mjcf, runner
from .callback import UD, PneumaticForces, collapse_error, switches, userdata_block
from .errors import ChamberCollapseError, DivergenceError, ModelError, ParameterError, SimulationError
from .metrics import RunningMetrics, row as metrics_row
from .model import PneumaticModel
from .plants import ActuatorLimits, Observation
from .recorder import derived_series
from .results import SERIES, SimulationResult
from .sensors import DifferentiatingSensor
from .simulation import Settings

DYNAMICS = ("piston_mass_kg", "link_inertia_kgm2", "mgh_nm")
_BODY_FIELDS = ("body_mass", "body_inertia", "body_ipos")


# --- parameters by name ------------------------------------------------------------------

def parameter_names(pmodel):
    """Every name ``apply_overrides`` accepts: ``UNIT.FIELD`` per UnitParams field, plus dynamics.

    ``UNIT.polytropic_exponent`` only where the model stores it (a 13th gas value): the size of
    a numeric is structure, the same in every model copy. ``PneumaticModel.load`` and
    ``from_xml_string`` store it (n = 1) in every model; a wrapped raw MjModel may not.
    """
    return [f"{u.name}.{f}" for u in pmodel.units
            for f in (*mjcf.stored_fields(pmodel.model, u.name), *DYNAMICS)]


def unit_dynamics(m, u):
    """(piston mass [kg], hinge inertia about its axis [kg m^2], mgh [N m]) of unit ``u`` in ``m``.

    Read as ``NumpyPlant.from_model`` does: diagonal of the mass matrix at qpos0, and the gravity
    torque on the hinge at theta = pi/2.
    """
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    d.qpos[u.hinge_qpos] = math.pi / 2
    mujoco.mj_forward(m, d)
    return M[u.slide_dof, u.slide_dof], M[u.hinge_dof, u.hinge_dof], d.qfrc_bias[u.hinge_dof]


def _hinge_body(m, u):
    jid = int(np.flatnonzero((m.jnt_qposadr == u.hinge_qpos) & (m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE))[0])
    return jid, int(m.jnt_bodyid[jid])


def apply_overrides(pmodel, overrides):
    """A new PneumaticModel (own MjModel copy) with the named values written (absolute, SI).

    Unknown name -> ParameterError naming it; unphysical result -> ModelError naming it.
    ``UNIT.mgh_nm`` moves the link's centre of mass along its arm (the inertia about the
    hinge kept); ``UNIT.link_inertia_kgm2`` changes the link's principal inertia about the
    hinge axis (which must be a principal axis of the link body).
    """
    overrides = dict(overrides or {})
    known = set(parameter_names(pmodel))
    for name in overrides:
        if name not in known:
            raise ParameterError(f"unknown parameter {name!r}; parameters are UNIT.FIELD, e.g. "
                                 f"{parameter_names(pmodel)[:2]} (see batch.parameter_names)")
    m = copy.copy(pmodel.model)
    for name, value in overrides.items():
        unit, field = name.split(".", 1)
        v = float(value)
        if not math.isfinite(v):
            raise ModelError(f"{name} = {value} is not finite")
        if field in DYNAMICS:
            continue
        m.numeric_data[mjcf.value_index(m, unit, field)] = v
    for u in pmodel.units:
        mgh = overrides.get(f"{u.name}.mgh_nm")
        inertia = overrides.get(f"{u.name}.link_inertia_kgm2")
        mass = overrides.get(f"{u.name}.piston_mass_kg")
        if mass is not None:
            if not mass > 0:
                raise ModelError(f"{u.name}.piston_mass_kg = {mass} must be > 0")
            sj = int(np.flatnonzero(m.jnt_qposadr == u.slide_qpos)[0])
            m.body_mass[m.jnt_bodyid[sj]] += mass - unit_dynamics(m, u)[0]
        if mgh is not None or inertia is not None:
            _, I0, mgh0 = unit_dynamics(m, u)
            jid, body = _hinge_body(m, u)
            if mgh is not None:
                if mgh0 == 0.0:
                    raise ModelError(f"{u.name}.mgh_nm: the link has no gravity torque to scale")
                a = m.jnt_axis[jid]
                r = m.body_ipos[body] - m.jnt_pos[jid]
                along = (r @ a) * a
                m.body_ipos[body] = m.jnt_pos[jid] + along + (r - along) * (mgh / mgh0)
            target = I0 if inertia is None else inertia
            _set_axis_inertia(m, u, jid, body, target, f"{u.name}.{'link_inertia_kgm2' if inertia is not None else 'mgh_nm'}")
        if mass is not None or mgh is not None or inertia is not None:
            mujoco.mj_setConst(m, mujoco.MjData(m))
    out = PneumaticModel(m, source=pmodel.source)
    for u in out.units:
        u.params.validate(f"{u.name}")
    return out


def _set_axis_inertia(m, u, jid, body, target, name):
    axis = m.jnt_axis[jid]
    # hinge axis in the body's inertial frame: must be one of its principal axes
    q = m.body_iquat[body]
    local = np.zeros(3)
    mujoco.mju_rotVecQuat(local, axis, np.array([q[0], -q[1], -q[2], -q[3]]))
    j = int(np.argmax(np.abs(local)))
    if not np.isclose(abs(local[j]), 1.0, atol=1e-9):
        raise ModelError(f"{name}: the hinge axis is not a principal axis of the link body")
    I_now = unit_dynamics(m, u)[1]
    inertia = m.body_inertia[body].copy()
    inertia[j] += target - I_now
    if not inertia[j] > 0:
        raise ModelError(f"{name} = {target}: the link's inertia about the hinge would be "
                         f"{inertia[j]:.4g} kg m^2 (<= 0)")
    # keep a physical body (triangle inequality): the other two moments, which a hinge about
    # this axis does not feel, grow to half of it if they must
    others = [i for i in range(3) if i != j]
    inertia[others] = np.maximum(inertia[others], inertia[j] / 2)
    m.body_inertia[body] = inertia


# --- the plant over a simulation axis ------------------------------------------------------

def _per_sim(value, nsim, what):
    return runner.per_item(value, nsim, what, "simulations")


class BatchPlant:
    """``nsim`` simulations of one model on ``mujoco.batch.Batch``, each with its own parameters.

    ``overrides``: None or one dict per simulation (``apply_overrides`` names), or the
    PneumaticModel ``apply_overrides`` made of one;
    ``friction``/``disturbance``: one value or one per simulation. ``advance`` steps the
    listed (default: all live) simulations and ends with ``mj_forward``'s stages, so
    ``observe`` reads exact accelerations; a simulation that fails is recorded in ``failed()``
    and left out of later calls.
    """

    def __init__(self, pmodel, nsim, nthread=None, overrides=None, friction=True, disturbance=True,
                 initial_theta=None, initial_x=None):
        pmodel = pmodel if isinstance(pmodel, PneumaticModel) else PneumaticModel.load(pmodel)
        self.pmodel = pmodel
        self.nsim = int(nsim)
        if self.nsim < 1:
            raise ParameterError(f"nsim must be >= 1, got {nsim}")
        self.unit_names = pmodel.unit_names
        self.physics_dt = pmodel.timestep
        nthread = os.cpu_count() if nthread is None else int(nthread)
        self.batch = mjbatch.Batch(pmodel.model, self.nsim, nthread=nthread)
        # model copies only to read their values from: not kept (memory grows with nsim)
        models = [o if isinstance(o, PneumaticModel) else apply_overrides(pmodel, o) if o else pmodel
                  for o in _per_sim(overrides, self.nsim, "overrides")]
        base = pmodel.model
        for field in ("numeric_data", *_BODY_FIELDS):
            if any(not np.array_equal(getattr(p.model, field), getattr(base, field)) for p in models):
                rows = self.batch.expand(field)
                for i, p in enumerate(models):
                    rows[i] = getattr(p.model, field)
        if self.batch.expanded("body_mass") is not None or self.batch.expanded("body_inertia") is not None \
                or self.batch.expanded("body_ipos") is not None:
            self.batch.set_const()
        self._switches = np.array([switches(f, d) for f, d in zip(
            _per_sim(friction, self.nsim, "friction"), _per_sim(disturbance, self.nsim, "disturbance"))])
        self.forces = PneumaticForces(pmodel)
        self._block = userdata_block(base)
        self._sq, self._sd, self._hq, self._hd, self._act = pmodel.index_arrays()
        self._gear = base.actuator_gear[self._act, 0].copy()
        self.limits = ActuatorLimits(base, self._act)
        b = self.batch
        self._qpos, self._qvel, self._ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self._time, self._userdata = b.bind("time"), b.bind("userdata")
        self._qacc, self._actuator_force = b.bind("qacc"), b.bind("actuator_force")
        self._failed = {}
        self._alive = np.ones(self.nsim, dtype=bool)
        self._expected_time = np.zeros(self.nsim)
        self._initial = (initial_theta, initial_x)
        self.reset(None, initial_theta, initial_x, forward=False)

    # plant interface ------------------------------------------------------------------------
    def __enter__(self):
        self.forces.__enter__()
        try:
            self._forward(self.live())
        except BaseException:
            self.forces.__exit__()
            raise
        return self

    def __exit__(self, *exc):
        return self.forces.__exit__(*exc)

    @property
    def time(self):
        return self._time

    def live(self):
        """Ids of the simulations that have not failed."""
        return np.flatnonzero(self._alive).astype(np.int32)

    def failed(self):
        """Per simulation, the error that stopped it."""
        return dict(self._failed)

    def fail(self, sim, error):
        """Stop simulation ``sim`` with ``error`` (e.g. a diverged controller)."""
        self._failed.setdefault(int(sim), error)
        self._alive[sim] = False

    def observe(self):
        return Observation(self._qpos[:, self._hq], self._qvel[:, self._hd], self._qacc[:, self._hd],
                           self._qpos[:, self._sq], self._qvel[:, self._sd])

    def applied_force(self):
        """Force the actuators applied over the last advance [N] (after clamping, gear and the
        slide's actfrcrange), (nsim, n_units)."""
        return self.limits.joint_force(self._actuator_force[:, self._act] * self._gear)

    def force_limited(self, ids, command_n, applied_force_n):
        """Per listed simulation and unit, whether the model's limits clamped the command held
        over the last advance (``ActuatorLimits.clamped``), or None when the model has none."""
        if not self.limits.any:
            return None
        return self.limits.clamped(command_n, self._actuator_force[ids][:, self._act], applied_force_n)

    def set_command(self, force_n):
        self._ctrl[:, self._act] = force_n

    def reset(self, ids=None, initial_theta=None, initial_x=None, forward=True):
        """Back to the initial state (the model's defaults, then the given angles/positions)."""
        ids = np.arange(self.nsim, dtype=np.int32) if ids is None else np.asarray(ids, dtype=np.int32)
        self.batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
        theta, x = (initial_theta, initial_x) if (initial_theta is not None or initial_x is not None) \
            else self._initial
        rows = ids[:, None]
        if theta is not None:
            self._qpos[rows, self._hq] = theta
        if x is not None:
            self._qpos[rows, self._sq] = x
        region = self.forces.region
        self._userdata[rows, np.arange(region.start, region.stop)] = self.forces.prepared_block(self._switches[ids])
        self._expected_time[ids] = self._time[ids]
        for i in ids:
            self._failed.pop(int(i), None)
        self._alive[ids] = True
        if forward and self.forces.active:
            self._forward(ids)

    def advance(self, nsteps, ids=None):
        ids = self.live() if ids is None else np.asarray(ids, dtype=np.int32)
        ids = ids[self._alive[ids]]
        if not ids.size:
            return
        self._expected_time[ids] += nsteps * self.physics_dt
        try:
            self.batch.step(ids, nstep=nsteps, stage=mujoco.mjtStage.mjSTAGE_ACC)
        except mjbatch.SimulationError as exc:
            for i in exc.ids:
                self.fail(i, SimulationError(f"MuJoCo error: {self.batch.error(int(i))}"))
        self._check(ids)

    # internals --------------------------------------------------------------------------------
    def _forward(self, ids):
        if len(ids):
            try:
                self.batch.forward(ids)
            except mjbatch.SimulationError as exc:
                for i in exc.ids:
                    self.fail(i, SimulationError(f"MuJoCo error: {self.batch.error(int(i))}"))
            self._check(ids)

    def _check(self, ids):
        t, want = self._time[ids], self._expected_time[ids]
        reset = ~(np.abs(t - want) <= 1e-9 * np.maximum(1.0, want))
        blocks = self._userdata[ids, self._block]
        for j in np.flatnonzero(reset | (blocks[:, UD["collapsed"]] != 0.0)):
            i = int(ids[j])
            if not self._alive[i]:
                continue
            if reset[j]:
                w = self.batch.warning[i]
                bad = [x.name[7:] for x in (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQPOS,
                                            mujoco.mjtWarning.mjWARN_BADQVEL) if w[int(x), 1]]
                self.fail(i, DivergenceError(f"MuJoCo reset the simulation ({', '.join(bad) or 'unknown cause'}) "
                                             f"before t = {want[j]:.4f} s: the state blew up"))
            else:
                self.fail(i, collapse_error(self.pmodel, blocks[j]))


# --- the batched closed loop -----------------------------------------------------------------

@dataclass
class BatchJob:
    """One simulation; every field may differ between jobs (see ``runner.run`` for their forms)."""

    controller: object = "tde"
    controller_options: object = None
    references: object = None
    settings: Settings = None
    overrides: dict = None
    label: str = ""


@dataclass
class BatchOutcome:
    status: str                 # "completed" or the message of the error that stopped it
    error_type: str = None      # None, "ChamberCollapseError", "DivergenceError", ...
    metrics: list = None        # per unit: the keys and values of SimulationResult.metrics()
    n_samples: int = 0          # samples computed
    result: SimulationResult = None   # the (partial) result when keep_series=True


def _groups(keys):
    """{key: ids} for a list of hashable keys, in first-seen order."""
    out = {}
    for i, k in enumerate(keys):
        out.setdefault(k, []).append(i)
    return {k: np.array(v, dtype=np.intp) for k, v in out.items()}


def run_batch(model, jobs, nthread=None, keep_series=False, progress=None):
    """Run every job on one ``BatchPlant``; returns one ``BatchOutcome`` per job, in order.

    ``model``: path, PneumaticModel or None (bundled default); ``nthread`` None = the machine's
    cores. ``progress(samples_done, samples_total)`` once per chunk. A failing simulation never
    raises out of run_batch; bad input (unknown controller, option or parameter, differing
    control periods) raises ``ParameterError``/``ModelError`` before any simulation. Ctrl-C
    raises KeyboardInterrupt after restoring the callback slot.
    """
    pmodel = model if isinstance(model, PneumaticModel) else PneumaticModel.load(model)
    jobs = list(jobs)
    if not jobs:
        return []
    nsim, n_units = len(jobs), len(pmodel.units)
    settings = [(j.settings or Settings()).validate() for j in jobs]
    L = settings[0].control_period_s
    if any(s.control_period_s != L for s in settings):
        raise ParameterError("all jobs of a batch need one control period; run one batch per period")
    # per-job model (overrides), controllers and references, exactly as runner.run builds them
    models = [apply_overrides(pmodel, j.overrides) if j.overrides else pmodel for j in jobs]
    built = [runner.build_loop(pm, j.controller, j.controller_options, j.references, s)
             for pm, j, s in zip(models, jobs, settings)]
    plant = BatchPlant(pmodel, nsim, nthread, overrides=models,
                       friction=[s.friction for s in settings], disturbance=[s.disturbance for s in settings])
    # keep of each job's model only what the results need
    models = [(pm.units, pm.source, pm.name) for pm in models]
    ratio = L / plant.physics_dt
    nsub = int(round(ratio))
    if nsub < 1 or abs(ratio - nsub) > 1e-9 * ratio:
        raise ParameterError(f"control period {L} s is not a whole number of physics steps ({plant.physics_dt} s)")
    n_of = np.array([int(round(s.duration_s / L)) for s in settings])
    n_max = int(n_of.max())
    chunk = settings[0].chunk_samples

    # stacks: one sensor per unit over all simulations, one controller per (unit, class)
    sensors = [DifferentiatingSensor.stack([DifferentiatingSensor(L, s.velocity_estimate, s.sensor_startup)
                                            for s in settings]) for _ in range(n_units)]
    stacks = []
    for u in range(n_units):
        for cls, ids in _groups([type(b[0][u]) for b in built]).items():
            stacks.append((u, ids, cls.stack([built[i][0][u] for i in ids])))
    ref_groups = [[(ids, built[ids[0]][1][u]) for ids in _groups(
        [(type(b[1][u]).__name__, repr(b[1][u].settings())) for b in built]).values()] for u in range(n_units)]
    max_force = np.array([s.max_abs_force_n for s in settings])
    max_angle = np.array([s.max_abs_angle_rad for s in settings])
    metrics = RunningMetrics(n_units, [s.settle_time_s for s in settings], nsim)
    controller_s = np.zeros(n_units)
    noisy = [i for i, s in enumerate(settings) if s.noise]
    rngs = {i: [np.random.default_rng(q) for q in np.random.SeedSequence(settings[i].seed).spawn(2)]
            for i in noisy}
    done = np.zeros(nsim, dtype=np.int64)
    series = None
    if keep_series:
        series = [{k: np.zeros((n, n_units)) for k in SERIES} for n in n_of]
        signals = [[{name: np.zeros(n) for name in c.signals} for c in b[0]] for b, n in zip(built, n_of)]
    noise_pos = np.zeros((chunk, nsim, n_units))
    noise_acc = np.zeros((chunk, nsim, n_units))
    command = np.zeros((nsim, n_units))
    ref = np.zeros((5, nsim, n_units))
    stopped = {}
    running = np.ones(nsim, dtype=bool)
    perf = _time.perf_counter
    wall0 = perf()
    total = int(n_of.sum())
    with plant, np.errstate(all="ignore"):
        for k in range(n_max):
            c = k % chunk
            if c == 0:   # noise of the next chunk, drawn per job in the order simulate draws it
                rows = min(chunk, n_max - k)
                for i in noisy:
                    s, (pr, ar) = settings[i], rngs[i]
                    m = max(0, min(rows, n_of[i] - k))
                    noise_pos[:m, i] = pr.normal(0.0, s.position_noise_rad, (m, n_units))
                    noise_acc[:m, i] = ar.normal(0.0, s.acceleration_noise_rad_s2, (m, n_units))
            for i in np.flatnonzero(running & ~plant._alive):   # failed in the initial forward
                stopped[int(i)] = plant.failed()[int(i)]
                running[i] = False
            active = np.flatnonzero(running & (n_of > k))
            if not active.size:
                break
            tk = k * L
            obs = plant.observe()
            th, thdd = obs.theta, obs.theta_ddot
            ys = [sensors[u].measure(th[:, u] + noise_pos[c, :, u], thdd[:, u] + noise_acc[c, :, u])
                  for u in range(n_units)]
            for u in range(n_units):
                for ids, r in ref_groups[u]:
                    ref[:, ids, u] = np.array(r.derivatives(tk))[:, None]
            for u, ids, ctl in stacks:
                y = type(ys[u])(*(f[ids] for f in ys[u]))
                c0 = perf()
                command[ids, u] = ctl.update(tk, y, tuple(ref[:, ids, u]))
                controller_s[u] += perf() - c0
            bad_f = ~(np.abs(command[active]) <= max_force[active, None])
            bad_a = ~(np.abs(th[active]) <= max_angle[active, None])
            for j in np.flatnonzero((bad_f | bad_a).any(axis=1)):
                i = int(active[j])
                u = int(np.flatnonzero(bad_f[j] | bad_a[j])[0])
                name = plant.unit_names[u]
                if bad_f[j, u]:
                    err = DivergenceError(f"unit '{name}': command {command[i, u]:.4g} N at t = {tk:.4f} s "
                                          f"exceeds {max_force[i]:.3g} N (controller diverged)")
                else:
                    err = DivergenceError(f"unit '{name}': hinge angle {th[i, u]:.3g} rad at t = {tk:.4f} s "
                                          f"exceeds {max_angle[i]} rad (diverged)")
                stopped[i] = err
                running[i] = False
                plant.fail(i, err)
            active = active[running[active]]
            state = (th[active].copy(), obs.theta_dot[active].copy(), thdd[active].copy(),
                     obs.x[active].copy(), obs.x_dot[active].copy())
            plant.set_command(command)
            plant.advance(nsub, active.astype(np.int32))
            force = plant.applied_force()[active]
            limited = plant.force_limited(active, command[active], force)
            # an error in this step: row k is still complete, as in simulate
            for j in np.flatnonzero(~plant._alive[active]):
                i = int(active[j])
                stopped[i] = plant.failed()[i]
                running[i] = False
                if not isinstance(stopped[i], ChamberCollapseError):
                    force[j] = command[i]   # reset or MuJoCo error: no meaningful applied force
                    if limited is not None:
                        limited[j] = False
            metrics.add_sample(active, tk, ref[0, active] - state[0], force.copy(), limited)
            done[active] = k + 1
            if series is not None:
                for j, i in enumerate(active):
                    sr = series[i]
                    sr["theta"][k], sr["theta_dot"][k], sr["theta_ddot"][k], sr["x"][k], sr["x_dot"][k] = \
                        (a[j] for a in state)
                    sr["theta_ref"][k] = ref[0, i]
                    sr["theta_meas"][k] = [ys[u].position[i] for u in range(n_units)]
                    sr["force"][k] = force[j]       # applied by the actuator (after clamping)
                    sr["command"][k] = command[i]   # what the controllers asked for
                for u, ids, ctl in stacks:
                    vals = ctl.signal_values()
                    for jj, i in enumerate(ids):
                        if done[i] == k + 1:
                            for name, v in zip(ctl.signals, vals):
                                signals[i][u][name][k] = np.broadcast_to(v, ids.shape)[jj]
            if progress is not None and ((k + 1) % chunk == 0 or k + 1 == n_max):
                progress(int(done.sum()), total)
    wall = perf() - wall0
    outcomes = []
    for i, (job, s, (ctls, refs), (units, source, model_name)) in enumerate(zip(jobs, settings, built, models)):
        err = stopped.get(i)
        status = "completed" if err is None else str(err)
        n = int(done[i])
        result = None
        if series is not None:
            sr = {k: v[:n] for k, v in series[i].items()}
            derived_series([u.params for u in units], sr["x"], sr["theta"], sr["p1"], sr["p2"], sr["k_x"], sr["k_theta"])
            result = SimulationResult(
                list(plant.unit_names), np.arange(n) * L, sr, [{k: v[:n] for k, v in sig.items()} for sig in signals[i]],
                settings={**asdict(s), "controllers": [dict(type=type(c).__name__, **c.settings()) for c in ctls],
                          "references": [r.settings() for r in refs], "model": source, "model_name": model_name,
                          "plant": "mujoco-batch", "overrides": dict(job.overrides or {}), "label": job.label},
                status=status, controller_seconds=controller_s / nsim, wall_time_s=wall / nsim,
                signal_units=[dict(c.signal_units) for c in ctls])
        per_unit_s = controller_s / nsim
        rows = [metrics_row(name, float(metrics.settle_time_s[i]), metrics.unit(u, i),
                            per_unit_s[u] / n * 1e6 if n else None, int(metrics.limited[i, u]))
                for u, name in enumerate(plant.unit_names)]
        outcomes.append(BatchOutcome(status, None if err is None else type(err).__name__, rows, n, result))
    return outcomes

