"""Random perturbations of a model's parameters, from a spec shaped like a sweep's ``[perturb]``.

A spec maps a parameter name ``"UNIT.FIELD"`` (``FIELD`` a ``UnitParams`` field, e.g.
``"sea.air_mass_front_kg"``) to ``{relative = r, distribution = "uniform" | "normal"}``:

    uniform: value = nominal * (1 + r * u),  u ~ U(-1, 1)    (+-r, e.g. r = 0.1 is +-10 %)
    normal:  value = nominal * (1 + r * z),  z ~ N(0, 1)     (sigma = r nominal)

``distribution`` defaults to "uniform". ``draw`` takes one number from the generator per listed
parameter, in the spec's order, so the same spec, nominal values and generator state give the
same values wherever they are drawn (a Monte Carlo sweep, a domain-randomised environment).
Values are absolute and SI, ready for ``UNIT.FIELD = value`` overrides.
"""

import math
from dataclasses import dataclass, fields

from .errors import ModelError, ParameterError
from .params import UnitParams

DISTRIBUTIONS = ("uniform", "normal")
# Numeric UnitParams fields (the joint names are text, not perturbable).
UNIT_FIELDS = tuple(f.name for f in fields(UnitParams) if f.type is float)


@dataclass(frozen=True)
class Perturbation:
    """One perturbed parameter: ``name`` is "UNIT.FIELD"; ``relative`` >= 0 (a fraction)."""

    name: str
    relative: float
    distribution: str = "uniform"

    @property
    def unit(self):
        return self.name.split(".", 1)[0]

    @property
    def field(self):
        return self.name.split(".", 1)[1]


def parse_spec(spec):
    """A tuple of ``Perturbation`` from ``{"UNIT.FIELD": {"relative": r, "distribution": d}}``.

    Keys other than parameter names (a sweep's ``samples`` and ``seed``) are not accepted here:
    the caller takes them out first. Raises ``ParameterError`` naming the offending entry.
    """
    if not isinstance(spec, dict):
        raise ParameterError(f"perturbation spec must be a mapping of 'UNIT.FIELD' to "
                             f"{{relative = ..., distribution = ...}}, got {type(spec).__name__}")
    out = []
    for name, entry in spec.items():
        unit, dot, field = str(name).partition(".")
        if not (dot and unit and field):
            raise ParameterError(f"perturbation {name!r}: parameter names are 'UNIT.FIELD'")
        if not isinstance(entry, dict):
            raise ParameterError(f"perturbation {name!r}: expected {{relative = ..., distribution = ...}}, "
                                 f"got {entry!r}")
        unknown = set(entry) - {"relative", "distribution"}
        if unknown:
            raise ParameterError(f"perturbation {name!r}: unknown key(s) {sorted(unknown)} "
                                 "(relative, distribution)")
        if "relative" not in entry:
            raise ParameterError(f"perturbation {name!r}: 'relative' is required")
        rel = entry["relative"]
        if isinstance(rel, bool) or not isinstance(rel, (int, float)) or not (math.isfinite(rel) and rel >= 0):
            raise ParameterError(f"perturbation {name!r}: relative must be a finite number >= 0, got {rel!r}")
        dist = entry.get("distribution", "uniform")
        if dist not in DISTRIBUTIONS:
            raise ParameterError(f"perturbation {name!r}: distribution must be one of {DISTRIBUTIONS}, "
                                 f"got {dist!r}")
        out.append(Perturbation(str(name), float(rel), dist))
    return tuple(out)


def unit_nominal_values(pmodel, perturbations):
    """Nominal value of each perturbation's ``UNIT.FIELD`` (a ``UnitParams`` field) in ``pmodel``.

    Unknown units or fields raise ``ParameterError`` naming them.
    """
    out = {}
    for p in perturbations:
        if p.unit not in pmodel.unit_names:
            raise ParameterError(f"perturbation {p.name!r}: no pneumatic unit {p.unit!r}; "
                                 f"units: {pmodel.unit_names}")
        if p.field not in UNIT_FIELDS:
            raise ParameterError(f"perturbation {p.name!r}: {p.field!r} is not a parameter of a unit; "
                                 f"choose from {list(UNIT_FIELDS)}")
        out[p.name] = float(getattr(pmodel.unit(p.unit).params, p.field))
    return out


def draw(perturbations, nominal, rng):
    """``{name: absolute value}``: one draw from ``rng`` (a numpy Generator) per perturbation."""
    out = {}
    for p in perturbations:
        u = rng.uniform(-1.0, 1.0) if p.distribution == "uniform" else rng.standard_normal()
        out[p.name] = nominal[p.name] * (1.0 + p.relative * float(u))
    return out


def with_unit_values(pmodel, values):
    # Temporary stand-in for batch.apply_overrides (issue 8, branch h-batch): replace it by that
    # once merged, which also covers the piston mass, link inertia and mgh.
    """A new ``PneumaticModel`` (own MjModel copy) whose units' parameters are ``values``.

    ``values`` maps "UNIT.FIELD" (``UnitParams`` fields only) to absolute values; the result is
    validated like a loaded model, so an unphysical value (a negative air mass drawn from a wide
    normal) raises ``ModelError`` naming it.
    """
    import copy

    import mujoco

    from .model import PneumaticModel
    from .params import GROUPS, PREFIX

    m = copy.copy(pmodel.model)
    for name, value in values.items():
        unit, _, field = name.partition(".")
        group = next((g for g, names in GROUPS.items() if field in names), None)
        if group is None or unit not in pmodel.unit_names:
            raise ParameterError(f"cannot set {name!r}: not a UNIT.FIELD of this model's units")
        nid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, f"{PREFIX}{unit}:{group}")
        m.numeric_data[int(m.numeric_adr[nid]) + GROUPS[group].index(field)] = value
    try:
        return PneumaticModel(m, source=pmodel.source)
    except ModelError as exc:
        raise ModelError(f"perturbed parameters are unphysical: {exc}") from None
