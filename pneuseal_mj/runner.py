"""One call from settings to results: model, plant, controllers and references for a run.

``CONTROLLERS`` maps a CLI name to a controller class, built as ``cls(dt=dt, **options)`` where
``options`` are its keyword arguments (unknown keys are an error). Add a controller with
``register(name, cls)`` here; the CLI's ``--controller`` choices come from this table.
"""

import inspect

import controllers as ctl

from .errors import ParameterError
from .model import PneumaticModel
from .plants import MuJoCoPlant, NumpyPlant
from .simulation import Settings, simulate
from .trajectories import Cosine, from_spec

CONTROLLERS = {}  # name -> controller class


def controller_parameters(name):
    """Keyword options the named controller accepts."""
    return _accepted(_lookup(name))


def _lookup(name):
    if name not in CONTROLLERS:
        raise ParameterError(f"unknown controller {name!r}; choose from {sorted(CONTROLLERS)}")
    return CONTROLLERS[name]


def register(name, cls):
    CONTROLLERS[name] = cls


def _accepted(cls):
    return set(inspect.signature(cls).parameters) - {"dt"}


def _build(cls, dt, options):
    accepted = _accepted(cls)
    unknown = set(options) - accepted
    if unknown:
        raise ParameterError(f"{cls.__name__} takes no option(s) {sorted(unknown)}; it takes {sorted(accepted)}")
    try:
        return cls(dt=dt, **options)
    except ValueError as exc:
        raise ParameterError(f"{cls.__name__}: {exc}") from None


register("tde", ctl.TDE)
register("open-loop", ctl.OpenLoop)
register("tde-learning", ctl.TDELearning)
register("tde-lpf", ctl.TDELowPass)
register("eso", ctl.ESO)


def make_controller(name, dt, options=None):
    return _build(_lookup(name), dt, dict(options or {}))


def _with_model_defaults(unit, name, options):
    """The unit's recommended settings (from the model) that ``name`` takes, under ``options``."""
    known = set().union(*(_accepted(c) for c in CONTROLLERS.values()))
    unknown = sorted(set(unit.controller_defaults) - known)
    if unknown:
        raise ParameterError(f"unit '{unit.name}': the model recommends unknown controller "
                             f"setting(s) {unknown}; known: {sorted(known)}")
    accepted = controller_parameters(name)
    return {**{k: v for k, v in unit.controller_defaults.items() if k in accepted}, **options}


def _per_unit(value, n, what):
    """Broadcast one value to n units, or check a list has one entry per unit."""
    if isinstance(value, (list, tuple)):
        if len(value) != n:
            raise ParameterError(f"{what}: got {len(value)} entries for {n} pneumatic units")
        return list(value)
    return [value] * n


def run(model=None, controller="tde", controller_options=None, references=None, settings=None,
        logger=None, progress=None, plant="mujoco", initial_theta=None, initial_x=None):
    """Simulate a model under one controller per unit; returns ``SimulationResult``.

    ``model``: a path, a ``PneumaticModel`` or None (the bundled single-joint SEA).
    ``controller`` / ``controller_options``: a name from ``CONTROLLERS`` and its options, or
    lists with one entry per unit (decentralised control with per-joint settings). Settings a
    model recommends for a unit (``<text name="pneuseal:U:controller">``) fill in whatever
    ``controller_options`` leave out.
    ``references``: trajectories (objects or text specs such as ``"cosine:0.5:3.14159"``), one
    per unit or one for all; default ``Cosine()`` on every joint.
    ``plant``: "mujoco", or "numpy" for the independent reference (``reference_plant``: its own
    reading of the model's MJCF file and its own equations; independent single-joint units only).
    """
    settings = (settings or Settings()).validate()
    pmodel = model if isinstance(model, PneumaticModel) else PneumaticModel.load(model)
    n = len(pmodel.units)
    names = _per_unit(controller, n, "controller")
    options = _per_unit(controller_options or {}, n, "controller options")
    refs = _per_unit(references if references is not None else Cosine(), n, "references")
    refs = [from_spec(r) if isinstance(r, str) else r for r in refs]
    options = [_with_model_defaults(u, c, o) for u, c, o in zip(pmodel.units, names, options)]
    controllers = [make_controller(c, settings.control_period_s, o) for c, o in zip(names, options)]
    params = [u.params for u in pmodel.units]
    if plant == "mujoco":
        p = MuJoCoPlant(pmodel, settings.friction, settings.disturbance, initial_theta, initial_x)
    elif plant == "numpy":
        p = NumpyPlant.from_model(pmodel, friction=settings.friction, disturbance=settings.disturbance,
                                  initial_theta=initial_theta, initial_x=initial_x)
    else:
        raise ParameterError(f"unknown plant {plant!r} (mujoco, numpy)")
    return simulate(p, controllers, refs, params, settings, logger=logger, progress=progress,
                    metadata={"model": pmodel.source, "model_name": pmodel.name, "plant": plant})
