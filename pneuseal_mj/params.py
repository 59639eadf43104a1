"""Parameters of one pneumatic unit (``UnitParams``): their values, derived quantities and checks.

The parameters themselves (names, symbols, SI units, ranges, defaults, and where a model file
stores them) are the table in ``schema.py``; how a model file stores a unit is ``mjcf.py``.
"""

import math
from dataclasses import dataclass, fields, replace

from . import gas, schema
from .errors import ModelError
from .schema import DISTURBANCE_FIELDS, FRICTION_FIELDS, GAS_FIELDS, GROUPS, POLYTROPIC_FIELD  # noqa: F401


def _schema_fields(cls):
    """Give ``cls`` one float field per row of ``schema.PARAMETERS``, in the table's order."""
    for p in schema.PARAMETERS:
        cls.__annotations__[p.name] = float
        setattr(cls, p.name, p.default)
    return dataclass(frozen=True)(cls)


@_schema_fields
class UnitParams:
    """One pneumatic unit: its joints, then one field per row of ``schema.PARAMETERS``
    (defaults: Table 1 of the paper and the uncertainties of Section 4).

    Table 1 lists the vane dimensions a = 0.04 m and b = 0.02 m as *diameters*; the radii are
    half of that. Only with radii 0.02/0.01 m does the linearised plant reproduce the paper's
    beta of about 152 (see README, "Choices where the paper is ambiguous").
    """

    slide_joint: str = "piston_slide"
    hinge_joint: str = "link_hinge"

    # --- derived quantities -------------------------------------------------------------
    @property
    def swept_volume_m3_per_rad(self):
        return gas.swept_volume_per_radian(
            self.vane_thickness_m, self.vane_outer_radius_m, self.vane_inner_radius_m
        )

    @property
    def m1RT_j(self):
        return self.air_mass_front_kg * self.gas_constant_j_per_kg_k * self.temperature_k

    @property
    def m2RT_j(self):
        return self.air_mass_back_kg * self.gas_constant_j_per_kg_k * self.temperature_k

    def geometry(self):
        """(A1, A2, V10, V20, m1RT, m2RT, C): the arguments the ``gas`` functions share."""
        return (
            self.area_front_m2,
            self.area_back_m2,
            self.volume_front_m3,
            self.volume_back_m3,
            self.m1RT_j,
            self.m2RT_j,
            self.swept_volume_m3_per_rad,
        )

    def without_friction(self):
        return replace(self, **{f: 0.0 for f in FRICTION_FIELDS})

    def without_coulomb_friction(self):
        return replace(self, hinge_coulomb_nm=0.0, piston_coulomb_n=0.0)

    def with_friction(self, friction):
        """``friction``: True (as given), False (none) or "viscous" (no Coulomb term)."""
        if friction == "viscous":
            return self.without_coulomb_friction()
        if friction is True:
            return self
        if friction is False:
            return self.without_friction()
        raise ValueError(f"friction must be True, False or 'viscous', got {friction!r}")

    def without_disturbance(self):
        return replace(self, hinge_disturbance_nm=0.0, piston_disturbance_n=0.0)

    def validate(self, where="unit"):
        """Raise ModelError naming the first unphysical value."""
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type is float or isinstance(v, float):
                if not math.isfinite(v):
                    raise ModelError(f"{where}: {f.name} = {v} is not finite")
        for p in schema.PARAMETERS:
            if not p.in_range(getattr(self, p.name)):
                raise ModelError(f"{where}: {schema.range_message(p.name, getattr(self, p.name))}")
        if self.vane_inner_radius_m >= self.vane_outer_radius_m:
            raise ModelError(
                f"{where}: vane_inner_radius_m must be smaller than vane_outer_radius_m"
            )
        # Each value may be finite while the gas law at rest overflows (huge areas, tiny volumes).
        try:
            g, n = self.geometry(), self.polytropic_exponent
            rest = [
                *g,
                *gas.pressures(0.0, 0.0, *g, n),
                *gas.coupling(0.0, 0.0, *g, self.ambient_pressure_pa, n),
                gas.stiffness_x(0.0, 0.0, *g, n),
                gas.stiffness_theta(0.0, 0.0, *g, n),
            ]
        except (OverflowError, ZeroDivisionError):
            rest = [math.inf]
        if not all(math.isfinite(v) for v in rest):
            raise ModelError(
                f"{where}: the gas law overflows at rest (pressures or stiffnesses are not "
                "finite): areas, volumes or air masses are out of any physical range"
            )
        return self
