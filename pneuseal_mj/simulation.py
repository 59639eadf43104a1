"""The sampled-data loop: sensors, controllers and zero-order hold around any plant.

At each sample t_k = k L the loop observes the plant (the response to the command held over
[t_{k-1}, t_k)), adds sensor noise, differentiates, asks each unit's controller for F(t_k), and
holds it over the next ``L / physics_dt`` integration steps. Row k of the result is the state at
t_k together with the command computed at t_k.
"""

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .errors import ParameterError

# The result and its record live in their own modules; their names stay importable from here.
from .recorder import (  # noqa: F401
    MEMORY_HEADROOM_BYTES,
    MEMORY_MARGIN,
    Recorder,
    check_memory,
    fit_signals,
)
from .results import DERIVED, SERIES, SimulationResult  # noqa: F401
from .sampling import Loop, SinglePlant, check_periods  # noqa: F401
from .sensors import (
    ACCELERATION_NOISE_RAD_S2,
    POSITION_NOISE_RAD,
    SENSOR_STARTUPS,
    VELOCITY_ESTIMATES,
)


@dataclass
class Settings:
    """Everything that defines a run besides the model and the controllers (SI units).

    Two kinds of setting live here, in this order:

    - the simulated system: how long and how often it is sampled (``duration_s``,
      ``control_period_s``), the plant's uncertainties (``friction``: True for the model's
      viscous and Coulomb friction, "viscous" for its viscous part only, False for none;
      ``disturbance``) and the sensors (``noise`` and its standard deviations and ``seed``,
      ``velocity_estimate``, ``sensor_startup``);
    - the run's bookkeeping, which never changes a sample: the metrics window
      (``settle_time_s``), the safety limits that stop a diverged run (``max_abs_angle_rad``,
      ``max_abs_force_n``), the chunk of samples handled at a time (``chunk_samples``) and the
      samples kept (``record_every``).

    They stay one flat set of keywords on purpose: a run is described by one name per setting
    everywhere a user meets it -- ``Settings(duration_s=2, settle_time_s=1)``, the
    ``pneuseal simulate`` options, a sweep's ``[base]``/``[grid]`` keys, an environment's
    arguments and the flat ``settings`` dict saved with every result -- and each of those
    mixes both kinds. Splitting the class would give every caller two objects to build and
    every saved result a nested schema, for a distinction the list above already makes.
    """

    # the simulated system
    duration_s: float = 10.0
    control_period_s: float = 1e-3
    friction: bool | Literal["viscous"] = True
    disturbance: bool = True
    noise: bool = False
    position_noise_rad: float = POSITION_NOISE_RAD
    acceleration_noise_rad_s2: float = ACCELERATION_NOISE_RAD_S2
    velocity_estimate: str = "backward"  # or "lag-compensated" (sensors.VELOCITY_ESTIMATES)
    sensor_startup: str = "difference"  # or "zero" (sensors.SENSOR_STARTUPS)
    seed: int = 0
    # the run's bookkeeping
    settle_time_s: float = 2.0
    max_abs_angle_rad: float = 50.0
    max_abs_force_n: float = 1e6
    chunk_samples: int = 250
    record_every: int = 1  # keep every Nth sample in the result; metrics still use every sample

    def validate(self):
        finite = lambda v: isinstance(v, (int, float)) and math.isfinite(v)  # noqa: E731
        if not (finite(self.control_period_s) and self.control_period_s > 0):
            raise ParameterError(
                f"control period must be a finite number > 0, got {self.control_period_s}"
            )
        if not (finite(self.duration_s) and self.duration_s >= self.control_period_s):
            raise ParameterError(
                f"duration must be at least one control period "
                f"({self.control_period_s} s), got {self.duration_s}"
            )
        for name in ("position_noise_rad", "acceleration_noise_rad_s2", "settle_time_s"):
            if not (finite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ParameterError(
                    f"{name} must be a finite number >= 0, got {getattr(self, name)}"
                )
        for name in ("max_abs_angle_rad", "max_abs_force_n"):
            if not getattr(self, name) > 0:  # inf allowed: no bound
                raise ParameterError(f"{name} must be > 0, got {getattr(self, name)}")
        # by type, not equality: 1 == True and 0.0 == False, which are not friction modes
        if not (
            isinstance(self.friction, bool)
            or isinstance(self.friction, str)
            and self.friction == "viscous"
        ):
            raise ParameterError(
                f"friction must be True, False or 'viscous', got {self.friction!r}"
            )
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ParameterError(f"seed must be an integer >= 0, got {self.seed!r}")
        if self.velocity_estimate not in VELOCITY_ESTIMATES:
            raise ParameterError(
                f"velocity estimate must be one of {VELOCITY_ESTIMATES}, "
                f"got {self.velocity_estimate!r}"
            )
        if self.sensor_startup not in SENSOR_STARTUPS:
            raise ParameterError(
                f"sensor start-up must be one of {SENSOR_STARTUPS}, got {self.sensor_startup!r}"
            )
        for name in ("chunk_samples", "record_every"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise ParameterError(f"{name} must be an integer >= 1, got {v!r}")
        return self


def simulate(
    plant,
    controllers,
    references,
    unit_params,
    settings=None,
    logger=None,
    progress=None,
    metadata=None,
    initial_command=None,
    on_sample=None,
):
    """Run the closed loop and return a ``SimulationResult``.

    ``controllers`` and ``references`` have one entry per unit of ``plant`` (decentralised:
    each controller sees only its own joint's sensors). ``unit_params`` (``UnitParams`` per
    unit) give the pressures and stiffnesses recorded alongside. ``logger``, if given, gets
    ``begin(result_info)``, ``chunk(result, start, stop)`` for every finished block of kept
    samples (result rows), and ``end(result)`` on every exit path. ``progress(k, n)`` is called
    once per chunk with simulated samples. ``metadata`` (a dict, e.g. the model's name and
    path) is merged into ``result.settings``. ``on_sample(k, plant)``, if given, is called
    after each sample's hold (an interactive viewer's pacing and drawing).
    ``initial_command`` [N] (one per unit): the motor forces held before t_0, e.g. those of a
    static equilibrium the plant starts at; every controller starts from its own unit's
    (``Controller.start_from``). Default: zero, the plant at rest with no force.
    ``on_sample(k, plant)``, if given, is called after sample k's physics steps (the plant at
    t_{k+1}); an exception it raises ends the run as any other would.

    The sample's rules are ``sampling.Loop``'s, shared with the batch and the environments.
    Before allocating, raises ``MemoryBudgetError`` if the arrays cannot fit in the memory
    available. On a collapse, a divergence or a failing controller raises ``SimulationError``
    (or a subclass: ``ChamberCollapseError``, ``DivergenceError``, ``ControllerError``), on
    Ctrl-C ``SimulationInterrupted`` (a ``KeyboardInterrupt``); either's ``result`` holds
    every sample computed before the stop.
    """
    settings = (settings or Settings()).validate()
    n_units = len(plant.unit_names)
    if len(controllers) != n_units or len(references) != n_units or len(unit_params) != n_units:
        raise ParameterError(
            f"need one controller, reference and parameter set per unit ({n_units}), got "
            f"{len(controllers)}, {len(references)}, {len(unit_params)}"
        )
    single = SinglePlant(plant)
    loop = Loop(
        single,
        [list(controllers)],
        [list(references)],
        [settings],
        None if initial_command is None else [np.asarray(initial_command, dtype=float)],
    )
    n = int(round(settings.duration_s / settings.control_period_s))
    rec = Recorder(
        plant, controllers, references, unit_params, settings, n, logger, progress, metadata
    )
    chunk = settings.chunk_samples
    plant.set_command(loop.decided)
    lim_s, xpos_s, xquat_s = rec.limited, rec.xpos, rec.xquat
    failures = loop.failures
    # the sample's three phases on floats, and the recorder's flat rows (recorder.ROW)
    measure, hold = loop.measure_one, loop.hold_one  # measure_one also decides
    command, ys, refs = loop.decided, loop.measurements, loop.ref_values
    units = range(n_units)
    record = rec.values.extend
    signals = [
        (c, out.extend, len(sig))
        for c, out, sig in zip(controllers, rec.signal_rows, rec.signals, strict=True)
        if sig
    ]
    base = 0  # sample held in row 0 of the recorder's buffers (rec.start)

    # The recorder keeps every computed sample on each way out (Recorder.__exit__).
    # Overflow and NaN in the controllers or the plant are caught by the loop's checks (and in
    # the recorder's flush), and reported as errors: numpy's warnings would only add noise.
    with rec, plant, np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        try:
            rec.start_clock()
            for k in range(n):
                state = measure(k)
                if failures:
                    raise failures[0][1]
                if xpos_s is not None:
                    xpos_s[k - base] = plant.data.xpos
                    xquat_s[k - base] = plant.data.xquat
                applied, limited = hold(command)
                if failures and not loop.row_kept(0):
                    raise failures[0][1]
                record(state)
                for u in units:
                    record((refs[u][0][0], ys[u][0], command[u], applied[u]))
                for c, add, width in signals:
                    values = c.signal_values()
                    if type(values) is tuple and len(values) == width:  # the built-ins' form
                        add(map(float, values))  # floats now: a mutable value is read once
                    else:
                        values = [*map(float, values)]
                        add(values if len(values) == width else fit_signals(values, width))
                if limited is not None:
                    lim_s[k - base] = limited[0]
                rec.done = done = k + 1
                if failures:
                    raise failures[0][1]
                if on_sample is not None:
                    on_sample(k, plant)
                if done - base >= chunk:
                    rec.flush(done)
                    base = done
        finally:
            rec.result.controller_seconds = loop.controller_seconds
    return rec.finish()
