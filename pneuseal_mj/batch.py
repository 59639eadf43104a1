"""TEMPORARY STAND-IN for the batched engine of issue 8 (branch h-batch owns the real one).

This module implements the names of the batch contract (``parameter_names``,
``apply_overrides``, ``BatchJob``, ``BatchOutcome``, ``run_batch``) serially on top of
``runner.run`` so that ``pneuseal sweep`` can be built and tested before the real engine lands.
It runs one simulation after the other on one core and has no ``BatchPlant``. When the real
``batch.py`` is merged, this file is replaced by it entirely.

Model parameters are named ``UNIT.FIELD`` (SI, absolute values): FIELD is a ``UnitParams``
field, or ``piston_mass_kg`` (the slide dof's mass [kg]), ``link_inertia_kgm2`` (the hinge
dof's inertia about its axis [kg m^2]) or ``mgh_nm`` (the amplitude of the gravity torque on
the hinge [N m]).
"""

import copy
import math
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from .errors import ModelError, ParameterError, SimulationError
from .model import PneumaticModel
from .params import GROUPS, PREFIX
from .simulation import Settings

BODY_FIELDS = ("piston_mass_kg", "link_inertia_kgm2", "mgh_nm")
UNIT_FIELDS = tuple(f for names in GROUPS.values() for f in names)


def parameter_names(pmodel):
    """Every overridable model parameter of ``pmodel``, as ``UNIT.FIELD``."""
    return [f"{u.name}.{f}" for u in pmodel.units for f in UNIT_FIELDS + BODY_FIELDS]


def _split(pmodel, name):
    unit, sep, field = name.partition(".")
    if not sep or unit not in pmodel.unit_names or field not in UNIT_FIELDS + BODY_FIELDS:
        raise ParameterError(f"unknown model parameter {name!r}; parameters are UNIT.FIELD with UNIT "
                             f"in {pmodel.unit_names} and FIELD a UnitParams field or one of {list(BODY_FIELDS)}")
    return pmodel.unit(unit), field


def _numeric_slice(m, name):
    i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, name)
    adr = int(m.numeric_adr[i])
    return slice(adr, adr + int(m.numeric_size[i]))


def body_values(m, unit):
    """(piston mass [kg], hinge inertia [kg m^2], gravity torque amplitude [N m]) at qpos0."""
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return (float(M[unit.slide_dof, unit.slide_dof]), float(M[unit.hinge_dof, unit.hinge_dof]),
            float(np.hypot(*_torque_vector(m, unit))))


def _torque_vector(m, unit):
    """Gravity torque on the hinge at hinge angles 0 and pi/2 (others at qpos0): it is
    a cos(theta) + b sin(theta), so these are (a, b) [N m]."""
    d = mujoco.MjData(m)
    out = []
    for angle in (0.0, math.pi / 2):
        d.qpos[:] = m.qpos0
        d.qpos[unit.hinge_qpos] = angle
        mujoco.mj_forward(m, d)
        out.append(d.qfrc_bias[unit.hinge_dof])
    return np.array(out)


def _axis_inertia(m, body, axis):
    """Inertia of ``body`` about its centre of mass around ``axis`` (body frame) [kg m^2]."""
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, m.body_iquat[body])
    a = R.reshape(3, 3).T @ axis
    return float(a @ (m.body_inertia[body] * a))


def _set_body_values(m, unit, targets, where):
    """Write piston mass, link inertia and mgh into ``m`` (in that order; inertia last)."""
    slide_body = int(m.jnt_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, unit.params.slide_joint)])
    hinge = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, unit.params.hinge_joint)
    link = int(m.jnt_bodyid[hinge])
    for key, value in targets.items():
        if not value > 0:
            raise ModelError(f"{where}.{key} = {value} must be > 0")
    d = mujoco.MjData(m)
    mass0, inertia0, _ = body_values(m, unit)
    if "piston_mass_kg" in targets:
        m.body_mass[slide_body] += targets["piston_mass_kg"] - mass0
        if not m.body_mass[slide_body] > 0:
            raise ModelError(f"{where}.piston_mass_kg = {targets['piston_mass_kg']} leaves body "
                             f"{slide_body} a non-positive mass")
    if "mgh_nm" in targets:
        # Scale the link's mass by k^2 and its centre-of-mass offset by 1/k: its gravity torque
        # scales by k and its inertia about the hinge stays. The torque vector is C + k B
        # (B: the link's own share, C: the bodies below it); solve |C + k B| = target, k > 0.
        mass = m.body_mass[link]
        ipos = m.body_ipos[link].copy()
        offset = ipos - m.jnt_pos[hinge]
        total = _torque_vector(m, unit)
        m.body_mass[link] = 0.0
        mujoco.mj_setConst(m, d)
        c = _torque_vector(m, unit)
        b = total - c
        target = targets["mgh_nm"]
        qa, qb, qc = b @ b, 2 * b @ c, c @ c - target**2
        disc = qb * qb - 4 * qa * qc
        k = (-qb + math.sqrt(disc)) / (2 * qa) if qa > 0 and disc >= 0 else -1.0
        if not k > 0:
            raise ModelError(f"{where}.mgh_nm = {target} cannot be reached by scaling the link's mass")
        m.body_mass[link] = mass * k * k
        m.body_ipos[link] = m.jnt_pos[hinge] + offset / k
        mujoco.mj_setConst(m, d)
    inertia_target = targets.get("link_inertia_kgm2", inertia0)
    _, inertia_now, _ = body_values(m, unit)
    own = _axis_inertia(m, link, m.jnt_axis[hinge])
    scale = 1.0 + (inertia_target - inertia_now) / own if own > 0 else -1.0
    if not scale > 0:
        raise ModelError(f"{where}.link_inertia_kgm2 = {inertia_target} is below what the link's "
                         f"mass and centre of mass alone give")
    m.body_inertia[link] *= scale
    mujoco.mj_setConst(m, d)
    return targets


def _check_body_values(m, unit, targets):
    got = dict(zip(BODY_FIELDS, body_values(m, unit)))
    for key, want in targets.items():
        if not math.isclose(got[key], want, rel_tol=1e-9, abs_tol=1e-12):
            raise ModelError(f"{unit.name}.{key} = {want} could not be realised together with the "
                             f"other overrides (got {got[key]})")


def apply_overrides(pmodel, overrides):
    """A new ``PneumaticModel`` (its own MjModel copy) with ``overrides`` {"UNIT.FIELD": value} written.

    Unknown names raise ``ParameterError``; an unphysical result raises ``ModelError`` naming it.
    """
    if not overrides:
        return pmodel
    per_unit = {}
    for name, value in overrides.items():
        unit, field = _split(pmodel, name)
        value = float(value)
        if not math.isfinite(value):
            raise ModelError(f"{name} = {value} is not finite")
        per_unit.setdefault(unit.name, {})[field] = value
    m = copy.deepcopy(pmodel.model)
    body_targets = []
    for unit_name, values in per_unit.items():
        unit = pmodel.unit(unit_name)
        where = f"{PREFIX}{unit_name}"
        gas_like = {k: v for k, v in values.items() if k in UNIT_FIELDS}
        replace(unit.params, **gas_like).validate(unit_name)
        for group, names in GROUPS.items():
            sl = _numeric_slice(m, f"{where}:{group}")
            for j, f in enumerate(names):
                if f in gas_like:
                    m.numeric_data[sl.start + j] = gas_like[f]
        body = {k: v for k, v in values.items() if k in BODY_FIELDS}
        if body:
            body_targets.append((unit, _set_body_values(m, unit, body, unit_name)))
    for unit, targets in body_targets:  # a link's mass also acts on the joints above it
        _check_body_values(m, unit, targets)
    return PneumaticModel(m, source=pmodel.source)


@dataclass
class BatchJob:
    """One simulation of a batch; every field may differ between jobs (see ``runner.run``)."""

    controller: object = "tde"
    controller_options: object = None
    references: object = None
    settings: Settings = None
    overrides: dict = None
    label: str = ""


@dataclass
class BatchOutcome:
    status: str                 # "completed" or the message of the error that stopped the run
    error_type: str = None      # None, "ChamberCollapseError", "DivergenceError", ...
    metrics: list = None        # per unit, as SimulationResult.metrics()
    n_samples: int = 0
    result: object = None       # the (partial) SimulationResult when keep_series=True


def run_batch(model, jobs, nthread=None, keep_series=False, progress=None):
    """Run ``jobs`` (``BatchJob``) on ``model`` (path, PneumaticModel or None); one outcome each.

    Stand-in: serial, ``nthread`` is ignored. A failing simulation never raises out of
    ``run_batch``; Ctrl-C raises ``KeyboardInterrupt``.
    """
    from . import runner

    pmodel = model if isinstance(model, PneumaticModel) else PneumaticModel.load(model)
    jobs = list(jobs)
    plants = [apply_overrides(pmodel, j.overrides) for j in jobs]  # bad input before any run
    settings = [(j.settings or Settings()).validate() for j in jobs]
    lengths = [int(round(s.duration_s / s.control_period_s)) for s in settings]
    done = 0
    outcomes = []
    for job, pm, s, n in zip(jobs, plants, settings, lengths):
        try:
            result = runner.run(pm, controller=job.controller, controller_options=job.controller_options,
                                references=job.references, settings=s)
            error_type = None
        except SimulationError as exc:
            if isinstance(exc.__context__, KeyboardInterrupt):
                raise KeyboardInterrupt from None
            result, error_type = exc.result, type(exc).__name__
        outcomes.append(BatchOutcome(result.status, error_type, result.metrics(), result.n_samples,
                                     result if keep_series else None))
        done += n
        if progress is not None:
            progress(done, sum(lengths))
    return outcomes
