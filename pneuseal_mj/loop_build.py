"""The controllers and references of a run, one per unit, built as every loop builds them.

``build_loop`` is the one place a controller spec (``registry``), its options and the settings
a model recommends for a unit (``<text name="pneuseal:U:controller">``) become controller
objects; ``runner.run``, ``batch.run_batch``, ``envs.ControllerPolicy`` and the sweeps call it.
"""

from .controllers.tunables import tunables
from .errors import ParameterError
from .registry import CONTROLLERS, make_controller, resolve
from .simulation import Settings
from .trajectories import Cosine, from_spec

DEFAULT_CONTROLLER = "tde"


def per_item(value, n, what, items="pneumatic units"):
    """Broadcast one value to n items (units, simulations), or check a list has one entry each."""
    if isinstance(value, (list, tuple)):
        if len(value) != n:
            raise ParameterError(f"{what}: got {len(value)} entries for {n} {items}")
        return list(value)
    return [value] * n


def recommended_controller(unit):
    """The controller the model recommends for ``unit`` (its text's ``controller=``), else TDE."""
    return getattr(unit, "controller_name", None) or DEFAULT_CONTROLLER


def with_model_defaults(unit, spec, options):
    """The unit's recommended settings (from the model) that ``spec``'s controller takes, under
    ``options`` (which win; a beta_bar given replaces a recommended ``beta_bar_schedule``)."""
    known = set().union(*(_accepted(name) for name in CONTROLLERS))
    accepted = _accepted(spec)
    unknown = sorted(set(unit.controller_defaults) - known - accepted)
    if unknown:
        raise ParameterError(
            f"unit '{unit.name}': the model recommends unknown controller "
            f"setting(s) {unknown}; known: {sorted(known | accepted)}"
        )
    recommended = {k: v for k, v in unit.controller_defaults.items() if k in accepted}
    if "beta_bar" in options and "beta_bar_schedule" not in options:
        recommended.pop("beta_bar_schedule", None)  # a constant gain given replaces the table
    return {**recommended, **options}


def _accepted(spec):
    return set(tunables(resolve(spec).cls))


def build_loop(pmodel, controller=None, controller_options=None, references=None, settings=None):
    """(controllers, references) of a run, one per unit.

    ``controller``: a spec (``registry``) for every unit, one per unit, or None: each unit's
    recommended controller (``recommended_controller``). Each built controller carries the
    record of its spec (``registry.controller_record``) for the saved results.
    """
    settings = settings or Settings()
    n = len(pmodel.units)
    names = per_item(controller, n, "controller")
    names = [
        recommended_controller(u) if c is None else c
        for u, c in zip(pmodel.units, names, strict=False)
    ]
    options = per_item(controller_options or {}, n, "controller options")
    refs = per_item(references if references is not None else Cosine(), n, "references")
    refs = [from_spec(r) if isinstance(r, str) else r for r in refs]
    options = [
        with_model_defaults(u, c, o) for u, c, o in zip(pmodel.units, names, options, strict=False)
    ]
    controllers = [
        make_controller(c, settings.control_period_s, o)
        for c, o in zip(names, options, strict=False)
    ]
    return controllers, refs
