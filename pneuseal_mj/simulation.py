"""The sampled-data loop: sensors, controllers and zero-order hold around any plant.

At each sample t_k = k L the loop observes the plant (the response to the command held over
[t_{k-1}, t_k)), adds sensor noise, differentiates, asks each unit's controller for F(t_k), and
holds it over the next ``L / physics_dt`` integration steps. Row k of the result is the state at
t_k together with the command computed at t_k.
"""

import math
import time as _time
from dataclasses import asdict, dataclass, field

import numpy as np

from . import gas, memory
from .errors import (DivergenceError, MemoryBudgetError, ParameterError, SimulationError,
                     SimulationInterrupted)
from .sensors import (ACCELERATION_NOISE_RAD_S2, POSITION_NOISE_RAD, SENSOR_STARTUPS,
                      VELOCITY_ESTIMATES, DifferentiatingSensor)


@dataclass
class Settings:
    """Everything that defines a run besides the model and the controllers (SI units)."""

    duration_s: float = 10.0
    control_period_s: float = 1e-3
    friction: bool = True
    disturbance: bool = True
    noise: bool = False
    position_noise_rad: float = POSITION_NOISE_RAD
    acceleration_noise_rad_s2: float = ACCELERATION_NOISE_RAD_S2
    velocity_estimate: str = "backward"   # or "lag-compensated" (sensors.VELOCITY_ESTIMATES)
    sensor_startup: str = "difference"    # or "zero" (sensors.SENSOR_STARTUPS)
    seed: int = 0
    settle_time_s: float = 2.0
    max_abs_angle_rad: float = 50.0
    max_abs_force_n: float = 1e6
    chunk_samples: int = 250
    record_every: int = 1   # keep every Nth sample in the result; metrics still use every sample

    def validate(self):
        finite = lambda v: isinstance(v, (int, float)) and math.isfinite(v)  # noqa: E731
        if not (finite(self.control_period_s) and self.control_period_s > 0):
            raise ParameterError(f"control period must be a finite number > 0, got {self.control_period_s}")
        if not (finite(self.duration_s) and self.duration_s >= self.control_period_s):
            raise ParameterError(f"duration must be at least one control period "
                                 f"({self.control_period_s} s), got {self.duration_s}")
        for name in ("position_noise_rad", "acceleration_noise_rad_s2", "settle_time_s"):
            if not (finite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ParameterError(f"{name} must be a finite number >= 0, got {getattr(self, name)}")
        for name in ("max_abs_angle_rad", "max_abs_force_n"):
            if not getattr(self, name) > 0:  # inf allowed: no bound
                raise ParameterError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.friction not in (True, False, "viscous"):
            raise ParameterError(f"friction must be True, False or 'viscous', got {self.friction!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ParameterError(f"seed must be an integer >= 0, got {self.seed!r}")
        if self.velocity_estimate not in VELOCITY_ESTIMATES:
            raise ParameterError(f"velocity estimate must be one of {VELOCITY_ESTIMATES}, "
                                 f"got {self.velocity_estimate!r}")
        if self.sensor_startup not in SENSOR_STARTUPS:
            raise ParameterError(f"sensor start-up must be one of {SENSOR_STARTUPS}, got {self.sensor_startup!r}")
        for name in ("chunk_samples", "record_every"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise ParameterError(f"{name} must be an integer >= 1, got {v!r}")
        return self


# Per-unit series, each (n_samples, n_units). "force" is the force the motor applied to the
# piston [N] (after the model's ctrlrange/forcerange and gear); "command" is what the
# controller asked for [N]. The two differ only where the model limits its motor.
SERIES = ("theta", "theta_dot", "theta_ddot", "theta_ref", "theta_meas", "x", "x_dot", "force",
          "command", "p1", "p2", "k_x", "k_theta")
DERIVED = ("p1", "p2", "k_x", "k_theta")  # computed from x and theta when a chunk is stored

# A run's arrays must fit MEMORY_MARGIN times over, plus MEMORY_HEADROOM_BYTES for the
# interpreter, MuJoCo and Rerun: a stopped run copies its arrays once (SimulationResult.truncated)
# and save_npz adds the error series.
MEMORY_MARGIN = 2.0
MEMORY_HEADROOM_BYTES = 256 * 2**20


class RunningMetrics:
    """Tracking and effort metrics summed over every simulated sample at or after the settle
    time, whatever ``Settings.record_every`` keeps; and, over the whole run, the samples on
    which the model's actuator limits clamped the command (``limited``)."""

    def __init__(self, n_units, settle_time_s):
        self.settle_time_s = settle_time_s
        self.simulated = 0
        self.after_settle = 0
        self.sum_e2, self.max_e, self.sum_f2, self.max_f = (np.zeros(n_units) for _ in range(4))
        self.limited = np.zeros(n_units, dtype=np.int64)

    def add(self, t, error, force, limited):
        self.simulated += len(t)
        self.limited += limited.sum(axis=0)
        keep = t >= self.settle_time_s
        if keep.any():
            e, f = error[keep], force[keep]
            self.after_settle += int(keep.sum())
            self.sum_e2 += np.sum(e * e, axis=0)
            self.sum_f2 += np.sum(f * f, axis=0)
            self.max_e = np.maximum(self.max_e, np.max(np.abs(e), axis=0))
            self.max_f = np.maximum(self.max_f, np.max(np.abs(f), axis=0))

    def copy(self):
        other = RunningMetrics(len(self.limited), self.settle_time_s)
        other.__dict__.update({k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in vars(self).items()})
        return other

    def unit(self, i):
        n = self.after_settle
        value = lambda v: float(v) if n else None  # noqa: E731
        return {"samples_after_settle": n, "rms_error_rad": value(np.sqrt(self.sum_e2[i] / max(n, 1))),
                "max_abs_error_rad": value(self.max_e[i]),
                "rms_force_n": value(np.sqrt(self.sum_f2[i] / max(n, 1))), "max_abs_force_n": value(self.max_f[i])}


@dataclass
class SimulationResult:
    """Sampled results. ``t`` is (n,); every name in ``SERIES`` is (n, n_units).

    ``signals[i]`` maps the names of unit i's controller internals to (n,) arrays.
    ``status`` is "completed", "interrupted" (Ctrl-C) or the message of the error that stopped
    the run early; then the arrays hold only the samples before the stop. With
    ``settings["record_every"]`` N > 1 the arrays hold every Nth sample; ``running`` holds the
    metrics over every simulated sample.
    """

    unit_names: list
    t: np.ndarray
    series: dict
    signals: list
    settings: dict = field(default_factory=dict)
    status: str = "completed"
    controller_seconds: np.ndarray = None   # total update() time per unit [s]
    wall_time_s: float = 0.0
    xpos: np.ndarray = None                 # (n, nbody, 3) body positions, when recorded
    xquat: np.ndarray = None                # (n, nbody, 4) body quaternions (w x y z)
    signal_units: list = None               # per unit: signal name -> unit
    running: RunningMetrics = None          # metrics over every simulated sample

    def __getattr__(self, name):
        series = self.__dict__.get("series")
        if series is not None and name in series:
            return series[name]
        raise AttributeError(name)

    @property
    def n_samples(self):
        """Samples held in the arrays."""
        return len(self.t)

    @property
    def n_simulated(self):
        """Samples simulated (``n_samples`` times about ``record_every``)."""
        return self.running.simulated if self.running is not None else self.n_samples

    @property
    def error(self):
        return self.series["theta_ref"] - self.series["theta"]

    def truncated(self, n):
        """A copy holding only the first n samples."""
        cut = lambda a: None if a is None else a[:n].copy()  # noqa: E731
        return SimulationResult(
            self.unit_names, self.t[:n].copy(), {k: v[:n].copy() for k, v in self.series.items()},
            [{k: v[:n].copy() for k, v in s.items()} for s in self.signals], dict(self.settings),
            self.status, self.controller_seconds, self.wall_time_s, cut(self.xpos), cut(self.xquat),
            self.signal_units, None if self.running is None else self.running.copy())

    def metrics(self, settle_time_s=None):
        """Per-unit tracking and effort metrics over the samples at or after the settle time.

        At the run's own settle time they cover every simulated sample (``running``); at another
        settle time they are computed from the arrays, i.e. from the kept samples only.
        A run shorter than the settle time has no such samples: its error and force metrics are
        None (not NaN), and ``samples_after_settle`` is 0. ``force_limited_samples`` counts the
        samples (whole run) on which the model's actuator limits clamped the command.
        """
        settle = self.settings.get("settle_time_s", 2.0) if settle_time_s is None else settle_time_s
        run = self.running
        keep = self.t >= settle
        rms = lambda a: float(np.sqrt(np.mean(a**2))) if a.size else None  # noqa: E731
        peak = lambda a: float(np.max(np.abs(a))) if a.size else None  # noqa: E731
        out = []
        for i, name in enumerate(self.unit_names):
            if run is not None and settle == run.settle_time_s:
                m = run.unit(i)
            else:
                e, f = self.error[keep, i], self.series["force"][keep, i]
                m = {"samples_after_settle": int(keep.sum()), "rms_error_rad": rms(e),
                     "max_abs_error_rad": peak(e), "rms_force_n": rms(f), "max_abs_force_n": peak(f)}
            us = (float(self.controller_seconds[i]) / self.n_simulated * 1e6
                  if self.controller_seconds is not None and self.n_simulated else None)
            # key order as before (CSV columns of the studies and sweeps follow it)
            out.append({"unit": name, "samples_after_settle": m.pop("samples_after_settle"),
                        "settle_time_s": settle, **m, "controller_us_per_sample": us,
                        "force_limited_samples": None if run is None else int(run.limited[i])})
        return out


def _derived(pmodel_units, x, theta, out_p1, out_p2, out_kx, out_kt):
    for i, p in enumerate(pmodel_units):
        g, n = p.geometry(), p.polytropic_exponent
        out_p1[:, i], out_p2[:, i] = gas.pressures(x[:, i], theta[:, i], *g, n)
        out_kx[:, i] = gas.stiffness_x(x[:, i], theta[:, i], *g, n)
        out_kt[:, i] = gas.stiffness_theta(x[:, i], theta[:, i], *g, n)


def _count(n):
    return f"{n:,}" if n < 10**15 else f"{n:.3g}"


def check_memory(n_kept, n_units, n_signals, nbody):
    """Raise ``MemoryBudgetError`` now if a run holding ``n_kept`` samples cannot fit in memory."""
    row = 8 * (1 + len(SERIES) * n_units + n_signals + 7 * nbody)  # bytes per kept sample
    held = n_kept * row
    available = memory.available_bytes()
    if available is None or MEMORY_MARGIN * held + MEMORY_HEADROOM_BYTES <= available:
        return held
    hint = "shorten the run"
    room = (available - MEMORY_HEADROOM_BYTES) / (MEMORY_MARGIN * row)
    if room >= 1:
        hint += (f" or keep every Nth sample with N >= {_count(math.ceil(n_kept / math.floor(room)))} "
                 "(record_every, --record-every)")
    raise MemoryBudgetError(
        f"the run would hold {memory.format_bytes(held)} of results ({_count(n_kept)} samples of {row} B) "
        f"and needs {MEMORY_MARGIN:g}x that plus {memory.format_bytes(MEMORY_HEADROOM_BYTES)}, "
        f"but {memory.format_bytes(available)} of memory is available: {hint}")


class _Recorder:
    """Owns a run's arrays. The loop writes sample k into row k - start of one-chunk buffers;
    ``commit`` folds those rows into the running metrics and copies every ``every``-th sample
    (k = 0, N, 2N, ...) into the result's arrays."""

    def __init__(self, result, every, chunk, dt, unit_params):
        n_units = len(result.unit_names)
        self.result, self.every, self.dt, self.unit_params = result, every, dt, unit_params
        self.buf = {k: np.zeros((chunk, n_units)) for k in SERIES if k not in DERIVED}
        self.limited = np.zeros((chunk, n_units), dtype=bool)
        self.signals = [{name: np.zeros(chunk) for name in s} for s in result.signals]
        self.xpos = None if result.xpos is None else np.zeros((chunk, *result.xpos.shape[1:]))
        self.xquat = None if result.xquat is None else np.zeros((chunk, *result.xquat.shape[1:]))
        self.start = 0   # simulated sample held in buffer row 0
        self.kept = 0    # rows of the result filled
        self.bad = None  # (series, time [s]) of the first non-finite value stored, if any

    def commit(self, stop):
        """Store samples [start, stop); returns the range of result rows they filled."""
        m = stop - self.start
        r, b = self.result, self.buf
        if m <= 0:
            return self.kept, self.kept
        t = (self.start + np.arange(m)) * self.dt
        r.running.add(t, b["theta_ref"][:m] - b["theta"][:m], b["force"][:m], self.limited[:m])
        rows = np.arange((-self.start) % self.every, m, self.every)
        dst = slice(self.kept, self.kept + len(rows))
        for k, a in b.items():
            r.series[k][dst] = a[rows]
        for mine, theirs in zip(self.signals, r.signals):
            for name, a in mine.items():
                theirs[name][dst] = a[rows]
        if self.xpos is not None:
            r.xpos[dst], r.xquat[dst] = self.xpos[rows], self.xquat[rows]
        s = r.series
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            _derived(self.unit_params, s["x"][dst], s["theta"][dst], s["p1"][dst], s["p2"][dst],
                     s["k_x"][dst], s["k_theta"][dst])
        end = dst.stop
        # Last line of defence (the loop checks the command, the angle and the applied force):
        # no non-finite value is kept. Rows from the first bad one on are dropped.
        arrays = [(k, a) for k, a in s.items()] + [(k, a) for sig in r.signals for k, a in sig.items()]
        for k, a in arrays if end > dst.start else ():  # a chunk may keep no row (every > chunk)
            bad = ~np.isfinite(a[dst].reshape(end - dst.start, -1)).all(axis=1)
            if bad.any():
                row = dst.start + int(np.argmax(bad))
                if row < end:
                    end, self.bad = row, (k, float(r.t[row]))
        first, self.start, self.kept = self.kept, stop, end
        return first, self.kept


def check_periods(controllers, period_s):
    """ParameterError unless every controller was built for the loop's sample period [s].

    The loop-building code gives controllers ``Settings.control_period_s``; this catches a
    controller built by hand for another period (its gains and filters would be wrong).
    """
    for c in controllers:
        if abs(c.dt - period_s) > 1e-12:
            raise ParameterError(f"controller {type(c).__name__} has dt = {c.dt} s, loop period is {period_s} s")


def simulate(plant, controllers, references, unit_params, settings=None, logger=None,
             progress=None, metadata=None, initial_command=None):
    """Run the closed loop and return a ``SimulationResult``.

    ``controllers`` and ``references`` have one entry per unit of ``plant`` (decentralised:
    each controller sees only its own joint's sensors). ``unit_params`` (``UnitParams`` per
    unit) give the pressures and stiffnesses recorded alongside. ``logger``, if given, gets
    ``begin(result_info)``, ``chunk(result, start, stop)`` for every finished block of kept
    samples (result rows), and ``end(result)`` on every exit path. ``progress(k, n)`` is called
    once per chunk with simulated samples. ``metadata`` (a dict, e.g. the model's name and
    path) is merged into ``result.settings``.
    ``initial_command`` [N] (one per unit): the motor forces held before t_0, e.g. those of a
    static equilibrium the plant starts at; every controller starts from its own unit's
    (``Controller.start_from``). Default: zero, the plant at rest with no force.

    Before allocating, raises ``MemoryBudgetError`` if the arrays cannot fit in the memory
    available. On a collapse or divergence raises ``SimulationError`` (or a subclass), on
    Ctrl-C ``SimulationInterrupted`` (a ``KeyboardInterrupt``); either's ``result`` holds
    every sample computed before the stop.
    """
    settings = (settings or Settings()).validate()
    n_units = len(plant.unit_names)
    if len(controllers) != n_units or len(references) != n_units or len(unit_params) != n_units:
        raise ParameterError(
            f"need one controller, reference and parameter set per unit ({n_units}), got "
            f"{len(controllers)}, {len(references)}, {len(unit_params)}")
    L = settings.control_period_s
    ratio = L / plant.physics_dt
    nsub = int(round(ratio))
    if nsub < 1 or abs(ratio - nsub) > 1e-9 * ratio:
        raise ParameterError(f"control period {L} s is not a whole number of physics steps "
                             f"({plant.physics_dt} s)")
    check_periods(controllers, L)
    n = int(round(settings.duration_s / L))
    every = settings.record_every
    n_kept = -(-n // every)
    record_poses = bool(getattr(logger, "record_body_poses", False)) and hasattr(plant, "data")
    nbody = plant.model.nbody if record_poses else 0
    check_memory(n_kept, n_units, sum(len(c.signals) for c in controllers), nbody)

    t = np.arange(0, n, every) * L
    series = {k: np.zeros((n_kept, n_units)) for k in SERIES}
    signals = [{name: np.zeros(n_kept) for name in c.signals} for c in controllers]
    result = SimulationResult(
        list(plant.unit_names), t, series, signals,
        settings={**asdict(settings), "controllers": [dict(type=type(c).__name__, **c.settings()) for c in controllers],
                  "references": [r.settings() for r in references], **(metadata or {})},
        controller_seconds=np.zeros(n_units),
        xpos=np.zeros((n_kept, nbody, 3)) if record_poses else None,
        xquat=np.zeros((n_kept, nbody, 4)) if record_poses else None,
        signal_units=[dict(c.signal_units) for c in controllers],
        running=RunningMetrics(n_units, settings.settle_time_s))
    chunk = settings.chunk_samples
    rec = _Recorder(result, every, chunk, L, unit_params)

    if settings.noise:
        # one stream per sensor kind, drawn a chunk at a time: the first k samples' noise does
        # not depend on the duration (nor on the chunk size)
        rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(settings.seed).spawn(2)]
        sd = (settings.position_noise_rad, settings.acceleration_noise_rad_s2)
        draw_noise = lambda: [g.normal(0.0, s, (chunk, n_units)) for g, s in zip(rngs, sd)]  # noqa: E731
    else:
        zeros = np.zeros((chunk, n_units))
        draw_noise = lambda: (zeros, zeros)  # noqa: E731
    noise_pos, noise_acc = draw_noise()
    sensors = [DifferentiatingSensor(L, settings.velocity_estimate, settings.sensor_startup)
               for _ in range(n_units)]
    command = np.zeros(n_units)
    if initial_command is not None:
        command[:] = initial_command
    for c, f0 in zip(controllers, command):
        c.reset()
        if initial_command is not None:
            c.start_from(f0)
    plant.set_command(command)
    b = rec.buf
    theta_s, thd_s, thdd_s = b["theta"], b["theta_dot"], b["theta_ddot"]
    ref_s, meas_s, x_s, xd_s, f_s, cmd_s = (b[k] for k in ("theta_ref", "theta_meas", "x", "x_dot", "force", "command"))
    lim_s, sig_s, xpos_s, xquat_s = rec.limited, rec.signals, rec.xpos, rec.xquat
    ctl_time = result.controller_seconds
    max_angle, max_force = settings.max_abs_angle_rad, settings.max_abs_force_n
    # Plants report the force the model let through (plants.py); one that does not applies the command.
    reports_applied = hasattr(plant, "applied_force_n")
    perf = _time.perf_counter
    units = range(n_units)
    done = 0  # samples whose rows are complete
    base = 0  # sample held in row 0 of the recorder's buffers (rec.start)
    wall0 = perf()

    def flush(stop, report=True):
        first, last = rec.commit(stop)
        if logger is not None and last > first:
            logger.chunk(result, first, last)
        if report and rec.bad:
            raise DivergenceError(f"{rec.bad[0]} is not finite at t = {rec.bad[1]:.4f} s (diverged)")
        if report and progress is not None:
            progress(stop, n)

    if logger is not None:
        logger.begin(result)
    try:
        # Overflow and NaN in the controllers or the plant are caught by the checks below (and
        # in flush), and reported as a DivergenceError: numpy's warnings would only add noise.
        with plant, np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            wall0 = perf()  # after entering: excludes the one-off callback compilation
            for k in range(n):
                tk = k * L
                j = k - base
                obs = plant.observe()
                th, thdd = obs.theta, obs.theta_ddot
                for i in units:
                    y = sensors[i].measure(th[i] + noise_pos[j, i], thdd[i] + noise_acc[j, i])
                    ref = references[i].derivatives(tk)
                    c0 = perf()
                    f = controllers[i].update(tk, y, ref)
                    ctl_time[i] += perf() - c0
                    if not abs(f) <= max_force:  # also catches NaN
                        raise DivergenceError(
                            f"unit '{plant.unit_names[i]}': command {f:.4g} N at t = {tk:.4f} s "
                            f"exceeds {max_force:.3g} N (controller diverged)")
                    if not abs(th[i]) <= max_angle:  # also catches NaN
                        raise DivergenceError(
                            f"unit '{plant.unit_names[i]}': hinge angle {th[i]:.3g} rad at t = {tk:.4f} s "
                            f"exceeds {max_angle} rad (diverged)")
                    command[i] = f
                    ref_s[j, i] = ref[0]
                    meas_s[j, i] = y.position
                    sig = sig_s[i]
                    if sig:
                        for name, value in zip(controllers[i].signals, controllers[i].signal_values()):
                            sig[name][j] = value
                theta_s[j] = th
                thd_s[j] = obs.theta_dot
                thdd_s[j] = thdd
                x_s[j] = obs.x
                xd_s[j] = obs.x_dot
                if xpos_s is not None:
                    xpos_s[j] = plant.data.xpos
                    xquat_s[j] = plant.data.xquat
                plant.set_command(command)
                cmd_s[j] = command
                if reports_applied:
                    applied = plant.applied_force_n
                    for i in units:
                        if not abs(applied[i]) <= max_force:  # a model's gear can overflow it
                            raise DivergenceError(
                                f"unit '{plant.unit_names[i]}': applied motor force {applied[i]:.4g} N "
                                f"at t = {tk:.4f} s exceeds {max_force:.3g} N (check the actuator's gear)")
                    f_s[j] = applied
                    lim_s[j] = plant.force_limited
                else:
                    f_s[j] = command
                done = k + 1
                plant.advance(nsub)
                if done - base >= chunk:
                    flush(done)
                    base = done
                    noise_pos, noise_acc = draw_noise()
    except (SimulationError, KeyboardInterrupt) as exc:
        flush(done, report=False)
        result.wall_time_s = perf() - wall0
        partial = result.truncated(rec.kept)
        interrupted = isinstance(exc, KeyboardInterrupt)
        partial.status = "interrupted" if interrupted else str(exc)
        if logger is not None:
            logger.end(partial)
        if interrupted:
            raise SimulationInterrupted(partial) from None
        exc.result = partial
        raise
    except BaseException as exc:
        # A bug or a failing logger: still hand the logger what was computed, with the reason.
        try:
            rec.commit(done)
        except Exception:  # noqa: BLE001  the original error matters more
            pass
        partial = result.truncated(rec.kept)
        partial.status = f"{type(exc).__name__}: {exc}"
        if logger is not None:
            try:
                logger.end(partial)
            except Exception:  # noqa: BLE001  the original error matters more
                pass
        raise
    flush(done)
    result.wall_time_s = perf() - wall0
    if logger is not None:
        logger.end(result)
    return result
