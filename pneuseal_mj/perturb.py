"""Random perturbations of a model's parameters: a sweep file's ``[perturb]`` section and a
domain-randomised environment's ``perturb`` spec, parsed, checked and drawn in one place.

A spec maps a parameter name ``"UNIT.FIELD"`` (``FIELD`` a ``UnitParams`` field, e.g.
``"sea.air_mass_front_kg"``, or ``piston_mass_kg``, ``link_inertia_kgm2``, ``mgh_nm``) to
``{relative = r, distribution = "uniform" | "normal"}``, r > 0:

    uniform: value = nominal * (1 + r * u),  u ~ U(-1, 1)    (+-r, e.g. r = 0.1 is +-10 %)
    normal:  value = nominal * (1 + r * z),  z ~ N(0, 1)     (sigma = r nominal)

``distribution`` defaults to "uniform". A parameter that must stay > 0 (volumes, areas, masses,
gas constant, temperature, radii, polytropic exponent, the dynamics) takes only a uniform draw
with r < 1, one that must stay >= 0 (friction, ambient pressure) only a uniform one with
r <= 1, so no draw is unphysical; a nominal value of 0 is refused (nothing to scale).

Two ways to draw u, for two uses:
  ``standard_draws(seed, p, samples)``: one stream per (seed, parameter name), so a sweep's
    sample s draws the same u at every grid point whatever else is perturbed;
  ``draw(perturbations, nominal, rng)``: one number from ``rng`` per parameter in the spec's
    order (an environment's episode stream).
Values are absolute and SI, ready for ``UNIT.FIELD = value`` overrides
(``overrides.apply_overrides``). Bad specs raise ``ParameterError`` naming ``perturb.KEY``.
"""

import math
import zlib
from dataclasses import dataclass, fields

import numpy as np

from . import schema
from .errors import ParameterError
from .overrides import DYNAMICS, parameter_names, unit_dynamics
from .params import UnitParams

DISTRIBUTIONS = ("uniform", "normal")
# Numeric UnitParams fields (the joint names are text, not perturbable).
UNIT_FIELDS = tuple(f.name for f in fields(UnitParams) if f.type is float)
# parameters whose value must stay > 0 or >= 0 (the schema's ranges, a body's mass and inertia)
POSITIVE = schema.POSITIVE + DYNAMICS
NONNEGATIVE = schema.NONNEGATIVE


@dataclass(frozen=True)
class Perturbation:
    """One perturbed parameter: ``name`` is "UNIT.FIELD"; ``relative`` > 0 (a fraction)."""

    name: str
    relative: float
    distribution: str = "uniform"

    @property
    def unit(self):
        return self.name.split(".", 1)[0]

    @property
    def field(self):
        return self.name.split(".", 1)[1]

    def value(self, nominal, u):
        """The perturbed value for a standard draw ``u``."""
        return float(nominal * (1.0 + self.relative * u))


def parse_spec(spec):
    """A tuple of ``Perturbation`` from ``{"UNIT.FIELD": {"relative": r, "distribution": d}}``.

    Keys other than parameter names (a sweep's ``samples`` and ``seed``: ``parse_section``) are
    refused. Whether UNIT and FIELD exist in a model is ``nominal_values``' check.
    """
    if not isinstance(spec, dict):
        raise ParameterError(
            f"perturb: expected a mapping of 'UNIT.FIELD' to "
            f"{{relative = ..., distribution = ...}}, got {type(spec).__name__}"
        )
    return tuple(_entry(str(key), entry) for key, entry in spec.items())


def _entry(key, entry):
    where = f"perturb.{key}"
    unit, dot, field_name = key.partition(".")
    if not (dot and unit and field_name):
        raise ParameterError(
            f"{where}: not a model parameter; only model parameters UNIT.FIELD are perturbed"
        )
    if not isinstance(entry, dict):
        raise ParameterError(
            f'{where}: expected {{ relative = R, distribution = "uniform" }}, got {entry!r}'
        )
    for k in entry:
        if k not in ("relative", "distribution"):
            raise ParameterError(f"{where}.{k}: unknown key (relative, distribution)")
    rel = entry.get("relative")
    if (
        isinstance(rel, bool)
        or not isinstance(rel, (int, float))
        or not (math.isfinite(rel) and rel > 0)
    ):
        raise ParameterError(f"{where}.relative: expected a finite number > 0, got {rel!r}")
    dist = entry.get("distribution", "uniform")
    if dist not in DISTRIBUTIONS:
        raise ParameterError(
            f"{where}.distribution: {dist!r}; choose from {', '.join(DISTRIBUTIONS)}"
        )
    if field_name in POSITIVE + NONNEGATIVE:
        strict = field_name in POSITIVE
        what = "non-positive" if strict else "negative"
        if dist == "normal":
            raise ParameterError(
                f"{where}: a normal distribution can make {field_name} {what}; "
                f"use a uniform one with relative < 1"
            )
        if rel > 1 or (strict and rel == 1):
            raise ParameterError(
                f"{where}: relative = {rel} can make {field_name} {what}; use relative < 1"
            )
    return Perturbation(key, float(rel), dist)


def parse_section(section):
    """``(samples, seed, perturbations)`` from a sweep file's ``[perturb]`` table.

    An empty section is one unperturbed sample: ``(1, 0, ())``.
    """
    if not section:
        return 1, 0, ()
    samples = section.get("samples")
    if isinstance(samples, bool) or not isinstance(samples, int):
        raise ParameterError(f"perturb.samples: expected an integer >= 1, got {samples!r}")
    if samples < 1:
        raise ParameterError(f"perturb.samples = {samples}: must be >= 1")
    seed = section.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ParameterError(f"perturb.seed: expected an integer >= 0, got {seed!r}")
    out = parse_spec({k: v for k, v in section.items() if k not in ("samples", "seed")})
    if not out:
        raise ParameterError(
            "perturb: no model parameter to perturb (samples alone would repeat the same run)"
        )
    return samples, seed, out


def model_value(pmodel, name):
    """The value of parameter ``"UNIT.FIELD"`` in ``pmodel`` (a ``UnitParams`` field, dynamics)."""
    unit_name, field_name = name.split(".", 1)
    unit = pmodel.unit(unit_name)
    if field_name in DYNAMICS:
        return float(unit_dynamics(pmodel.model, unit)[DYNAMICS.index(field_name)])
    return float(getattr(unit.params, field_name))


def nominal_values(pmodel, perturbations, overrides=None):
    """Nominal value of each perturbed parameter: ``overrides[name]`` where given, else the
    model's. Checks that every name is a parameter of ``pmodel``, that no nominal is 0 and that
    no uniform draw makes a vane's inner radius reach its outer one.
    """
    overrides = overrides or {}
    known = set(parameter_names(pmodel))
    out = {}
    for p in perturbations:
        if p.name not in known:
            raise ParameterError(
                f"perturb.{p.name}: no such parameter; units are "
                f"{pmodel.unit_names}, fields {list(UNIT_FIELDS) + list(DYNAMICS)}"
            )
        out[p.name] = (
            float(overrides[p.name]) if p.name in overrides else model_value(pmodel, p.name)
        )
        if out[p.name] == 0.0:
            raise ParameterError(
                f"perturb.{p.name}: its nominal value is 0, so a relative perturbation does nothing"
            )
    _check_radii(pmodel, perturbations, out, overrides)
    return out


def _check_radii(pmodel, perturbations, nominal, overrides):
    """Over the whole support of the draws, each vane's inner radius stays below its outer one."""
    support = {
        p.name: (nominal[p.name] * (1 - p.relative), nominal[p.name] * (1 + p.relative))
        for p in perturbations
        if p.distribution == "uniform"
    }
    for unit in pmodel.unit_names:
        inner, outer = f"{unit}.vane_inner_radius_m", f"{unit}.vane_outer_radius_m"
        if inner not in support and outer not in support:
            continue
        fixed = lambda n: float(overrides[n]) if n in overrides else model_value(pmodel, n)  # noqa: E731
        hi = support.get(inner, (None, fixed(inner)))[1]
        lo = support.get(outer, (fixed(outer), None))[0]
        if not hi < lo:
            key = outer if outer in support else inner
            raise ParameterError(
                f"perturb.{key}: some draws make {inner} ({hi:.4g} m) >= "
                f"{outer} ({lo:.4g} m); use a smaller relative"
            )


def standard_draws(seed, perturbation, samples):
    """u for ``samples`` samples: a stream per (seed, parameter name), independent of the others."""
    rng = np.random.default_rng(
        np.random.SeedSequence([seed, zlib.crc32(perturbation.name.encode())])
    )
    if perturbation.distribution == "uniform":
        return rng.uniform(-1.0, 1.0, samples)
    return rng.standard_normal(samples)


def draw(perturbations, nominal, rng):
    """``{name: absolute value}``: one draw from ``rng`` (a numpy Generator) per perturbation."""
    out = {}
    for p in perturbations:
        u = rng.uniform(-1.0, 1.0) if p.distribution == "uniform" else rng.standard_normal()
        out[p.name] = p.value(nominal[p.name], float(u))
    return out
