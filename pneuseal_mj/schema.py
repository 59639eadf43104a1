"""The parameters of one pneumatic unit: one table, read by everything that names them.

Each row gives a parameter's field name (the ``UnitParams`` field, and the ``FIELD`` of the
sweep's, ``--param``'s and the environments' ``UNIT.FIELD``), its symbol in the paper, its SI
unit, where the MJCF file stores it (``<numeric name="pneuseal:UNIT:GROUP">``, value number
``slot``, from 0), the values it may take and its default (Table 1 of the paper and the
uncertainties of its Section 4).

Who reads the table:

* ``params.UnitParams``: its fields and defaults, and ``validate``'s range checks and messages;
* ``mjcf.py`` (the file format): parsing a unit's numerics, writing them, the optional trailing
  values, the value address ``overrides.apply_overrides`` writes to;
* ``callback.py``: the compiled callback's offsets inside each numeric (``slot``), frozen into
  the machine code as constants;
* ``perturb.py``: which parameters a random draw must keep > 0 or >= 0.

Adding a parameter is a row here plus the physics that uses it (a ``gas``/``friction``/
``disturbance`` function and the callback line that calls it). A new value at the end of a
group must be ``optional`` (with its default) so that existing model files keep loading; an
optional value is written only when it differs from its default.

The independent reference plant (``reference_plant.py``) does not read this table: it reads the
MJCF text with its own slot numbers, so that a wrong slot here shows up as a difference between
the two plants.
"""

import math
from dataclasses import dataclass

# valid ranges
POSITIVE_RANGE = "> 0"
NONNEGATIVE_RANGE = ">= 0"
ANY_RANGE = "finite"


@dataclass(frozen=True)
class Parameter:
    """One row of the table. ``range`` is one of ``"> 0"``, ``">= 0"``, ``"finite"``."""

    name: str
    symbol: str
    unit: str
    group: str
    slot: int
    range: str
    default: float
    optional: bool = False  # may be absent from a model file (then ``default``)

    def in_range(self, value):
        if self.range == POSITIVE_RANGE:
            return value > 0
        if self.range == NONNEGATIVE_RANGE:
            return value >= 0
        return True


_P = Parameter
PARAMETERS = (
    # gas: piston, chambers, air, vanes (paper Section 2, Table 1)
    _P("area_front_m2", "A1", "m^2", "gas", 0, POSITIVE_RANGE, 0.0011),
    _P("area_back_m2", "A2", "m^2", "gas", 1, POSITIVE_RANGE, 0.0009),
    _P("volume_front_m3", "V10", "m^3", "gas", 2, POSITIVE_RANGE, 0.0003),
    _P("volume_back_m3", "V20", "m^3", "gas", 3, POSITIVE_RANGE, 0.0003),
    _P("air_mass_front_kg", "m1", "kg", "gas", 4, POSITIVE_RANGE, 3.6123e-4),
    _P("air_mass_back_kg", "m2", "kg", "gas", 5, POSITIVE_RANGE, 3.6123e-4),
    _P("gas_constant_j_per_kg_k", "R", "J/(kg K)", "gas", 6, POSITIVE_RANGE, 287.0),
    _P("temperature_k", "T", "K", "gas", 7, POSITIVE_RANGE, 293.0),
    _P("vane_thickness_m", "delta", "m", "gas", 8, POSITIVE_RANGE, 0.03),
    _P("vane_outer_radius_m", "r_out", "m", "gas", 9, POSITIVE_RANGE, 0.02),
    _P("vane_inner_radius_m", "r_in", "m", "gas", 10, POSITIVE_RANGE, 0.01),
    _P("ambient_pressure_pa", "P_atm", "Pa", "gas", 11, NONNEGATIVE_RANGE, 101325.0),
    # friction -(c_v v + c_c sgn v) on each joint (Section 4)
    _P(
        "hinge_viscous_nms_per_rad",
        "c_v,hinge",
        "N m s/rad",
        "friction",
        0,
        NONNEGATIVE_RANGE,
        0.02,
    ),
    _P("hinge_coulomb_nm", "c_c,hinge", "N m", "friction", 1, NONNEGATIVE_RANGE, 0.02),
    _P("piston_viscous_ns_per_m", "c_v,piston", "N s/m", "friction", 2, NONNEGATIVE_RANGE, 2.0),
    _P("piston_coulomb_n", "c_c,piston", "N", "friction", 3, NONNEGATIVE_RANGE, 2.0),
    # disturbances a sin(omega t + phase) (Section 4: D1 = 0.61 sin(60 t), D2 = cos(60 t))
    _P("hinge_disturbance_nm", "a_hinge", "N m", "disturbance", 0, ANY_RANGE, 0.61),
    _P("hinge_disturbance_omega_rad_s", "omega_hinge", "rad/s", "disturbance", 1, ANY_RANGE, 60.0),
    _P("hinge_disturbance_phase_rad", "phi_hinge", "rad", "disturbance", 2, ANY_RANGE, 0.0),
    _P("piston_disturbance_n", "a_piston", "N", "disturbance", 3, ANY_RANGE, 1.0),
    _P(
        "piston_disturbance_omega_rad_s", "omega_piston", "rad/s", "disturbance", 4, ANY_RANGE, 60.0
    ),
    _P(
        "piston_disturbance_phase_rad",
        "phi_piston",
        "rad",
        "disturbance",
        5,
        ANY_RANGE,
        math.pi / 2,
    ),
    # n of P V^n = const; 1 = isothermal (the paper), 1.4 = adiabatic air. Optional, so models
    # written before it existed keep their 12 gas values.
    _P("polytropic_exponent", "n", "1", "gas", 12, POSITIVE_RANGE, 1.0, optional=True),
)
del _P

BY_NAME = {p.name: p for p in PARAMETERS}
NAMES = tuple(p.name for p in PARAMETERS)


def _groups():
    """{group: rows in slot order}, checking that every group's slots are 0, 1, 2, ... with the
    optional values last (a model file lists a group's values in slot order, and may stop
    before its optional ones)."""
    out = {}
    for p in PARAMETERS:
        out.setdefault(p.group, []).append(p)
    for group, rows in out.items():
        rows.sort(key=lambda p: p.slot)
        if [p.slot for p in rows] != list(range(len(rows))):
            raise AssertionError(f"schema: the slots of group {group!r} are not 0..{len(rows) - 1}")
        flags = [p.optional for p in rows]
        if flags != sorted(flags):
            raise AssertionError(
                f"schema: a required value of group {group!r} follows an optional one"
            )
    return {group: tuple(rows) for group, rows in out.items()}


GROUP_ROWS = _groups()
# {group: required field names in slot order}: what every model file stores
GROUPS = {g: tuple(p.name for p in rows if not p.optional) for g, rows in GROUP_ROWS.items()}
# {group: optional field names in slot order}, after the required ones
OPTIONAL = {g: tuple(p.name for p in rows if p.optional) for g, rows in GROUP_ROWS.items()}
GAS_FIELDS, FRICTION_FIELDS, DISTURBANCE_FIELDS = (
    GROUPS["gas"],
    GROUPS["friction"],
    GROUPS["disturbance"],
)
POLYTROPIC_FIELD = "polytropic_exponent"

# fields a value must keep > 0 or >= 0 (UnitParams.validate; perturb.py's draws)
POSITIVE = tuple(p.name for p in PARAMETERS if p.range == POSITIVE_RANGE)
NONNEGATIVE = tuple(p.name for p in PARAMETERS if p.range == NONNEGATIVE_RANGE)


def slot(name):
    """Position of field ``name`` inside its group's numeric."""
    return BY_NAME[name].slot


def range_message(name, value):
    """``validate``'s message for a value out of its range."""
    return f"{name} = {value} must be {BY_NAME[name].range}"


def table():
    """The table as Markdown lines (``python -m pneuseal_mj.schema`` prints it)."""
    lines = [
        "| field | symbol | unit | MJCF numeric, slot | range | default |",
        "|---|---|---|---|---|---|",
    ]
    for p in PARAMETERS:
        where = f"pneuseal:UNIT:{p.group} [{p.slot}]" + (" (optional)" if p.optional else "")
        lines.append(f"| {p.name} | {p.symbol} | {p.unit} | {where} | {p.range} | {p.default!r} |")
    return lines


if __name__ == "__main__":
    print("\n".join(table()))
