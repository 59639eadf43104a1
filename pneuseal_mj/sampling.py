"""The sampled-data loop, written once: measure, decide, check, hold, for one or many simulations.

Every way of running the closed loop -- one run (``simulation.simulate``), a batch on
``mujoco.batch`` (``batch.run_batch``, so every sweep), and both Gymnasium environments, where
the agent decides instead of a controller -- goes through ``Loop``. One sample t_k = k L is

    measure(k)  observe the plant at t_k; stop a simulation whose hinge angle left its bound;
                add the sensor noise of sample k and differentiate (``sensors``); evaluate the
                references at t_k
    decide(k)   each unit's controller gives the command F(t_k) [N]; stop a simulation whose
                controller raised, returned no finite number or one beyond the force bound
    hold()      hold the commands over [t_k, t_k + L): L / physics_dt integration steps of the
                live simulations; read the force each motor applied and whether the model's
                limits clamped it; stop a simulation the plant failed (collapse, MuJoCo reset)
                or whose applied force left the bound

A failure stops only its own simulation; ``failures`` keeps the first error of each, and the
phase it happened in says whether row k exists (a failure in ``hold`` leaves the row complete:
the state at t_k and the command held from it; one in ``measure`` or ``decide`` does not).

Plants carry a leading simulation axis (``batch.BatchPlant``, or ``SinglePlant`` around one
``plants.MuJoCoPlant`` / ``reference_plant.ReferencePlant``). Controllers run in *lanes*, one per
unit and group of simulations:

- with one simulation (a ``SinglePlant``), every controller is called with Python/numpy
  floats: exactly the arithmetic of a controller written for one joint;
- in a batch, a class that says it is vectorized (``vectorized = True`` and ``stack``, as the
  built-ins do: ``registry.is_vectorized``) serves every simulation that uses it as one stacked
  object, with (nsim,) arrays; any other class runs as one instance per simulation, called with
  floats, so a controller written with ``max``, ``min``, ``math`` and ``if`` works everywhere.
"""

import math
import numbers
import time as _time

import numpy as np

from .controllers.base import Measurement
from .errors import (
    ChamberCollapseError,
    ControllerError,
    DivergenceError,
    ParameterError,
    SimulationError,
)
from .observation import Observation, state_lists, state_tuple
from .plants import Failures
from .registry import is_vectorized
from .sensors import DifferentiatingSensor

# The phase a failure happened in; only a failure while holding (the plant's) keeps row k.
MEASURE, DECIDE, HOLD, APPLIED = "measure", "decide", "hold", "applied"
_FIRST = np.zeros(1, dtype=np.intp)  # the ids of a single run


def hold_steps(period_s, physics_dt):
    """Physics steps per sample: L / physics_dt, which must be a whole number."""
    ratio = period_s / physics_dt
    nsub = int(round(ratio))
    if nsub < 1 or abs(ratio - nsub) > 1e-9 * ratio:
        raise ParameterError(
            f"control period {period_s} s is not a whole number of physics steps ({physics_dt} s)"
        )
    return nsub


def check_periods(controllers, period_s):
    """ParameterError unless every controller was built for the loop's sample period [s].

    The loop-building code gives controllers ``Settings.control_period_s``; this catches a
    controller built by hand for another period (its gains and filters would be wrong).
    """
    for c in controllers:
        dt = getattr(c, "dt", period_s)
        if not abs(dt - period_s) <= 1e-12:
            raise ParameterError(
                f"controller {type(c).__name__} has dt = {dt} s, loop period is {period_s} s"
            )


class NoiseStreams:
    """Sensor noise of each simulation, the same values however it is run.

    ``SeedSequence(seed).spawn(2)`` gives one stream for the position and one for the
    acceleration noise, drawn ``chunk`` samples at a time in sample order, so the noise of the
    first k samples depends neither on the run's length nor on the chunk size (nor on whether
    the simulation runs alone, in a batch or in an environment). ``rows(k)`` are the (nsim,
    n_units) position and acceleration noise of sample k; zero for a simulation without noise.
    """

    def __init__(self, settings, n_units, chunk, n_samples=None):
        self.nsim, self.chunk = len(settings), int(chunk)
        self.noisy = [i for i, s in enumerate(settings) if s.noise]
        self.sd = {
            i: (settings[i].position_noise_rad, settings[i].acceleration_noise_rad_s2)
            for i in self.noisy
        }
        self.rngs = {
            i: [np.random.default_rng(q) for q in np.random.SeedSequence(settings[i].seed).spawn(2)]
            for i in self.noisy
        }
        self.n_samples = n_samples  # per simulation: no draws beyond its end (None: unbounded)
        self.pos = np.zeros((self.chunk, self.nsim, n_units))
        self.acc = np.zeros((self.chunk, self.nsim, n_units))
        self.start = None
        self.sim_start = np.full(self.nsim, -1)  # per simulation, for ``row``

    def reseed(self, sim, settings):
        """Simulation ``sim`` starts anew (its sample 0) with the noise of ``settings``."""
        if settings.noise:
            if sim not in self.noisy:
                self.noisy.append(sim)
            self.sd[sim] = (settings.position_noise_rad, settings.acceleration_noise_rad_s2)
            self.rngs[sim] = [
                np.random.default_rng(q) for q in np.random.SeedSequence(settings.seed).spawn(2)
            ]
        elif sim in self.noisy:
            self.noisy.remove(sim)
        self.pos[:, sim] = self.acc[:, sim] = 0.0
        self.sim_start[sim] = -1

    def row(self, sim, k):
        """(position, acceleration) noise (n_units,) of sample k of simulation ``sim`` alone, for
        simulations that do not share one sample index (environments that reset one by one)."""
        start = k - k % self.chunk
        if start != self.sim_start[sim]:
            self.sim_start[sim] = start
            if sim in self.rngs and sim in self.noisy:
                (pr, ar), (sp, sa) = self.rngs[sim], self.sd[sim]
                n_units = self.pos.shape[2]
                self.pos[:, sim] = pr.normal(0.0, sp, (self.chunk, n_units))
                self.acc[:, sim] = ar.normal(0.0, sa, (self.chunk, n_units))
        j = k - start
        return self.pos[j, sim], self.acc[j, sim]

    def rows(self, k):
        start = k - k % self.chunk
        if start != self.start and self.noisy:
            self.start = start
            n_units = self.pos.shape[2]
            for i in self.noisy:
                m = self.chunk
                if self.n_samples is not None:
                    m = max(0, min(m, int(self.n_samples[i]) - start))
                (pr, ar), (sp, sa) = self.rngs[i], self.sd[i]
                self.pos[:m, i] = pr.normal(0.0, sp, (m, n_units))
                self.acc[:m, i] = ar.normal(0.0, sa, (m, n_units))
        j = k - start
        return self.pos[j], self.acc[j]


class SinglePlant(Failures):
    """One plant (``plants.MuJoCoPlant`` or the reference plant) with the batch plant's
    failure record (``live``/``fail``/``failed``/``errors``, one simulation), read and
    commanded in Python floats: a single run works on one value per unit, where numpy's
    per-call cost would exceed the arithmetic.

    ``observe_state()``: the true state as one tuple of floats (``observation.STATE`` order, one
    value per unit each); ``reports``: whether the plant reports the force its motors apply
    (``applied_force_n``); ``clamps``: whether the model's limits can clamp a command (the
    plant reports them and has some), so ``force_limited`` has something to say. The loop
    holds a command with ``hold(force_n, nsteps)`` (the plant's ``set_command`` then its
    ``advance``, unless nsteps is 0) and records a failure itself (``Loop.hold_one``)."""

    def __init__(self, plant):
        self.plant = plant
        self.unit_names = plant.unit_names
        self.physics_dt = plant.physics_dt
        self._init_failures(1)
        self.reports = hasattr(plant, "applied_force_n")
        limits = getattr(plant, "limits", None)
        self.clamps = self.reports and limits is not None and limits.any
        # ``hold(force_n, nsteps)``: the plant's own if it has one (one call per sample)
        self.hold = getattr(plant, "hold", None) or self._set_and_advance
        if hasattr(plant, "observe_state"):
            self.observe_state = plant.observe_state  # no layer of its own per sample
        elif hasattr(plant, "observe_values"):
            self.observe_state = lambda: state_tuple(plant.observe_values())
        else:
            self.observe_state = lambda: state_tuple(
                np.asarray(a, dtype=float).tolist() for a in plant.observe()
            )

    @property
    def data(self):
        return self.plant.data

    def _set_and_advance(self, force_n, nsteps):
        self.plant.set_command(force_n)
        if nsteps:
            self.plant.advance(nsteps)

    def observe_values(self):
        """The true state at the plant's time: five lists (theta, theta_dot, theta_ddot, x,
        x_dot) of one float per unit."""
        return state_lists(self.observe_state(), len(self.unit_names))

    def force_limited(self, ids, command_n, applied_force_n):
        """Whether the model's limits clamped the command held, (1, n_units), or None when
        they cannot (``clamps`` false)."""
        if not self.clamps:
            return None
        return self.plant.force_limited[None]


class _Lane:
    """Controllers of one unit over a group of simulations ``ids``."""

    __slots__ = ("unit", "ids", "controller", "instances", "group", "every")


class Loop:
    """The rules of one sample for every simulation of ``plant`` (module docstring).

    ``controllers``: per simulation, one controller per unit (None: the caller decides, as an
    environment's agent does); ``references``: per simulation, one per unit; ``settings``: per
    simulation (``simulation.Settings``, validated), all with one control period;
    ``initial_command`` [N]: None or per simulation one force per unit (or None), held before
    t_0, which the controllers start from (``Controller.start_from``).

    Per sample: ``begin(k)``, then ``measure(k)``, ``decide(k)`` (skipped where an agent
    decides: it writes ``command``) and ``hold(ids)``. After ``measure(k)``: ``obs`` (the true
    state at t_k, arrays (nsim, n_units)), ``measurements`` (per unit: a ``Measurement`` of
    floats with one simulation, of (nsim,) arrays in a batch), ``ref_values`` (per unit and
    reference group, the five derivatives at t_k; group 0 with one simulation) and, in a batch
    only, ``meas`` (the measured angle [rad], (nsim, n_units)) and ``ref`` (5, nsim, n_units).
    After ``decide(k)``: ``command`` [N] (nsim, n_units). ``hold(ids)`` returns ``(applied,
    limited)``: the applied force [N] and the clamp flags (None: the model has no limits),
    (len(ids), n_units) for the ``ids`` held. ``failures``: {sim: (phase, error)}.
    ``controller_seconds`` [s]: per unit, the time spent in the controllers' updates.

    With one simulation (a ``SinglePlant``) every phase works on Python floats, one per unit:
    a sample is a few dozen float operations, and numpy's per-call cost on arrays of one
    element would be several times their cost. The phases are then ``measure_one(k)``
    (which also decides: ``measure`` calls it) and ``hold_one(command)`` (``hold`` calls it):
    ``state`` holds the true state at t_k as one tuple of floats (``observation.STATE`` order;
    ``obs`` makes arrays of it on demand), the controllers' commands go into the list
    ``decided`` (``decide`` copies them into ``command``), and ``hold_one`` holds a list of
    floats and returns the applied force as a list. The arithmetic is the same
    IEEE-754 double arithmetic either way, so the numbers are identical.
    """

    def __init__(
        self, plant, controllers, references, settings, initial_command=None, independent=False
    ):
        self.plant = plant
        self.nsim = nsim = len(settings)
        self.units = units = list(plant.unit_names)
        self.n_units = nu = len(units)
        self.settings = settings
        self.L = L = settings[0].control_period_s
        if any(s.control_period_s != L for s in settings):
            raise ParameterError(
                "all simulations of a batch need one control period; run one batch per period"
            )
        self.nsub = hold_steps(L, plant.physics_dt)
        self.scalar = isinstance(plant, SinglePlant)
        self.max_force = np.array([s.max_abs_force_n for s in settings])
        self.max_angle = np.array([s.max_abs_angle_rad for s in settings])
        self._max_force_col, self._max_angle_col = self.max_force[:, None], self.max_angle[:, None]
        self._max_force = [float(v) for v in self.max_force]
        self._max_angle = [float(v) for v in self.max_angle]
        self.references = references
        self.failures = {}
        self.running = np.ones(nsim, dtype=bool)
        self.command = np.zeros((nsim, nu))
        self.ref = np.zeros((5, nsim, nu))
        self.meas = np.zeros((nsim, nu))
        self._controller_seconds = np.zeros(nu)
        self.obs = None
        # one sample past the duration: an environment observes t_N after its last step
        self.noise = NoiseStreams(
            settings,
            nu,
            settings[0].chunk_samples,
            [int(round(s.duration_s / L)) + 1 for s in settings],
        )
        # ``ids`` is this very array while every simulation runs (``begin``): the phases then
        # address whole arrays and slices, where an index of all the rows would copy them at
        # several times the cost (0.5-5.7 us each at 256 simulations, measured)
        self.every = np.arange(nsim)
        self.k, self.ids = 0, self.every
        sensors = [
            [DifferentiatingSensor(L, s.velocity_estimate, s.sensor_startup) for s in settings]
            for _ in units
        ]
        if independent:  # per simulation and unit: simulations with their own sample index
            self.sensors = [[row[i] for row in sensors] for i in range(nsim)]
            self.measurements_of = [None] * nsim
        else:
            self.sensors = [
                row[0] if self.scalar else DifferentiatingSensor.stack(row) for row in sensors
            ]
        # references evaluated once per unit and sample for each group of equal ones
        self._ref_groups = []
        for u in range(nu):
            groups = _groups(
                [
                    (
                        type(r[u]).__name__,
                        repr(r[u].settings()) if hasattr(r[u], "settings") else id(r[u]),
                    )
                    for r in references
                ]
            )
            # per group: its ids, where its values go in ``ref`` (its ids, or every row for one
            # group of all), and its reference
            self._ref_groups.append(
                [
                    (ids, slice(None) if len(ids) == nsim else ids, references[ids[0]][u])
                    for ids in groups.values()
                ]
            )
        self.ref_values = [[None] * len(g) for g in self._ref_groups]
        self._ref_index = [np.zeros(nsim, dtype=np.intp) for _ in units]
        for u, groups in enumerate(self._ref_groups):
            for g, (ids, _, _) in enumerate(groups):
                self._ref_index[u][ids] = g
        self.n_of = np.array([int(round(s.duration_s / L)) for s in settings])
        self.lanes = []
        if controllers is not None:
            check_periods([c for per_sim in controllers for c in per_sim], L)
            for i, per_sim in enumerate(controllers):
                f0 = None if initial_command is None else initial_command[i]
                for u, c in enumerate(per_sim):
                    try:
                        c.reset()
                        if f0 is not None and hasattr(c, "start_from"):
                            c.start_from(f0[u])
                    except Exception as exc:  # noqa: BLE001  a user's controller: one line, nothing run
                        raise ParameterError(
                            f"controller {type(c).__name__} (unit '{units[u]}'): reset "
                            f"raised {type(exc).__name__}: {exc}"
                        ) from None
                if f0 is not None:
                    self.command[i] = f0
            for u in range(nu):
                for cls, ids in _groups([type(c[u]) for c in controllers]).items():
                    if not self.scalar and is_vectorized(cls):
                        self.lanes.append(
                            self._lane(u, ids, cls.stack([controllers[i][u] for i in ids]), None)
                        )
                    else:
                        for i in ids:
                            self.lanes.append(self._lane(u, np.array([i]), None, controllers[i][u]))
        self.controllers = controllers
        self._perf = _time.perf_counter
        self.k_of = None  # per simulation, the sample held (``begin_each``; independent only)
        if self.scalar:
            # the single run's per-sample state, in floats (class docstring)
            self.state = None
            self.measurements = [None] * nu
            self.decided = self.command[0].tolist()
            self._observe = plant.observe_state
            self._no_noise = [0.0] * nu
            self._noisy = self.noise.noisy  # the list itself: a reseed changes it in place
            # per unit: its sensor, its reference (one group per unit) and where its
            # acceleration is in ``state``
            self._per_unit = [
                (u, self.sensors[u], self._ref_groups[u][0][2], 2 * nu + u) for u in range(nu)
            ]
            self._one = [(lane.unit, lane.instances) for lane in self.lanes]
            self._spent = [0.0] * nu
            self._angle_limit, self._force_limit = self._max_angle[0], self._max_force[0]
            self._unit_range = range(nu)

    def _lane(self, u, ids, stacked, instance):
        lane = _Lane()
        lane.unit, lane.ids, lane.controller, lane.instances = u, ids, stacked, instance
        lane.group = int(self._ref_index[u][ids[0]])
        lane.every = len(ids) == self.nsim  # the ids of ``_groups`` ascend: then all, in order
        return lane

    @property
    def obs(self):
        """The true state at t_k (``Observation`` of (nsim, n_units) arrays), after ``measure``."""
        if self.scalar and self.state is not None:
            return Observation(*(np.array([v]) for v in state_lists(self.state, self.n_units)))
        return self._obs

    @obs.setter
    def obs(self, value):
        self._obs = value

    @property
    def controller_seconds(self):
        """Per unit, the time spent in the controllers' updates [s]."""
        if self.scalar:
            return np.array(self._spent)
        return self._controller_seconds

    # --- the three phases --------------------------------------------------------------------
    def begin_each(self, k_of):
        """Start, for simulations with their own sample index (``independent``), the hold of
        sample ``k_of[i]`` of each simulation i: the index its failure messages name."""
        self.k_of = np.asarray(k_of, dtype=np.int64)

    def begin(self, k):
        """Start sample k: ``ids``, the simulations that run it (not stopped, not yet at their
        duration: a simulation that reached it stops running without a failure)."""
        self.k = k
        if self.scalar:  # one simulation, stopped by its first failure: its caller ends the run
            return _FIRST
        if k == 0:  # failed before the first sample (the batch's initial forward)
            for i, err in self.plant.failed().items():
                self._stop(i, MEASURE, err)
        self.running &= self.n_of > k
        self.ids = self.every if self.running.all() else np.flatnonzero(self.running)
        return self.ids

    def measure(self, k):
        """Observe t_k, check the angles, measure, evaluate the references (class docstring)."""
        if self.scalar:
            return self.measure_one(k)
        tk = k * self.L
        obs = self.obs = self.plant.observe()
        th, thdd = obs.theta, obs.theta_ddot
        npos, nacc = self.noise.rows(k)
        act = self.ids
        if act is self.every:
            bad = ~(np.abs(th) <= self._max_angle_col)
        else:
            bad = ~(np.abs(th[act]) <= self.max_angle[act, None])
        if bad.any():
            for j in np.flatnonzero(bad.any(axis=1)):
                i = int(act[j])
                u = int(np.flatnonzero(bad[j])[0])
                self._stop(
                    i, MEASURE, _angle_error(self.units[u], th[i, u], tk, self._max_angle[i])
                )
        self.measurements = [
            s.measure(th[:, u] + npos[:, u], thdd[:, u] + nacc[:, u])
            for u, s in enumerate(self.sensors)
        ]
        for u, y in enumerate(self.measurements):
            self.meas[:, u] = y.position
        for u, groups in enumerate(self._ref_groups):
            values = self.ref_values[u]
            for g, (_, rows, r) in enumerate(groups):
                values[g] = v = r.derivatives(tk)
                self.ref[:, rows, u] = np.asarray(v, dtype=float)[:, None]
        return obs

    def measure_one(self, k):
        """``measure`` and then ``decide`` of the one simulation of a ``SinglePlant``: the same
        rules on floats, in one call. Sets ``state`` (the true state at t_k, one tuple of floats
        in ``observation.STATE`` order) and returns it; the controllers' commands [N] go into
        ``decided`` (one float per unit; none without controllers, where an agent decides).
        Also starts sample k (``begin``)."""
        self.k = k
        tk = k * self.L
        state = self.state = self._observe()
        limit = self._angle_limit
        if self._noisy:
            npos, nacc = self.noise.rows(k)
            npos, nacc = npos[0].tolist(), nacc[0].tolist()
        else:  # the noise row is zero: adding it keeps the arithmetic (-0.0 + 0.0 is 0.0)
            npos = nacc = self._no_noise
        ys, rv = self.measurements, self.ref_values
        # one pass over the units; a unit beyond the bound stops the run before the units
        # after it are read (what the earlier ones measured is then never used)
        for u, sensor, ref, acc_at in self._per_unit:
            t = state[u]
            if not abs(t) <= limit:  # also catches NaN
                self._stop(0, MEASURE, _angle_error(self.units[u], t, tk, limit))
                return state
            ys[u] = sensor.measure(t + npos[u], state[acc_at] + nacc[u])
            rv[u][0] = ref.derivatives(tk)
        # decide
        perf, cmd, spent, limit = self._perf, self.decided, self._spent, self._force_limit
        for u, c in self._one:
            t0 = perf()
            try:
                f = c.update(tk, ys[u], rv[u][0])
            except Exception as exc:  # noqa: BLE001  a user's controller: stops its simulation
                spent[u] += perf() - t0
                self._stop(0, DECIDE, _raised_error(c, self.units[u], exc, tk))
                return state
            spent[u] += perf() - t0
            if not isinstance(f, float):
                f = _as_force(f, c, self.units[u], tk)
                if isinstance(f, ControllerError):
                    self._stop(0, DECIDE, f)
                    return state
            if not abs(f) <= limit:
                self._stop(0, DECIDE, _force_error(c, self.units[u], f, tk, limit))
                return state
            cmd[u] = f
        return state

    def measure_each(self, ids, k_of):
        """``measure`` for simulations with their own sample index (``independent``): each of
        ``ids`` is observed at its t = k_of[i] L; its angles checked, its sensors read,
        ``measurements_of[i]`` and ``references_of(i)`` set. Returns the observation."""
        obs = self.obs = self.plant.observe()
        th, thdd = obs.theta, obs.theta_ddot
        for i in ids:
            i = int(i)
            k = int(k_of[i])
            tk = k * self.L
            row_t = th[i]
            limit = self._max_angle[i]
            bad = ~(np.abs(row_t) <= limit)
            if bad.any():
                u = int(np.flatnonzero(bad)[0])
                self._stop(i, MEASURE, _angle_error(self.units[u], row_t[u], tk, limit))
                continue
            npos, nacc = self.noise.row(i, k)
            self.measurements_of[i] = [
                s.measure(row_t[u] + npos[u], thdd[i, u] + nacc[u])
                for u, s in enumerate(self.sensors[i])
            ]
            self.ref[:, i, :] = np.array([r.derivatives(tk) for r in self.references[i]]).T
        return obs

    def restart(self, ids, settings):
        """Simulations ``ids`` start anew at their sample 0 (``independent``): sensors reset,
        noise reseeded from ``settings`` (one per id), failures forgotten, command zero."""
        for i, s in zip(ids, settings, strict=False):
            i = int(i)
            self.settings[i] = s
            for sensor in self.sensors[i]:
                sensor.reset()
            self.noise.reseed(i, s)
            self.failures.pop(i, None)
            self.running[i] = True
            self.command[i] = 0.0

    def decide(self, k):
        """Every live simulation's controllers give the command held from t_k [N]."""
        if self.scalar:  # measure_one decided
            self.command[0] = self.decided
            return
        tk = k * self.L
        perf, cmd, spent = self._perf, self.command, self._controller_seconds
        for lane in self.lanes:
            u = lane.unit
            c = lane.instances
            if c is not None:  # one simulation's own controller, on floats
                i = int(lane.ids[0])
                if not self.running[i]:
                    continue
                y = Measurement(*(float(a[i]) for a in self.measurements[u]))
                ref = self.ref_values[u][lane.group]
                t0 = perf()
                try:
                    f = c.update(tk, y, ref)
                except Exception as exc:  # noqa: BLE001  a user's controller: stops its simulation
                    spent[u] += perf() - t0
                    self._stop(i, DECIDE, _raised_error(c, self.units[u], exc, tk))
                    continue
                spent[u] += perf() - t0
                if not isinstance(f, float):
                    f = _as_force(f, c, self.units[u], tk)
                    if isinstance(f, ControllerError):
                        self._stop(i, DECIDE, f)
                        continue
                if not abs(f) <= self._max_force[i]:
                    self._stop(i, DECIDE, _force_error(c, self.units[u], f, tk, self._max_force[i]))
                    continue
                cmd[i, u] = f
            else:  # one stacked controller over its simulations, on arrays
                ids = lane.ids
                y = self.measurements[u]
                if lane.every:  # copies all the same: the controller may keep what it is given
                    rows = slice(None)
                    y, ref = Measurement(*(a.copy() for a in y)), tuple(self.ref[:, :, u].copy())
                else:
                    rows = ids
                    y, ref = Measurement(*(a[ids] for a in y)), tuple(self.ref[:, ids, u])
                t0 = perf()
                try:
                    f = lane.controller.update(tk, y, ref)
                    if not (
                        type(f) is np.ndarray and f.shape == ids.shape and f.dtype == np.float64
                    ):
                        f = np.broadcast_to(np.asarray(f, dtype=float), ids.shape)
                except Exception as exc:  # noqa: BLE001  the stack's simulations share its update
                    spent[u] += perf() - t0
                    err = _raised_error(lane.controller, self.units[u], exc, tk)
                    for i in ids[self.running[ids]]:
                        self._stop(int(i), DECIDE, err)
                    continue
                spent[u] += perf() - t0
                cmd[rows, u] = f
                bad = ~(np.abs(f) <= self.max_force[rows])
                if bad.any():
                    for j in np.flatnonzero(bad & self.running[ids]):
                        i = int(ids[j])
                        self._stop(
                            i,
                            DECIDE,
                            _force_error(
                                lane.controller, self.units[u], float(f[j]), tk, self._max_force[i]
                            ),
                        )

    def hold(self, ids):
        """Hold ``command`` over the sample period on simulations ``ids`` (the live ones of
        this sample); ``applied``/``limited`` then describe those rows."""
        if self.scalar:
            return self.hold_one(self.command[0].tolist())
        plant = self.plant
        self.hold_start(ids)
        plant.advance(self.nsub, ids.astype(np.int32))
        return self.hold_finish(ids)

    def hold_start(self, ids):
        """The first half of ``hold``: the commands written to the plant. Its caller then
        advances ``ids`` by ``nsub`` steps (perhaps on another thread) and calls ``hold_finish``."""
        self.plant.set_command(self.command)

    def hold_finish(self, ids):
        """The second half of ``hold``, after the plant advanced ``ids``."""
        plant = self.plant
        every = ids is self.every
        applied = plant.applied_force()
        if not every:
            applied = applied[ids]
        limited = plant.force_limited(ids, self.command[ids], applied) if plant.clamps else None
        # the plant's new failures among ids (a few, and rarely: no per-id pass every sample)
        failed = plant.failed()
        new = [i for i in failed if i not in self.failures]
        if new:
            row = {i: j for j, i in enumerate(ids.tolist())}
            for i in sorted((i for i in new if i in row), key=row.get):
                j, err = row[i], failed[i]
                self.failures[i] = (HOLD, err)
                self.running[i] = False
                if not isinstance(err, ChamberCollapseError):
                    # reset or MuJoCo error: no meaningful applied force
                    applied[j] = self.command[i]
                    if limited is not None:
                        limited[j] = False
        bad = ~(np.abs(applied) <= (self._max_force_col if every else self.max_force[ids, None]))
        if bad.any():
            for j in np.flatnonzero(bad.any(axis=1)):
                i = int(ids[j])
                if int(i) in self.failures:
                    continue
                u = int(np.flatnonzero(bad[j])[0])
                tk = (self.k if self.k_of is None else int(self.k_of[i])) * self.L
                err = _applied_error(self.units[u], applied[j, u], tk, self._max_force[i])
                self._stop(i, APPLIED, err)
        return applied, limited

    def hold_one(self, command):
        """``hold`` of the one simulation of a ``SinglePlant``: the same rules on floats.
        Holds ``command`` (one float per unit [N], a list) over the sample period; returns the
        applied force as one float per unit and the clamp flags (1, n_units) or None."""
        plant = self.plant
        try:
            plant.hold(command, 0 if plant.errors else self.nsub)  # a failed plant stays put
        except SimulationError as exc:
            plant.fail(0, exc)
        # what the model's limits and gear let through, or the command for a plant that
        # does not report it
        if not plant.reports:
            applied = list(command)
        else:
            applied = plant.plant.applied_force_n
            if type(applied) is not list:
                applied = applied.tolist()
        limited = plant.force_limited(_FIRST, command, applied) if plant.clamps else None
        if plant.errors and 0 not in self.failures:
            err = plant.errors[0]
            self.failures[0] = (HOLD, err)
            self.running[0] = False
            if not isinstance(err, ChamberCollapseError):
                applied = command  # reset: no meaningful applied force
                limited = None if limited is None else np.zeros_like(limited)
        limit = self._force_limit
        for u in self._unit_range:  # an enumerate costs twice as much
            if not abs(applied[u]) <= limit:
                if 0 not in self.failures:
                    err = _applied_error(self.units[u], applied[u], self.k * self.L, limit)
                    self._stop(0, APPLIED, err)
                break
        return applied, limited

    # --- internals ---------------------------------------------------------------------------
    def _stop(self, sim, phase, error):
        if sim in self.failures:
            return
        self.failures[sim] = (phase, error)
        self.running[sim] = False
        self.plant.fail(sim, error)

    def row_kept(self, sim):
        """Whether the failed simulation ``sim`` has its row of the failing sample."""
        phase, _ = self.failures[sim]
        return phase == HOLD


def _groups(keys):
    """{key: ids} for a list of hashable keys, in first-seen order."""
    out = {}
    for i, k in enumerate(keys):
        out.setdefault(k, []).append(i)
    return {k: np.array(v, dtype=np.intp) for k, v in out.items()}


def _angle_error(unit, theta, tk, limit):
    return DivergenceError(
        f"unit '{unit}': hinge angle {theta:.3g} rad at t = {tk:.4f} s "
        f"exceeds {limit} rad (diverged)"
    )


def _raised_error(controller, unit, exc, tk):
    """The ControllerError of an ``update`` that raised ``exc`` at ``tk`` [s]."""
    return ControllerError(
        f"controller {type(controller).__name__} (unit '{unit}') raised "
        f"{type(exc).__name__}: {exc} at t = {tk:.4f} s"
    )


def _applied_error(unit, f, tk, limit):
    """The DivergenceError of a motor force ``f`` [N] applied beyond ``limit`` [N] at ``tk``."""
    return DivergenceError(
        f"unit '{unit}': applied motor force {f:.4g} N at t = {tk:.4f} s exceeds {limit:.3g} N "
        "(check the actuator's gear)"
    )


def _force_error(controller, unit, f, tk, limit):
    if not math.isfinite(f):
        return ControllerError(
            f"controller {type(controller).__name__} (unit '{unit}') returned {f} "
            f"at t = {tk:.4f} s, not a finite force"
        )
    return DivergenceError(
        f"unit '{unit}': command {f:.4g} N at t = {tk:.4f} s "
        f"exceeds {limit:.3g} N (controller diverged)"
    )


def _as_force(value, controller, unit, tk):
    """``value`` as a float force [N], or the ControllerError saying why it is none."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, np.ndarray) and value.shape == () and value.dtype.kind in "fiu":
        return float(value)
    shape = f" of shape {value.shape}" if isinstance(value, np.ndarray) else ""
    return ControllerError(
        f"controller {type(controller).__name__} (unit '{unit}') returned "
        f"{type(value).__name__}{shape} {value!r:.60} at t = {tk:.4f} s: "
        "update must return one force [N] (a float)"
    )
