"""One call from settings to results: model, plant, controllers and references for a run.

``CONTROLLERS`` maps a CLI name to a controller class, built as ``cls(dt=dt, **options)`` where
``dt`` is the loop's sample period (``Settings.control_period_s``: the only source of it) and
``options`` are its keyword arguments (unknown keys are an error). Add a controller with
``register(name, cls)`` here; the CLI's ``--controller`` choices and its controller options,
with their kinds, defaults and help, come from this table (``controllers.tunables``).
"""

import controllers as ctl
from controllers.tunables import tunables

from . import equilibrium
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
    """Add a controller: every constructor argument but ``dt`` annotated with its kind and defaulted."""
    incomplete = [t.name for t in tunables(cls).values() if t.kind is None]
    if incomplete:
        raise TypeError(f"{cls.__name__}: annotate the kind of {incomplete} (controllers.tunables)")
    CONTROLLERS[name] = cls


def _accepted(cls):
    return set(tunables(cls))


def default(name, option):
    """The default of a registered controller's option, from its constructor's signature."""
    return tunables(_lookup(name))[option].default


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


with_model_defaults = _with_model_defaults   # public: fit.py builds the loops a run would


def per_item(value, n, what, items="pneumatic units"):
    """Broadcast one value to n items (units, simulations), or check a list has one entry each."""
    if isinstance(value, (list, tuple)):
        if len(value) != n:
            raise ParameterError(f"{what}: got {len(value)} entries for {n} {items}")
        return list(value)
    return [value] * n


def build_loop(pmodel, controller=None, controller_options=None, references=None, settings=None):
    """(controllers, references) of a run, one per unit, as ``run`` builds them."""
    settings = settings or Settings()
    n = len(pmodel.units)
    names = per_item(controller, n, "controller")
    options = per_item(controller_options or {}, n, "controller options")
    refs = per_item(references if references is not None else Cosine(), n, "references")
    refs = [from_spec(r) if isinstance(r, str) else r for r in refs]
    # no controller named: the one each unit's model text recommends, else TDE
    names = [c if c is not None else (u.controller_name or "tde") for u, c in zip(pmodel.units, names)]
    options = [_with_model_defaults(u, c, o) for u, c, o in zip(pmodel.units, names, options)]
    controllers = [make_controller(c, settings.control_period_s, o) for c, o in zip(names, options)]
    return controllers, refs


def run(model=None, controller=None, controller_options=None, references=None, settings=None,
        logger=None, progress=None, plant="mujoco", initial_theta=None, initial_x=None,
        initial="rest", overrides=None):
    """Simulate a model under one controller per unit; returns ``SimulationResult``.

    ``model``: a path, a ``PneumaticModel`` or None (the bundled single-joint SEA).
    ``controller`` / ``controller_options``: a name from ``CONTROLLERS`` and its options, or
    lists with one entry per unit (decentralised control with per-joint settings). None (or a
    None entry): the controller the model recommends for that unit (``controller=`` in its
    controller text), else "tde". Settings a
    model recommends for a unit (``<text name="pneuseal:U:controller">``) fill in whatever
    ``controller_options`` leave out.
    ``references``: trajectories (objects or text specs such as ``"cosine:0.5:3.14159"``), one
    per unit or one for all; default ``Cosine()`` on every joint.
    ``plant``: "mujoco", or "numpy" for the independent reference (``reference_plant``: its own
    reading of the model's MJCF file and its own equations; independent single-joint units only).
    ``initial``: "rest" (default, the paper's study: hinges at ``initial_theta`` or 0, pistons at
    ``initial_x`` or 0, no force) or "equilibrium": every unit at the static equilibrium of its
    reference's initial angle (``equilibrium.solve``: hinge angle, piston position, the other
    joints as their actuators hold them, and the motor force, which every controller starts
    from, so the first held command is that force: no start-up kick).
    ``overrides``: ``{"UNIT.FIELD": value}`` written into a copy of the model first
    (``batch.apply_overrides``), so any batch simulation can be rerun alone.
    """
    settings = (settings or Settings()).validate()
    pmodel = model if isinstance(model, PneumaticModel) else PneumaticModel.load(model)
    if overrides:
        if plant != "mujoco":
            raise ParameterError("parameter overrides apply to the MuJoCo plant; the reference plant "
                                 "reads the model file on its own")
        from .batch import apply_overrides
        pmodel = apply_overrides(pmodel, overrides)
    controllers, refs = build_loop(pmodel, controller, controller_options, references, settings)
    params = [u.params for u in pmodel.units]
    qpos = command = None
    if initial == "equilibrium":
        if initial_theta is not None or initial_x is not None:
            raise ParameterError("initial='equilibrium' solves the initial angles and piston "
                                 "positions; do not give initial_theta or initial_x")
        eq = equilibrium.solve(pmodel, [r.derivatives(0.0)[0] for r in refs])
        qpos, command, initial_theta, initial_x = eq.qpos, eq.force, eq.theta, eq.x
    elif initial != "rest":
        raise ParameterError(f"unknown initial state {initial!r} (rest, equilibrium)")
    if plant == "mujoco":
        p = MuJoCoPlant(pmodel, settings.friction, settings.disturbance, initial_theta, initial_x, qpos)
    elif plant == "numpy":
        p = NumpyPlant.from_model(pmodel, friction=settings.friction, disturbance=settings.disturbance,
                                  initial_theta=initial_theta, initial_x=initial_x)
    else:
        raise ParameterError(f"unknown plant {plant!r} (mujoco, numpy)")
    return simulate(p, controllers, refs, params, settings, logger=logger, progress=progress,
                    metadata={"model": pmodel.source, "model_name": pmodel.name, "plant": plant,
                              "initial": initial,
                              **({"overrides": dict(overrides)} if overrides else {})},
                    initial_command=command)
