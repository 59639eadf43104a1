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

from . import gas
from .errors import DivergenceError, ParameterError, SimulationError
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
        if self.chunk_samples < 1:
            raise ParameterError("chunk_samples must be >= 1")
        return self


# Per-unit series, each (n_samples, n_units).
SERIES = ("theta", "theta_dot", "theta_ddot", "theta_ref", "theta_meas", "x", "x_dot", "force",
          "p1", "p2", "k_x", "k_theta")


@dataclass
class SimulationResult:
    """Sampled results. ``t`` is (n,); every name in ``SERIES`` is (n, n_units).

    ``signals[i]`` maps the names of unit i's controller internals to (n,) arrays.
    ``status`` is "completed" or the message of the error that stopped the run early; then the
    arrays hold only the samples before the stop.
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

    def __getattr__(self, name):
        series = self.__dict__.get("series")
        if series is not None and name in series:
            return series[name]
        raise AttributeError(name)

    @property
    def n_samples(self):
        return len(self.t)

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
            self.signal_units)

    def metrics(self, settle_time_s=None):
        """Per-unit tracking and effort metrics over the samples at or after the settle time.

        A run shorter than the settle time has no such samples: its error and force metrics are
        None (not NaN), and ``samples_after_settle`` is 0.
        """
        settle = self.settings.get("settle_time_s", 2.0) if settle_time_s is None else settle_time_s
        keep = self.t >= settle
        rms = lambda a: float(np.sqrt(np.mean(a**2))) if a.size else None  # noqa: E731
        peak = lambda a: float(np.max(np.abs(a))) if a.size else None  # noqa: E731
        out = []
        for i, name in enumerate(self.unit_names):
            e, f = self.error[keep, i], self.series["force"][keep, i]
            us = (float(self.controller_seconds[i]) / self.n_samples * 1e6
                  if self.controller_seconds is not None and self.n_samples else None)
            out.append({"unit": name, "samples_after_settle": int(keep.sum()), "settle_time_s": settle,
                        "rms_error_rad": rms(e), "max_abs_error_rad": peak(e),
                        "rms_force_n": rms(f), "max_abs_force_n": peak(f),
                        "controller_us_per_sample": us})
        return out


def _derived(pmodel_units, x, theta, out_p1, out_p2, out_kx, out_kt):
    for i, p in enumerate(pmodel_units):
        g, n = p.geometry(), p.polytropic_exponent
        out_p1[:, i], out_p2[:, i] = gas.pressures(x[:, i], theta[:, i], *g, n)
        out_kx[:, i] = gas.stiffness_x(x[:, i], theta[:, i], *g, n)
        out_kt[:, i] = gas.stiffness_theta(x[:, i], theta[:, i], *g, n)


def simulate(plant, controllers, references, unit_params, settings=None, logger=None,
             progress=None, metadata=None, initial_command=None):
    """Run the closed loop and return a ``SimulationResult``.

    ``controllers`` and ``references`` have one entry per unit of ``plant`` (decentralised:
    each controller sees only its own joint's sensors). ``unit_params`` (``UnitParams`` per
    unit) give the pressures and stiffnesses recorded alongside. ``logger``, if given, gets
    ``begin(result_info)``, ``chunk(result, start, stop)`` for every finished block of samples,
    and ``end(result)`` on every exit path. ``progress(k, n)`` is called once per chunk.
    ``metadata`` (a dict, e.g. the model's name and path) is merged into ``result.settings``.
    ``initial_command`` [N] (one per unit): the motor forces held before t_0, e.g. those of a
    static equilibrium the plant starts at; every controller starts from its own unit's
    (``Controller.start_from``). Default: zero, the plant at rest with no force.

    On a collapse, divergence or Ctrl-C, raises ``SimulationError`` (or a subclass) whose
    ``result`` holds every sample computed before the stop.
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
    for c in controllers:
        if abs(c.dt - L) > 1e-12:
            raise ParameterError(f"controller {type(c).__name__} has dt = {c.dt} s, loop period is {L} s")
    n = int(round(settings.duration_s / L))

    t = np.arange(n) * L
    series = {k: np.zeros((n, n_units)) for k in SERIES}
    signals = [{name: np.zeros(n) for name in c.signals} for c in controllers]
    record_poses = bool(getattr(logger, "record_body_poses", False)) and hasattr(plant, "data")
    nbody = plant.model.nbody if record_poses else 0
    result = SimulationResult(
        list(plant.unit_names), t, series, signals,
        settings={**asdict(settings), "controllers": [dict(type=type(c).__name__, **c.settings()) for c in controllers],
                  "references": [r.settings() for r in references], **(metadata or {})},
        controller_seconds=np.zeros(n_units),
        xpos=np.zeros((n, nbody, 3)) if record_poses else None,
        xquat=np.zeros((n, nbody, 4)) if record_poses else None,
        signal_units=[dict(c.signal_units) for c in controllers])

    if settings.noise:
        # one stream per sensor kind: the first k samples' noise does not depend on the duration
        pos_rng, acc_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(settings.seed).spawn(2))
        noise_pos = pos_rng.normal(0.0, settings.position_noise_rad, (n, n_units))
        noise_acc = acc_rng.normal(0.0, settings.acceleration_noise_rad_s2, (n, n_units))
    else:
        noise_pos = noise_acc = np.zeros((n, n_units))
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
    theta_s, thd_s, thdd_s = series["theta"], series["theta_dot"], series["theta_ddot"]
    ref_s, meas_s, x_s, xd_s, f_s = (series[k] for k in ("theta_ref", "theta_meas", "x", "x_dot", "force"))
    ctl_time = result.controller_seconds
    max_angle, max_force = settings.max_abs_angle_rad, settings.max_abs_force_n
    perf = _time.perf_counter
    units = range(n_units)
    done = 0  # samples whose rows are complete
    flushed = 0
    wall0 = perf()

    def flush(stop):
        nonlocal flushed
        if stop > flushed:
            sl = slice(flushed, stop)
            _derived(unit_params, x_s[sl], theta_s[sl], series["p1"][sl], series["p2"][sl],
                     series["k_x"][sl], series["k_theta"][sl])
            if logger is not None:
                logger.chunk(result, flushed, stop)
            flushed = stop
        if progress is not None:
            progress(stop, n)

    if logger is not None:
        logger.begin(result)
    try:
        with plant:
            wall0 = perf()  # after entering: excludes the one-off callback compilation
            for k in range(n):
                tk = t[k]
                obs = plant.observe()
                th, thdd = obs.theta, obs.theta_ddot
                for i in units:
                    y = sensors[i].measure(th[i] + noise_pos[k, i], thdd[i] + noise_acc[k, i])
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
                    ref_s[k, i] = ref[0]
                    meas_s[k, i] = y.position
                    sig = signals[i]
                    if sig:
                        for name, value in zip(controllers[i].signals, controllers[i].signal_values()):
                            sig[name][k] = value
                theta_s[k] = th
                thd_s[k] = obs.theta_dot
                thdd_s[k] = thdd
                x_s[k] = obs.x
                xd_s[k] = obs.x_dot
                f_s[k] = command
                if record_poses:
                    result.xpos[k] = plant.data.xpos
                    result.xquat[k] = plant.data.xquat
                done = k + 1
                plant.set_command(command)
                plant.advance(nsub)
                if done - flushed >= settings.chunk_samples:
                    flush(done)
    except (SimulationError, KeyboardInterrupt) as exc:
        flush(done)
        result.wall_time_s = perf() - wall0
        partial = result.truncated(done)
        message = "interrupted" if isinstance(exc, KeyboardInterrupt) else str(exc)
        partial.status = message
        if logger is not None:
            logger.end(partial)
        if isinstance(exc, KeyboardInterrupt):
            raise SimulationError(message, partial) from None
        exc.result = partial
        raise
    except BaseException as exc:
        # A bug or a failing logger: still hand the logger what was computed, with the reason.
        partial = result.truncated(done)
        partial.status = f"{type(exc).__name__}: {exc}"
        if logger is not None:
            try:
                _derived(unit_params, partial.x, partial.theta, partial.p1, partial.p2,
                         partial.k_x, partial.k_theta)
                logger.end(partial)
            except Exception:  # noqa: BLE001  the original error matters more
                pass
        raise
    flush(done)
    result.wall_time_s = perf() - wall0
    if logger is not None:
        logger.end(result)
    return result
