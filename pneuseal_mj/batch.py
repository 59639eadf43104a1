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

import contextlib
import os
import time as _time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass

import mujoco
import numpy as np
from mujoco import batch as mjbatch

from .callback import UD, PneumaticForces, collapse_error, switches, userdata_block
from .errors import DivergenceError, ParameterError, SimulationError
from .loop_build import build_loop, per_item
from .metrics import RunningMetrics
from .metrics import row as metrics_row
from .model import PneumaticModel

# The parameters by name live in their own module; their names stay importable from here.
from .overrides import DYNAMICS, apply_overrides, parameter_names, unit_dynamics  # noqa: F401
from .plants import ActuatorLimits, Failures, Observation
from .recorder import derived_series
from .registry import controller_record
from .results import SERIES, SimulationResult
from .sampling import Loop
from .simulation import Settings

_BODY_FIELDS = ("body_mass", "body_inertia", "body_ipos")


# --- the plant over a simulation axis ------------------------------------------------------


def _per_sim(value, nsim, what):
    return per_item(value, nsim, what, "simulations")


class BatchPlant(Failures):
    """``nsim`` simulations of one model on ``mujoco.batch.Batch``, each with its own parameters.

    ``overrides``: None or one dict per simulation (``apply_overrides`` names), or the
    PneumaticModel ``apply_overrides`` made of one;
    ``friction``/``disturbance``: one value or one per simulation. ``advance`` steps the
    listed (default: all live) simulations and ends with ``mj_forward``'s stages, so
    ``observe`` reads exact accelerations; a simulation that fails is recorded in ``failed()``
    and left out of later calls. ``clamps``: whether the model's limits can clamp a command
    (``force_limited`` then has something to say), as the loop's plants all tell it.
    """

    def __init__(
        self,
        pmodel,
        nsim,
        nthread=None,
        overrides=None,
        friction=True,
        disturbance=True,
        initial_theta=None,
        initial_x=None,
    ):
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
        models = [
            o if isinstance(o, PneumaticModel) else apply_overrides(pmodel, o) if o else pmodel
            for o in _per_sim(overrides, self.nsim, "overrides")
        ]
        base = pmodel.model
        for field in ("numeric_data", *_BODY_FIELDS):
            if any(
                not np.array_equal(getattr(p.model, field), getattr(base, field)) for p in models
            ):
                rows = self.batch.expand(field)
                for i, p in enumerate(models):
                    rows[i] = getattr(p.model, field)
        if (
            self.batch.expanded("body_mass") is not None
            or self.batch.expanded("body_inertia") is not None
            or self.batch.expanded("body_ipos") is not None
        ):
            self.batch.set_const()
        self._switches = np.array(
            [
                switches(f, d)
                for f, d in zip(
                    _per_sim(friction, self.nsim, "friction"),
                    _per_sim(disturbance, self.nsim, "disturbance"),
                    strict=True,
                )
            ]
        )
        self.forces = PneumaticForces(pmodel)
        self._block = userdata_block(base)
        self._collapsed = self._block.start + UD["collapsed"]
        self._sq, self._sd, self._hq, self._hd, self._act = pmodel.index_arrays()
        self._gear = base.actuator_gear[self._act, 0].copy()
        self.limits = ActuatorLimits(base, self._act)
        self.clamps = self.limits.any  # whether force_limited has anything to say
        b = self.batch
        self._qpos, self._qvel, self._ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self._time, self._userdata = b.bind("time"), b.bind("userdata")
        self._qacc, self._actuator_force = b.bind("qacc"), b.bind("actuator_force")
        self._init_failures(self.nsim)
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

    def observe(self):
        return Observation(
            self._qpos[:, self._hq],
            self._qvel[:, self._hd],
            self._qacc[:, self._hd],
            self._qpos[:, self._sq],
            self._qvel[:, self._sd],
        )

    def applied_force(self):
        """Force the actuators applied over the last advance [N] (after clamping, gear and the
        slide's actfrcrange), (nsim, n_units)."""
        return self.limits.joint_force(self._actuator_force[:, self._act] * self._gear)

    def force_limited(self, ids, command_n, applied_force_n):
        """Per listed simulation and unit, whether the model's limits clamped the command held
        over the last advance (``ActuatorLimits.clamped``), or None when the model has none."""
        if not self.limits.any:
            return None
        return self.limits.clamped(
            command_n, self._actuator_force[ids][:, self._act], applied_force_n
        )

    def set_command(self, force_n):
        self._ctrl[:, self._act] = force_n

    def reset(self, ids=None, initial_theta=None, initial_x=None, forward=True):
        """Back to the initial state (the model's defaults, then the given angles/positions)."""
        ids = (
            np.arange(self.nsim, dtype=np.int32) if ids is None else np.asarray(ids, dtype=np.int32)
        )
        self.batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
        theta, x = (
            (initial_theta, initial_x)
            if (initial_theta is not None or initial_x is not None)
            else self._initial
        )
        rows = ids[:, None]
        if theta is not None:
            self._qpos[rows, self._hq] = theta
        if x is not None:
            self._qpos[rows, self._sq] = x
        region = self.forces.region
        self._userdata[rows, np.arange(region.start, region.stop)] = self.forces.prepared_block(
            self._switches[ids]
        )
        self._expected_time[ids] = self._time[ids]
        for i in ids:
            self.errors.pop(int(i), None)
        self._alive[ids] = True
        if forward and self.forces.active:
            self._forward(ids)

    def advance(self, nsteps, ids=None):
        ids = self.live() if ids is None else np.asarray(ids, dtype=np.int32)
        ids = ids[self._alive[ids]]
        if not ids.size:
            return
        # every simulation (the common case): whole arrays and slices, no per-id indexing, and
        # no ids for the batch to validate
        every = len(ids) == self.nsim
        rows = slice(None) if every else ids
        self._expected_time[rows] += nsteps * self.physics_dt
        try:
            self.batch.step(None if every else ids, nstep=nsteps, stage=mujoco.mjtStage.mjSTAGE_ACC)
        except mjbatch.SimulationError as exc:
            for i in exc.ids:
                self.fail(i, SimulationError(f"MuJoCo error: {self.batch.error(int(i))}"))
        self._check(ids, rows)

    # internals --------------------------------------------------------------------------------
    def _forward(self, ids):
        if len(ids):
            try:
                self.batch.forward(ids)
            except mjbatch.SimulationError as exc:
                for i in exc.ids:
                    self.fail(i, SimulationError(f"MuJoCo error: {self.batch.error(int(i))}"))
            self._check(ids)

    def _check(self, ids, rows=None):
        """Record the failures of simulations ``ids`` (``rows``: the same simulations as an
        index, a slice for all of them) after a call: MuJoCo's reset, a chamber's collapse."""
        rows = ids if rows is None else rows
        t, want = self._time[rows], self._expected_time[rows]
        reset = ~(np.abs(t - want) <= 1e-9 * np.maximum(1.0, want))
        # the collapse flag alone, per sample; a flagged simulation's whole block below
        flagged = reset | (self._userdata[rows, self._collapsed] != 0.0)
        if not flagged.any():
            return
        blocks = self._userdata[ids, self._block]
        for j in np.flatnonzero(flagged):
            i = int(ids[j])
            if not self._alive[i]:
                continue
            if reset[j]:
                w = self.batch.warning[i]
                bad = [
                    x.name[7:]
                    for x in (
                        mujoco.mjtWarning.mjWARN_BADQACC,
                        mujoco.mjtWarning.mjWARN_BADQPOS,
                        mujoco.mjtWarning.mjWARN_BADQVEL,
                    )
                    if w[int(x), 1]
                ]
                self.fail(
                    i,
                    DivergenceError(
                        f"MuJoCo reset the simulation ({', '.join(bad) or 'unknown cause'}) "
                        f"before t = {want[j]:.4f} s: the state blew up"
                    ),
                )
            else:
                self.fail(i, collapse_error(self.pmodel, blocks[j]))


def _as_slice(index):
    """A slice for an ascending run of consecutive indexes (one unit's column, every row), else
    the index array itself. On (nsim, n) arrays a slice and a copy cost a quarter of a fancy
    index: 0.76 against 3.1 us for a (256, 1) column, measured."""
    index = np.asarray(index)
    if index.ndim == 1 and index.size and (np.diff(index) == 1).all():
        return slice(int(index[0]), int(index[-1]) + 1)
    return index


class BatchGroup:
    """The simulations ``ids`` of a ``BatchPlant`` as a plant of their own: simulation j of the
    group is ``ids[j]`` of the batch. Reads and writes touch only the group's rows, so one group
    can be measured and commanded while another steps. ``whole``: the group is every simulation
    of the batch, in order (one group: the default with every core stepping); its rows are then
    addressed as slices. ``clamps``: whether the model's limits can clamp a command."""

    def __init__(self, plant, ids):
        self.plant = plant
        self.ids = np.asarray(ids, dtype=np.int32)
        self.unit_names, self.physics_dt = plant.unit_names, plant.physics_dt
        self.whole = len(self.ids) == plant.nsim and bool((self.ids == np.arange(plant.nsim)).all())
        self.clamps = plant.clamps
        self._rows = slice(None) if self.whole else self.ids[:, None]
        self._local = np.full(plant.nsim, -1, dtype=np.int64)
        self._local[self.ids] = np.arange(len(self.ids))
        # the units' columns; for the whole batch as slices where they are consecutive, and
        # then a read is a view that ``observe`` copies (the hold overwrites the plant's arrays).
        # With rows picked by an index, the columns stay index arrays (both broadcast).
        cols = (plant._hq, plant._hd, plant._sq, plant._sd, plant._act)
        self._cols = tuple(_as_slice(c) for c in cols) if self.whole else cols
        self._views = self.whole and all(isinstance(c, slice) for c in self._cols)

    def observe(self):
        p, r = self.plant, self._rows
        hq, hd, sq, sd, _ = self._cols
        arrays = (p._qpos[r, hq], p._qvel[r, hd], p._qacc[r, hd], p._qpos[r, sq], p._qvel[r, sd])
        if self._views:
            arrays = (a.copy() for a in arrays)
        return Observation(*arrays)

    def set_command(self, force_n):
        self.plant._ctrl[self._rows, self._cols[4]] = force_n

    def advance(self, nsteps, ids):
        self.plant.advance(nsteps, ids if self.whole else self.ids[ids])

    def applied_force(self):
        p = self.plant
        return p.limits.joint_force(p._actuator_force[self._rows, self._cols[4]] * p._gear)

    def force_limited(self, ids, command_n, applied_force_n):
        return self.plant.force_limited(self.ids[ids], command_n, applied_force_n)

    def failed(self):
        return {int(self._local[i]): e for i, e in self.plant.errors.items() if self._local[i] >= 0}

    def fail(self, sim, error):
        self.plant.fail(self.ids[sim], error)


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
    status: str  # "completed" or the message of the error that stopped it
    error_type: str = None  # None, "ChamberCollapseError", "DivergenceError", ...
    metrics: list = None  # per unit: the keys and values of SimulationResult.metrics()
    n_samples: int = 0  # samples computed
    result: SimulationResult = None  # the (partial) result when keep_series=True


_DONE = Future()
_DONE.set_result(None)


class _Here:
    """``submit`` of an executor that runs the call on this thread: one group has no other to
    overlap with, and a hand-off to a pool thread and back each sample would only cost time."""

    @staticmethod
    def submit(fn, *args):
        fn(*args)
        return _DONE


OVERLAP_MIN_SIMS = 16  # below this, half a batch is too little physics to hide the loop behind


def overlaps(nsim, nthread):
    """Whether ``run_batch`` pipelines by default: from ``OVERLAP_MIN_SIMS`` simulations on, and
    only when the physics leaves a core to this thread (``nthread`` below the machine's cores).
    With every core stepping, the loop's work cannot hide behind the physics, and the
    pipeline's thread hand-offs cost time: on 2 cores with 2 threads, 256 simulations took
    1.26 and 1.33 times the raw physics' wall time pipelined, 0.94 and 1.11 in one group
    (two runs, loaded machine; docs/BENCHMARKS.md)."""
    return nsim >= OVERLAP_MIN_SIMS and nthread < (os.cpu_count() or 1)


def _store_rows(series, signals, loop, group_ids, active, sims, k, state, force, done):
    """Row k of each listed simulation's series and controller signals (keep_series)."""
    command, ref0, meas = loop.command, loop.ref[0], loop.meas
    for j, (a, i) in enumerate(zip(active.tolist(), sims.tolist(), strict=False)):
        sr = series[i]
        sr["theta"][k], sr["theta_dot"][k], sr["theta_ddot"][k], sr["x"][k], sr["x_dot"][k] = (
            s[j] for s in state
        )
        sr["theta_ref"][k] = ref0[a]
        sr["theta_meas"][k] = meas[a]
        sr["force"][k] = force[j]  # applied by the actuator (after clamping)
        sr["command"][k] = command[a]  # what the controllers asked for
    for lane in loop.lanes:
        u = lane.unit
        if lane.controller is not None:
            names = getattr(lane.controller, "signals", ())
            if not names:
                continue
            vals = lane.controller.signal_values()
            for jj, a in enumerate(lane.ids.tolist()):
                i = int(group_ids[a])
                if done[i] == k + 1:
                    for name, v in zip(names, vals, strict=False):
                        signals[i][u][name][k] = np.broadcast_to(v, lane.ids.shape)[jj]
        else:
            c = lane.instances
            i = int(group_ids[lane.ids[0]])
            if done[i] == k + 1 and getattr(c, "signals", ()):
                for name, v in zip(c.signals, c.signal_values(), strict=False):
                    signals[i][u][name][k] = v


def run_batch(model, jobs, nthread=None, keep_series=False, progress=None, overlap=None):
    """Run every job on one ``BatchPlant``; returns one ``BatchOutcome`` per job, in order.

    ``model``: path, PneumaticModel or None (bundled default); ``nthread`` None = the machine's
    cores. ``progress(samples_done, samples_total)`` once per chunk. A failing simulation never
    raises out of run_batch; bad input (unknown controller, option or parameter, differing
    control periods) raises ``ParameterError``/``ModelError`` before any simulation. Ctrl-C
    raises KeyboardInterrupt after restoring the callback slot. ``overlap``: step one half of the
    simulations while the other's controllers run (None: ``overlaps(nsim, nthread)``).
    """
    pmodel = model if isinstance(model, PneumaticModel) else PneumaticModel.load(model)
    jobs = list(jobs)
    if not jobs:
        return []
    nsim, n_units = len(jobs), len(pmodel.units)
    settings = [(j.settings or Settings()).validate() for j in jobs]
    L = settings[0].control_period_s
    if any(s.control_period_s != L for s in settings):
        raise ParameterError(
            "all jobs of a batch need one control period; run one batch per period"
        )
    # per-job model (overrides), controllers and references, exactly as runner.run builds them
    models = [apply_overrides(pmodel, j.overrides) if j.overrides else pmodel for j in jobs]
    built = [
        build_loop(pm, j.controller, j.controller_options, j.references, s)
        for pm, j, s in zip(models, jobs, settings, strict=False)
    ]
    plant = BatchPlant(
        pmodel,
        nsim,
        nthread,
        overrides=models,
        friction=[s.friction for s in settings],
        disturbance=[s.disturbance for s in settings],
    )
    # keep of each job's model only what the results need
    models = [(pm.units, pm.source, pm.name) for pm in models]
    n_of = np.array([int(round(s.duration_s / L)) for s in settings])
    n_max = int(n_of.max())
    chunk = settings[0].chunk_samples
    # Two groups of simulations in a pipeline: one steps on MuJoCo's threads (which release the
    # GIL) while this thread measures and decides for the other, so the loop's Python work hides
    # behind the physics. Each group is its own Loop over its rows of the one BatchPlant; every
    # simulation computes exactly what it would alone (tested against runner.run).
    overlap = overlaps(nsim, plant.batch.nthread) if overlap is None else bool(overlap)
    overlap = overlap and nsim >= 2
    parts = np.array_split(np.arange(nsim), 2) if overlap else [np.arange(nsim)]
    groups = []
    for ids in parts:
        view = BatchGroup(plant, ids)
        groups.append(
            (
                view,
                Loop(
                    view,
                    [built[i][0] for i in ids],
                    [built[i][1] for i in ids],
                    [settings[i] for i in ids],
                ),
            )
        )
    metrics = RunningMetrics(n_units, [s.settle_time_s for s in settings], nsim)
    done = np.zeros(nsim, dtype=np.int64)
    series = signals = None
    if keep_series:
        series = [{k: np.zeros((n, n_units)) for k in SERIES} for n in n_of]
        signals = [
            [{name: np.zeros(n) for name in getattr(c, "signals", ())} for c in b[0]]
            for b, n in zip(built, n_of, strict=False)
        ]
    perf = _time.perf_counter
    wall0 = perf()
    total = int(n_of.sum())

    def finish(g, future, state, active, k):
        """The hold of group g at sample k is over: its rows of sample k (module docstring)."""
        view, loop = groups[g]
        future.result()
        force, limited = loop.hold_finish(active)
        failures = loop.failures
        if failures:
            kept = np.array(
                [i not in failures or loop.row_kept(i) for i in active.tolist()], dtype=bool
            )
            if not kept.all():
                active, force, state = active[kept], force[kept], tuple(a[kept] for a in state)
                limited = None if limited is None else limited[kept]
        group_whole = active is loop.every  # every simulation of the group: its rows in order
        if group_whole:
            sims, ref = view.ids, loop.ref[0]
        else:
            sims, ref = view.ids[active], loop.ref[0, active]
        every = view.whole and group_whole
        metrics.add_sample(sims, k * L, ref - state[0], force.copy(), limited, every=every)
        done[sims] = k + 1
        if series is not None:
            _store_rows(series, signals, loop, view.ids, active, sims, k, state, force, done)

    with (
        plant,
        np.errstate(all="ignore"),
        ThreadPoolExecutor(1, thread_name_prefix="pneuseal-batch")
        if len(groups) > 1
        else contextlib.nullcontext(_Here()) as pool,
    ):
        pending = None
        for k in range(n_max):
            busy = False
            for g, (view, loop) in enumerate(groups):
                if pending is not None and pending[0] == g:  # one group: no other to overlap with
                    finish(*pending)
                    pending = None
                active = loop.begin(k)
                state = None
                if active.size:
                    obs = loop.measure(k)
                    loop.decide(k)
                    if not loop.running.all():
                        active = active[loop.running[active]]
                    # the state at t_k, before the hold overwrites the plant's arrays (observe
                    # copied it: with every simulation running it is kept as it is)
                    state = (
                        (obs.theta, obs.theta_dot, obs.theta_ddot, obs.x, obs.x_dot)
                        if active is loop.every
                        else (
                            obs.theta[active],
                            obs.theta_dot[active],
                            obs.theta_ddot[active],
                            obs.x[active],
                            obs.x_dot[active],
                        )
                    )
                    loop.hold_start(active)
                if pending is not None:
                    finish(*pending)
                    pending = None
                if state is not None:
                    busy = True
                    future = pool.submit(view.advance, loop.nsub, active.astype(np.int32))
                    pending = (g, future, state, active, k)
            if not busy:
                break
            if progress is not None and ((k + 1) % chunk == 0 or k + 1 == n_max):
                if pending is not None:  # once a chunk, the pipeline drains so the count is exact
                    finish(*pending)
                    pending = None
                progress(int(done.sum()), total)
        if pending is not None:
            finish(*pending)
    failures = {int(view.ids[j]): f for view, loop in groups for j, f in loop.failures.items()}
    stopped = {i: err for i, (_, err) in failures.items()}
    controller_s = sum(loop.controller_seconds for _, loop in groups)
    wall = perf() - wall0
    outcomes = []
    for i, (job, s, (ctls, refs), (units, source, model_name)) in enumerate(
        zip(jobs, settings, built, models, strict=False)
    ):
        err = stopped.get(i)
        status = "completed" if err is None else str(err)
        n = int(done[i])
        result = None
        if series is not None:
            sr = {k: v[:n] for k, v in series[i].items()}
            derived_series(
                [u.params for u in units],
                sr["x"],
                sr["theta"],
                sr["p1"],
                sr["p2"],
                sr["k_x"],
                sr["k_theta"],
            )
            result = SimulationResult(
                list(plant.unit_names),
                np.arange(n) * L,
                sr,
                [{k: v[:n] for k, v in sig.items()} for sig in signals[i]],
                settings={
                    **asdict(s),
                    "controllers": [controller_record(c) for c in ctls],
                    "references": [r.settings() for r in refs],
                    "model": source,
                    "model_name": model_name,
                    "plant": "mujoco-batch",
                    "overrides": dict(job.overrides or {}),
                    "label": job.label,
                },
                status=status,
                controller_seconds=controller_s / nsim,
                wall_time_s=wall / nsim,
                signal_units=[dict(getattr(c, "signal_units", {})) for c in ctls],
            )
        per_unit_s = controller_s / nsim
        rows = [
            metrics_row(
                name,
                float(metrics.settle_time_s[i]),
                metrics.unit(u, i),
                per_unit_s[u] / n * 1e6 if n else None,
                int(metrics.limited[i, u]),
            )
            for u, name in enumerate(plant.unit_names)
        ]
        outcomes.append(
            BatchOutcome(status, None if err is None else type(err).__name__, rows, n, result)
        )
    return outcomes
