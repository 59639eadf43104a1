"""How pneumatic units are stored in an MJCF model: reading, writing and re-reading them.

A unit named ``U`` lives in the model's ``<custom>`` section, so a model file is complete:

    <text    name="pneuseal:U"
             data="slide=<slide joint> hinge=<hinge joint>"/>
    <numeric name="pneuseal:U:gas"
             data="A1 A2 V10 V20 m1 m2 R T delta r_out r_in P_atm [n]"/>
    <numeric name="pneuseal:U:friction"
             data="hinge_viscous hinge_coulomb piston_viscous piston_coulomb"/>
    <numeric name="pneuseal:U:disturbance"
             data="hinge_amp hinge_omega hinge_phase piston_amp piston_omega piston_phase"/>
    <text    name="pneuseal:U:controller"
             data="[controller=tde-learning] beta_bar=400 tau_c=0.05"/>  (optional)
    <text    name="pneuseal:U:fit"
             data="start=... range_rad=lo,hi ..."/>  (optional, fit.py)

Which value sits in which slot of which numeric, its SI unit and its valid range are the table
in ``schema.py``. A group's optional values come last and may be left out: the 13th gas value
``n`` is the polytropic exponent (absent: 1, isothermal, the paper's gas; 1.4: adiabatic air),
written only when it differs from 1, so models without it keep their layout. On loading,
``reserve_optional_slots`` gives every numeric its optional slots (at their defaults), so that
a loaded model's exponent can be overridden like any other value (the size of a numeric is
structure, fixed when the model is compiled).

The optional controller text holds the model author's recommended controller settings for that
joint (keyword=value, numbers), and optionally which controller (``controller=NAME``, e.g. the
one ``pneuseal fit`` chose) and a beta_bar scheduled on the hinge angle
(``beta_bar_schedule=ANGLE:BETA_BAR,...``, the TDE family's table, e.g. ``0:380,0.5:420``);
command-line or Python options override them.

Units (SI): areas m^2, volumes m^3, air masses kg, R J/(kg K), T K, lengths m, pressure Pa;
hinge friction N m s/rad and N m, piston friction N s/m and N; disturbance amplitudes N m
(hinge) and N (piston), angular frequencies rad/s, phases rad.

Readers of this format: ``find_units`` (a compiled ``MjModel``: ``model.PneumaticModel``),
``existing_units`` (an ``MjSpec`` being edited: ``build.py``), ``value_index`` (a value's
address in ``MjModel.numeric_data``: ``overrides.apply_overrides``, the callback's layout).
Writer: ``write_unit`` (``build.add_pneumatic_unit``). The independent reference plant parses
the same text on its own (``reference_plant.py``).
"""

import math
from dataclasses import dataclass, field

import mujoco

from .errors import ModelError
from .params import UnitParams
from .schema import BY_NAME, GROUP_ROWS, GROUPS, OPTIONAL, PARAMETERS

PREFIX = "pneuseal:"


def unit_text_name(unit):
    """Name of the ``<text>`` that declares unit ``unit`` (its joints)."""
    return f"{PREFIX}{unit}"


def numeric_name(unit, group):
    """Name of unit ``unit``'s ``<numeric>`` holding parameter group ``group``."""
    return f"{PREFIX}{unit}:{group}"


def controller_text_name(unit):
    return f"{PREFIX}{unit}:controller"


def unit_of_text(name):
    """The unit a ``<text>`` named ``name`` declares, or None (another text)."""
    if not name or not name.startswith(PREFIX) or ":" in name[len(PREFIX) :]:
        return None
    return name[len(PREFIX) :]


# --- the text entries ----------------------------------------------------------------------


def joint_text(slide, hinge):
    """Inverse of ``parse_joint_text``."""
    return f"slide={slide} hinge={hinge}"


def parse_joint_text(text, where):
    """Parse ``"slide=NAME hinge=NAME"`` into (slide, hinge)."""
    expected = f'expected data="slide=<joint> hinge=<joint>", got {text!r}'
    pairs = {}
    for tok in text.split():
        key, sep, value = tok.partition("=")
        if key not in ("slide", "hinge"):
            raise ModelError(f"{where}: unknown key {key!r} ({expected})")
        if not sep or not value or key in pairs:
            raise ModelError(f"{where}: {expected}")
        pairs[key] = value
    if len(pairs) != 2:
        raise ModelError(f"{where}: {expected}")
    return pairs["slide"], pairs["hinge"]


TABLES = ("beta_bar_schedule",)  # settings stored as a table ANGLE:VALUE,... (not a number)


def _table_kind():
    """The controllers' table kind (``controllers.tunables.SCHEDULE``), which checks and writes a
    table. Imported here, not with the module: loading a model that holds no table (every
    bundled one) then needs no controllers package, as in a checkout that is not installed."""
    from .controllers.tunables import SCHEDULE

    return SCHEDULE


def parse_controller_text(text, where):
    """Parse ``"[controller=NAME] key=value key=value"`` into a dict of recommended settings:
    numbers, plus under ``"controller"`` the recommended controller's spec (a registered name,
    ``PATH.py:CLASS`` or ``MODULE:CLASS``; text without whitespace) when the text names one,
    and the ``TABLES`` as tuples of (angle [rad], value) pairs."""
    out = {}
    for tok in text.split():
        key, sep, value = tok.partition("=")
        if key in out:
            raise ModelError(f"{where}: {key} is given twice")
        if key == "controller":
            if not value:
                raise ModelError(f"{where}: controller= names no controller")
            out[key] = value
            continue
        if key in TABLES:
            try:
                out[key] = _table_kind().check(key, value)
            except ValueError as exc:
                raise ModelError(f"{where}: {exc}") from None
            continue
        try:
            if not sep or not key:
                raise ValueError
            out[key] = float(value)
        except ValueError:
            raise ModelError(f"{where}: expected key=number pairs, got {tok!r}") from None
        if not math.isfinite(out[key]):
            raise ModelError(f"{where}: {key} = {value} is not finite")
    return out


def controller_text(settings):
    """Inverse of ``parse_controller_text`` (the controller's name first, if any)."""
    name = settings.get("controller")
    if name is not None and (
        not isinstance(name, str) or not name or any(c.isspace() for c in name)
    ):
        raise ModelError(
            f"controller {name!r}: a recommended controller is text without whitespace"
        )
    head = [f"controller={name}"] if name is not None else []
    body = []
    for k, v in settings.items():
        if k == "controller":
            continue
        if k in TABLES:
            try:
                table = _table_kind().check(k, v)
            except ValueError as exc:
                raise ModelError(f"controller setting {exc}") from None
            if table is not None:  # no table: the constant gain, nothing to write
                body.append(f"{k}={_table_kind().text(table)}")
            continue
        body.append(f"{k}={float(v)!r}")
    return " ".join(head + body)


# --- the numerics --------------------------------------------------------------------------


def group_values(params, group):
    """The values of numeric ``group`` for ``params``, in slot order; the optional ones only
    if some differs from its default (so a file without them keeps its layout)."""
    values = [float(getattr(params, f)) for f in GROUPS[group]]
    optional = [float(getattr(params, f)) for f in OPTIONAL[group]]
    if any(v != BY_NAME[f].default for v, f in zip(optional, OPTIONAL[group], strict=False)):
        values += optional
    return values


def from_groups(slide, hinge, groups, where):
    """Build UnitParams from the numeric groups ``{group: values}``, checking their lengths."""
    values = {}
    for name, names in GROUPS.items():
        data = groups.get(name)
        if data is None:
            raise ModelError(f'{where}: missing <numeric name="{where}:{name}">')
        optional = OPTIONAL[name]
        counts = range(len(names), len(names) + len(optional) + 1)
        if len(data) not in counts:
            raise ModelError(
                f"{where}:{name} has {len(data)} values, expected {len(names)} ({' '.join(names)})"
                + "".join(
                    f" or {len(names) + k + 1} (... {' '.join(optional[: k + 1])})"
                    for k in range(len(optional))
                )
            )
        values.update(zip(names + optional, (float(v) for v in data), strict=False))
    return UnitParams(slide_joint=slide, hinge_joint=hinge, **values).validate(where)


def stored_fields(m, unit):
    """The fields of unit ``unit`` that model ``m`` stores, in the table's order: every required
    one, and the optional ones its numerics have room for."""
    size = {group: int(m.numeric_size[numeric_id(m, unit, group)]) for group in GROUPS}
    return [p.name for p in PARAMETERS if p.slot < size[p.group]]


def value_index(m, unit, name):
    """Index of unit ``unit``'s parameter ``name`` in ``m.numeric_data`` (the model must store it:
    ``stored_fields``)."""
    p = BY_NAME[name]
    return int(m.numeric_adr[numeric_id(m, unit, p.group)]) + p.slot


def numeric_id(m, unit, group):
    """Id of unit ``unit``'s numeric ``group`` in compiled model ``m``."""
    i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, numeric_name(unit, group))
    if i < 0:
        raise ModelError(f"the model has no numeric {numeric_name(unit, group)!r}")
    return i


def reserve_optional_slots(spec):
    """Give every unit's numerics their optional values, at their defaults, where the file has none.

    With the slot a loaded model's polytropic exponent can be overridden like any other value
    (``overrides.apply_overrides``, ``pneuseal simulate --param UNIT.polytropic_exponent=1.4``).
    n = 1 gives bit-identical isothermal forces (``gas.py``).
    """
    for numeric in spec.numerics:
        for group, rows in GROUP_ROWS.items():
            if (
                numeric.name.startswith(PREFIX)
                and numeric.name.endswith(f":{group}")
                and len(numeric.data) == len(GROUPS[group])
                and OPTIONAL[group]
            ):
                numeric.data = [*numeric.data, *(p.default for p in rows if p.optional)]
                numeric.size = len(rows)
    return spec


# --- a compiled model ----------------------------------------------------------------------


@dataclass(frozen=True)
class Unit:
    """One pneumatic unit resolved against a compiled model."""

    name: str
    params: UnitParams
    slide_qpos: int
    slide_dof: int
    hinge_qpos: int
    hinge_dof: int
    actuator: int
    controller_defaults: dict = field(
        default_factory=dict
    )  # from <text name="pneuseal:U:controller">
    controller_name: str = None  # the controller that text recommends (its controller=), or None


def read_text(m, i):
    """The data of ``<text>`` number ``i`` of compiled model ``m``."""
    adr, size = int(m.text_adr[i]), int(m.text_size[i])
    return bytes(m.text_data[adr : adr + size]).split(b"\0", 1)[0].decode()


def _joint(m, name, kind, where):
    jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
    if jid < 0:
        raise ModelError(f"{where}: no joint named {name!r} in the model")
    if m.jnt_type[jid] != kind:
        raise ModelError(f"{where}: joint {name!r} must be a {kind.name[6:].lower()} joint")
    return jid


def find_units(m):
    """Units declared in a compiled model, in declaration order."""
    texts = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_TEXT, i): i for i in range(m.ntext)}
    numerics = {}
    for i in range(m.nnumeric):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_NUMERIC, i)
        if name and name.startswith(PREFIX):
            adr, size = int(m.numeric_adr[i]), int(m.numeric_size[i])
            numerics[name] = m.numeric_data[adr : adr + size].copy()
    units = []
    for name, i in texts.items():
        unit_name = unit_of_text(name)
        if unit_name is None:
            continue
        slide, hinge = parse_joint_text(read_text(m, i), name)
        groups = {g: numerics.get(numeric_name(unit_name, g)) for g in GROUPS}
        params = from_groups(slide, hinge, groups, name)
        sj = _joint(m, slide, mujoco.mjtJoint.mjJNT_SLIDE, name)
        hj = _joint(m, hinge, mujoco.mjtJoint.mjJNT_HINGE, name)
        act = [
            a
            for a in range(m.nu)
            if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and m.actuator_trnid[a, 0] == sj
        ]
        if len(act) != 1:
            raise ModelError(
                f"{name}: expected exactly one actuator on joint {slide!r}, found {len(act)}"
            )
        ctl_name = controller_text_name(unit_name)
        ctl = (
            parse_controller_text(read_text(m, texts[ctl_name]), ctl_name)
            if ctl_name in texts
            else {}
        )
        recommended = ctl.pop("controller", None)
        units.append(
            Unit(
                unit_name,
                params,
                int(m.jnt_qposadr[sj]),
                int(m.jnt_dofadr[sj]),
                int(m.jnt_qposadr[hj]),
                int(m.jnt_dofadr[hj]),
                act[0],
                ctl,
                recommended,
            )
        )
    used = [u.slide_dof for u in units] + [u.hinge_dof for u in units]
    if len(set(used)) != len(used):
        raise ModelError("two pneumatic units share a joint")
    return units


# --- a spec being edited -------------------------------------------------------------------


def existing_units(spec):
    """{unit name: hinge joint name} of the units already declared in the spec."""
    out = {}
    for t in spec.texts:
        unit = unit_of_text(t.name)
        if unit:
            out[unit] = parse_joint_text(t.data, t.name)[1]
    return out


def write_unit(spec, name, params, controller_defaults=None):
    """Declare unit ``name`` (joints ``params.slide_joint``/``hinge_joint``) in ``spec``'s
    ``<custom>`` section: its text, its numerics and, if given, its controller settings.
    Settings that would not load again raise ``ModelError`` before anything is written."""
    text = controller_text(controller_defaults or {})
    parse_controller_text(text, controller_text_name(name))  # same check as on loading
    spec.add_text(
        name=unit_text_name(name), data=joint_text(params.slide_joint, params.hinge_joint)
    )
    for group in GROUPS:
        values = group_values(params, group)
        spec.add_numeric(name=numeric_name(name, group), data=values, size=len(values))
    if text:
        spec.add_text(name=controller_text_name(name), data=text)


def delete_unit(spec, name):
    """Delete unit ``name``'s ``<custom>`` entries from ``spec``; returns its slide joint's name."""
    slide = None
    for t in list(spec.texts):
        if t.name == unit_text_name(name):
            slide = parse_joint_text(t.data, t.name)[0]
        if t.name == unit_text_name(name) or t.name.startswith(f"{PREFIX}{name}:"):
            spec.delete(t)
    for nm in list(spec.numerics):
        if nm.name.startswith(f"{PREFIX}{name}:"):
            spec.delete(nm)
    return slide
