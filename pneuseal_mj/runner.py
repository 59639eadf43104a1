"""One call from settings to results: model, plant, controllers and references for a run.

Controllers are named by a spec (``registry``: a registered name such as ``tde``, an
entry-point name, ``PATH.py:CLASS`` or ``MODULE:CLASS``) and built as ``cls(dt=dt, **options)``
where ``dt`` is the loop's sample period (``Settings.control_period_s``: the only source of it)
and ``options`` are its tunables (unknown keys are an error). ``register(name, cls)`` adds a
name; the CLI's ``pneuseal controllers`` lists them with their tunables.
"""

from . import equilibrium
from .errors import ParameterError
from .loop_build import build_loop, per_item, recommended_controller, with_model_defaults  # noqa: F401
from .model import PneumaticModel
from .overrides import apply_overrides
from .plants import MuJoCoPlant, NumpyPlant

# The controller table and spec resolution live in ``registry``; their names stay importable here.
from .registry import (  # noqa: F401
    CONTROLLERS,
    controller_parameters,
    default,
    make_controller,
    register,
    resolve,
)
from .simulation import Settings, simulate


def run(
    model=None,
    controller=None,
    controller_options=None,
    references=None,
    settings=None,
    logger=None,
    progress=None,
    plant="mujoco",
    initial_theta=None,
    initial_x=None,
    initial="rest",
    overrides=None,
    on_sample=None,
):
    """Simulate a model under one controller per unit; returns ``SimulationResult``.

    ``model``: a path, a ``PneumaticModel`` or None (the bundled single-joint SEA).
    ``controller`` / ``controller_options``: a controller spec (``registry``) and its options,
    or lists with one entry per unit (decentralised control with per-joint settings); None
    runs each unit's recommended controller (the model's ``controller=``, else TDE). Settings a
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
    (``overrides.apply_overrides``), so any batch simulation can be rerun alone.
    ``on_sample``: ``simulate``'s per-sample hook (video frames, the live viewer).
    """
    settings = (settings or Settings()).validate()
    pmodel = model if isinstance(model, PneumaticModel) else PneumaticModel.load(model)
    if overrides:
        if plant != "mujoco":
            raise ParameterError(
                "parameter overrides apply to the MuJoCo plant; the reference plant "
                "reads the model file on its own"
            )
        pmodel = apply_overrides(pmodel, overrides)
    controllers, refs = build_loop(pmodel, controller, controller_options, references, settings)
    params = [u.params for u in pmodel.units]
    qpos = command = None
    if initial == "equilibrium":
        if initial_theta is not None or initial_x is not None:
            raise ParameterError(
                "initial='equilibrium' solves the initial angles and piston "
                "positions; do not give initial_theta or initial_x"
            )
        eq = equilibrium.solve(pmodel, [r.derivatives(0.0)[0] for r in refs])
        qpos, command, initial_theta, initial_x = eq.qpos, eq.force, eq.theta, eq.x
    elif initial != "rest":
        raise ParameterError(f"unknown initial state {initial!r} (rest, equilibrium)")
    if plant == "mujoco":
        p = MuJoCoPlant(
            pmodel, settings.friction, settings.disturbance, initial_theta, initial_x, qpos
        )
    elif plant == "numpy":
        p = NumpyPlant.from_model(
            pmodel,
            friction=settings.friction,
            disturbance=settings.disturbance,
            initial_theta=initial_theta,
            initial_x=initial_x,
        )
    else:
        raise ParameterError(f"unknown plant {plant!r} (mujoco, numpy)")
    return simulate(
        p,
        controllers,
        refs,
        params,
        settings,
        logger=logger,
        progress=progress,
        metadata={
            "model": pmodel.source,
            "model_name": pmodel.name,
            "plant": plant,
            "initial": initial,
            **({"overrides": dict(overrides)} if overrides else {}),
        },
        initial_command=command,
        on_sample=on_sample,
    )
