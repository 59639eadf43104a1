"""Model parameters by name: every value a sweep, a perturbation or ``--param`` can set.

``UNIT.FIELD`` names a ``UnitParams`` field stored in the model's numerics, or one of the
unit's rigid-body quantities (``DYNAMICS``: piston mass, link inertia about the hinge, mgh);
``apply_overrides`` writes them into a copy of the model, absolute and SI.
"""

import copy
import math

import mujoco
import numpy as np

from . import mjcf
from .errors import ModelError, ParameterError
from .model import PneumaticModel

DYNAMICS = ("piston_mass_kg", "link_inertia_kgm2", "mgh_nm")


def parameter_names(pmodel):
    """Every name ``apply_overrides`` accepts: ``UNIT.FIELD`` per UnitParams field, plus dynamics.

    ``UNIT.polytropic_exponent`` only where the model stores it (a 13th gas value): the size of
    a numeric is structure, the same in every model copy. ``PneumaticModel.load`` and
    ``from_xml_string`` store it (n = 1) in every model; a wrapped raw MjModel may not.
    """
    return [
        f"{u.name}.{f}"
        for u in pmodel.units
        for f in (*mjcf.stored_fields(pmodel.model, u.name), *DYNAMICS)
    ]


def unit_dynamics(m, u):
    """(piston mass [kg], hinge inertia about its axis [kg m^2], mgh [N m]) of unit ``u`` in ``m``.

    Read as ``NumpyPlant.from_model`` does: diagonal of the mass matrix at qpos0, and the gravity
    torque on the hinge at theta = pi/2.
    """
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    d.qpos[u.hinge_qpos] = math.pi / 2
    mujoco.mj_forward(m, d)
    return M[u.slide_dof, u.slide_dof], M[u.hinge_dof, u.hinge_dof], d.qfrc_bias[u.hinge_dof]


def _hinge_body(m, u):
    jid = int(
        np.flatnonzero(
            (m.jnt_qposadr == u.hinge_qpos) & (m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)
        )[0]
    )
    return jid, int(m.jnt_bodyid[jid])


def apply_overrides(pmodel, overrides):
    """A new PneumaticModel (own MjModel copy) with the named values written (absolute, SI).

    Unknown name -> ParameterError naming it; unphysical result -> ModelError naming it.
    ``UNIT.mgh_nm`` moves the link's centre of mass along its arm (the inertia about the
    hinge kept); ``UNIT.link_inertia_kgm2`` changes the link's principal inertia about the
    hinge axis (which must be a principal axis of the link body).
    """
    overrides = dict(overrides or {})
    known = set(parameter_names(pmodel))
    for name in overrides:
        if name not in known:
            raise ParameterError(
                f"unknown parameter {name!r}; parameters are UNIT.FIELD, e.g. "
                f"{parameter_names(pmodel)[:2]} (see batch.parameter_names)"
            )
    m = copy.copy(pmodel.model)
    for name, value in overrides.items():
        unit, field = name.split(".", 1)
        v = float(value)
        if not math.isfinite(v):
            raise ModelError(f"{name} = {value} is not finite")
        if field in DYNAMICS:
            continue
        m.numeric_data[mjcf.value_index(m, unit, field)] = v
    for u in pmodel.units:
        mgh = overrides.get(f"{u.name}.mgh_nm")
        inertia = overrides.get(f"{u.name}.link_inertia_kgm2")
        mass = overrides.get(f"{u.name}.piston_mass_kg")
        if mass is not None:
            if not mass > 0:
                raise ModelError(f"{u.name}.piston_mass_kg = {mass} must be > 0")
            sj = int(np.flatnonzero(m.jnt_qposadr == u.slide_qpos)[0])
            m.body_mass[m.jnt_bodyid[sj]] += mass - unit_dynamics(m, u)[0]
        if mgh is not None or inertia is not None:
            _, I0, mgh0 = unit_dynamics(m, u)
            jid, body = _hinge_body(m, u)
            if mgh is not None:
                if mgh0 == 0.0:
                    raise ModelError(f"{u.name}.mgh_nm: the link has no gravity torque to scale")
                a = m.jnt_axis[jid]
                r = m.body_ipos[body] - m.jnt_pos[jid]
                along = (r @ a) * a
                m.body_ipos[body] = m.jnt_pos[jid] + along + (r - along) * (mgh / mgh0)
            target = I0 if inertia is None else inertia
            _set_axis_inertia(
                m,
                u,
                jid,
                body,
                target,
                f"{u.name}.{'link_inertia_kgm2' if inertia is not None else 'mgh_nm'}",
            )
        if mass is not None or mgh is not None or inertia is not None:
            mujoco.mj_setConst(m, mujoco.MjData(m))
    out = PneumaticModel(m, source=pmodel.source)
    for u in out.units:
        u.params.validate(f"{u.name}")
    return out


def _set_axis_inertia(m, u, jid, body, target, name):
    axis = m.jnt_axis[jid]
    # hinge axis in the body's inertial frame: must be one of its principal axes
    q = m.body_iquat[body]
    local = np.zeros(3)
    mujoco.mju_rotVecQuat(local, axis, np.array([q[0], -q[1], -q[2], -q[3]]))
    j = int(np.argmax(np.abs(local)))
    if not np.isclose(abs(local[j]), 1.0, atol=1e-9):
        raise ModelError(f"{name}: the hinge axis is not a principal axis of the link body")
    I_now = unit_dynamics(m, u)[1]
    inertia = m.body_inertia[body].copy()
    inertia[j] += target - I_now
    if not inertia[j] > 0:
        raise ModelError(
            f"{name} = {target}: the link's inertia about the hinge would be "
            f"{inertia[j]:.4g} kg m^2 (<= 0)"
        )
    # keep a physical body (triangle inequality): the other two moments, which a hinge about
    # this axis does not feel, grow to half of it if they must
    others = [i for i in range(3) if i != j]
    inertia[others] = np.maximum(inertia[others], inertia[j] / 2)
    m.body_inertia[body] = inertia
