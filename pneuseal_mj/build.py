"""Building pneumatic models with ``mujoco.MjSpec``: make any hinge pneumatic, or build a chain.

Two entry points:

``add_pneumatic_unit(spec, hinge, name, params)``
    Adds one pneumatic unit to an existing hinge of any MJCF model: a piston body on a slide
    joint fixed to the world (the master cylinder sits off the body, as in the paper), an
    unclamped motor on that slide, and the unit's parameters in ``<custom>`` in the format
    ``mjcf.py`` defines, so ``PneumaticModel`` finds the unit in the compiled model or in the
    XML written by ``spec.to_xml()``.

``planar_chain(path_or_dict)``
    Builds an N-joint planar serial chain (hinges about y, links hanging along -z at
    theta = 0, every angle relative to the previous link) from a short TOML or JSON parameter
    file; see ``models/arm2/arm2.toml`` for the format.

``python -m pneuseal_mj.build CHAIN.toml -o MODEL.xml`` writes the XML of a chain.
"""

import argparse
import json
import math
import sys
from dataclasses import fields, replace
from pathlib import Path
from xml.etree import ElementTree

import mujoco
import numpy as np

from . import mjcf
from .errors import ModelError, ParameterError
from .files import check_writable
from .model import reserve_userdata
from .params import UnitParams

PISTON_MASS_KG = 1.5  # paper Section 2: B = 1.5 kg
PISTON_INERTIA_KGM2 = 1e-3  # irrelevant for a slide; only keeps the body's inertia valid
PISTON_STROKE_M = 0.12  # half-length of the drawn cylinder housing (visual only)

_UNIT_FIELDS = {f.name for f in fields(UnitParams)} - {"slide_joint", "hinge_joint"}


def use_paper_options(spec, timestep_s=1e-4):
    """The paper's integration settings: RK4 at 0.1 ms, contacts off (the units never touch)."""
    spec.option.timestep = timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    return spec


def scaled(params, factor):
    """A unit ``factor`` times the size of ``params`` at the same pressures.

    Piston areas, trapped volumes and air masses scale by ``factor`` and the vane radii by
    ``sqrt(factor)`` (so the swept volume per radian C scales by ``factor``). Pressures at a
    given angle and piston stroke are then unchanged while the hinge torque, the piston force
    and the stiffnesses k_x, k_theta and dtau/dx all scale by ``factor``; the transmission
    ratio C/A1 [m/rad] is unchanged. Friction and disturbances are left as they are.
    """
    if not (isinstance(factor, (int, float)) and math.isfinite(factor) and factor > 0):
        raise ModelError(f"size_factor must be a positive number, got {factor!r}")
    f, r = float(factor), math.sqrt(float(factor))
    return replace(
        params,
        area_front_m2=params.area_front_m2 * f,
        area_back_m2=params.area_back_m2 * f,
        volume_front_m3=params.volume_front_m3 * f,
        volume_back_m3=params.volume_back_m3 * f,
        air_mass_front_kg=params.air_mass_front_kg * f,
        air_mass_back_kg=params.air_mass_back_kg * f,
        vane_outer_radius_m=params.vane_outer_radius_m * r,
        vane_inner_radius_m=params.vane_inner_radius_m * r,
    )


def _hinge_anchor(spec, hinge):
    """World position [m] of a hinge's anchor at qpos0 (compiles a copy of the spec)."""
    try:
        m = spec.copy().compile()
    except ValueError as exc:
        raise ModelError(
            f"the model does not compile: {str(exc).strip().splitlines()[0]}"
        ) from None
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    return d.xanchor[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, hinge)].copy()


def add_pneumatic_unit(
    spec,
    hinge_joint,
    name,
    params=None,
    piston_pos=None,
    piston_axis=(1.0, 0.0, 0.0),
    piston_mass_kg=PISTON_MASS_KG,
    controller_defaults=None,
):
    """Make the hinge ``hinge_joint`` of ``spec`` pneumatic; returns the stored ``UnitParams``.

    ``name``: the unit's name (no ':' or spaces); the slide, piston body and motor are named
    ``<name>_slide``, ``<name>_piston``, ``<name>_motor``. ``params``: a ``UnitParams``
    (default: Table 1); its joint names are replaced by the ones used here.
    ``piston_pos`` [m]: where the piston body sits in the world (default: 0.4 m behind and
    0.2 m above the hinge anchor, shifted 0.15 m sideways per unit already in the spec);
    ``piston_axis``: its slide direction in the world; ``piston_mass_kg``: B.
    ``controller_defaults``: recommended controller settings for this joint (e.g.
    ``{"beta_bar": 400}``), stored in the model and used unless the user overrides them.
    The spec's options are left alone; see ``use_paper_options``.
    """
    if not name or any(c in name for c in ": \t\n"):
        raise ModelError(f"unit name {name!r} must be non-empty without ':' or whitespace")
    joint = spec.joint(hinge_joint)
    if joint is None:
        raise ModelError(f"unit {name!r}: no joint named {hinge_joint!r} in the model")
    if joint.type != mujoco.mjtJoint.mjJNT_HINGE:
        raise ModelError(
            f"unit {name!r}: joint {hinge_joint!r} is a {joint.type.name[6:].lower()} joint, "
            "not a hinge"
        )
    units = mjcf.existing_units(spec)
    if name in units:
        raise ModelError(f"the model already has a pneumatic unit named {name!r}")
    if hinge_joint in units.values():
        raise ModelError(f"hinge {hinge_joint!r} already has a pneumatic unit")
    slide, body_name, motor = f"{name}_slide", f"{name}_piston", f"{name}_motor"
    for kind, n in (("joint", slide), ("body", body_name), ("actuator", motor)):
        if getattr(spec, kind)(n) is not None:
            raise ModelError(f"unit {name!r}: the model already has a {kind} named {n!r}")
    if not (math.isfinite(piston_mass_kg) and piston_mass_kg > 0):
        raise ModelError(f"unit {name!r}: piston_mass_kg must be > 0, got {piston_mass_kg}")
    axis = np.asarray(piston_axis, dtype=float)
    if axis.shape != (3,) or not np.linalg.norm(axis) > 0:
        raise ModelError(
            f"unit {name!r}: piston_axis must be a non-zero 3-vector, got {piston_axis!r}"
        )
    axis = axis / np.linalg.norm(axis)
    params = replace(params or UnitParams(), slide_joint=slide, hinge_joint=hinge_joint)
    params.validate(mjcf.unit_text_name(name))
    if piston_pos is None:
        piston_pos = _hinge_anchor(spec, hinge_joint) + (-0.4, 0.15 * len(units), 0.2)

    bore = math.sqrt(params.area_front_m2 / math.pi)
    rod = (
        math.sqrt((params.area_front_m2 - params.area_back_m2) / math.pi)
        if (params.area_front_m2 > params.area_back_m2)
        else 0.3 * bore
    )
    visual = dict(contype=0, conaffinity=0, density=0.0)
    spec.worldbody.add_geom(
        name=f"{name}_cylinder",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[bore * 1.01, 0, 0],
        fromto=[
            *(np.asarray(piston_pos) - PISTON_STROKE_M * axis),
            *(np.asarray(piston_pos) + PISTON_STROKE_M * axis),
        ],
        rgba=[0.7, 0.7, 0.75, 0.3],
        **visual,
    )
    # ipos must be given: without it spec.to_xml() silently drops the <inertial> element.
    body = spec.worldbody.add_body(
        name=body_name,
        pos=list(map(float, piston_pos)),
        mass=piston_mass_kg,
        ipos=[0.0, 0.0, 0.0],
        inertia=[PISTON_INERTIA_KGM2] * 3,
        explicitinertial=True,
    )
    body.add_joint(name=slide, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=list(axis))
    body.add_geom(
        name=f"{name}_head",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[bore, 0, 0],
        fromto=[*(-0.01 * axis), *(0.01 * axis)],
        rgba=[0.2, 0.4, 0.8, 1],
        **visual,
    )
    body.add_geom(
        name=f"{name}_rod",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        size=[rod, 0, 0],
        fromto=[*(-(PISTON_STROKE_M + 0.04) * axis), *(-0.01 * axis)],
        rgba=[0.5, 0.5, 0.5, 1],
        **visual,
    )
    # Unclamped motor force F_m [N] on the piston, as in the paper.
    spec.add_actuator(
        name=motor,
        target=slide,
        trntype=mujoco.mjtTrn.mjTRN_JOINT,
        ctrllimited=mujoco.mjtLimited.mjLIMITED_FALSE,
    )
    mjcf.write_unit(spec, name, params, controller_defaults)
    reserve_userdata(spec)
    return params


def remove_pneumatic_unit(spec, name):
    """Remove unit ``name`` from ``spec``: its piston body (with its slide), its motor, its
    drawn cylinder and its ``<custom>`` entries; the hinge it drove stays, passive."""
    units = mjcf.existing_units(spec)
    if name not in units:
        raise ModelError(f"the model has no pneumatic unit named {name!r}")
    slide = mjcf.delete_unit(spec, name)
    for a in list(spec.actuators):
        if a.target == slide:
            spec.delete(a)
    joint = spec.joint(slide)
    if joint is not None:
        spec.delete(joint.parent)  # the piston body and everything on it
    geom = spec.geom(f"{name}_cylinder")
    if geom is not None:
        spec.delete(geom)
    return units[name]


# --- planar chains from a parameter file -------------------------------------------------

_TOP_KEYS = {"name", "timestep_s", "gravity_m_s2", "base_pos_m", "unit", "link"}
_LINK_KEYS = {
    "name",
    "joint",
    "length_m",
    "mass_kg",
    "com_m",
    "inertia_kgm2",
    "radius_m",
    "unit",
    "controller",
}
_UNIT_EXTRA = {"size_factor", "piston_mass_kg"}


def _number(value, where, positive=False, nonnegative=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ModelError(f"{where} must be a finite number, got {value!r}")
    if positive and not value > 0:
        raise ModelError(f"{where} must be > 0, got {value!r}")
    if nonnegative and value < 0:
        raise ModelError(f"{where} must be >= 0, got {value!r}")
    return float(value)


def _vector(value, where, n=3):
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ModelError(f"{where} must be a list of {n} numbers, got {value!r}")
    return [_number(v, f"{where}[{i}]") for i, v in enumerate(value)]


def _check_keys(table, allowed, where):
    if not isinstance(table, dict):
        raise ModelError(f"{where} must be a table, got {type(table).__name__}")
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ModelError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")


def _unit_overrides(table, where):
    _check_keys(table, _UNIT_FIELDS | _UNIT_EXTRA, where)
    return {k: _number(v, f"{where}.{k}") for k, v in table.items()}


def read_parameters(source):
    """A chain parameter table from a TOML or JSON file (by suffix), or a dict as is."""
    if isinstance(source, dict):
        return source, "<dict>"
    path = Path(source)
    if not path.is_file():
        raise ModelError(f"chain parameter file not found: {path}")
    text = path.read_text()
    try:
        if path.suffix.lower() == ".json":
            return json.loads(text), str(path)
        if path.suffix.lower() == ".toml":
            try:
                import tomllib
            except ImportError:  # Python 3.10
                raise ModelError(
                    f"{path}: reading TOML needs Python >= 3.11; use a .json file"
                ) from None
            return tomllib.loads(text), str(path)
    except (ValueError, json.JSONDecodeError) as exc:  # TOMLDecodeError is a ValueError
        raise ModelError(f"{path}: malformed {path.suffix[1:].upper()}: {exc}") from None
    raise ModelError(
        f"{path}: chain parameter files are .toml or .json, not {path.suffix or 'no suffix'!r}"
    )


def planar_chain(source):
    """An ``MjSpec`` of the planar serial chain described by a TOML/JSON file or a dict.

    Top level: ``name``, ``timestep_s`` (1e-4), ``gravity_m_s2`` (9.81, along -z; 0 for a
    horizontal plane), ``base_pos_m`` ([0, 0, 1]), ``[unit]`` defaults for every unit, and one
    ``[[link]]`` per joint, proximal first: ``name`` (body), ``joint`` (hinge and unit name),
    ``length_m`` (hinge to the next hinge), ``mass_kg``, ``com_m`` (hinge to centre of mass along
    the link), ``inertia_kgm2`` (about the centre of mass; a number, or 3 principal moments with
    the hinge axis y second), optional ``radius_m`` (drawing only) and ``[link.unit]``:
    ``UnitParams`` field overrides plus ``size_factor`` (see ``scaled``) and ``piston_mass_kg``;
    ``unit = false`` leaves the joint passive. Unspecified unit fields are Table 1.
    ``[link.controller]``: recommended controller settings for the joint (numbers).
    Raises ``ModelError`` naming the file and the offending key.
    """
    table, where = read_parameters(source)
    _check_keys(table, _TOP_KEYS, where)
    name = table.get("name", "chain")
    if not isinstance(name, str) or not name:
        raise ModelError(f"{where}: name must be a non-empty string")
    timestep = _number(table.get("timestep_s", 1e-4), f"{where}: timestep_s", positive=True)
    gravity = _number(table.get("gravity_m_s2", 9.81), f"{where}: gravity_m_s2", nonnegative=True)
    base = _vector(table.get("base_pos_m", [0.0, 0.0, 1.0]), f"{where}: base_pos_m")
    defaults = _unit_overrides(table.get("unit", {}), f"{where}: [unit]")
    links = table.get("link")
    if not isinstance(links, list) or not links:
        raise ModelError(f"{where}: needs at least one [[link]] table")

    spec = mujoco.MjSpec()
    spec.modelname = name
    spec.compiler.degree = False
    use_paper_options(spec, timestep)
    spec.option.gravity = [0.0, 0.0, -gravity]
    parent, pos, units, seen = spec.worldbody, base, [], set()
    for i, link in enumerate(links):
        lw = f"{where}: link {i + 1}"
        _check_keys(link, _LINK_KEYS, lw)
        missing = sorted(
            {"name", "joint", "length_m", "mass_kg", "com_m", "inertia_kgm2"} - set(link)
        )
        if missing:
            raise ModelError(f"{lw}: missing key(s) {missing}")
        for key in ("name", "joint"):
            if (
                not isinstance(link[key], str)
                or not link[key]
                or any(c in link[key] for c in ": \t")
            ):
                raise ModelError(f"{lw}: {key} must be a non-empty string without ':' or spaces")
            if (key, link[key]) in seen:
                raise ModelError(
                    f"{lw}: {key} {link[key]!r} is used twice; link and joint names must be unique"
                )
            seen.add((key, link[key]))
        length = _number(link["length_m"], f"{lw}: length_m", positive=True)
        mass = _number(link["mass_kg"], f"{lw}: mass_kg", positive=True)
        com = _number(link["com_m"], f"{lw}: com_m")
        inertia = link["inertia_kgm2"]
        inertia = (
            [_number(inertia, f"{lw}: inertia_kgm2", positive=True)] * 3
            if not isinstance(inertia, list)
            else _vector(inertia, f"{lw}: inertia_kgm2")
        )
        if min(inertia) <= 0:
            raise ModelError(f"{lw}: inertia_kgm2 must be positive, got {inertia}")
        radius = _number(link.get("radius_m", 0.02), f"{lw}: radius_m", positive=True)
        try:
            body = parent.add_body(
                name=link["name"],
                pos=pos,
                mass=mass,
                ipos=[0.0, 0.0, -com],
                inertia=inertia,
                explicitinertial=True,
            )
        except ValueError as exc:
            raise ModelError(f"{lw}: {exc}") from None
        body.add_joint(name=link["joint"], type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0])
        body.add_geom(
            name=f"{link['name']}_geom",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[radius, 0, 0],
            fromto=[0, 0, 0, 0, 0, -length],
            rgba=[0.9, 0.5, 0.2, 1],
            contype=0,
            conaffinity=0,
            density=0.0,
        )
        unit = link.get("unit", {})
        if unit is not False:
            over = {**defaults, **_unit_overrides(unit, f"{lw}: [link.unit]")}
            size = over.pop("size_factor", 1.0)
            piston_mass = over.pop("piston_mass_kg", PISTON_MASS_KG)
            try:
                params = scaled(UnitParams(**over), size)
            except ModelError as exc:
                raise ModelError(f"{lw}: {exc}") from None
            ctl = link.get("controller", {})
            if not isinstance(ctl, dict):
                raise ModelError(f"{lw}: [link.controller] must be a table of numbers, got {ctl!r}")
            ctl = {k: _number(v, f"{lw}: [link.controller].{k}") for k, v in ctl.items()}
            units.append((link["joint"], params, piston_mass, ctl))
        parent, pos = body, [0.0, 0.0, -length]
    if not units:
        raise ModelError(f"{where}: no pneumatic unit (every link has unit = false)")
    for k, (joint, params, piston_mass, ctl) in enumerate(units):
        # Master cylinders in a column behind the base, off the body (visual placement only).
        add_pneumatic_unit(
            spec,
            joint,
            joint,
            params,
            piston_mass_kg=piston_mass,
            piston_pos=[base[0] - 0.5, 0.0, base[2] + 0.3 - 0.15 * k],
            controller_defaults=ctl,
        )
    return spec


def _full(values):
    return " ".join(repr(float(v)) for v in values)


def to_xml(spec):
    """``spec.to_xml()`` with every number the dynamics depend on written in full precision.

    MuJoCo 4.0.1's XML writer keeps 6 significant digits, so a scaled vane radius or a phase
    of pi/2 would not survive a save and reload. Here the ``<numeric>`` data, body positions,
    ``<inertial>`` mass/pos/diaginertia, joint axes, the timestep and gravity are rewritten
    from the spec with ``repr`` (shortest exact decimal); visual-only numbers stay rounded.
    """
    root = ElementTree.fromstring(spec.to_xml())
    for el in root.iter("numeric"):
        el.set("data", _full(spec.numeric(el.get("name")).data))
    for el in root.iter("body"):
        body = spec.body(el.get("name")) if el.get("name") else None
        if body is None:
            continue
        if el.get("pos") is not None:
            el.set("pos", _full(body.pos))
        inertial = el.find("inertial")
        if inertial is not None:
            inertial.set("mass", repr(float(body.mass)))
            inertial.set("pos", _full(body.ipos))
            if inertial.get("diaginertia") is not None:
                inertial.set("diaginertia", _full(body.inertia))
    for el in root.iter("joint"):
        joint = spec.joint(el.get("name")) if el.get("name") else None
        if joint is not None and el.get("axis") is not None:
            el.set("axis", _full(joint.axis))
    option = root.find("option")
    if option is not None:
        option.set("timestep", repr(float(spec.option.timestep)))
        if option.get("gravity") is not None:
            option.set("gravity", _full(spec.option.gravity))
    ElementTree.indent(root, space="  ")
    return ElementTree.tostring(root, encoding="unicode") + "\n"


def chain_xml(source):
    """The MJCF text of a chain, with a header naming the parameter file it came from."""
    spec = planar_chain(source)
    origin = Path(source).name if not isinstance(source, dict) else "a parameter dict"
    header = (
        f"<!-- Generated by pneuseal_mj.build from {origin}; edit that file and regenerate:\n"
        f"     python -m pneuseal_mj.build {origin} -o {spec.modelname}.xml -->\n"
    )
    return header + to_xml(spec)


def main(argv=None):
    p = argparse.ArgumentParser(
        prog="python -m pneuseal_mj.build",
        description="Write the MJCF of a planar pneumatic chain.",
    )
    p.add_argument("parameters", help="chain parameter file (.toml or .json)")
    p.add_argument("-o", "--out", required=True, help="MJCF file to write")
    args = p.parse_args(argv)
    try:
        check_writable(args.out)
        text = chain_xml(args.parameters)
    except (ModelError, ParameterError) as exc:
        print(f"pneuseal: error: {exc}", file=sys.stderr)
        return 2
    Path(args.out).write_text(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
