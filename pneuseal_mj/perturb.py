"""Random perturbations of a model's parameters, from a spec shaped like a sweep's ``[perturb]``.

A spec maps a parameter name ``"UNIT.FIELD"`` (``FIELD`` a ``UnitParams`` field, e.g.
``"sea.air_mass_front_kg"``, or ``piston_mass_kg``, ``link_inertia_kgm2``, ``mgh_nm``) to
``{relative = r, distribution = "uniform" | "normal"}``:

    uniform: value = nominal * (1 + r * u),  u ~ U(-1, 1)    (+-r, e.g. r = 0.1 is +-10 %)
    normal:  value = nominal * (1 + r * z),  z ~ N(0, 1)     (sigma = r nominal)

``distribution`` defaults to "uniform". ``draw`` takes one number from the generator per listed
parameter, in the spec's order, so the same spec, nominal values and generator state give the
same values wherever they are drawn (a Monte Carlo sweep, a domain-randomised environment).
Values are absolute and SI, ready for ``UNIT.FIELD = value`` overrides.
"""

import math
from dataclasses import dataclass, fields

from .errors import ParameterError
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


def nominal_values(pmodel, perturbations):
    """Nominal value of each perturbed parameter in ``pmodel``: a ``UnitParams`` field, or a
    unit's ``piston_mass_kg``, ``link_inertia_kgm2`` or ``mgh_nm`` (``batch.parameter_names``).

    Unknown names raise ``ParameterError`` naming them.
    """
    from .batch import DYNAMICS, parameter_names, unit_dynamics

    known = set(parameter_names(pmodel))
    out = {}
    for p in perturbations:
        if p.name not in known:
            raise ParameterError(f"perturbation {p.name!r}: no such parameter; units are "
                                 f"{pmodel.unit_names}, fields {list(UNIT_FIELDS) + list(DYNAMICS)}")
        unit = pmodel.unit(p.unit)
        if p.field in DYNAMICS:
            out[p.name] = float(unit_dynamics(pmodel.model, unit)[DYNAMICS.index(p.field)])
        else:
            out[p.name] = float(getattr(unit.params, p.field))
    return out


def draw(perturbations, nominal, rng):
    """``{name: absolute value}``: one draw from ``rng`` (a numpy Generator) per perturbation.

    Apply the values with ``batch.apply_overrides(pmodel, values)``.
    """
    out = {}
    for p in perturbations:
        u = rng.uniform(-1.0, 1.0) if p.distribution == "uniform" else rng.standard_normal()
        out[p.name] = nominal[p.name] * (1.0 + p.relative * float(u))
    return out
